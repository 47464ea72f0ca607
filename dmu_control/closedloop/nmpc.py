"""Nonlinear model-predictive clutch control: a real-time iteration on the one chain model, with an
extended Kalman filter of the states, the load and the kiss-point offset.

The ECU samples the speed sensors every ``sample_time`` (10 ms by default) and
sets the commanded pressure, held until the next sample; the valve receives it
after the hydraulics' dead time.  Per sample:

1. **Estimation** (:class:`Estimator`): an extended Kalman filter on the slip
   phase's model, augmented by two slowly varying parameters, a *pressure
   offset* (the kiss-point error and, to first order, a friction error: the
   clutch torque is that of the command plus the offset) and a *load torque*
   on the clutch output shaft (the vehicle's mass and the grade as one load
   term, the chain input ``Mr``).  It reads the engine speed, the clutch slip
   and the vehicle speed, with sensor noise and quantisation
   (:class:`Sensors`); a chamber-pressure sensor is optional.
2. **Delay compensation**: the estimate is predicted over the dead time with
   the commands already on their way to the valve.
3. **Real-time iteration** (:class:`Nmpc`): the launch from there over a
   receding horizon (0.5 s in 25 intervals), single shooting with RK4 steps of
   the chain's own equations (:func:`~dmu_control.design.problem.phase_model`,
   no copy), the command piecewise constant.  The cost is a Gauss-Newton
   least-squares tracking of the offline optimum (its slip and passenger
   acceleration, each relative to a scale, and its command), plus the command's
   rate; the command's range and rate limit are bounds, the design's stall
   margin a row with a stiff penalised slack (soft: a heavy car may need it),
   and, with an engine-speed reference, a guard ``guard_margin`` below the
   reference's engine speed a softer least-squares penalty where the
   linearisation point falls below it (a weak engine at full load cannot
   always hold it).  With engine coordination
   the ECU also plays the optimum's engine-speed request, and one more
   decision, an offset of the whole request over the horizon (idle..rated,
   rate-limited, costing its size), lets the engine's floors raise it where a
   heavy car on a grade would lug the engine.  The linearisation is condensed
   in NumPy (the horizon's sensitivities) into a dense QP of 2 x intervals + 1
   variables solved by qpOASES (measured faster than OSQP, DAQP and qrqp on
   it, ``benchmarks/mpc_speed.py``).  One QP per sample
   (``iterations = 1``) is the real-time iteration; more are SQP iterations.  A
   failed QP keeps the previous plan, shifted, and is counted.
4. **Lock-up**: once the measured slip stays within ``lock_slip`` for
   ``lock_samples`` samples (or the reference's end plus ``t_force`` has passed
   unlocked), the command ramps at the valve's rate limit to ``p_max`` for the
   static torque margin, as the slip controller does.

The reference is the replay of the nominal car's optimum
(:func:`nominal_reference`; engine-clutch coordinated unless
``coordinate_engine`` is off): the controller's model is the nominal car's.
Of the car itself it knows only what a control unit is told before it moves
(``known_load``): its mass (the suspension's load weighing) and the grade
(route data), which start the estimator's load term.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import math
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.closedloop.control_loop import SAMPLE_TIME
from dmu_control.closedloop.estimation import LOAD_SCALE, Estimator, PredictionModel, Sensors
from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import ModelError
from dmu_control.core.units import BAR, RPM
from dmu_control.design.limits import engagement_limits
from dmu_control.model.engine import SPEED_REQUEST
from dmu_control.model.powertrain import build_drive
from dmu_control.model.resistance import grade_force
from dmu_control.sim.simulate import SimulationResult

__all__ = ["EngagementReference", "Estimator", "MpcRun", "MpcStep", "Nmpc", "NmpcController", "NmpcSettings",
           "PredictionModel", "Sensors", "launch_cost", "make_nmpc", "nominal_reference", "reference_t_max",
           "run_nmpc"]


_DEVNULL: int | None = None  # one descriptor of /dev/null per process (the QP of every sample is silenced)


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """File descriptor 1 to /dev/null for the block (output of C code, which ``sys.stdout`` does not see)."""
    global _DEVNULL
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured): nothing to silence
        yield
        return
    sys.stdout.flush()
    if _DEVNULL is None:
        _DEVNULL = os.open(os.devnull, os.O_WRONLY)
    saved = os.dup(fd)
    try:
        os.dup2(_DEVNULL, fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
    finally:
        os.close(saved)


@dataclass(frozen=True)
class NmpcSettings:
    """Tuning of the NMPC (defaults work for the shipped railcars).

    Attributes
    ----------
    sample_time : float
        ECU sample time, s.
    horizon : float
        Prediction horizon, s.
    intervals : int
        Intervals of the horizon (the command is constant on each).
    iterations : int
        Gauss-Newton SQP iterations per sample (1: the real-time iteration).
    qp_solver : str
        CasADi ``conic`` plugin of the dense QP (``qpoases``, ``osqp``, ``daqp``, ``qrqp``).
    slip_scale : float
        Slip error that costs as much as one unit, rad/s.
    accel_scale : float
        Passenger-acceleration error that costs one unit, m/s^2.
    pressure_scale : float
        Command deviation from the reference command that costs one unit, Pa.
    rate_weight : float
        Weight of the command's rate relative to the rate limit (it filters the sensor noise out of the
        command: on the nominal railcar_laden the launch cost was 26 % above the offline optimum's at 0.3,
        4 % at 5, 0.2 % without sensor noise).
    slack_weight : float
        Weight of the slack of the stall-margin row (per 10 rad/s below ``engine.stall_speed +
        optimization.stall_margin``; measured when the guard was that row too, over the 48 hardest of 200
        sampled railcar_laden cars: 30 of them succeed at 1000, 28 at 3000, 27 at 300).
    lock_slip : float
        |measured slip| at or below which the clutch counts as locked, rad/s.
    lock_samples : int
        Consecutive locked samples before the command ramps to ``p_max``.
    t_force : float
        Time after the reference's lock-up at which an unlocked clutch is closed by the ramp, s.
    s_end : float
        Slip reference after the reference's lock-up, rad/s (negative: the lock-up is certain).
    reference_time_factor : float
        The reference is the nominal optimum for this share of ``optimization.t_max``: the rest is margin
        for cars that need longer (measured over 40 sampled railcar_laden cars: success 60 % at 1, 72 % at
        5/6, 42 % at 2/3, where the faster reference's jerk fails).
    coordinate_engine : bool
        The ECU also sets the engine-speed request, following the nominal engine-clutch optimum's
        (``False``: the request stays at the set-point and the reference is the pressure-only optimum).
    request_scale : float
        Offset of the engine-speed request from the reference's that costs one unit, rad/s.  The NMPC
        raises the request where the engine would otherwise fall below its stall margin (a heavy car, a
        steep grade), held over the horizon and rate-limited like the request itself.
    guard_margin : float
        How far the guard lets the engine fall below the reference's engine speed, rad/s (never below
        the offline design's stall margin, ``engine.stall_speed + optimization.stall_margin``; 0: the
        stall margin alone).  A heavy car on a grade pulls the engine down from where the nominal launch
        runs it; the guard raises the request before the engine lugs.  On a known extra load
        (:meth:`NmpcController.know_load`) the guard is lifted by the governor's droop on it, up to the
        idle speed.
    guard_weight : float
        Weight of the guard (per 10 rad/s below it), a least-squares penalty on the intervals where the
        linearisation point runs the engine below the guard, beside the stall-margin row: a weak engine at
        full load cannot hold the reference's speed whatever the request, and a guard as stiff as the stall
        margin then swings the command (the engine recovers, the pressure rises, it sags again: a 5 Hz
        surge the passengers feel).  Measured over the 73 of 200 sampled railcar_laden cars on more than
        25 per mille: 61 succeed at 1000 (the stiff guard), 64 at 300, 67 at 100 and at 30; the nominal
        launch is the same at all of them (the guard is inactive there).  As a second slack of the stall
        row the QP took up to 40 ms at the p99 instead of 3 ms (qpOASES's active set cycled).
    known_load : bool
        The control unit knows the car's mass (load weighing) and the grade (route data) before it moves
        (:meth:`NmpcController.know_load`); ``False``: it assumes the nominal car on level track.
    """

    sample_time: float = SAMPLE_TIME
    horizon: float = 0.5
    intervals: int = 25
    iterations: int = 1
    qp_solver: str = "qpoases"
    slip_scale: float = 1.0
    accel_scale: float = 0.05
    pressure_scale: float = 2.0 * BAR
    rate_weight: float = 5.0
    slack_weight: float = 1000.0
    lock_slip: float = 0.3
    lock_samples: int = 3
    t_force: float = 1.0
    s_end: float = -0.3
    reference_time_factor: float = 5.0 / 6.0
    coordinate_engine: bool = True
    request_scale: float = 100.0 * RPM
    guard_margin: float = 30.0 * RPM
    guard_weight: float = 100.0
    known_load: bool = True

    @property
    def interval(self) -> float:
        """Length of one horizon interval, s."""
        return self.horizon / self.intervals


@dataclass(frozen=True)
class EngagementReference:
    """What the NMPC tracks: the slip, the passenger acceleration and the command of a launch, vs time.

    Attributes
    ----------
    t : ndarray
        Time from the command's start, s.
    slip : ndarray
        Clutch slip, rad/s (after the lock-up ``s_end``).
    accel : ndarray
        Passenger acceleration, m/s^2.
    command : ndarray
        Commanded pressure at the valve, Pa.
    lockup_time : float
        The reference's lock-up, s.
    request : ndarray or None
        The engine-speed request, rad/s (``None``: the set-point throughout).
    engine_speed : ndarray or None
        The engine speed, rad/s (what the stall guard keeps the engine near).
    """

    t: np.ndarray
    slip: np.ndarray
    accel: np.ndarray
    command: np.ndarray
    lockup_time: float
    request: np.ndarray | None = None
    engine_speed: np.ndarray | None = None

    @classmethod
    def from_result(cls, res: SimulationResult, s_end: float = -0.3) -> EngagementReference:
        """The reference of a simulated launch (its slip set to ``s_end`` from its lock-up on; the request
        that of its schedule, when the schedule carries one)."""
        t_lock = res.lockup_time()
        if t_lock is None:
            raise ModelError("the reference launch never locks up")
        slip = np.where(res.t >= t_lock, s_end, res.y["slip"])
        t = np.asarray(res.t, float)
        sched = getattr(res.drive, "schedule", None)
        request = (np.interp(t, sched.t_s, sched.w_set) if sched is not None and sched.w_set is not None
                   else None)
        return cls(t, slip, np.asarray(res.y["a_passenger"], float), np.asarray(res.y["p_cmd"], float),
                   float(t_lock), request, np.asarray(res.y["n1"], float))

    def engine_speed_at(self, t: np.ndarray) -> np.ndarray:
        """The reference's engine speed at times ``t``, rad/s (held after the end)."""
        assert self.engine_speed is not None
        return np.interp(t, self.t, self.engine_speed)

    def request_at(self, t: np.ndarray | float, default: float) -> np.ndarray:
        """The engine-speed request at times ``t`` (``default`` without one), rad/s."""
        if self.request is None:
            return np.full(np.shape(t), float(default))
        return np.interp(t, self.t, self.request)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(slip, accel, command)`` at times ``t`` (held after the end)."""
        return (np.interp(t, self.t, self.slip), np.interp(t, self.t, self.accel),
                np.interp(t, self.t, self.command))


def nominal_reference(sc: Scenario, s_end: float = -0.3, t_max: float | None = None,
                      coordinate_engine: bool = True) -> tuple[EngagementReference, Any]:
    """The replay of the nominal car's optimum (within ``t_max``, default the scenario's) as a reference,
    and the optimum itself.

    With ``coordinate_engine`` the optimum is the engine-clutch one when the scenario optimises the
    engine-speed request (``optimization.coordinate_engine``), and the reference carries that request;
    without, it is the pressure-only optimum."""
    from dmu_control.design.ocp import optimize_schedule

    o = sc.optimization
    if o is not None and not coordinate_engine:
        sc = dc.replace(sc, optimization=dc.replace(o, coordinate_engine=False))
    opt = optimize_schedule(sc, t_max=t_max)
    return EngagementReference.from_result(opt.result, s_end), opt


@dataclass(frozen=True)
class MpcStep:
    """One sample of the NMPC (a row of ``mpc_steps.csv``)."""

    t_s: float
    solve_s: float
    iterations: int
    status: str


class Nmpc:
    """The horizon problem and its real-time iteration (see the module docstring)."""

    def __init__(self, model: PredictionModel, reference: EngagementReference, settings: NmpcSettings) -> None:
        self.model, self.ref, self.s = model, reference, settings
        lim = model.limits
        M, h = settings.intervals, settings.interval
        self.M, self.h = M, h
        self.p_lo, self.p_hi = lim.kiss_pressure / BAR, lim.max_pressure / BAR
        self.dp_max = model.command.rate * h / BAR
        self.w_min = lim.min_engine_speed
        e = model.drive.scenario.engine
        #: The request's range and its offset's change per sample, rad/s.
        self.r_lo, self.r_hi = e.idle_speed, e.rated_speed
        self.dr_max = (lim.speed_request[2] if lim.speed_request else 0.0) * settings.sample_time
        n, m = 2 * M + 1, 2 * M
        self._qp_size = (n, m)
        opts: dict[str, Any] = {"error_on_fail": False}
        if settings.qp_solver == "qpoases":
            opts.update(printLevel="none")
        elif settings.qp_solver == "osqp":
            opts.update(osqp={"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7})
        elif settings.qp_solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False)
        self._qp_spec = (settings.qp_solver, {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}, opts)
        self.qp = self._new_qp()
        D = np.eye(M) - np.eye(M, k=-1)  # command differences (the first against the previous command)
        self.D = D
        self.plan: np.ndarray | None = None
        self.solved = np.zeros(M)
        #: The offset the NMPC adds to the reference's engine-speed request, rad/s.
        self.offset = 0.0
        #: The governor's expected extra droop on this car's known load, rad/s (raises the stall guard).
        self.droop = 0.0

    def reset(self) -> None:
        self.plan = None
        self.offset = 0.0
        self.qp = self._new_qp()

    def _new_qp(self) -> ca.Function:
        """A QP solver with fresh memory: qpOASES hot-starts from its last solution, so each launch gets its
        own and starts from nothing, whatever launch ran before (the same seed gives the same study on any
        number of workers)."""
        solver, sparsity, opts = self._qp_spec
        n, m = self._qp_size
        with _c_stdout_silenced():  # qpOASES prints its licence banner on the C stdout when it is created
            qp = ca.conic("nmpc_qp", solver, sparsity, opts)
            qp(h=np.eye(n), g=np.zeros(n), a=np.zeros((m, n)), lba=-np.ones(m), uba=np.ones(m),
               lbx=-np.ones(n), ubx=np.ones(n))
        return qp

    def _rollout(self, z0: np.ndarray, plan: np.ndarray, d: np.ndarray, request: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Outputs ``Y`` (M x outputs) along the plan and their sensitivities ``dY/dp`` (M x outputs x M) and ``dY/dr``
        (M x outputs)."""
        return self.model.rollout(self.h, z0, plan, d, request)

    @property
    def coordinated(self) -> bool:
        """Whether the ECU sets the engine-speed request (the reference carries one)."""
        return self.s.coordinate_engine and self.ref.request is not None

    def request(self, t: np.ndarray | float) -> np.ndarray:
        """The engine-speed request of the slip phase at (plant) times ``t``, rad/s: the reference's, held
        at its value at the reference's lock-up for a car that needs longer, plus the NMPC's
        :attr:`offset` (the set-point when not coordinated)."""
        if not self.coordinated:
            return np.full(np.shape(t), self.model.setpoint)
        return self._reference_request(t) + self.offset

    def _reference_request(self, t: np.ndarray | float) -> np.ndarray:
        """The reference's request at ``t``, held from its lock-up on, rad/s (coordinated only)."""
        return self.ref.request_at(np.minimum(t, self.ref.lockup_time), self.model.setpoint)

    def solve(self, t0: float, z0: np.ndarray, p_prev: float, d: np.ndarray) -> tuple[float, int, str]:
        """The command (bar) for the interval from ``t0`` (valve time), the iterations and the status."""
        s, M, h = self.s, self.M, self.h
        tt = t0 + h * np.arange(1, M + 1)
        s_ref, a_ref, p_ref = self.ref.at(tt)
        # the engine's floors: the design's stall margin, a QP row with a stiff slack (slack_weight); with an
        # engine-speed reference also a guard no further than guard_margin below it (a known extra load lifts
        # it by the governor's droop on that load, up to the idle speed), a softer penalty (guard_weight) on
        # the intervals the linearisation point takes below it: a weak engine at full load cannot always
        # hold it, and a stiff guard then swings the command (see NmpcSettings.guard_weight)
        w_guard = None
        if self.ref.engine_speed is not None and s.guard_margin > 0 and s.guard_weight > 0:
            w_ref = self.ref.engine_speed_at(tt) - s.guard_margin
            w_guard = np.maximum(self.w_min, w_ref + np.minimum(self.droop, np.maximum(self.r_lo - w_ref, 0.0)))
        p_ref = p_ref / BAR
        if self.plan is None:
            self.plan = np.full(M, p_prev)
        plan, status, it = self.plan.copy(), "success", 0
        ps = s.pressure_scale / BAR
        # the request offset (coordinated): tracked to 0, within the request's range and its rate limit
        off0 = self.offset
        base = self._reference_request(t0 + h * np.arange(M)) if self.coordinated else None
        if base is not None:
            in_lo, in_hi = self.r_lo - float(base.min()), self.r_hi - float(base.max())
            o_lo, o_hi = max(in_lo, off0 - self.dr_max), min(in_hi, off0 + self.dr_max)
            if o_lo > o_hi:  # the reference's request moves the offset out of range faster than its rate limit
                o_lo = o_hi = float(np.clip(off0, in_lo, in_hi))  # the range wins (else the QP is infeasible)
        else:
            o_lo = o_hi = 0.0
        off = float(np.clip(off0, o_lo, o_hi))
        rs = s.request_scale
        for it in range(1, s.iterations + 1):  # noqa: B007 - the count is reported
            Y, dY, dR = self._rollout(z0, plan, d, None if base is None else base + off)
            if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(dY)) and np.all(np.isfinite(dR))):
                status = "model not finite"
                break
            # residuals r + J dx, x = (dp, d_offset, slack)
            diff = self.D @ plan - np.r_[p_prev, np.zeros(M - 1)]
            wr = s.rate_weight / self.dp_max
            r = np.r_[(Y[:, 1] - s_ref) / s.slip_scale, (Y[:, 4] - a_ref) / s.accel_scale,
                      (plan - p_ref) / ps, wr * diff, off / rs, np.zeros(M)]
            Z, z1, o1 = np.zeros((M, M)), np.zeros((M, 1)), np.zeros((1, M))
            # the offset guards the engine only: it does not chase the tracked slip and acceleration
            J = np.block([[dY[:, 1, :] / s.slip_scale, z1, Z], [dY[:, 4, :] / s.accel_scale, z1, Z],
                          [np.eye(M) / ps, z1, Z], [wr * self.D, z1, Z], [o1, np.ones((1, 1)) / rs, o1],
                          [Z, z1, s.slack_weight * np.eye(M)]])
            if w_guard is not None:
                below = np.nonzero(Y[:, 0] < w_guard)[0]
                if below.size:  # the guard's penalty, (w - w_guard) / 10 rad/s per unit of guard_weight
                    gw = s.guard_weight / 10.0
                    r = np.r_[r, gw * (Y[below, 0] - w_guard[below])]
                    J = np.vstack([J, np.hstack([gw * dY[below, 0, :], gw * dR[below, 0:1],
                                                 np.zeros((below.size, M))])])
            H = J.T @ J + 1e-8 * np.eye(J.shape[1])
            g = J.T @ r
            # rows: stall margin (w + dw - w_min) / 10 + slack >= 0; command rate
            A = np.block([[dY[:, 0, :] / 10.0, dR[:, 0:1] / 10.0, np.eye(M)], [self.D, z1, Z]])
            lba = np.r_[-(Y[:, 0] - self.w_min) / 10.0, -self.dp_max - diff]
            uba = np.r_[np.full(M, np.inf), self.dp_max - diff]
            lbx = np.r_[self.p_lo - plan, o_lo - off, np.zeros(M)]
            ubx = np.r_[self.p_hi - plan, o_hi - off, np.full(M, np.inf)]
            try:
                with _c_stdout_silenced():  # qpOASES prints its failures; the status records them
                    sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
                ok = bool(self.qp.stats().get("success", False))
            except RuntimeError:
                ok = False
            if not ok:
                status = f"qp failed: {self.qp.stats().get('return_status', 'error')}"
                break
            x = np.asarray(sol["x"]).ravel()
            step = x[:M]
            plan = np.clip(plan + step, self.p_lo, self.p_hi)
            off = float(np.clip(off + x[M], o_lo, o_hi))
            if np.max(np.abs(step)) < 1e-4 and abs(x[M]) < 1e-3:
                break
        if status == "success":
            self.plan, self.offset = plan, off
        self.solved = self.plan.copy()  # the plan applied from t0 (a failed QP: the previous one, shifted)
        # shift by one sample for the next call (piecewise constant plan on intervals of h)
        idx = np.minimum(((np.arange(M) * h + s.sample_time) / h + 1e-9).astype(int), M - 1)
        out = float(self.plan[0])
        self.plan = self.plan[idx]
        return out, it, status


@dataclass
class NmpcController:
    """The NMPC as a sampled controller of :func:`~dmu_control.closedloop.control_loop.run_closed_loop`.

    Attributes
    ----------
    nmpc : Nmpc
    estimator : Estimator
    dead_samples : int
        The nominal dead time in samples (the delay the prediction compensates).
    stall_speed : float
        Engine speed below which a vanished slip is no lock-up, rad/s.
    steps : list of MpcStep
        One per sample that solved (the post-lock-up ramp solves nothing).
    predictions : list of (t, times, slip)
        The predicted slip over the horizon, every ``keep_every`` samples (for figures).
    """

    nmpc: Nmpc
    estimator: Estimator
    dead_samples: int
    stall_speed: float
    keep_every: int = 25
    steps: list[MpcStep] = field(default_factory=list)
    predictions: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)
    _sent: list[float] = field(default_factory=list, repr=False)
    _sent_request: list[float] = field(default_factory=list, repr=False)
    _locked: int = field(default=0, repr=False)
    _ramping: bool = field(default=False, repr=False)
    _t_ramp: float = field(default=0.0, repr=False)
    _load_prior: float = field(default=0.0, repr=False)
    _rng: np.random.Generator = field(default_factory=np.random.default_rng, repr=False)

    def know_car(self, car: Scenario) -> None:
        """:meth:`know_load` of a car's scenario (its mass and grade) when ``settings.known_load``, else
        nothing known."""
        if self.nmpc.s.known_load:
            self.know_load(car.vehicle.mass, car.vehicle.grade)
        else:
            self.know_load(None)

    def know_load(self, mass: float | None, grade: float = 0.0) -> None:
        """What the control unit knows of the next car before it moves: its mass (the suspension's load
        weighing) and the grade (route data), or ``None`` (nothing: the nominal car on level track).

        The estimator's load term starts at the load it implies (the grade force and the rolling
        resistance beyond the nominal car's, on the clutch output shaft) instead of zero, and the stall
        guard is lifted by the governor's droop on that extra load (load / proportional gain), up to the
        idle speed: the engine is kept from sagging where the nominal launch lets it.
        """
        m = self.nmpc
        if mass is None:
            self._load_prior = m.droop = 0.0
            return
        drive = m.model.drive
        v = drive.scenario.vehicle
        R, i_t = v.wheel_radius, drive.i_t
        # beyond what the model already has: the nominal car's grade force and rolling resistance
        extra = grade_force(dc.replace(v, mass=mass, grade=grade)) - grade_force(v) + v.davis_a * (mass / v.mass - 1.0)
        self._load_prior = extra * R / i_t / LOAD_SCALE
        # a governed engine droops by load / Kp before its integrator catches up: the stall guard expects it
        kp = drive.scenario.engine.governor_gain if drive.scenario.engine.governor != "none" else 0.0
        m.droop = max(extra * R / i_t, 0.0) / kp if kp > 0 else 0.0

    @property
    def sample_time(self) -> float:
        return self.nmpc.s.sample_time

    def reset(self) -> None:
        self.nmpc.reset()
        self.estimator.load_prior = self._load_prior
        self.estimator.reset()
        self.steps.clear()
        self.predictions.clear()
        self._sent.clear()
        self._sent_request.clear()
        self._locked, self._ramping, self._t_ramp = 0, False, 0.0
        self._rng = np.random.default_rng(self.estimator.sensors.seed)

    def _valve(self, j: int) -> float:
        """The command (bar) at the valve during sample ``j`` (the dead time's queue)."""
        i = max(j - self.dead_samples, 0)
        if i < len(self._sent):
            return self._sent[i]
        return self._sent[-1] if self._sent else self.nmpc.model.start_command

    def _engine_request(self, j: int) -> float | None:
        """The engine-speed request (rad/s) at the engine during sample ``j`` (``None``: the set-point)."""
        if not self._sent_request:
            return None
        return self._sent_request[min(max(j - self.dead_samples, 0), len(self._sent_request) - 1)]

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]:
        est, s = self.estimator, self.nmpc.s
        j = len(self._sent)
        meas = est.sensors.measure(self._rng, y)
        if not self._ramping:  # the slip phase's model: after lock-up the estimate is frozen
            if j > 0:
                est.predict(self._valve(j - 1), self._engine_request(j - 1))
            est.update(meas, self._engine_request(j))
        p_last = self._sent[-1] if self._sent else self.nmpc.model.start_command
        ok = abs(meas[1]) <= s.lock_slip and meas[0] >= self.stall_speed
        self._locked = self._locked + 1 if ok else 0
        overdue = t >= self.nmpc.ref.lockup_time + s.t_force
        t_arrive = t + self.dead_samples * s.sample_time  # when what is sent now reaches the valve and engine
        if self._ramping or self._locked >= s.lock_samples or overdue:
            if not self._ramping:
                self._ramping, self._t_ramp = True, t
            p = min(self.nmpc.p_hi, p_last + self.nmpc.model.command.rate / BAR * s.sample_time)
            # the reference's request after its lock-up, from this car's lock-up on
            m = self.nmpc
            request = float(np.clip(m.ref.request_at(t_arrive - self._t_ramp + m.ref.lockup_time, m.model.setpoint)
                                    + m.offset, m.r_lo, m.r_hi))
        else:
            request = float(self.nmpc.request(t_arrive))
            # the state when this command reaches the valve: the queued commands, predicted
            z = est.z.copy()
            for i in range(self.dead_samples):
                z = self.nmpc.model.step(s.sample_time, z, self._valve(j + i), est.d, self._engine_request(j + i))[0]
            tc = time.perf_counter()
            t0 = t + self.dead_samples * s.sample_time
            p, it, status = self.nmpc.solve(t0, z, p_last, est.d)
            self.steps.append(MpcStep(t, time.perf_counter() - tc, it, status))
            if j % self.keep_every == 0:
                m = self.nmpc
                self.predictions.append((t0, t0 + m.h * np.arange(m.M + 1), self._predicted_slip(z, est.d, t0)))
        self._sent.append(p)
        if not self.nmpc.coordinated:
            return {"p_cmd": p * BAR}
        self._sent_request.append(request)
        return {"p_cmd": p * BAR, SPEED_REQUEST: request}

    def _predicted_slip(self, z: np.ndarray, d: np.ndarray, t0: float) -> np.ndarray:
        """The slip now and along the plan just solved (before its shift), rad/s."""
        m = self.nmpc
        Y, _, _ = m.model.rollout(m.h, z, m.solved, d,
                                  m.request(t0 + m.h * np.arange(m.M)) if m.coordinated else None)
        return np.r_[m.model.outputs(z, d)[0][1], Y[:, 1]]

    @property
    def estimates(self) -> dict[str, float]:
        """The estimator's parameters now: ``pressure_offset_bar``, ``load_torque_Nm``."""
        d = self.estimator.d
        return {"pressure_offset_bar": float(d[0]), "load_torque_Nm": float(d[1] * LOAD_SCALE)}


def reference_t_max(sc: Scenario, settings: NmpcSettings) -> float:
    """The engagement-time limit of the reference optimum, s (``reference_time_factor`` x ``t_max``)."""
    from dmu_control.design.limits import settings as optimization_settings

    return settings.reference_time_factor * float(optimization_settings(sc).t_max)


def make_nmpc(sc: Scenario, *, settings: NmpcSettings | None = None, sensors: Sensors | None = None,
              reference: EngagementReference | None = None) -> NmpcController:
    """An NMPC for the nominal scenario ``sc`` (its reference the nominal optimum, :func:`nominal_reference`,
    unless given).

    Only nominal data of ``sc`` is used: the controller built here is the one run on every sampled car.
    """
    settings = settings or NmpcSettings()
    sensors = sensors or Sensors()
    if sc.clutch is None:
        raise ModelError(f"{sc.name}: model-predictive clutch control needs a [clutch] section")
    if settings.horizon <= 0 or settings.intervals < 2 or settings.sample_time <= 0:
        raise ModelError("NMPC: horizon > 0, intervals >= 2 and sample_time > 0 are required")
    drive = build_drive(sc, "lamellar")
    limits = engagement_limits(drive)
    if reference is None:
        reference, _ = nominal_reference(sc, settings.s_end, reference_t_max(sc, settings), settings.coordinate_engine)
    model = PredictionModel(drive, limits, sorted({settings.interval, settings.sample_time}))
    est = Estimator(model, sensors, settings.sample_time)
    dead = round(sc.hydraulics.dead_time / settings.sample_time)
    return NmpcController(Nmpc(model, reference, settings), est, dead, sc.engine.stall_speed)


@dataclass
class MpcRun:
    """One closed-loop NMPC launch.

    Attributes
    ----------
    result : SimulationResult
        The event-exact plant's launch.
    steps : list of MpcStep
        One per solved sample (``mpc_steps.csv``).
    predictions : list of (t, times, slip)
        Predicted slip over the horizon at some samples.
    reference : EngagementReference
    estimates : dict
        The estimator's parameters at the end of the slip phase.
    """

    result: SimulationResult
    steps: list[MpcStep]
    predictions: list[tuple[float, np.ndarray, np.ndarray]]
    reference: EngagementReference
    estimates: dict[str, float]

    @property
    def fallbacks(self) -> int:
        """Samples whose QP failed (the previous plan, shifted, was applied)."""
        return sum(s.status != "success" for s in self.steps)

    def step_times(self) -> dict[str, float]:
        """Median and 99th percentile of the solve time per sample, s."""
        t = np.array([s.solve_s for s in self.steps]) if self.steps else np.zeros(1)
        return {"median_step_s": float(np.median(t)), "p99_step_s": float(np.percentile(t, 99))}


def run_nmpc(plant: Scenario, controller: NmpcController, t_end: float) -> MpcRun:
    """One launch of ``plant`` (a sampled car, or the nominal one) under ``controller`` (built for the nominal
    car by :func:`make_nmpc`), on the event-exact simulator with the plant's own dead time."""
    from dmu_control.closedloop.control_loop import closed_loop_simulator, run_closed_loop

    sim = closed_loop_simulator(plant, sample_time=controller.sample_time)
    controller.know_car(plant)
    res = run_closed_loop(sim, controller, t_end)
    return MpcRun(res, list(controller.steps), list(controller.predictions), controller.nmpc.ref,
                  controller.estimates)


def launch_cost(res: SimulationResult, sc: Scenario) -> float:
    """The offline optimum's weighted cost evaluated on a simulated launch: the scenario's weights times the
    passenger jerk^2 integral over lock-up plus the settle window, the slip energy and the lock-up time, each
    over its reference (:func:`~dmu_control.design.limits.cost_references`); ``inf`` without a lock-up.  The
    same function on the optimum's replay and on a closed-loop launch compares the two."""
    from dmu_control.design.limits import cost_references
    from dmu_control.design.limits import settings as optimization_settings
    from dmu_control.design.problem import weights_of
    from dmu_control.sim.metrics import compute_metrics

    t_lock = res.lockup_time()
    if t_lock is None:
        return math.inf
    refs, w = cost_references(build_drive(sc, "lamellar")), weights_of(sc)
    win = res.t <= t_lock + float(optimization_settings(sc).settle_time) + 1e-12
    jerk_int = float(np.trapezoid(res.y["jerk_passenger"][win] ** 2, res.t[win]))
    energy = float(compute_metrics(res)["slip_energy_J"])
    return (w.w_jerk * jerk_int / refs.jerk_integral + w.w_energy * energy / refs.slip_energy
            + w.w_time * t_lock / refs.time)

