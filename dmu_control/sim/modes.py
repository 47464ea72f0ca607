"""Compiled functions of one clutch-mode set: right-hand side, outputs, event functions.

Between events the modes are fixed and the right-hand side is smooth; it is
built from the one definition in :mod:`dmu_control.model.chain` as CasADi
``SX`` and evaluated by the integrators (:mod:`dmu_control.sim.integrators`)
and, mapped over the samples, for the outputs and event functions.

The functions take ``(t, x, uh)``: time, dynamic state and held inputs.  The
integrators evaluate the plant at ``min(max(t, t_lo), t_hi)``, inside the
*input window* ``(t_lo, t_hi)``: between two declared discontinuities of the
inputs it is the open interval between them (``nextafter`` of each), so a step
that ends on a discontinuity sees the inputs' limit from inside the interval
whichever way the plant writes the jump (``t < t_s`` or ``t <= t_s``); samples
are evaluated at their time clipped to the window the same way.  Without
discontinuities the window is ``(-inf, inf)`` and changes nothing.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from dmu_control.core.compiled import SampleLoop, compile_functions, compile_loop
from dmu_control.model.chain import CASADI, FORWARD, STUCK

if TYPE_CHECKING:
    from dmu_control.sim.simulate import Simulator

EV_TOL = 1e-9  # an event function below -EV_TOL (1 + |g|) has crossed zero
BLOCK = 256  # samples per evaluation of the mapped output and event functions in CasADi's VM
#: Scale of the break-away detector carried by a stuck element's dissipation state (see :class:`Mode`).
DETECTOR_GAIN = 1e-20
NO_WINDOW = (-np.inf, np.inf)


class Fast:
    """Zero-copy evaluation of a CasADi Function through its buffer API.

    ``np.array(DM)`` converts element by element; for thousands of samples
    that costs more than the integration itself.
    """

    def __init__(self, F: ca.Function, n_in: Sequence[int], n_out: Sequence[int]) -> None:
        self.F = F
        self.buf, self.trig = F.buffer()
        self.ins = []
        for i in n_in:
            a = np.zeros(F.nnz_in(i))
            self.buf.set_arg(i, memoryview(a))
            self.ins.append(a)
        self.outs = []
        for i in n_out:
            if not F.sparsity_out(i).is_dense():
                raise ValueError("fast evaluation needs dense outputs")
            a = np.zeros(F.nnz_out(i))
            self.buf.set_res(i, memoryview(a))
            self.outs.append((a, (F.size1_out(i), F.size2_out(i))))

    def __call__(self, *args: Any) -> list[np.ndarray]:
        for a, v in zip(self.ins, args):
            a[:] = np.ravel(np.asarray(v, dtype=float), order="F")
        return self.trigger()

    def trigger(self) -> list[np.ndarray]:
        """Evaluate with the inputs as they stand in :attr:`ins` (written in place by the caller)."""
        self.trig()
        return [a.reshape(shape, order="F").copy() for a, shape in self.outs]


def blockwise(G: Fast, *cols: np.ndarray) -> np.ndarray:
    """A function mapped over :data:`BLOCK` samples (columns), evaluated block by block (the last one
    padded with its last sample)."""
    n, B = cols[0].shape[1], BLOCK
    out = []
    for i in range(0, n, B):
        j = min(i + B, n)
        blk = [c[:, i:j] for c in cols]
        if j - i < B:
            blk = [np.concatenate([c, np.repeat(c[:, -1:], B - (j - i), axis=1)], axis=1) for c in blk]
        out.append(G(*blk)[0][:, : j - i])
    return np.concatenate(out, axis=1) if len(out) > 1 else out[0]


def _detectors(margins: list[tuple[Any, Any]]) -> list[Any]:
    """``DETECTOR_GAIN * sum(max(-z, 0))`` over each stuck element's two shifted margins ``z``, with a
    structurally zero derivative.

    The detectors must not change the integration: a dependence of the energy
    rows on the state would add entries to the Newton matrix, whose sparse LU
    then orders and rounds differently (measured: 1e-8 relative changes of the
    shipped start-ups).  CasADi's ``stop_diff`` (MX only) expands to a call
    node without derivatives; its inputs are the margins the right-hand side
    computes anyway.
    """
    r = ca.SX.sym("r", 2)
    z = r + EV_TOL * (1 + ca.fabs(r))
    inner = ca.Function("detector", [r], [DETECTOR_GAIN * ca.sum1(ca.fmax(-z, 0.0))])
    rm = ca.MX.sym("r", 2)
    nd = ca.Function("detector_nd", [rm], [ca.stop_diff(inner(rm), 1)]).expand()
    return [nd(ca.vertcat(a, b)) for a, b in margins]


class Mode:
    """Compiled functions of one mode set (rhs, outputs, event functions, integrators).

    Event functions ``g`` (two rows per friction element): for a stuck one the
    margins ``cap - lam`` and ``cap + lam`` (break-away forward/backward), for
    a sliding one ``mode * slip`` and a constant 1; a mode ends when a row
    turns negative.

    The dissipation of a stuck element is zero, so its energy state
    ``D:<element>`` is constant in this mode; the integrators give it instead
    the derivative ``DETECTOR_GAIN * sum(max(-z, 0))`` over the element's two
    margins ``z`` (shifted by the event tolerance).  It stays exactly zero
    while the element holds, and any integrator step at which a margin is
    negative makes it non-zero: a break-away that begins and ends between two
    output samples is seen, at no cost (the margins are already part of the
    right-hand side) and without changing the integration otherwise (the
    detector has no derivative, :func:`_detectors`).
    """

    def __init__(self, sim: Simulator, modes: tuple[int, ...]) -> None:
        plant, chain = sim.plant, sim.plant.chain
        nd = sim.nd
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", nd)
        uh = ca.SX.sym("uh", len(sim.held))
        w = ca.SX.sym("w", 2)
        u = plant.inputs(CASADI, t)
        u.update({name: uh[i] for i, name in enumerate(sim.held)})
        ev = chain.evaluate(CASADI, t, x, u, modes)
        xdot = ca.vertcat(*ev["xdot"][:nd])
        qdot = ca.vertcat(*ev["xdot"][nd:])
        outs = plant.outputs(CASADI, ev)
        series = [outs[k] for k in sim.output_names]
        for of in sim.derivatives.values():  # exact: (d y / d x) xdot + d y / d t, never differenced
            series.append(ca.jtimes(outs[of], x, xdot) + ca.jacobian(outs[of], t))
        args = [t, x, uh]
        self.out = ca.Function("out", args, [ca.densify(ca.vertcat(*series))])
        g, det = self._event_functions(chain, ev, modes, t)
        gv = ca.densify(ca.vertcat(*g)) if g else ca.DM.zeros(0, 1)
        self.g = ca.Function("g", args, [gv])
        qdot_int = qdot
        if det:
            keys = chain.energy_keys
            extra = [ca.SX(0.0)] * len(keys)
            for name, e in zip(det, _detectors(list(det.values()))):
                extra[keys.index(f"D:{name}")] = e
            qdot_int = qdot + ca.vertcat(*extra)
        # the energy rows that carry a break-away detector (see the class docstring)
        self.detector_rows = np.array([chain.energy_keys.index(f"D:{n}") for n in det], dtype=int)
        tw = ca.fmin(ca.fmax(t, w[0]), w[1])  # the integrators' time: inside the input window
        self.rhs = ca.Function("rhs", [t, x, uh, w], [ca.substitute(xdot, t, tw), ca.substitute(qdot_int, t, tw)])
        self.modes = modes
        self.n_events = int(gv.shape[0])
        self.sim = weakref.proxy(sim)  # no reference cycle: a finished simulator is freed at once
        self._gv = gv
        self._g_gdot: Fast | None = None  # built on the first event located in this mode
        self._chunks: dict[int, Any] = {}
        self._step: Any = None
        self._fine: dict[int, Any] = {}
        self._mapped: dict[int, Fast] = {}
        self._compiled_maps: dict[str, SampleLoop | None] = {}
        self._dae_c: dict[float, ca.Function | None] = {}
        self._drivers: dict[str, Any] = {}  # compiled DOP853 drivers (sim.integrators)
        self._t, self._x, self._uh, self._w, self._xdot, self._qdot = t, x, uh, w, xdot, qdot_int

    @staticmethod
    def _event_functions(chain: Any, ev: dict[str, Any], modes: tuple[int, ...],
                         t: Any) -> tuple[list[Any], dict[str, Any]]:
        g: list[Any] = []
        det: dict[str, Any] = {}
        for c, m in zip(chain.clutches, modes):
            if m == STUCK:
                rows = [ev["cap"][c.name] - ev["lam"][c.name], ev["cap"][c.name] + ev["lam"][c.name]]
                det[c.name] = (rows[0], rows[1])
                g += rows
            else:
                g += [m * ev["slip"][c.name], 1.0 + 0.0 * t]
        return g, det

    def _map(self, F: ca.Function, key: str, n: int) -> Fast:
        k = hash((key, n))
        if k not in self._mapped:
            self._mapped[k] = Fast(F.map(n) if n > 1 else F, [0, 1, 2], [0])
        return self._mapped[k]

    def _compiled(self, F: ca.Function, key: str) -> SampleLoop | None:
        """``F`` over any number of samples as compiled C (``None`` without a compiler)."""
        if key not in self._compiled_maps:
            self._compiled_maps[key] = compile_loop(F)
        return self._compiled_maps[key]

    def _eval(self, F: ca.Function, key: str, T: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``F`` at the samples: compiled once the simulator is run repeatedly, else in CasADi's VM.

        In the VM with ``adaptive=False`` (one-shot simulators) in blocks of one fixed map size: a new
        map per length costs more to build than the padding of the last block costs to evaluate."""
        n = len(T)
        cols = (T[None, :], X, U)
        if self.sim.compile_now:
            C = self._compiled(F, key)
            if C is not None:
                return C(*cols)
        if n == 1 or self.sim.adaptive:  # a simulator for repeated runs: one map per length (cached)
            return self._map(F, key, n)(*cols)[0]
        return blockwise(self._map(F, key, BLOCK), *cols)

    def outputs(self, T: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Output matrix (rows: output names, then derivatives) at the samples (times inside the window)."""
        return self._eval(self.out, "out", T, X, U)

    def events(self, T: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Event functions (rows) at the samples; a mode ends when one turns negative."""
        return self._eval(self.g, "g", T, X, U)

    def holding(self, t: float, x: np.ndarray, uh: np.ndarray) -> dict[int, tuple[float, float, float]]:
        """``j -> (lam, cap, |lam| - cap)`` of each stuck clutch ``j`` at one point, from the event rows
        ``cap - lam``, ``cap + lam`` (:meth:`_event_functions`)."""
        g = self.events(np.array([t]), x[:, None], uh[:, None])[:, 0]
        out = {}
        for j, mode in enumerate(self.modes):
            if mode == STUCK:
                lo, hi = float(g[2 * j]), float(g[2 * j + 1])
                out[j] = (0.5 * (hi - lo), 0.5 * (hi + lo), -min(lo, hi))
        return out

    def slips(self, t: float, x: np.ndarray, uh: np.ndarray) -> np.ndarray:
        """Each clutch's slip at one point, for a mode set in which all slide forward (event rows
        ``slip``, 1)."""
        if any(m != FORWARD for m in self.modes):
            raise ValueError("slips() needs every clutch sliding forward")
        return self.events(np.array([t]), x[:, None], uh[:, None])[0::2, 0]

    def g_and_rate(self, t: float, x: np.ndarray, uh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Event functions and their time derivatives at one point."""
        if self._g_gdot is None:
            # the event functions and their time derivatives along the trajectory (for Newton's method)
            gv, tt, xx, xd = self._gv, self._t, self._x, self._xdot
            gdot = ca.densify(ca.jtimes(gv, xx, xd) + ca.jacobian(gv, tt)) if gv.shape[0] else ca.DM.zeros(0, 1)
            self._g_gdot = Fast(ca.Function("g_gdot", [tt, xx, self._uh], [gv, gdot]), [0, 1, 2], [0, 1])
        g, gd = self._g_gdot(t, x, uh)
        return g.ravel(), gd.ravel()

    def integration_dae(self, e_scale: float, compiled: bool) -> dict[str, Any] | ca.Function:
        """The DAE the integrators of this mode solve, in CasADi's integrator form.

        State ``[x; q / e_scale]`` (the energies scaled, see
        :class:`~dmu_control.sim.integrators.CvodesBackend`), integration variable
        ``s``, parameters ``(t0, H, lo, hi, uh)``: the right-hand side
        ``H f(clamp(t0 + H s, lo, hi), x, uh)``.  ``compiled``: as a compiled
        function with its Jacobian (C, cached; CVODES calls it without CasADi's
        VM), unless no compiler is available.
        """
        if compiled and e_scale in self._dae_c:
            return self._dae_c[e_scale] or self._dae_sx(e_scale)
        dae = self._dae_sx(e_scale)
        if not compiled:
            return dae
        F = ca.Function("mode_dae", [dae["t"], dae["x"], ca.SX(0, 1), dae["p"], ca.SX(0, 1)],
                        [dae["ode"], ca.SX(0, 1), ca.SX(0, 1), ca.SX(0, 1)], ca.dyn_in(), ca.dyn_out())
        # the library holds the two functions CVODES asks the oracle for by name (right-hand side and
        # its state Jacobian, made by the same factory calls as for an SX oracle): CasADi then loads
        # them from the library, with no MX wrapper between CVODES and the C code
        names = list(ca.dyn_in())
        dae_f = F.factory("daeF", names, ["ode", "alg"])
        jac_f = F.factory("jacF", names, ["jac:ode:x", "jac:alg:x", "jac:ode:z", "jac:alg:z"])
        C = compile_functions([F, dae_f, jac_f], "mode_dae")
        self._dae_c[e_scale] = None if C is None else C[0]
        return self._dae_c[e_scale] or dae

    def _dae_sx(self, e_scale: float) -> dict[str, Any]:
        s, q = ca.SX.sym("s"), ca.SX.sym("q", self._qdot.shape[0])
        t0, H, lo, hi = (ca.SX.sym(n) for n in ("t0", "H", "lo", "hi"))
        tt = ca.fmin(ca.fmax(t0 + H * s, lo), hi)
        ode = H * ca.substitute(ca.vertcat(self._xdot, self._qdot / e_scale), self._t, tt)
        return {"x": ca.vertcat(self._x, q), "p": ca.vertcat(t0, H, lo, hi, self._uh), "t": s, "ode": ode}

    def forget_integrators(self) -> None:
        """Drop the integrators built so far (the next use builds them again, e.g. compiled)."""
        self._chunks.clear()
        self._fine.clear()
        self._step = None

    # Integrators are built lazily (about 1 ms each): a mode that is only
    # visited at an event instant never pays for them.
    def chunk(self, n: int) -> Any:
        """Integrator over the next ``n`` output steps."""
        if n not in self._chunks:
            self._chunks[n] = self.sim.backend.make_chunk(self, n)
        return self._chunks[n]

    def step(self) -> Any:
        """Integrator over one interval of any length ``H``."""
        if self._step is None:
            self._step = self.sim.backend.make_step(self)
        return self._step

    def fine(self, n: int) -> Any:
        """Integrator with ``n`` equal samples over an interval of any length."""
        if n not in self._fine:
            self._fine[n] = self.sim.backend.make_fine(self, n)
        return self._fine[n]
