"""Integrators of one mode: DOP853 and CVODES (variable step), and a fixed-step RK4 reference.

Each backend builds, for a :class:`~dmu_control.sim.modes.Mode`, a *chunk*
integrator over ``n`` output steps, a *step* integrator over one interval
of any length and a *fine* one with ``n`` equal samples over an interval of
any length (to look between two output samples).  Their parameters are the
start time, the input window ``(t_lo, t_hi)`` (see :mod:`dmu_control.sim.modes`)
and the held inputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from dmu_control.core.errors import IntegratorError
from dmu_control.sim.dop853 import OK, compiled_driver
from dmu_control.sim.modes import Fast

if TYPE_CHECKING:
    from dmu_control.sim.modes import Mode

Window = tuple[float, float]
Chunk = Callable[[float, np.ndarray, np.ndarray, Window], tuple[np.ndarray, np.ndarray, np.ndarray]]
Step = Callable[[float, np.ndarray, float, np.ndarray, Window], tuple[np.ndarray, np.ndarray]]
Fine = Callable[[float, np.ndarray, float, np.ndarray, Window], tuple[np.ndarray, np.ndarray, np.ndarray]]


#: The likely cause of each CVODES failure, for the one-line error (the flag alone tells a user nothing).
_CAUSES = {
    "CV_TOO_MUCH_WORK": "the equations are too stiff for the integrator: a very large gain, stiffness or damping "
                        "against a small inertia (e.g. engine.governor_gain, coupling.stiffness or coupling.damping "
                        "against engine.inertia)",
    "CV_CONV_FAILURE": "the corrector did not converge: the equations are very stiff (a very large gain or "
                       "stiffness, e.g. engine.governor_gain or coupling.stiffness)",
    "CV_ERR_FAILURE": "the step size fell to its minimum: a very large gain or stiffness, or an extreme input",
    "CV_RHSFUNC_FAIL": "the model could not be evaluated (a value that is not a finite number: extreme parameter "
                       "values overflow it)",
    "CV_TOO_CLOSE": "the interval to integrate is too short for the time scale",
}


def integrator_error(exc: Exception, t: float) -> IntegratorError | None:
    """The one-line error of a CVODES failure raised at time ``t`` (``None`` for any other error)."""
    text = str(exc)
    flag = next((f for f in _CAUSES if f in text), None)
    if flag is None:
        flag = next((f for f in ("CV_FIRST_RHSFUNC_ERR", "CV_REPTD_RHSFUNC_ERR", "CV_UNREC_RHSFUNC_ERR")
                     if f in text), None)
        if flag is None:
            return None
        cause = _CAUSES["CV_RHSFUNC_FAIL"]
    else:
        cause = _CAUSES[flag]
    return IntegratorError(f"the simulation failed at t = {t:.6g} s (CVODES {flag}): {cause}", flag=flag, t=t)


def _trigger(F: Fast, t0: float) -> list[np.ndarray]:
    """``F.trigger()``, a CVODES failure turned into an :class:`IntegratorError` naming the likely cause."""
    try:
        return F.trigger()
    except RuntimeError as exc:
        err = integrator_error(exc, t0)
        if err is None:
            raise
        raise err from None


class CvodesBackend:
    """Variable-step CVODES (Adams-Moulton, Newton iterations) integration of each mode.

    The energy integrals are integrated as extra *states*, scaled by
    ``1 / e_scale`` so that the absolute tolerance acts on them as
    ``atol * e_scale`` joules: measured on railcar_laden, CVODES's separate
    quadrature module (one more callback and corrector per step) took about
    30 % of the integration time, and with the energies in the error test as
    states of their natural size the tiny absolute tolerance near 0 J forced
    37 % more steps.
    """

    name = "cvodes"

    def __init__(self, rtol: float, atol: float, e_scale: float) -> None:
        # Adams-Moulton with Newton iterations, measured against BDF (railcar_laden, rtol 1e-10):
        # 13.1 vs 15.0 ms, RK4 agreement 4.8e-9 vs 3.2e-8.
        # disable_internal_warnings: CVODES's own lines ("mxstep steps taken before reaching tout") are not
        # printed; its failures become one IntegratorError naming the likely cause
        self.opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 200000,
                     "linear_multistep_method": "adams", "disable_internal_warnings": True}
        self.e_scale = float(e_scale)

    def _integrator(self, m: Mode, name: str, grid: Any) -> Fast:
        """CVODES over ``grid`` in the integration variable ``s``, parameters ``(t0, H, lo, hi, uh)``.

        The plant's time is ``t0 + H s`` clamped to the input window ``(lo, hi)``
        and the right-hand side is scaled by ``H`` (an interval of any length
        mapped to ``s`` in [0, 1]; the chunks integrate in seconds, ``H = 1``).
        Once the simulator is run repeatedly, CVODES calls the compiled right-hand
        side and Jacobian (:meth:`Mode.integration_dae`), else CasADi's VM.
        """
        dae = m.integration_dae(self.e_scale, compiled=bool(m.sim.compile_now))
        return Fast(ca.integrator(name, "cvodes", dae, 0.0, grid, self.opts), [0, 2], [0])

    def make_chunk(self, m: Mode, n: int) -> Chunk:
        sim = m.sim
        nd, es = sim.nd, self.e_scale
        grid = np.arange(1, n + 1) * sim.h
        F = self._integrator(m, "chunk", grid)
        xin, pin = F.ins  # written in place (the energies start at 0 J in every call)
        pin[1] = 1.0  # H: the chunk integrates in seconds

        def run(t0: float, x0: np.ndarray, uh: np.ndarray, w: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            xin[:nd] = x0
            pin[0], pin[2], pin[3], pin[4:] = t0, w[0], w[1], uh
            (xf,) = _trigger(F, t0)
            return t0 + grid, xf[:nd], xf[nd:] * es

        return run

    def make_step(self, m: Mode) -> Step:
        sim = m.sim
        nd, es = sim.nd, self.e_scale
        F = self._integrator(m, "step", 1.0)
        xin, pin = F.ins

        def run(t0: float, x0: np.ndarray, H: float, uh: np.ndarray, w: Window) -> tuple[np.ndarray, np.ndarray]:
            xin[:nd] = x0
            pin[0], pin[1], pin[2], pin[3], pin[4:] = t0, H, w[0], w[1], uh
            (xf,) = _trigger(F, t0)
            xf = xf.ravel()
            return xf[:nd], xf[nd:] * es

        return run

    def make_fine(self, m: Mode, n: int) -> Fine:
        sim = m.sim
        nd, es = sim.nd, self.e_scale
        grid = np.arange(1, n + 1) / n
        F = self._integrator(m, "fine", grid)
        xin, pin = F.ins

        def run(t0: float, x0: np.ndarray, Hv: float, uh: np.ndarray,
                w: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            xin[:nd] = x0
            pin[0], pin[1], pin[2], pin[3], pin[4:] = t0, Hv, w[0], w[1], uh
            (xf,) = _trigger(F, t0)
            return t0 + Hv * grid, xf[:nd], xf[nd:] * es

        return run


class Dop853Backend:
    """Dormand-Prince 8(5,3) with dense output as compiled C (:mod:`dmu_control.sim.dop853`), else CVODES.

    The default.  Once the simulator compiles (from its second run, see
    :class:`~dmu_control.sim.simulate.Simulator`) each mode is integrated by
    DOP853's loop compiled to C with the mode's right-hand side.  Before
    that, and without a C compiler, :class:`CvodesBackend` integrates: DOP853
    needs about four times CVODES's right-hand-side evaluations, which in
    CasADi's VM are the dearer part.  The two agree to the tolerance, not to
    the last bit (measured on the shipped start-ups at rtol 1e-10: about 1e-8
    relative against RK4 for both).  Steps are at most ``h_max`` (s).  A call
    that DOP853 cannot finish -- Hairer's stiffness test fires after
    :data:`~dmu_control.sim.dop853.STIFF_BUDGET` steps (a very stiff coupling,
    a large governor gain against a small inertia), the step size collapses
    or the right-hand side is not finite -- is redone by CVODES with BDF,
    which also names the likely cause if it fails too.  ``calls`` counts the
    calls each integrator made.
    """

    name = "dop853"

    def __init__(self, rtol: float, atol: float, e_scale: float, h_max: float) -> None:
        self.tol = np.array([rtol, atol, 0.0], float)  # (rtol, atol, longest step in the call's variable)
        self.h_max = float(h_max)
        self.e_scale = float(e_scale)
        self.cvodes = CvodesBackend(rtol, atol, e_scale)  # before compiling, and without a compiler
        self.stiff = CvodesBackend(rtol, atol, e_scale)  # where DOP853 gives up
        self.stiff.opts["linear_multistep_method"] = "bdf"
        self.calls = {"dop853": 0, "cvodes": 0}

    def _driver(self, m: Mode) -> Any:
        """The mode's compiled driver (``None`` before the simulator compiles, or without a compiler)."""
        if not m.sim.compile_now:
            return None
        if "dop853" not in m._drivers:
            m._drivers["dop853"] = compiled_driver(m._dae_sx(self.e_scale))
        return m._drivers["dop853"]

    def _counted(self, run: Callable[..., Any]) -> Callable[..., Any]:
        """A CVODES integrator whose calls are counted."""
        calls = self.calls

        def counted(*args: Any) -> Any:
            calls["cvodes"] += 1
            return run(*args)

        return counted

    def _solver(self, m: Mode, drv: Any, grid: np.ndarray) -> Callable[..., Any]:
        """``solve(t0, x0, H, uh, w) -> (states, energies)`` at ``grid`` (in ``s``, the plant's time being
        ``t0 + H s``), or ``None`` where DOP853 gives up (the call is then CVODES's)."""
        sim = m.sim
        nd, es = sim.nd, self.e_scale
        p = np.zeros(4 + len(sim.held))
        y0 = np.zeros(nd + sim.nq)  # the energies start at 0 J in every call
        tol, calls = self.tol, self.calls

        def solve(t0: float, x0: np.ndarray, H: float, uh: np.ndarray, w: Window) -> Any:
            y0[:nd] = x0
            p[0], p[1], p[2], p[3], p[4:] = t0, H, w[0], w[1], uh
            tol[2] = self.h_max / H if H > 0 else math.inf  # the longest step in s (time t0 + H s)
            status, Y, _, _ = drv(y0, p, tol, grid)
            if status != OK:
                calls["cvodes"] += 1
                return None
            calls["dop853"] += 1
            return Y[:nd], Y[nd:] * es

        return solve

    def make_chunk(self, m: Mode, n: int) -> Chunk:
        drv = self._driver(m)
        if drv is None:
            return self._counted(self.cvodes.make_chunk(m, n))
        grid = np.arange(1, n + 1) * m.sim.h
        solve = self._solver(m, drv, grid)
        stiff: list[Chunk] = []

        def run(t0: float, x0: np.ndarray, uh: np.ndarray, w: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            r = solve(t0, x0, 1.0, uh, w)
            if r is None:
                stiff[:] = stiff or [self.stiff.make_chunk(m, n)]
                return stiff[0](t0, x0, uh, w)
            return t0 + grid, r[0], r[1]

        return run

    def make_step(self, m: Mode) -> Step:
        drv = self._driver(m)
        if drv is None:
            return self._counted(self.cvodes.make_step(m))
        solve = self._solver(m, drv, np.ones(1))
        stiff: list[Step] = []

        def run(t0: float, x0: np.ndarray, H: float, uh: np.ndarray, w: Window) -> tuple[np.ndarray, np.ndarray]:
            r = solve(t0, x0, H, uh, w)
            if r is None:
                stiff[:] = stiff or [self.stiff.make_step(m)]
                return stiff[0](t0, x0, H, uh, w)
            return r[0][:, 0], r[1][:, 0]

        return run

    def make_fine(self, m: Mode, n: int) -> Fine:
        drv = self._driver(m)
        if drv is None:
            return self._counted(self.cvodes.make_fine(m, n))
        grid = np.arange(1, n + 1) / n
        solve = self._solver(m, drv, grid)
        stiff: list[Fine] = []

        def run(t0: float, x0: np.ndarray, H: float, uh: np.ndarray,
                w: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            r = solve(t0, x0, H, uh, w)
            if r is None:
                stiff[:] = stiff or [self.stiff.make_fine(m, n)]
                return stiff[0](t0, x0, H, uh, w)
            return t0 + H * grid, r[0], r[1]

        return run


class RK4Backend:
    """Fixed-step classical Runge-Kutta, for reference solutions (``dt`` s)."""

    name = "rk4"  # one chunk length (adaptive is off): each length would be a new unrolled RK4 map

    def __init__(self, dt: float) -> None:
        self.dt = dt

    def _rk4(self, m: Mode, n_sub: int, H: Any) -> ca.Function:
        t0, x0, q0 = ca.SX.sym("t0"), ca.SX.sym("x", m._x.shape[0]), ca.SX.sym("q", m._qdot.shape[0])
        uh, w = m._uh, m._w
        dt = H / n_sub

        def f(t: Any, x: Any) -> Any:
            return m.rhs(t, x, uh, w)

        k1, l1 = f(t0, x0)
        k2, l2 = f(t0 + dt / 2, x0 + dt / 2 * k1)
        k3, l3 = f(t0 + dt / 2, x0 + dt / 2 * k2)
        k4, l4 = f(t0 + dt, x0 + dt * k3)
        x1 = x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q1 = q0 + dt / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        args = [t0, x0, q0, uh, w] if not isinstance(H, ca.SX) or H.is_constant() else [t0, x0, q0, uh, w, H]
        return ca.Function("rk4", args, [t0 + dt, x1, q1])

    def make_chunk(self, m: Mode, n: int) -> Chunk:
        sim = m.sim
        n_sub = max(1, round(sim.h / self.dt))
        one = self._rk4(m, n_sub, sim.h)
        # n_sub RK4 steps = one output step; K output steps = one chunk.
        t0, x0, q0 = ca.MX.sym("t0"), ca.MX.sym("x", sim.nd), ca.MX.sym("q", sim.nq)
        uh, w = ca.MX.sym("uh", len(sim.held)), ca.MX.sym("w", 2)
        inner = one.mapaccum("inner", n_sub, [0, 1, 2], [0, 1, 2])
        ti, xi, qi = inner(t0, x0, q0, uh, w)
        out_step = ca.Function("out_step", [t0, x0, q0, uh, w], [ti[-1], xi[:, -1], qi[:, -1]])
        outer = out_step.mapaccum("outer", n, [0, 1, 2], [0, 1, 2])

        def run(t: float, x: np.ndarray, u: np.ndarray, win: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            _, X, Q = outer(t, x, np.zeros(sim.nq), u, np.array(win))
            return t + np.arange(1, n + 1) * sim.h, X.full(), Q.full()

        return run

    def make_step(self, m: Mode) -> Step:
        sim = m.sim
        H = ca.SX.sym("H")
        n_sub = max(1, math.ceil(sim.h / self.dt))
        t0, x0 = ca.SX.sym("t0"), ca.SX.sym("x", sim.nd)
        one = self._rk4(m, n_sub, H)
        F = one.mapaccum("sub", n_sub, [0, 1, 2], [0, 1, 2])
        q0 = ca.SX.zeros(sim.nq)
        _, X, Q = F(t0, x0, q0, m._uh, m._w, H)
        G = ca.Function("stepH", [t0, x0, H, m._uh, m._w], [X[:, -1], Q[:, -1]])

        def run(t: float, x: np.ndarray, h: float, u: np.ndarray, win: Window) -> tuple[np.ndarray, np.ndarray]:
            xf, qf = G(t, x, h, u, np.array(win))
            return xf.full().ravel(), qf.full().ravel()

        return run

    def make_fine(self, m: Mode, n: int) -> Fine:
        step = self.make_step(m)

        def run(t0: float, x0: np.ndarray, H: float, uh: np.ndarray,
                w: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            T = t0 + H * np.arange(1, n + 1) / n
            X, Q = np.zeros((len(x0), n)), np.zeros((m.sim.nq, n))
            t, x, q = t0, x0, np.zeros(m.sim.nq)
            for k in range(n):
                x, dq = step(t, x, float(T[k]) - t, uh, w)
                t, q = float(T[k]), q + dq
                X[:, k], Q[:, k] = x, q
            return T, X, Q

        return run
