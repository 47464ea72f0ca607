"""Baselines for the optimal pressure schedule.

(a) :func:`best_ramp`: the best *linear* pressure ramp, by grid search over the
    ramp rate and the start offset (the pressure step at t = 0 above the
    break-away pressure), under the same limits and the same engagement-time
    bound as the OCP, each candidate simulated with the event-exact simulator.
    "Best" = lowest peak |jerk| over the slip phase and the settle window
    among the feasible ramps (ties broken by slip energy).
(b) :func:`scipy_baseline`: what a user would write without this package:
    ``scipy.optimize.minimize(method="SLSQP")`` over ~20 piecewise-linear
    pressure knots, each cost evaluation a single-shooting ``solve_ivp`` of
    the slip phase (right-hand side from ``chain.evaluate(NUMPY, ...)``),
    with lock-up located by an event, the no-lurch condition and the limits
    as penalties/constraints.  It optimises the same cost as the OCP
    (:mod:`dmu_control.design.problem`) over the same horizon.

Both read the limits from :mod:`dmu_control.design.limits`, as the OCP does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.units import BAR, RPM
from dmu_control.design.limits import (
    EngagementLimits,
    clutch_gain,
    engagement_limits,
    role,
    settings,
    state_at_rest,
)
from dmu_control.design.problem import REG, Objective, Weights, dissipation_key, weights_of
from dmu_control.design.results import summary
from dmu_control.model.chain import FORWARD, NUMPY, STUCK
from dmu_control.model.engine import full_load_table
from dmu_control.model.powertrain import Drive, build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.simulate import SimulationResult, Simulator


def ramp(p0: float, offset: float, rate: float, p_hold: float) -> PressureSchedule:
    """``p0 + offset`` at t = 0, then ``rate`` Pa/s up to ``p_hold`` (held)."""
    ps = p0 + offset
    if p_hold <= ps:
        return PressureSchedule((0.0,), (ps,))
    return PressureSchedule((0.0, (p_hold - ps) / rate), (ps, p_hold))


def _simulate(drive: Drive, sched: PressureSchedule, t_end: float, **sim_kw: Any) -> SimulationResult:
    """One ramp: a one-shot simulator (built for one run: ``adaptive=False``)."""
    d = build_drive(drive.scenario, "lamellar", drive.gear, schedule=sched)
    return Simulator(d, adaptive=False, **sim_kw).run(t_end)


#: Relative start of the seeding ramp above the break-away pressure (far above the event tolerance).
_ABOVE_BREAKAWAY = 1e-6

#: The OCP's seeding ramp needs no 1e-10 accuracy: the optimum does not depend on the guess (to 1e-9 for
#: 5 % perturbations, measured), and a 2 ms sample grid resolves intervals down to N = 800.
GUESS_SIMULATION = {"rtol": 1e-7, "output_step": 2e-3}


def _lugs(drive: Drive, limits: EngagementLimits, res: SimulationResult, t_lock: float | None) -> bool:
    """The engine runs on its full-load curve (within the OCP's torque reserve) before lock-up: a seed the
    OCP would first have to pull out of that region (measured: from such a seed IPOPT needs 150 iterations
    at t_max = 3 s on railcar_laden instead of about 40)."""
    if limits.torque_reserve <= 0:
        return False
    e = drive.scenario.engine
    slip = res.t <= (t_lock if t_lock is not None else res.t[-1])
    full = full_load_table(e).numeric(res.y["n1"][slip])
    return bool(np.any(res.y["Mk"][slip] > (1.0 - limits.torque_reserve) * full))


def guess_ramp(drive: Drive, limits: EngagementLimits) -> tuple[PressureSchedule, SimulationResult, float]:
    """A simulated ramp that locks up at about 85 % of ``t_max`` without stalling (the OCP's initial guess).

    The rate is first estimated from the torque needed to bring the output
    inertia to engine speed, ``k r T^2 / 2 = J2 w_e``, then raised when the
    ramp does not lock up within ``t_max`` and lowered when it pulls the
    engine below the stall margin.

    Returns
    -------
    schedule, result, t_lock
        The ramp, its simulation (to ``t_max`` + settle window) and its lock-up time (``t_max`` when none).
    """
    p0, p_hold, t_max = limits.breakaway_pressure, limits.hold_pressure, limits.t_max
    rmax = limits.command_rate
    k = clutch_gain(drive, p0)
    w_e = drive.scenario.engine.initial_speed
    Tg = 0.85 * t_max
    r = min(2.0 * drive.J2 * w_e / (k * Tg**2), rmax)
    w_min = limits.min_engine_speed
    last = None
    for _ in range(8):
        # a hair above the break-away pressure: the car rolls from t = 0 (the OCP's start: brake in
        # FORWARD with v >= 0), so the simulator builds no stuck-brake mode for the zero-length stuck
        # phase at t = 0 (measured: the guess 31 -> 23 ms, the same optimum and iterations)
        if limits.approach is None:
            s = ramp(p0, _ABOVE_BREAKAWAY * p0, r, p_hold)
        else:  # the approach, then a ramp from its last command (shifted to the OCP's start)
            pa = limits.approach.command
            s = limits.with_approach(ramp(pa, 0.0, r, max(p_hold, pa)))
        res = _simulate(drive, s, t_max + limits.settle_time, **GUESS_SIMULATION)
        lk = res.lockup_time(role(drive, "clutch"))
        last = (s, res, lk if lk is not None else t_max)
        stall = float(np.min(res.y["n1"])) < w_min or _lugs(drive, limits, res, lk)
        if lk is not None and lk <= t_max and not stall:
            return last
        if stall:
            r = r / 1.25
        elif r >= rmax:
            break
        else:
            r = min(1.25 * r, rmax)
    assert last is not None
    return last


@dataclass
class RampResult:
    """The best linear ramp and the grid it was chosen from."""

    schedule: PressureSchedule
    rate_Pa_s: float
    offset_Pa: float
    metrics: dict[str, Any]
    grid: list[dict[str, Any]]
    result: SimulationResult

    @property
    def metrics_summary(self) -> dict[str, Any]:
        """The OCP's summary metrics of this ramp (``engagement_time_s`` = its lock-up time)."""
        return summary(self.metrics)


def ramp_feasible(limits: EngagementLimits, m: dict[str, Any], res: SimulationResult) -> list[str]:
    """The limits a simulated start-up violates (empty = feasible)."""
    bad = []
    lk = m["lockup_time_s"]
    if lk is None or lk > limits.t_max:
        bad.append("no lock-up within t_max")
    if m["min_engine_speed_rpm"] < limits.min_engine_speed / RPM:
        bad.append("engine speed")
    if m["adhesion_utilisation"] > 1.0:
        bad.append("adhesion")
    if m["slip_energy_J"] > limits.slip_energy:
        bad.append("slip energy")
    if m.get("reslip_time_s") is not None:
        bad.append("clutch slips after lock-up")
    return bad


def ramp_grid(sc: Scenario, gear: int | None = None, *, t_max: float | None = None, rates: int = 14,
              offsets: tuple[float, ...] = (0.0, 0.25 * BAR, 0.5 * BAR, 1.0 * BAR),
              keep: bool = False) -> list[dict[str, Any]]:
    """Simulate a grid of linear ramps (rate x start offset); one row per ramp.

    Each ramp is simulated until its lock-up plus the settle window (the
    same window the OCP's cost and replay cover).  Rows hold the summary
    metrics, ``feasible`` and the list of ``violations``; with ``keep`` also
    the schedule, metrics and simulation result (keys ``_schedule``,
    ``_metrics``, ``_result``).
    """
    drive = build_drive(sc, "lamellar", gear)
    lim = engagement_limits(drive, t_max=t_max)
    t_max, t_s = lim.t_max, lim.settle_time
    p0, ph, rmax = lim.breakaway_pressure, lim.hold_pressure, lim.command_rate
    k = clutch_gain(drive, p0)
    # slowest useful rate: ramp torque impulse k r T^2/2 just brings J2 to engine speed at t_max
    rmin = min(2.0 * drive.J2 * sc.engine.initial_speed / (k * t_max**2), rmax)
    clutch = role(drive, "clutch")
    grid: list[dict[str, Any]] = []
    for r in np.geomspace(0.8 * rmin, rmax, rates):
        for off in offsets:
            s = ramp(p0, off, float(r), ph)
            res = _simulate(drive, s, t_max + t_s)
            lk = res.lockup_time(clutch)
            if lk is not None and lk + t_s < res.t[-1] - 1e-9:
                res = _simulate(drive, s, lk + t_s)  # same window as the OCP replay
            m = compute_metrics(res)
            bad = ramp_feasible(lim, m, res)
            row: dict[str, Any] = {"rate_bar_s": float(r) / BAR, "offset_bar": off / BAR, **summary(m),
                                   "feasible": not bad, "violations": bad}
            if keep:
                row.update({"_schedule": s, "_metrics": m, "_result": res, "_rate": float(r), "_offset": off})
            grid.append(row)
    return grid


def best_ramp(sc: Scenario, gear: int | None = None, *, t_max: float | None = None,
              rates: int = 14, offsets: tuple[float, ...] = (0.0, 0.25 * BAR, 0.5 * BAR, 1.0 * BAR)) -> RampResult:
    """Grid search for the linear ramp of lowest peak |jerk| under the OCP's limits.

    Raises
    ------
    InfeasibleDesign
        When no ramp of the grid satisfies the limits.
    """
    t_max = float(t_max or settings(sc).t_max)
    grid = ramp_grid(sc, gear, t_max=t_max, rates=rates, offsets=offsets, keep=True)
    ok = [r for r in grid if r["feasible"]]
    if not ok:
        raise InfeasibleDesign(f"{sc.name}: no linear ramp of the grid locks up within t_max = {t_max:g} s "
                               "within the limits")
    b = min(ok, key=lambda r: (r["peak_abs_jerk_m_s3"], r["slip_energy_J"]))
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in grid]
    return RampResult(b["_schedule"], b["_rate"], b["_offset"], b["_metrics"], public, b["_result"])


# --------------------------------------------------------------------------
# scipy baseline
# --------------------------------------------------------------------------


@dataclass
class ScipyResult:
    """Result of the single-shooting SLSQP baseline."""

    schedule: PressureSchedule
    cost: float
    solve_time_s: float
    n_fev: int
    success: bool
    message: str
    T: float
    feasible: bool = False


class _SingleShooting:
    """The OCP's cost of a slip-phase command by plain ``solve_ivp`` integration (no symbolic derivatives)."""

    def __init__(self, drive: Drive, limits: EngagementLimits, weights: Weights) -> None:
        ch = drive.chain
        self.drive, self.ch, self.lim, self.w = drive, ch, limits, weights
        self.nc, self.nd = ch.n_clusters, 2 * ch.n_clusters + len(ch.aux)
        names = [c.name for c in ch.clutches]
        self.i_clutch = names.index(role(drive, "clutch"))
        self.m_slip = [FORWARD] * len(names)
        self.m_stuck = list(self.m_slip)
        self.m_stuck[self.i_clutch] = STUCK
        self.clutch = ch.clutches[self.i_clutch]
        self.i_e = ch.energy_keys.index(dissipation_key(drive))
        self.cmd = role(drive, "pressure_command")
        self.engine = ch.cluster_of[ch.inertia_index(role(drive, "engine"))]
        self.x_init = state_at_rest(drive, limits.breakaway_pressure)

    def _eval(self, t: float, y: np.ndarray, modes: list[int], p: float) -> dict[str, Any]:
        return self.ch.evaluate(NUMPY, t, list(y[:self.nd]), {self.cmd: p}, modes)

    def _acc(self, t: float, y: np.ndarray, modes: list[int], sched: Any) -> float:
        # the passengers' acceleration, as the OCP's cost (the drivetrain's when the carbody is rigid)
        return float(self.drive.outputs(NUMPY, self._eval(t, y, modes, sched(t)))["a_passenger"])

    def _full(self, t: float, y: np.ndarray, modes: list[int], sched: Any) -> np.ndarray:
        nd = self.nd
        ev = self._eval(t, y, modes, sched(t))
        xd = np.array([float(v) for v in ev["xdot"][:nd]])
        # jerk by a forward difference of a along the flow (no symbolic derivatives)
        eps = 1e-6
        j = (self._acc(t + eps, y[:nd] + eps * xd, modes, sched) - self._acc(t, y[:nd], modes, sched)) / eps
        pe = float(ev["xdot"][nd + self.i_e]) if modes[self.i_clutch] != STUCK else 0.0
        return np.concatenate([xd, [pe, j * j]])

    def __call__(self, tk: np.ndarray, knots: np.ndarray) -> dict[str, Any]:
        """Cost, lock-up residuals (``slip_T``, ``sdot_T``), lowest engine speed ``w_min`` and slip energy ``E``."""
        T = float(tk[-1])
        sched = lambda t: float(np.interp(t, tk, knots))  # noqa: E731
        y0 = np.concatenate([self.x_init, [0.0, 0.0]])
        r1 = solve_ivp(lambda t, y: self._full(t, y, self.m_slip, sched), (0.0, T), y0, method="RK45", rtol=1e-6,
                       atol=1e-6, max_step=0.02)
        yT = r1.y[:, -1]
        evT = self._eval(T, yT, self.m_slip, sched(T))
        slip_T = float(evT["slip"][self.clutch.name])
        sdot_T = float(evT["alpha"][self.clutch.a] - evT["alpha"][self.clutch.b])
        hold = lambda t: float(knots[-1])  # noqa: E731
        r2 = solve_ivp(lambda t, y: self._full(t, y, self.m_stuck, hold), (T, T + self.lim.settle_time), yT,
                       method="RK45", rtol=1e-6, atol=1e-6, max_step=0.02)
        w_eng = np.concatenate([r1.y[self.nc + self.engine], r2.y[self.nc + self.engine]])
        Jj = float(r2.y[-1, -1])
        E = float(yT[-2])
        h = np.diff(tk)
        reg = REG * float(np.sum((np.diff(knots) / h / self.lim.command_rate) ** 2 * h))
        cost = float(Objective("weighted", self.lim.references).cost(self.w.vector(), jerk=Jj, energy=E, time=T,
                                                                     reg=reg))
        return {"cost": cost, "slip_T": slip_T, "sdot_T": sdot_T, "w_min": float(np.min(w_eng)), "E": E,
                "knots": knots, "tk": tk}


def scipy_baseline(sc: Scenario, gear: int | None = None, *, n_knots: int = 20, t_max: float | None = None,
                   weights: Weights | None = None, maxiter: int = 60, x0: np.ndarray | None = None,
                   evaluate: tuple[Any, Any] | None = None) -> ScipyResult:
    """SLSQP over ``n_knots`` pressure knots (and the engagement time), single shooting with ``solve_ivp``.

    The cost is evaluated exactly as the OCP's (jerk^2 integral over the slip
    phase and the settle window, slip energy, time, rate regularisation) but
    by a plain variable-step integration of the two phases; the jerk comes
    from a finite-difference of the numeric right-hand side along the
    trajectory (what a user without symbolic tools would do).
    Constraints (SLSQP inequalities): slip(T) = 0, d slip/dt(T) = 0, knot rates
    within the rate limit, engine speed, slip energy.

    ``evaluate=(t_knots, p_knots)`` only evaluates the single-shooting cost
    of that slip-phase command (a dict with ``cost``, ``slip_T``, ``sdot_T``,
    ``w_min``, ``E``) instead of optimising.

    Returns
    -------
    ScipyResult
    """
    drive = build_drive(sc, "lamellar", gear)
    lim = engagement_limits(drive, t_max=t_max)
    shoot = _SingleShooting(drive, lim, weights or weights_of(sc))
    if evaluate is not None:
        return shoot(np.asarray(evaluate[0], float), np.asarray(evaluate[1], float))  # type: ignore[return-value]
    p0, rate, t_max, e_max = lim.breakaway_pressure, lim.command_rate, lim.t_max, lim.slip_energy
    cache: dict[bytes, dict[str, Any]] = {}

    def sim(z: np.ndarray) -> dict[str, Any]:
        key = np.asarray(z).tobytes()
        if key not in cache:
            knots = p0 + np.concatenate([[0.0], np.cumsum(z[1:])]) * BAR
            cache[key] = shoot(np.linspace(0.0, float(z[0]), len(knots)), knots)
        return cache[key]

    n = n_knots - 1
    if x0 is None:
        # the same guess idea as the OCP's: a ramp that locks up at about 85 % of t_max
        Tg = 0.85 * t_max
        r = min(2.0 * drive.J2 * sc.engine.initial_speed / (clutch_gain(drive, p0) * Tg**2), rate)
        x0 = np.concatenate([[Tg], np.full(n, r * Tg / n / BAR)])
    dmax = lambda z: rate * z[0] / n / BAR  # noqa: E731
    cons = [
        {"type": "eq", "fun": lambda z: [sim(z)["slip_T"] / 10.0, sim(z)["sdot_T"] / 10.0]},
        {"type": "ineq", "fun": lambda z: np.concatenate([dmax(z) - z[1:], dmax(z) + z[1:]])},
        {"type": "ineq", "fun": lambda z: [(sim(z)["w_min"] - lim.min_engine_speed) / 10.0,
                                           (e_max - sim(z)["E"]) / 1e5 if math.isfinite(e_max) else 1.0,
                                           (lim.max_pressure - np.max(sim(z)["knots"])) / BAR,
                                           (np.min(sim(z)["knots"]) - lim.kiss_pressure) / BAR]},
    ]
    bounds = [(0.2, t_max)] + [(-rate * t_max / n / BAR, rate * t_max / n / BAR)] * n
    t0 = time.perf_counter()
    r = minimize(lambda z: sim(z)["cost"], x0, method="SLSQP", bounds=bounds, constraints=cons,
                 options={"maxiter": maxiter, "ftol": 1e-6})
    dt = time.perf_counter() - t0
    s = sim(r.x)
    feas = (abs(s["slip_T"]) <= 0.1 and abs(s["sdot_T"]) <= 1.0 and s["w_min"] >= lim.min_engine_speed - 0.1
            and s["E"] <= e_max * (1 + 1e-6))
    return ScipyResult(lim.continued(s["tk"], s["knots"]), float(s["cost"]), dt, int(r.nfev), bool(r.success),
                       str(r.message), float(r.x[0]), feas)
