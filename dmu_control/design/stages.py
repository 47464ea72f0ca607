"""A stage-structured NLP: small per-stage functions, their exact derivatives, assembled sparse.

A direct-collocation OCP is a sum of stages (intervals) that each touch a
few variables.  CasADi's automatic derivatives of the whole expanded NLP
are one long instruction stream per derivative (343 000 instructions for
the Lagrangian Hessian of the pressure OCP at N = 200) that the virtual
machine streams from memory at every call.  Here each stage *type* is one
small SX function ``S(v, c, p) -> (g, f)`` of its local variables ``v``
(gathered from the decision vector by an index column per instance),
per-instance constants ``c`` and the NLP parameters ``p``.  Its gradient,
Jacobian and Lagrangian Hessian are derived symbolically once per type
(a few hundred instructions each), compiled to C on request or when cached
(:mod:`dmu_control.core.compiled`; the code does not depend on the number
of instances, so one library serves every N of a design) and mapped over the
instances; the global vectors and sparse matrices are assembled by constant
sparse scatter matrices.  The functions are handed to ``nlpsol`` as its
``grad_f``, ``jac_g`` and ``hess_lag`` (the signatures of CasADi's own
``nlp_grad_f``, ``nlp_jac_g`` and ``nlp_hess_l``).

The equations are not copied: every stage function is built from the
model's functions by the caller, and :meth:`StageNLP.reference` gives the
same NLP as one expression for CasADi's own derivatives (tests compare the
two).

Constraint rows are ordered stage type by stage type, instance by instance.  The same stage list can
be ordered stage by stage for an OCP solver (:mod:`dmu_control.design.stage_order`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from dmu_control.core.compiled import compile_functions


@dataclass
class Stage:
    """One stage type and its instances.

    Attributes
    ----------
    name : str
        Identifier (C-safe) of the stage type.
    fun : casadi.Function
        SX function ``(v, c, p) -> (g, f)``: local constraint rows (column)
        and objective contribution (scalar).
    vi : ndarray of int, shape (nv, n)
        Decision-vector index of each local variable, one column per
        instance; the indices of one instance are distinct.
    c : ndarray, shape (nc, n)
        Per-instance constants.
    """

    name: str
    fun: ca.Function
    vi: np.ndarray
    c: np.ndarray

    @property
    def n(self) -> int:
        return int(self.vi.shape[1])


class _Local(NamedTuple):
    """Sizes and derivative sparsity of one stage type."""

    ng: int
    nv: int
    J: ca.Sparsity  # local Jacobian of g
    H: ca.Sparsity  # lower triangle of the local Lagrangian Hessian


def _scatter(rows: np.ndarray, n_rows: int, n_cols: int) -> ca.DM:
    """A constant 0/1 matrix that adds entry ``j`` of a vector into row ``rows[j]``."""
    cols = np.arange(len(rows))
    sp = ca.Sparsity.triplet(n_rows, n_cols, rows.tolist(), cols.tolist())
    return ca.DM(sp, 1.0)


class StageNLP:
    """The NLP ``min sum f_s  s.t.  g = [g_s ...]`` of the stages, with assembled exact derivatives.

    Parameters
    ----------
    nx : int
        Number of decision variables.
    np_ : int
        Number of NLP parameters.
    stages : list of Stage
    compiled : bool, optional
        ``True``: evaluate the stage functions as compiled C (compiled now
        when this machine has no cached library, which takes 10-30 s).
        ``None`` (default): compiled C when the library is cached, CasADi's VM
        otherwise -- the generated code contains the scenario's constants, so
        every new design is a new library, and one optimisation of it is over
        in a few seconds on the VM (measured: 5-7 s on the VM against 35 s
        with the compiler run for a design of the coverage study; the VM runs
        the same numbers to rounding).  ``False``: the VM.
    """

    def __init__(self, nx: int, np_: int, stages: list[Stage], *, compiled: bool | None = None) -> None:
        self.nx, self.np, self.stages = nx, np_, stages
        x = ca.MX.sym("x", nx)
        p = ca.MX.sym("p", np_)
        self.x, self.p = x, p
        # per stage type: the local derivative functions (SX)
        funs: list[ca.Function] = []
        self._local: list[_Local] = []
        for s in stages:
            v, c, pp = s.fun.sx_in()
            g, f = s.fun(v, c, pp)
            ng, nv = g.shape[0], v.shape[0]
            if s.vi.shape[0] != nv:
                raise ValueError(f"stage {s.name}: {s.vi.shape[0]} indices for {nv} local variables")
            for k in range(s.n):
                if len(set(s.vi[:, k].tolist())) != nv:
                    raise ValueError(f"stage {s.name}, instance {k}: repeated variable indices")
            lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ng)
            J = ca.jacobian(g, v)
            H = ca.tril(ca.hessian(lf * f + ca.dot(lg, g), v)[0])
            opts = {"cse": True}
            F_fg = ca.Function(f"{s.name}_fg", [v, c, pp], [g, f], opts)
            F_gf = ca.Function(f"{s.name}_gf", [v, c, pp], [f, ca.gradient(f, v)], opts)
            F_jac = ca.Function(f"{s.name}_jac", [v, c, pp], [g, J.nz[:]], opts)
            F_hess = ca.Function(f"{s.name}_hess", [v, c, pp, lf, lg], [H.nz[:]], opts)
            # (adj1_*: the reverse derivative of F_fg in the library, for nlpsol's multiplier gradient)
            funs += [F_fg, F_gf, F_jac, F_hess, F_fg.reverse(1)]
            self._local.append(_Local(ng, nv, J.sparsity(), H.sparsity()))
        ext = compile_functions(funs, "stages", build=compiled is True) if compiled is not False else None
        if compiled is True and ext is None:
            raise RuntimeError("compiling the stage functions failed")
        self.compiled = ext is not None
        self._fg_sx = funs[0::5]  # the SX stage functions themselves (for reference())
        use = ext if ext is not None else funs
        self.ng = sum(loc.ng * s.n for loc, s in zip(self._local, stages))
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ng)
        grad_parts, jac_g_parts, jac_parts, hess_parts = [], [], [], []
        f_grad_parts = []  # the objective again from the gradient functions: nlp_grad_f does not evaluate g
        grad_rows, jac_r, jac_c, hess_r, hess_c = [], [], [], [], []
        off = 0
        self.g, self.f = self._fg(use[0::5])
        for i, (s, loc) in enumerate(zip(stages, self._local)):
            ng, nv, n = loc.ng, loc.nv, s.n
            F_gf, F_jac, F_hess = use[5 * i + 1:5 * i + 4]
            V, C = self._gather(s)
            fk2, Gk = F_gf.map(n)(V, C, p)
            f_grad_parts.append(ca.sum2(fk2))
            grad_parts.append(ca.vec(Gk))
            grad_rows.append(s.vi.ravel(order="F"))
            gk3, Jk = F_jac.map(n)(V, C, p)
            jac_g_parts.append(ca.vec(gk3))
            jac_parts.append(ca.vec(Jk))
            # global positions of the local entries, instance by instance (the order of vec(Jk), vec(Hk))
            r_loc, c_loc = (np.array(t, int) for t in loc.J.get_triplet())
            jac_r.append((off + np.arange(n)[:, None] * ng + r_loc).ravel())
            jac_c.append(s.vi[c_loc, :].T.ravel())
            Lk = ca.reshape(lam_g[off:off + ng * n], ng, n)
            Hk = F_hess.map(n)(V, C, p, lam_f, Lk)
            hess_parts.append(ca.vec(Hk))
            a, b = (np.array(t, int) for t in loc.H.get_triplet())
            ga, gb = s.vi[a, :].T.ravel(), s.vi[b, :].T.ravel()
            hess_r.append(np.minimum(ga, gb))  # upper triangle of the global Hessian
            hess_c.append(np.maximum(ga, gb))
            off += ng * n
        cat = np.concatenate
        grad_all = ca.vertcat(*grad_parts)
        grad_rows_a = cat(grad_rows)
        A_grad = _scatter(grad_rows_a, nx, len(grad_rows_a))
        grad = ca.mtimes(A_grad, grad_all)
        # Jacobian: every local entry has its own global entry (rows belong to one stage)
        jr, jc = cat(jac_r), cat(jac_c)
        sp_j, mapping = ca.Sparsity.triplet(self.ng, nx, jr.tolist(), jc.tolist(), True)
        mp = np.asarray(mapping, int)
        if len(set(mp.tolist())) != len(mp):
            raise ValueError("two stage Jacobian entries map to the same global entry")
        jac_nz = ca.mtimes(_scatter(mp, sp_j.nnz(), len(mp)), ca.vertcat(*jac_parts))
        # Hessian: entries of stages that share variables add up
        hr, hc = cat(hess_r), cat(hess_c)
        sp_h, mapping = ca.Sparsity.triplet(nx, nx, hr.tolist(), hc.tolist(), True)
        mp = np.asarray(mapping, int)
        hess_nz = ca.mtimes(_scatter(mp, sp_h.nnz(), len(mp)), ca.vertcat(*hess_parts))
        f_grad = sum(f_grad_parts[1:], f_grad_parts[0])
        self.grad_f = ca.Function("nlp_grad_f", [x, p], [f_grad, grad], ["x", "p"], ["f", "grad_f_x"])
        self.jac_g = ca.Function("nlp_jac_g", [x, p], [ca.vertcat(*jac_g_parts), ca.MX(sp_j, jac_nz)],
                                 ["x", "p"], ["g", "jac_g_x"])
        self.hess_lag = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.MX(sp_h, hess_nz)],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    @property
    def nlp(self) -> dict[str, ca.MX]:
        """The NLP for ``nlpsol`` (with :attr:`options` for its derivatives): objective and constraints
        evaluated by the compiled stage functions."""
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    @property
    def options(self) -> dict[str, object]:
        """``nlpsol`` options that hand it the assembled derivative functions."""
        return {"grad_f": self.grad_f, "jac_g": self.jac_g, "hess_lag": self.hess_lag,
                "calc_lam_p": False, "calc_lam_x": False, "calc_multipliers": False}

    def reference(self) -> dict[str, ca.MX]:
        """The same NLP built from the SX stage functions only (for CasADi's own derivatives)."""
        g, f = self._fg(self._fg_sx)
        return {"x": self.x, "p": self.p, "f": f, "g": g}

    def _gather(self, s: Stage) -> tuple[ca.MX, ca.DM]:
        """The local variables (one column per instance) and constants of stage type ``s``."""
        nv, n = s.vi.shape
        return ca.reshape(self.x[s.vi.ravel(order="F").tolist()], nv, n), ca.DM(np.asarray(s.c, float).reshape(-1, n))

    def _fg(self, fg: list[ca.Function]) -> tuple[ca.MX, ca.MX]:
        """Constraints and objective of all instances from the stage functions ``fg`` (one per type)."""
        g_parts, f_parts = [], []
        for F, s in zip(fg, self.stages):
            gk, fk = F.map(s.n)(*self._gather(s), self.p)
            g_parts.append(ca.vec(gk))
            f_parts.append(ca.sum2(fk))
        return ca.vertcat(*g_parts), sum(f_parts[1:], f_parts[0])
