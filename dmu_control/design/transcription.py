"""Direct collocation of the launch OCP (:mod:`dmu_control.design.problem`) into a stage-structured NLP.

Radau IIA collocation of degree ``optimization.collocation_degree`` (L-stable:
the stiff engine-drum mode of the coupling does not force tiny steps), one
collocation function per sub-phase mapped over its intervals.  The cost
integrals are not collocated states: each interval returns ``h sum_j b_j q(z_j)``
with the method's own weights (the values collocated quadrature states would
have), and the slip energy so far is one variable per slip-phase node.

:class:`DecisionLayout` owns the decision vector (blocks, node and
collocation indices, pack/unpack, bounds); :class:`Transcription` builds from
it the list of stage types (:class:`dmu_control.design.stages.Stage`: a slip
interval per sub-phase, the lock-up condition, a settle interval, the global
terms) with their constraint bounds and tags.  IPOPT gets that list as a
:class:`~dmu_control.design.stages.StageNLP`; fatrop gets the same list in
stage order (:class:`dmu_control.design.stage_order.StageOrder`).

Variables are scaled to O(1..100): angles in 0.1 rad, speeds in 10 rad/s,
pressures in bar, energies in 100 kJ, rates in units of the rate limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.design.problem import (
    COST_TERMS,
    KJ,
    N_PARAMS,
    OUTPUTS,
    REG,
    TAG_APPROACH,
    EngagementProblem,
    dissipation_key,
)
from dmu_control.design.stages import Stage
from dmu_control.sim.simulate import SimulationResult

#: Scale of the slip-energy variables, J.
E_SC = 100 * KJ


# --------------------------------------------------------------------------
# Collocation
# --------------------------------------------------------------------------


def radau_coefficients(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radau IIA coefficients of degree ``d``.

    Returns
    -------
    C : ndarray, shape (d + 1, d)
        ``h z'(tau_j) = sum_r C[r, j] z_r`` over the start and the collocation
        points (:func:`casadi.collocation_coeff`).
    D : ndarray, shape (d + 1,)
        ``z(1) = sum_r D[r] z_r`` (for Radau: the last collocation point; from CasADi too).
    b : ndarray, shape (d,)
        Quadrature weights of the collocation points: the integrals of the
        Lagrange basis through them.  Not CasADi's third output, which
        interpolates through the interval's start as well: it equals ``b``
        only from ``d = 2`` on (to rounding), and is 0.5 instead of implicit
        Euler's 1 at ``d = 1``.  (The last row of the Butcher matrix
        ``inv(C[1:, :]^T)`` is ``b`` too, but a few ulps off: enough to change
        IPOPT's path on a kinked problem, measured.)
    """
    tau = ca.collocation_points(d, "radau")
    C, D, _B = ca.collocation_coeff(tau)
    b = np.zeros(d)
    for j in range(d):
        p = np.poly1d([1.0])
        for r in range(d):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        P = np.polyint(p)
        b[j] = P(1.0) - P(0.0)
    return np.array(C), np.array(D).ravel(), b


def collocation(f: ca.Function, d: int) -> ca.Function:
    """Radau IIA collocation of one interval of ``f(z, u) -> (z_dot, q)``.

    ``G(z0, zc, u, h) -> (residuals (nz*d), q_int)`` with the collocation
    states ``zc`` stacked point by point (the last one is the interval's end);
    ``q_int = h sum_j b_j q(z_j)`` integrates the quadrature integrands.
    """
    nz, nu = f.size1_in(0), f.size1_in(1)
    C, _D, b = radau_coefficients(d)
    z0, zc, u, h = ca.SX.sym("z0", nz), ca.SX.sym("zc", nz * d), ca.SX.sym("u", nu), ca.SX.sym("h")
    Z = [z0] + [zc[j * nz:(j + 1) * nz] for j in range(d)]
    res = []
    qint: Any = 0.0
    for j in range(1, d + 1):
        zp = C[0, j - 1] * Z[0]
        for r in range(1, d + 1):
            zp = zp + C[r, j - 1] * Z[r]
        fj, qj = f(Z[j], u)
        res.append(h * fj - zp)
        qint = qint + h * b[j - 1] * qj
    return ca.Function("G", [z0, zc, u, h], [ca.vertcat(*res), qint])


RADAU_TAU = {d: [0.0, *ca.collocation_points(d, "radau")] for d in (1, 2, 3, 4, 5)}


def allocate_intervals(spans: Sequence[float], N: int) -> list[int]:
    """Intervals per sub-phase: by slip span, at least ``max(3, N/8)`` each (the last one shapes the lock-up)."""
    rng = np.asarray(spans, float)
    nmin = max(3, N // 8)
    n = np.maximum(np.round(N * rng / rng.sum()).astype(int), nmin)
    while n.sum() > N:
        n[np.argmax(n)] -= 1
    while n.sum() < N:
        n[np.argmax(rng / n)] += 1
    return [int(v) for v in n]


# --------------------------------------------------------------------------
# The decision vector
# --------------------------------------------------------------------------


class DecisionLayout:
    """The decision vector: named blocks, stored column by column (one column per interval or node).

    ======  ============  =====================================================
    block   shape         content (scaled)
    ======  ============  =====================================================
    ``T``   (n_sub, 1)    sub-phase durations, s
    ``Z0``  (nz, 1)       the state at t = 0 (fixed by its bounds)
    ``C1``  (nz*d, N)     slip-interval collocation states, point by point
    ``U``   (nu, N)       command rates per slip interval / rate limit
    ``C2``  (nz*d, N2)    settle-interval collocation states
    ``E``   (1, N + 1)    slip energy at the slip-phase nodes / :data:`E_SC`
    ``TK``  (1, N)        lifted layout only: each slip interval's copy of its
                          sub-phase duration (equal by constraint), s
    ======  ============  =====================================================

    Radau's last collocation point is the interval's end, so the nodes after
    the start are the last collocation states (:meth:`node`), not variables
    of their own.  Fatrop's stage order (:meth:`stage_state`,
    :meth:`stage_control`) is read from the same indices.  :attr:`lbx` and
    :attr:`ubx` are the bounds, set by the transcription.
    """

    def __init__(self, nz: int, nu: int, d: int, n_sub: int, N: int, N2: int, lifted: bool = False) -> None:
        self.nz, self.nu, self.d, self.n_sub, self.N, self.N2 = nz, nu, d, n_sub, N, N2
        self.lifted = lifted
        shapes = [("T", n_sub, 1), ("Z0", nz, 1), ("C1", nz * d, N), ("U", nu, N), ("C2", nz * d, N2),
                  ("E", 1, N + 1)]
        if lifted:
            shapes.append(("TK", 1, N))
        self.blocks: dict[str, tuple[int, int, int]] = {}
        off = 0
        for name, r, c in shapes:
            self.blocks[name] = (off, r, c)
            off += r * c
        self.n = off
        self.last = slice((d - 1) * nz, d * nz)  # the last collocation point within a column of C1/C2
        self.lbx, self.ubx = np.full(self.n, -np.inf), np.full(self.n, np.inf)

    @property
    def K(self) -> int:
        """Number of intervals (slip and settle); stages 0..K in fatrop's order."""
        return self.N + self.N2

    def index(self, name: str, row: Any, col: Any) -> np.ndarray:
        """Positions of entries ``(row, col)`` of a block (broadcast)."""
        o, r, _c = self.blocks[name]
        return o + np.asarray(col) * r + np.asarray(row)

    def get(self, w: np.ndarray, name: str) -> np.ndarray:
        """A block of ``w`` as a (rows, cols) array."""
        o, r, c = self.blocks[name]
        return np.asarray(w, float).ravel()[o:o + r * c].reshape(c, r).T

    def pack(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Decision vector from (scaled) blocks (inverse of :meth:`get`)."""
        w = np.zeros(self.n)
        for name, (o, r, c) in self.blocks.items():
            w[o:o + r * c] = np.asarray(parts[name], float).reshape(r, c).T.ravel()
        return w

    def node(self, k: int) -> np.ndarray:
        """Indices of node ``k``'s state (0..N slip phase, N..K settle window)."""
        j = np.arange(self.nz)
        if k == 0:
            return self.index("Z0", j, 0)
        last = (self.d - 1) * self.nz + j
        return self.index("C1", last, k - 1) if k <= self.N else self.index("C2", last, k - self.N - 1)

    def colloc(self, k: int) -> np.ndarray:
        """Indices of interval ``k``'s collocation states."""
        rows = np.arange(self.nz * self.d)
        return self.index("C1", rows, k) if k < self.N else self.index("C2", rows, k - self.N)

    def rate(self, k: int) -> np.ndarray:
        """Indices of slip interval ``k``'s command rates (none in the settle window)."""
        return self.index("U", np.arange(self.nu), k) if k < self.N else np.zeros(0, int)

    def durations(self) -> np.ndarray:
        return self.index("T", np.arange(self.n_sub), 0)

    def duration_copy(self, k: int) -> int:
        """Index of slip interval ``k``'s copy of its sub-phase duration (lifted layout only)."""
        return int(self.index("TK", 0, k))

    def energy(self, k: int) -> int:
        """Index of the slip energy at slip-phase node ``k``."""
        return int(self.index("E", 0, k))

    def node_states(self, block: str, j: int) -> np.ndarray:
        """Indices of state ``j`` at the ends of the intervals of ``block`` (``C1`` or ``C2``)."""
        o, r, c = self.blocks[block]
        return o + np.arange(c) * r + (self.d - 1) * self.nz + j

    def stage_state(self, k: int) -> np.ndarray:
        """Fatrop's state of stage ``k``: node ``k``, the durations, the slip energy so far."""
        return np.concatenate([self.node(k), self.durations(), [self.energy(min(k, self.N))]])

    def stage_control(self, k: int) -> np.ndarray:
        """Fatrop's control of stage ``k``: the interval's collocation states and rates (none at stage K)."""
        if k == self.K:
            return np.zeros(0, int)
        return np.concatenate([self.colloc(k), self.rate(k)])


# --------------------------------------------------------------------------
# The transcription
# --------------------------------------------------------------------------


@dataclass
class StageRows:
    """A stage type with its constraint bounds and tags, and which fatrop stage owns each instance.

    ``lbg``, ``ubg``: shape (ng, n); ``tags[r][k]``: row ``r`` of instance ``k``; ``owner[k]``: the
    interval (fatrop stage) instance ``k`` belongs to.
    """

    stage: Stage
    lbg: np.ndarray
    ubg: np.ndarray
    tags: list[list[str]]
    owner: np.ndarray


Row = tuple[Any, Any, Any, Any]


def _settle_path(cmd: Any, x0: float, duration: float, steps: int = 400) -> Any:
    """``t -> x(t)`` of a command's prescribed settle-window motion from ``x0`` (RK4 on
    :meth:`Command.settle_derivative`, interpolated).

    The RK4 steps are one CasADi ``mapaccum`` call (400 calls of the derivative from Python cost about
    20 ms per guess); its operations are the step-by-step ones, so the path is the same to the last bit.
    """
    x = ca.SX.sym("x")
    f = ca.Function("settle_rate", [x], [cmd.settle_derivative(x)])
    h = duration / steps
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    step = ca.Function("settle_step", [x], [x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])
    arr = np.concatenate([[float(x0)], np.array(step.mapaccum("settle_steps", steps)(x0)).ravel()])
    ts = np.linspace(0.0, duration, steps + 1)
    return lambda tq: np.interp(tq, ts, arr)


def _rows_of(rows: list[Row], n: int) -> tuple[list[Any], np.ndarray, np.ndarray, list[list[str]]]:
    """Expressions, bounds (shape (rows, n)) and tags of ``(expression, lower, upper, tag(s))`` rows."""
    exprs, lo, hi, tg = [], [], [], []
    for e, lo_, hi_, tag in rows:
        exprs.append(e)
        lo.append(np.broadcast_to(np.asarray(lo_, float), (n,)))
        hi.append(np.broadcast_to(np.asarray(hi_, float), (n,)))
        tg.append([tag] * n if isinstance(tag, str) else list(tag))
    return exprs, np.array(lo).reshape(-1, n), np.array(hi).reshape(-1, n), tg


class Transcription:
    """The collocated NLP of an :class:`EngagementProblem`: layout, stages, bounds and read-back functions.

    Parameters
    ----------
    problem : EngagementProblem
    N : int
        Slip-phase intervals (shared among the sub-phases, :func:`allocate_intervals`).
    N2 : int
        Settle-window intervals.
    d : int
        Collocation degree.
    lifted : bool
        Give every slip interval a copy of its sub-phase duration (block ``TK``), chained by equality rows
        (the stage ``copy``), instead of the duration itself: the same NLP with no dense column.
    """

    def __init__(self, problem: EngagementProblem, N: int, N2: int, d: int, lifted: bool = False) -> None:
        self.problem, self.N, self.N2, self.d = problem, N, N2, d
        co = problem.coords
        self.nz, self.nu = co.nz, co.nu
        slip = problem.slip_phases
        self.n_ph = allocate_intervals([ph.slip_from - ph.slip_to for ph in slip], N)
        A = np.zeros((len(slip), N))  # interval lengths = durations @ A
        k0 = 0
        for i, n_i in enumerate(self.n_ph):
            A[i, k0:k0 + n_i] = 1.0 / n_i
            k0 += n_i
        self.A = A
        self.G1 = [collocation(ph.f, d) for ph in slip]
        self.G2 = collocation(problem.settle.f, d)
        self.h2 = problem.limits.settle_time / N2
        self.rates = np.array([c.rate for c in problem.commands])
        self.settle_rates = np.array([c.settle_rate for c in problem.commands])
        self.layout = DecisionLayout(self.nz, self.nu, d, len(slip), N, N2, lifted)
        self._slip_rows()
        self.stages = self._stages()
        self.lbg = np.concatenate([s.lbg.ravel(order="F") for s in self.stages])
        self.ubg = np.concatenate([s.ubg.ravel(order="F") for s in self.stages])
        self.g_tags = [t for s in self.stages for k in range(s.stage.n) for t in (row[k] for row in s.tags)]
        self.bound_tags = self._bounds()
        self._read_back()

    # -- stages -----------------------------------------------------------------

    def _slip_rows(self) -> None:
        """Per slip interval: the slip range at its end node and the tag (the sub-phase end is an equality)."""
        lo, hi, tg = [], [], []
        for i, (ph, n_i) in enumerate(zip(self.problem.slip_phases, self.n_ph)):
            floor = self.problem.slip_floor(i, np.arange(1, n_i + 1) / n_i)  # at each interval's end node
            for k in range(n_i):
                end = k == n_i - 1
                lo.append(ph.slip_to if end else floor[k])
                hi.append(ph.slip_to if end else ph.slip_max)
                tg.append(ph.end_tag if end else (TAG_APPROACH if floor[k] > ph.slip_to else "slip >= 0"))
        self._slip_lo, self._slip_hi, self._slip_tags = np.array(lo), np.array(hi), tg

    def _stage(self, name: str, v: Any, c: Any, p: Any, g_parts: list[Any], f: Any, vi: np.ndarray,
               cv: np.ndarray, bounds: tuple[np.ndarray, np.ndarray, list[list[str]]],
               owner: np.ndarray) -> StageRows:
        fun = ca.Function(name, [v, c, p], [ca.vertcat(*g_parts), ca.SX(f)])
        lo, hi, tg = bounds
        return StageRows(Stage(name, fun, vi, cv), lo, hi, tg, np.asarray(owner, int))

    def _slip_stage(self, i: int, k0: int, p: Any) -> StageRows:
        """Slip intervals of sub-phase ``i``: v = (node, collocation points, rates, duration, slip energy at
        both ends), c = 1 / intervals of the sub-phase.  The slip energy so far is one variable per node with a
        row per interval (one dense "sum <= limit" row made CasADi's derivative generation quadratic in N)."""
        L, nz, nu, d = self.layout, self.nz, self.nu, self.d
        ph, G, n_i = self.problem.slip_phases[i], self.G1[i], self.n_ph[i]
        sc_z = self.problem.coords.scale
        sc_c = np.tile(sc_z, d)
        o = nz + nz * d
        v, c = ca.SX.sym("v", o + nu + 3), ca.SX.sym("c", 1)
        zs, C, Us = v[:nz] * sc_z, v[nz:o] * sc_c, v[o:o + nu]
        Ti, Ek, Ek1 = v[o + nu], v[o + nu + 1], v[o + nu + 2]
        h = Ti * c[0]
        u = Us * self.rates
        res, q = G(zs, C, u, h)
        y = ph.out(C[L.last], u)
        sl = slice(k0, k0 + n_i)
        rows = self.problem.slip_node_rows(y, self._slip_lo[sl], self._slip_hi[sl], self._slip_tags[sl])
        for j in range(d - 1):  # the path limits between the nodes too (Radau's last point is the node)
            # the floor at the interval's end node is below the one inside it (a loose but safe limit)
            rows += self.problem.path_rows(ph.out(C[j * nz:(j + 1) * nz], u), self._slip_lo[sl], ph.slip_max)
        exprs, lo, hi, tg = _rows_of(rows, n_i)
        ng0 = nz * d + 1
        ks = np.arange(k0, k0 + n_i)
        vi = np.vstack([np.column_stack([L.node(int(k)) for k in ks]),
                        np.column_stack([L.colloc(int(k)) for k in ks]),
                        np.column_stack([L.rate(int(k)) for k in ks]),
                        [[L.duration_copy(int(k)) for k in ks]] if L.lifted else np.full((1, n_i), L.durations()[i]),
                        [[L.energy(int(k)) for k in ks]], [[L.energy(int(k) + 1) for k in ks]]])
        f = self.problem.objective.cost(p, jerk=q[1], reg=REG * h * ca.sumsqr(Us))
        # the energy row is x_{k+1} - F(x_k, u_k) with a unit coefficient: fatrop's gap form as it stands
        g = [res / sc_c, (Ek1 * E_SC - Ek * E_SC - q[0]) / E_SC, *exprs]
        bounds = (np.vstack([np.zeros((ng0, n_i)), lo]), np.vstack([np.zeros((ng0, n_i)), hi]),
                  [["dynamics"] * n_i] * ng0 + tg)
        return self._stage(f"slip{i}", v, c, p, g, f, vi, np.full((1, n_i), 1.0 / n_i), bounds, ks)

    def _lockup_stage(self, p: Any) -> StageRows:
        """Lock-up: no lurch, at the last slip node with the last rates."""
        L, nz, N = self.layout, self.nz, self.N
        v, c = ca.SX.sym("v", nz + self.nu), ca.SX.sym("c", 0)
        out = self.problem.slip_phases[-1].out
        exprs, lo, hi, tg = _rows_of(self.problem.lockup_rows(out(v[:nz] * self.problem.coords.scale,
                                                                  v[nz:] * self.rates)), 1)
        vi = np.concatenate([L.node(N), L.rate(N - 1)])[:, None]
        return self._stage("lockup", v, c, p, exprs, 0.0 * v[0], vi, np.zeros((0, 1)), (lo, hi, tg), [N - 1])

    def _settle_stage(self, p: Any) -> StageRows:
        """Settle intervals: v = (node, collocation points), the commands at their settle rates."""
        L, nz, d, N, N2 = self.layout, self.nz, self.d, self.N, self.N2
        sc_z = self.problem.coords.scale
        sc_c = np.tile(sc_z, d)
        v, c = ca.SX.sym("v", nz + nz * d), ca.SX.sym("c", 0)
        zs, C = v[:nz] * sc_z, v[nz:] * sc_c
        res, q = self.G2(zs, C, self.settle_rates, self.h2)
        out = self.problem.settle.out
        rows = self.problem.settle_node_rows(out(C[L.last], self.settle_rates))
        for j in range(d - 1):  # the capacity between the nodes too (Radau's last point is the node)
            rows += self.problem.settle_capacity_rows(out(C[j * nz:(j + 1) * nz], self.settle_rates))
        exprs, lo, hi, tg = _rows_of(rows, N2)
        ng0 = nz * d
        ks = N + np.arange(N2)
        vi = np.vstack([np.column_stack([L.node(int(k)) for k in ks]),
                        np.column_stack([L.colloc(int(k)) for k in ks])])
        bounds = (np.vstack([np.zeros((ng0, N2)), lo]), np.vstack([np.zeros((ng0, N2)), hi]),
                  [["dynamics"] * N2] * ng0 + tg)
        return self._stage("settle", v, c, p, [res / sc_c, *exprs], self.problem.objective.cost(p, jerk=q[1]), vi,
                           np.zeros((0, N2)), bounds, ks)

    def _global_stage(self, p: Any) -> StageRows:
        """The engagement time and the slip energy at lock-up (the time bound and their cost terms)."""
        L, nph = self.layout, len(self.n_ph)
        v, c = ca.SX.sym("v", nph + 1), ca.SX.sym("c", 0)
        T = ca.sum1(v[:nph])
        exprs, lo, hi, tg = _rows_of(self.problem.engagement_rows(T), 1)
        f = self.problem.objective.cost(p, energy=v[nph] * E_SC, time=T)
        vi = np.concatenate([L.durations(), [L.energy(self.N)]])[:, None]
        return self._stage("global", v, c, p, exprs, f, vi, np.zeros((0, 1)), (lo, hi, tg), [0])

    def _copy_stage(self, p: Any) -> StageRows:
        """The lifted durations: each slip interval's copy equals the previous interval's (the sub-phase's
        duration itself for its first interval), so that no KKT column is dense."""
        L, N = self.layout, self.N
        v, c = ca.SX.sym("v", 2), ca.SX.sym("c", 0)
        prev, k0 = [], 0
        for i, n_i in enumerate(self.n_ph):
            prev += [int(L.durations()[i])] + [L.duration_copy(k) for k in range(k0, k0 + n_i - 1)]
            k0 += n_i
        vi = np.array([[L.duration_copy(k) for k in range(N)], prev])
        return self._stage("copy", v, c, p, [v[0] - v[1]], 0.0 * v[0], vi, np.zeros((0, N)),
                           (np.zeros((1, N)), np.zeros((1, N)), [["dynamics"] * N]), np.arange(N))

    def _stages(self) -> list[StageRows]:
        p = ca.SX.sym("p", N_PARAMS)
        out, k0 = [], 0
        for i, n_i in enumerate(self.n_ph):
            out.append(self._slip_stage(i, k0, p))
            k0 += n_i
        if self.layout.lifted:
            out.append(self._copy_stage(p))
        return [*out, self._lockup_stage(p), self._settle_stage(p), self._global_stage(p)]

    # -- bounds -------------------------------------------------------------------

    def _bounds(self) -> list[tuple[np.ndarray, str]]:
        """Set the layout's bounds; returns the (positions, tag) of the node limits that are state bounds."""
        L, prob = self.layout, self.problem
        co, lim = prob.coords, prob.limits
        lbx, ubx = L.lbx, L.ubx
        Tix = L.durations()
        lbx[Tix], ubx[Tix] = 1e-3 * lim.slip_time_max, lim.slip_time_max
        z0 = prob.initial_state() / co.scale
        lbx[L.node(0)], ubx[L.node(0)] = z0, z0
        # the commands within their range at the nodes (the last collocation points)
        for j, cmd in enumerate(prob.commands):
            nodes = L.node_states("C1", co.i_cmd + j)
            lbx[nodes], ubx[nodes] = cmd.lower / cmd.scale, cmd.upper / cmd.scale
        U = L.index("U", np.arange(self.nu)[:, None], np.arange(self.N)[None, :]).ravel()
        lbx[U], ubx[U] = -1.0, 1.0
        # node limits that are state bounds (engine speed, vehicle speed), at the nodes after the start
        tags: list[tuple[np.ndarray, str]] = []
        for block, found in (("C1", prob.node_bounds), ("C2", prob.node_bounds_settle)):
            for row, (j, c) in found.items():
                limit, _scale, tag = prob.node_limits[row]
                nodes = L.node_states(block, j)
                lbx[nodes] = np.maximum(lbx[nodes], limit / (c * co.scale[j]))
                tags.append((nodes, tag))
        E = L.index("E", 0, np.arange(self.N + 1))
        lbx[E], ubx[E] = 0.0, (1.0 - lim.energy_reserve) * lim.slip_energy / E_SC
        lbx[E[0]] = ubx[E[0]] = prob.start_energy / E_SC  # what the approach dissipated (0 without one)
        return tags

    # -- read-back ------------------------------------------------------------------

    def _read_back(self) -> None:
        """Functions of a decision vector: the cost terms and the node outputs (post-processing only)."""
        L, N, N2, d = self.layout, self.N, self.N2, self.d
        w = ca.MX.sym("w", L.n)
        sc_z = ca.DM(self.problem.coords.scale)
        sc_c = ca.repmat(sc_z, d, 1)

        def blk(name: str) -> Any:
            o, r, c = L.blocks[name]
            return ca.reshape(w[o:o + r * c], r, c)

        Tph = blk("T")
        h1 = ca.mtimes(Tph.T, ca.DM(self.A))  # 1 x N interval lengths
        C1 = blk("C1") * ca.repmat(sc_c, 1, N)
        Z1 = ca.horzcat(blk("Z0") * sc_z, C1[L.last, :])
        Us = blk("U")
        U = Us * ca.repmat(ca.DM(self.rates), 1, N)
        C2 = blk("C2") * ca.repmat(sc_c, 1, N2)
        Z2 = C2[L.last, :]
        Z2f = ca.horzcat(Z1[:, N], Z2)
        u2 = ca.repmat(ca.DM(self.settle_rates), 1, N2)
        q1s, Y1s = [], []
        k0 = 0
        for G1, ph, n_i in zip(self.G1, self.problem.slip_phases, self.n_ph):
            sl = slice(k0, k0 + n_i)
            q1s.append(G1.map(n_i)(Z1[:, sl], C1[:, sl], U[:, sl], h1[:, sl])[1])
            Y1s.append(ph.out.map(n_i)(Z1[:, k0 + 1:k0 + n_i + 1], U[:, sl]))
            k0 += n_i
        q1 = ca.horzcat(*q1s)
        q2 = self.G2.map(N2)(Z2f[:, :N2], C2, u2, self.h2)[1]
        out2 = self.problem.settle.out
        jerk = ca.sum2(q1[1, :]) + ca.sum2(q2[1, :])  # integral of jerk^2 over both phases
        reg = REG * ca.sum2(h1 * ca.sum1(Us**2))
        E = blk("E")[0, N] * E_SC
        self._terms = ca.Function("terms", [w], [jerk, E, ca.sum1(Tph), reg])
        yT = self.problem.slip_phases[-1].out(Z1[:, N], U[:, N - 1])
        self._Y = ca.Function("Y", [w], [ca.horzcat(*Y1s), out2.map(N2)(Z2, u2), yT,
                                         out2(Z1[:, N], ca.DM(self.settle_rates))])

    def cost_terms(self, w: np.ndarray) -> dict[str, float]:
        """The unweighted cost terms (:data:`~dmu_control.design.problem.COST_TERMS`) of a decision vector."""
        return dict(zip(COST_TERMS, (float(v) for v in self._terms(w))))

    def node_times(self, Tph: Sequence[float]) -> np.ndarray:
        """Node times of the slip phase for sub-phase durations ``Tph``."""
        h = np.asarray(Tph, float) @ self.A
        return np.concatenate([[0.0], np.cumsum(h)])

    def unpack(self, w: np.ndarray) -> dict[str, Any]:
        """Physical values of a decision vector: ``T``, ``T_phases``, node times ``t1``, node states
        ``Z1``/``Z2``, command rates ``U`` (SI per s, one row per command), slip energy ``E`` (J)."""
        L = self.layout
        sc = self.problem.coords.scale[:, None]
        Tph = L.get(w, "T")[:, 0]
        Z1 = np.column_stack([L.get(w, "Z0"), L.get(w, "C1")[L.last]]) * sc
        return {"T": float(np.sum(Tph)), "T_phases": Tph, "t1": self.node_times(Tph), "Z1": Z1,
                "U": L.get(w, "U") * self.rates[:, None], "Z2": L.get(w, "C2")[L.last] * sc,
                "E": L.get(w, "E")[0] * E_SC}

    def trajectory(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """Node values of both phases (SI): ``t``, ``phase`` (1 slip, 2 settle) and the rows of the outputs."""
        d = self.unpack(w)
        Y1, Y2, yT, y2T = (np.array(v) for v in self._Y(w))
        T = d["T"]
        t2 = T + np.linspace(0.0, self.problem.limits.settle_time, self.N2 + 1)
        y0 = np.array(self.problem.slip_phases[0].out(d["Z1"][:, 0], d["U"][:, 0])).ravel()
        Y1 = np.column_stack([y0, Y1])
        Y2 = np.column_stack([np.array(y2T).ravel(), Y2])
        out = {"t": np.concatenate([d["t1"], t2]),
               "phase": np.concatenate([np.ones(self.N + 1), 2 * np.ones(self.N2 + 1)])}
        for i, k in enumerate(OUTPUTS):
            out[k] = np.concatenate([Y1[i], Y2[i]])
        out["a_before_lockup"] = np.array([float(np.array(yT).ravel()[OUTPUTS.index("a_drive")])])
        E = d["E"]
        out["E_slip"] = np.concatenate([E, np.full(self.N2 + 1, E[-1])])
        return out

    # -- initial values ----------------------------------------------------------------

    def guess_from_simulation(self, res: SimulationResult, t_lock: float) -> np.ndarray:
        """Decision vector sampled from a simulated (ramp) start-up that locks up at ``t_lock``."""
        L, prob = self.layout, self.problem
        co = prob.coords
        t0 = prob.limits.start_time  # the OCP's t = 0 on the simulation's (the command's) clock
        t = res.t - t0
        t_lock = t_lock - t0
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, X = t[keep], res.x[:, keep]
        # a command the seeding simulation did not vary (the engine-speed request) is at its start value
        cmds = [res.y[c.input][keep] if c.input in res.y else np.full(t.shape, c.start) for c in prob.commands]

        def states(tq: np.ndarray) -> np.ndarray:
            Xi = np.array([np.interp(tq, t, X[i]) for i in range(co.nd)])
            return co.z(Xi, [np.interp(tq, t, c) for c in cmds]) / co.scale[:, None]

        tau = np.array(RADAU_TAU[self.d][1:])
        T = float(min(t_lock, prob.limits.slip_time_max))
        # sub-phase ends where the simulated slip passes the mu breakpoints
        slip = res.y["slip"][keep]
        ends = []
        n_bounds = len(prob.slip_phases) + 1
        for ph in prob.slip_phases[:-1]:
            idx = np.nonzero((slip <= ph.slip_to) & (t <= T))[0]
            ends.append(float(t[idx[0]]) if idx.size else T * (len(ends) + 1) / n_bounds)
        ends.append(T)
        Tph = np.maximum(np.diff(np.concatenate([[0.0], ends])), 1e-3 * prob.limits.slip_time_max)
        T = float(np.sum(Tph))
        t1 = self.node_times(Tph)
        h1 = np.diff(t1)
        Z1 = states(t1)
        Z1[:, 0] = prob.initial_state() / co.scale
        C1 = np.vstack([states(t1[:-1] + tj * h1) for tj in tau])
        i = co.i_cmd
        U = np.clip(np.diff(Z1[i:] * co.scale[i:, None], axis=1) / h1 / self.rates[:, None], -1.0, 1.0)
        t2 = T + np.linspace(0.0, prob.limits.settle_time, self.N2 + 1)
        C2 = np.vstack([states(t2[:-1] + tj * self.h2) for tj in tau])
        # the commands in the settle window follow their prescribed motion (Command.settle_derivative) from
        # their value at lock-up, not the seeding ramp's: a seed off it puts the steep smooth stop (tanh)
        # in saturation, where Newton sees no slope and mends the window one interval per iteration
        # (measured: 40 of 77 iterations at N = 200 on railcar_laden)
        nz = co.scale.size
        for j, cmd in enumerate(prob.commands):
            path = _settle_path(cmd, float(Z1[i + j, -1] * co.scale[i + j]), prob.limits.settle_time)
            for q, tj in enumerate(tau):
                C2[q * nz + i + j] = path(t2[:-1] - T + tj * self.h2) / co.scale[i + j]
        E = np.interp(t1, t, res.energy[dissipation_key(prob.drive)][keep])[None, :] / E_SC
        parts = {"T": Tph[:, None], "Z0": Z1[:, :1], "C1": C1, "U": U, "C2": C2, "E": E}
        if L.lifted:
            parts["TK"] = (Tph @ (self.A > 0))[None, :]
        w = L.pack(parts)
        return np.clip(w, L.lbx, L.ubx)

