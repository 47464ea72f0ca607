"""Event-exact hybrid simulation of a drive (stick-slip clutches and brakes).

Between events the clutch modes are fixed and the right-hand side is smooth;
it is compiled from the one definition in :mod:`dmu_control.chain` (CasADi
``SX``) and integrated by CVODES on the output grid.  Mode changes are located
as events:

* a sliding clutch's slip reaches zero -> it sticks if the torque needed to
  keep both sides together is within the static capacity, else it slips on in
  the other direction;
* a stuck clutch's transmitted torque reaches +-static capacity -> break-away.

An event is bracketed on the output grid and its time found by Brent's method
on an integrator of variable length (to ~1e-13 s); the state at the event is
the integrator's, not an interpolation.  At lock-up the speeds are projected
onto the constraint with a momentum-conserving (mass-weighted) projection.
Several clutches and brakes may stick and slip at once; after each event the
mode set is made consistent (stuck clutches over capacity are released one at
a time, the worst first).

Jerk is evaluated from the model: ``da/dt = (d a / d x) xdot + d a / d t``
(a CasADi Jacobian-times-vector), never by differencing samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from .chain import BACKWARD, CASADI, FORWARD, MODE_NAMES, NUMPY, STUCK
from .errors import ModelError
from .powertrain import Drive

OUTPUT_KEYS: tuple[str, ...] = (
    "Mk", "Mr", "Mpr", "Mt", "Mc", "n1", "n2", "dphi", "slip", "v", "a", "p", "p_cmd", "P_slip", "F_traction",
)
_EV_TOL = 1e-9


@dataclass(frozen=True)
class Event:
    """A mode change: time (s), element name and the element's new mode."""

    t: float
    element: str
    mode: str


@dataclass
class SimulationResult:
    """Time series and events of one simulation.

    Attributes
    ----------
    t : ndarray
        Sample times, s (an event appears twice: before and after the change).
    y : dict of ndarray
        Output series in SI units, keys :data:`OUTPUT_KEYS` plus ``jerk``.
    x : ndarray
        Dynamic states (rows) at the samples.
    energy : dict of ndarray
        Cumulative energy quadratures (``W:<source>``, ``D:<element>``), J.
    modes : ndarray
        Clutch modes at each sample (one column per clutch).
    events : list of Event
    drive : Drive
    """

    t: np.ndarray
    y: dict[str, np.ndarray]
    x: np.ndarray
    energy: dict[str, np.ndarray]
    modes: np.ndarray
    events: list[Event]
    drive: Drive
    stats: dict[str, Any] = field(default_factory=dict)

    def lockup_time(self, clutch: str = "clutch") -> float | None:
        """Time of the first lock-up of ``clutch`` (None when it never sticks)."""
        for e in self.events:
            if e.element == clutch and e.mode == "stuck":
                return e.t
        return None


class _Mode:
    """Compiled functions of one mode set (rhs, outputs, events, integrators)."""

    def __init__(self, sim: Simulator, modes: tuple[int, ...]) -> None:
        drive, chain = sim.drive, sim.drive.chain
        nd = sim.nd
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", nd)
        ev = chain.evaluate(CASADI, t, x, drive.inputs(CASADI, t), modes)
        xdot = ca.vertcat(*ev["xdot"][:nd])
        qdot = ca.vertcat(*ev["xdot"][nd:])
        outs = drive.outputs(CASADI, ev)
        a = outs["a"]
        jerk = ca.jtimes(a, x, xdot) + ca.jacobian(a, t)
        self.out = ca.Function("out", [t, x], [ca.vertcat(*[outs[k] for k in OUTPUT_KEYS], jerk)])
        g = []
        for c, m in zip(chain.clutches, modes):
            if m == STUCK:
                g += [ev["cap"][c.name] - ev["lam"][c.name], ev["cap"][c.name] + ev["lam"][c.name]]
            else:
                g += [m * ev["slip"][c.name], 1.0 + 0.0 * t]
        self.g = ca.Function("g", [t, x], [ca.vertcat(*g)] if g else [ca.DM.zeros(0, 1)])
        self.rhs = ca.Function("rhs", [t, x], [xdot, qdot])
        self.modes = modes
        self.sim = sim
        self._chunk: Any = None
        self._step: Any = None
        self._t, self._x, self._xdot, self._qdot = t, x, xdot, qdot

    # Integrators are built lazily: a mode that is only visited at an event
    # instant never pays for them.
    def chunk(self) -> Any:
        if self._chunk is None:
            self._chunk = self.sim.backend.make_chunk(self)
        return self._chunk

    def step(self) -> Any:
        if self._step is None:
            self._step = self.sim.backend.make_step(self)
        return self._step


class _CvodesBackend:
    """Variable-step CVODES (Adams) integration of each mode."""

    name = "cvodes"

    def __init__(self, rtol: float, atol: float) -> None:
        self.opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 200000,
                     "linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"}

    def make_chunk(self, m: _Mode) -> Any:
        sim = m.sim
        tau, p0 = ca.SX.sym("tau"), ca.SX.sym("t0")
        sub = lambda e: ca.substitute(e, m._t, p0 + tau)  # noqa: E731
        dae = {"x": m._x, "p": p0, "t": tau, "ode": sub(m._xdot), "quad": sub(m._qdot)}
        grid = np.arange(1, sim.K + 1) * sim.h
        F = ca.integrator("chunk", "cvodes", dae, 0.0, grid, self.opts)

        def run(t0: float, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            r = F(x0=x0, p=t0)
            return t0 + grid, np.array(r["xf"]), np.array(r["qf"])

        return run

    def make_step(self, m: _Mode) -> Any:
        s, p0, H = ca.SX.sym("s"), ca.SX.sym("t0"), ca.SX.sym("H")
        sub = lambda e: H * ca.substitute(e, m._t, p0 + H * s)  # noqa: E731
        dae = {"x": m._x, "p": ca.vertcat(p0, H), "t": s, "ode": sub(m._xdot), "quad": sub(m._qdot)}
        F = ca.integrator("step", "cvodes", dae, 0.0, 1.0, self.opts)

        def run(t0: float, x0: np.ndarray, H: float) -> tuple[np.ndarray, np.ndarray]:
            r = F(x0=x0, p=[t0, H])
            return np.array(r["xf"]).ravel(), np.array(r["qf"]).ravel()

        return run


class _RK4Backend:
    """Fixed-step classical Runge-Kutta, for reference solutions (``dt`` s)."""

    name = "rk4"

    def __init__(self, dt: float) -> None:
        self.dt = dt

    def _rk4(self, m: _Mode, n_sub: int, H: Any) -> ca.Function:
        t0, x0, q0 = ca.SX.sym("t0"), ca.SX.sym("x", m._x.shape[0]), ca.SX.sym("q", m._qdot.shape[0])
        dt = H / n_sub
        f = m.rhs
        k1, l1 = f(t0, x0)
        k2, l2 = f(t0 + dt / 2, x0 + dt / 2 * k1)
        k3, l3 = f(t0 + dt / 2, x0 + dt / 2 * k2)
        k4, l4 = f(t0 + dt, x0 + dt * k3)
        x1 = x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q1 = q0 + dt / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        return ca.Function("rk4", [t0, x0, q0], [t0 + dt, x1, q1])

    def make_chunk(self, m: _Mode) -> Any:
        sim = m.sim
        n_sub = max(1, round(sim.h / self.dt))
        one = self._rk4(m, n_sub, sim.h)
        # n_sub RK4 steps = one output step; K output steps = one chunk.
        t0, x0, q0 = ca.MX.sym("t0"), ca.MX.sym("x", sim.nd), ca.MX.sym("q", sim.nq)
        tt, xx, qq = t0, x0, q0
        inner = one.mapaccum("inner", n_sub, [0, 1, 2], [0, 1, 2])
        ti, xi, qi = inner(tt, xx, qq)
        out_step = ca.Function("out_step", [t0, x0, q0], [ti[-1], xi[:, -1], qi[:, -1]])
        outer = out_step.mapaccum("outer", sim.K, [0, 1, 2], [0, 1, 2])

        def run(t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            T, X, Q = outer(t, x, np.zeros(sim.nq))
            return t + np.arange(1, sim.K + 1) * sim.h, np.array(X), np.array(Q)

        return run

    def make_step(self, m: _Mode) -> Any:
        sim = m.sim
        H = ca.SX.sym("H")
        n_sub = max(1, math.ceil(sim.h / self.dt))
        t0, x0 = ca.SX.sym("t0"), ca.SX.sym("x", sim.nd)
        one = self._rk4(m, n_sub, H)
        F = one.mapaccum("sub", n_sub, [0, 1, 2], [0, 1, 2])
        q0 = ca.SX.zeros(sim.nq)
        T, X, Q = F(t0, x0, q0)
        G = ca.Function("stepH", [t0, x0, H], [X[:, -1], Q[:, -1]])

        def run(t: float, x: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
            xf, qf = G(t, x, h)
            return np.array(xf).ravel(), np.array(qf).ravel()

        return run


class Simulator:
    """A compiled drive: build once, simulate many times.

    Parameters
    ----------
    drive : Drive
    rtol : float, optional
        Relative tolerance (default the scenario's ``simulation.rtol``).
    output_step : float, optional
        Output sample step, s (default the scenario's).
    method : {"cvodes", "rk4"}
        ``rk4`` is a fixed-step reference with step ``dt``.
    dt : float
        RK4 step, s.
    chunk : float
        Length of one integrator call, s.
    """

    def __init__(self, drive: Drive, *, rtol: float | None = None, output_step: float | None = None,
                 method: str = "cvodes", dt: float = 1e-5, chunk: float = 0.25) -> None:
        sc = drive.scenario
        self.drive = drive
        self.chain = drive.chain
        self.nd = 2 * self.chain.n_clusters + len(self.chain.aux)
        self.nq = len(self.chain.energy_keys)
        self.h = float(output_step or sc.simulation.output_step)
        self.K = max(1, round(chunk / self.h))
        rtol = float(rtol or sc.simulation.rtol)
        if method == "cvodes":
            self.backend: Any = _CvodesBackend(rtol, rtol)
        elif method == "rk4":
            self.backend = _RK4Backend(dt)
        else:
            raise ValueError(f"unknown method {method!r}")
        self._modes: dict[tuple[int, ...], _Mode] = {}

    # -- modes -----------------------------------------------------------------

    def mode(self, modes: Sequence[int]) -> _Mode:
        key = tuple(int(m) for m in modes)
        if key not in self._modes:
            self._modes[key] = _Mode(self, key)
        return self._modes[key]

    def _eval_num(self, t: float, x: np.ndarray, modes: Sequence[int]) -> dict[str, Any]:
        d = self.drive
        return d.chain.evaluate(NUMPY, t, list(x), d.inputs(NUMPY, t), modes)

    def _project(self, x: np.ndarray, modes: Sequence[int]) -> np.ndarray:
        """Mass-weighted projection of the speeds onto the stuck constraints."""
        ch = self.chain
        stuck = [c.name for c, m in zip(ch.clutches, modes) if m == STUCK]
        if not stuck:
            return x
        nc = ch.n_clusters
        G = ch.constraint_rows(stuck)
        Minv = 1.0 / ch.cluster_mass
        w = x[nc:2 * nc]
        lam = np.linalg.solve((G * Minv) @ G.T, G @ w)
        x = x.copy()
        x[nc:2 * nc] = w - Minv * (G.T @ lam)
        return x

    def consistent_modes(self, t: float, x: np.ndarray, modes: Sequence[int]) -> list[int]:
        """Release stuck clutches whose needed torque exceeds the static capacity."""
        modes = list(modes)
        for _ in range(len(modes) + 1):
            ev = self._eval_num(t, x, modes)
            worst, excess = None, 0.0
            for j, c in enumerate(self.chain.clutches):
                if modes[j] != STUCK:
                    continue
                lam, cap = float(ev["lam"][c.name]), float(ev["cap"][c.name])
                over = abs(lam) - cap
                if over > _EV_TOL * (1.0 + cap) and over > excess:
                    worst, excess = j, over
            if worst is None:
                return modes
            lam = float(ev["lam"][self.chain.clutches[worst].name])
            modes[worst] = FORWARD if lam > 0 else BACKWARD
        raise ModelError("no consistent clutch mode set found")

    def initial_modes(self, t: float, x: np.ndarray) -> list[int]:
        ev = self._eval_num(t, x, [FORWARD] * len(self.chain.clutches))
        modes = []
        for c in self.chain.clutches:
            s = float(ev["slip"][c.name])
            modes.append(STUCK if abs(s) <= 1e-12 * (1 + abs(s)) else (FORWARD if s > 0 else BACKWARD))
        return self.consistent_modes(t, x, modes)

    # -- the event loop ------------------------------------------------------------

    def run(self, t_end: float | None = None, x0: np.ndarray | None = None) -> SimulationResult:
        """Simulate from the chain's initial state (paper eq. 11 for the paper scenario).

        Parameters
        ----------
        t_end : float, optional
            End time, s (default the scenario's ``simulation.t_end``).
        x0 : ndarray, optional
            Initial dynamic state (default :meth:`Chain.x0`).

        Returns
        -------
        SimulationResult
        """
        t_end = float(t_end or self.drive.scenario.simulation.t_end)
        h = self.h
        n_grid = int(round(t_end / h))
        x = (self.chain.x0()[: self.nd] if x0 is None else np.asarray(x0, float)).copy()
        q = np.zeros(self.nq)
        t = 0.0
        modes = self.initial_modes(t, x)
        x = self._project(x, modes)
        events: list[Event] = []
        segs: list[tuple[tuple[int, ...], list[np.ndarray], list[np.ndarray], list[np.ndarray]]] = []
        cur = (tuple(modes), [np.array([t])], [x[:, None]], [q[:, None]])
        n_events_here, t_last_event = 0, -1.0
        while t < t_end - 1e-12:
            m = self.mode(modes)
            k = int(math.floor(t / h + 1e-9))
            if t > k * h + 1e-12 * max(1.0, t):  # off grid after an event: step to the next grid point
                H = min((k + 1) * h, t_end) - t
                xf, dq = m.step()(t, x, H)
                T, X, Q = np.array([t + H]), xf[:, None], (q + dq)[:, None]
            else:
                T, X, dQ = m.chunk()(t, x)
                keep = T <= t_end + 1e-9
                if not keep.any():
                    keep[0] = True
                T, X, Q = T[keep], X[:, keep], q[:, None] + dQ[:, keep]
                if T[-1] > t_end:
                    T[-1] = t_end
            # bracket the first event on the samples
            G = np.array(m.g(T[None, :], X)) if self.chain.clutches else np.zeros((0, len(T)))
            g0 = np.array(m.g(t, x)).ravel() if self.chain.clutches else np.zeros(0)
            hit = None
            if G.size:
                neg = (G < -_EV_TOL * (1 + np.abs(G)))
                cols = np.nonzero(neg.any(axis=0))[0]
                if cols.size:
                    hit = int(cols[0])
            if hit is None:
                cur[1].append(T)
                cur[2].append(X)
                cur[3].append(Q)
                t, x, q = float(T[-1]), X[:, -1].copy(), Q[:, -1].copy()
                continue
            # the bracket [ta, tb] and its start state
            if hit == 0:
                ta, xa, qa, ga = t, x, q, g0
            else:
                ta, xa, qa, ga = float(T[hit - 1]), X[:, hit - 1], Q[:, hit - 1], G[:, hit - 1]
                cur[1].append(T[:hit])
                cur[2].append(X[:, :hit])
                cur[3].append(Q[:, :hit])
            tb = float(T[hit])
            step = m.step()
            best: tuple[float, int] | None = None
            for i in np.nonzero(G[:, hit] < -_EV_TOL * (1 + np.abs(G[:, hit])))[0]:
                def gi(H: float, i: int = int(i)) -> float:
                    if H <= 0:
                        return float(ga[i])
                    xe, _ = step(ta, xa, H)
                    return float(np.array(m.g(ta + H, xe)).ravel()[i])
                lo = gi(0.0)
                if lo < 0:  # already violated at the bracket start (grazing): switch now
                    He = 0.0
                else:
                    He = brentq(gi, 0.0, tb - ta, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=200)
                if best is None or He < best[0]:
                    best = (He, int(i))
            assert best is not None
            He, gi_idx = best
            if He > 0:
                xe, dq = step(ta, xa, He)
                qe = qa + dq
            else:
                xe, qe = xa.copy(), qa.copy()
            te = ta + He
            j, second = divmod(gi_idx, 2)
            clutch = self.chain.clutches[j]
            new = list(modes)
            if modes[j] == STUCK:
                new[j] = FORWARD if second == 0 else BACKWARD
            else:
                new[j] = STUCK
                # slip reached zero: remove the O(tol) residual exactly
            new = self.consistent_modes(te, self._project(xe, new) if new[j] == STUCK else xe, new)
            xe_post = self._project(xe, new)
            cur[1].append(np.array([te]))
            cur[2].append(xe[:, None])
            cur[3].append(qe[:, None])
            segs.append(cur)
            for jj, c in enumerate(self.chain.clutches):
                if new[jj] != modes[jj]:
                    events.append(Event(te, c.name, MODE_NAMES[new[jj]]))
            if new == modes:
                # slip crossed zero but the clutch cannot hold: it reverses
                new[j] = -modes[j] if modes[j] != STUCK else new[j]
                events.append(Event(te, clutch.name, MODE_NAMES[new[j]]))
            n_events_here = n_events_here + 1 if te - t_last_event < 1e-9 else 0
            t_last_event = te
            if n_events_here > 20:
                raise ModelError(f"clutch {clutch.name!r} chatters at t = {te:.6g} s (mode changes without progress)")
            modes = new
            t, x, q = te, xe_post, qe
            cur = (tuple(modes), [np.array([t])], [x[:, None]], [q[:, None]])
        segs.append(cur)
        return self._assemble(segs, events, n_grid)

    def _assemble(self, segs: list, events: list[Event], n_grid: int) -> SimulationResult:
        Ts, Xs, Qs, Ys, Ms = [], [], [], [], []
        for modes, tl, xl, ql in segs:
            T = np.concatenate(tl)
            X = np.concatenate(xl, axis=1)
            Q = np.concatenate(ql, axis=1)
            Y = np.array(self.mode(modes).out(T[None, :], X))
            Ts.append(T)
            Xs.append(X)
            Qs.append(Q)
            Ys.append(Y)
            Ms.append(np.tile(np.array(modes, dtype=int), (len(T), 1)))
        T = np.concatenate(Ts)
        X = np.concatenate(Xs, axis=1)
        Q = np.concatenate(Qs, axis=1)
        Y = np.concatenate(Ys, axis=1)
        keys = [*OUTPUT_KEYS, "jerk"]
        y = {k: Y[i] for i, k in enumerate(keys)}
        energy = {k: Q[i] for i, k in enumerate(self.chain.energy_keys)}
        modes = np.concatenate(Ms, axis=0) if Ms else np.zeros((len(T), 0), int)
        return SimulationResult(T, y, X, energy, modes, events, self.drive,
                                {"method": self.backend.name, "n_samples": int(len(T))})


def simulate(drive: Drive, t_end: float | None = None, **kw: Any) -> SimulationResult:
    """Build a :class:`Simulator` for ``drive`` and run it once."""
    return Simulator(drive, **kw).run(t_end)
