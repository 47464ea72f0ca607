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
   rate; the command's range and rate limit are bounds, the engine's stall
   margin a row with a penalised slack (soft: a heavy car may need it).  The
   linearisation is condensed in NumPy (the horizon's sensitivities) into a
   dense QP of 2 x intervals variables solved by qpOASES (measured faster than
   OSQP, DAQP and qrqp on it, ``benchmarks/mpc_speed.py``).  One QP per sample
   (``iterations = 1``) is the real-time iteration; more are SQP iterations.  A
   failed QP keeps the previous plan, shifted, and is counted.
4. **Lock-up**: once the measured slip stays within ``lock_slip`` for
   ``lock_samples`` samples (or the reference's end plus ``t_force`` has passed
   unlocked), the command ramps at the valve's rate limit to ``p_max`` for the
   static torque margin, as the slip controller does.

The reference is the replay of the nominal car's pressure-only optimum
(:func:`nominal_reference`): the controller knows only the nominal car.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.closedloop.control_loop import SAMPLE_TIME
from dmu_control.config.scenario import Scenario
from dmu_control.core.compiled import compile_functions
from dmu_control.core.errors import ModelError
from dmu_control.core.units import BAR, RPM
from dmu_control.design.limits import EngagementLimits, engagement_limits
from dmu_control.design.problem import ROW, Coordinates, phase_model, pressure_command
from dmu_control.model.powertrain import Drive, build_drive
from dmu_control.sim.simulate import SimulationResult

__all__ = ["EngagementReference", "Estimator", "MpcRun", "MpcStep", "Nmpc", "NmpcController", "NmpcSettings",
           "PredictionModel", "Sensors", "launch_cost", "make_nmpc", "nominal_reference", "reference_t_max",
           "run_nmpc"]

#: The chain input the estimator's load term drives (N m on the clutch output shaft).
LOAD_INPUT = "Mr"
#: Largest RK4 step, s: the engine-drum mode (about 50 Hz, damping ratio 0.3 on railcar_laden) needs
#: |lambda h| within RK4's stability region.
MAX_RK4_STEP = 0.005
#: Scale of the load term in the estimator, N m.
LOAD_SCALE = 1e3


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """File descriptor 1 to /dev/null for the block (output of C code, which ``sys.stdout`` does not see)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured): nothing to silence
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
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
        Weight of the stall-margin slack (per 10 rad/s below the margin).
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
    slack_weight: float = 10.0
    lock_slip: float = 0.3
    lock_samples: int = 3
    t_force: float = 1.0
    s_end: float = -0.3
    reference_time_factor: float = 5.0 / 6.0

    @property
    def interval(self) -> float:
        """Length of one horizon interval, s."""
        return self.horizon / self.intervals


@dataclass(frozen=True)
class Sensors:
    """The ECU's sensors: Gaussian noise and quantisation on the speeds (and the pressure, when fitted).

    Attributes
    ----------
    speed_noise : float
        Standard deviation of the engine-speed and slip measurements, rad/s.
    speed_resolution : float
        Quantisation step of those speeds, rad/s (0: none).
    vehicle_speed_noise : float
        Standard deviation of the vehicle speed, m/s.
    pressure_sensor : bool
        Whether the clutch chamber pressure is measured.
    pressure_noise : float
        Its standard deviation, Pa.
    seed : int
        Seed of the noise (the same seed gives the same launch).
    """

    speed_noise: float = 1.0 * RPM
    speed_resolution: float = 0.5 * RPM
    vehicle_speed_noise: float = 0.005
    pressure_sensor: bool = False
    pressure_noise: float = 0.02 * BAR
    seed: int = 0

    def sigma(self) -> np.ndarray:
        """Standard deviations of the measurement vector (engine speed, slip, vehicle speed[, pressure])
        in the estimator's units (rad/s, rad/s, m/s[, bar]); quantisation adds its uniform variance."""
        q = self.speed_resolution / math.sqrt(12.0)
        s = [math.hypot(self.speed_noise, q), math.hypot(self.speed_noise, q), self.vehicle_speed_noise]
        if self.pressure_sensor:
            s.append(self.pressure_noise / BAR)
        return np.maximum(np.array(s), 1e-6)

    def measure(self, rng: np.random.Generator, y: dict[str, float]) -> np.ndarray:
        """The measurement vector of the plant's outputs ``y`` (engine speed ``n1``, ``slip``, ``v``, ``p``)."""
        m = np.array([y["n1"], y["slip"], y["v"]] + ([y["p"] / BAR] if self.pressure_sensor else []))
        noise = [self.speed_noise, self.speed_noise, self.vehicle_speed_noise]
        if self.pressure_sensor:
            noise.append(self.pressure_noise / BAR)
        m = m + rng.normal(0.0, 1.0, m.size) * np.array(noise)
        if self.speed_resolution > 0:
            m[:2] = np.round(m[:2] / self.speed_resolution) * self.speed_resolution
        return m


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
    """

    t: np.ndarray
    slip: np.ndarray
    accel: np.ndarray
    command: np.ndarray
    lockup_time: float

    @classmethod
    def from_result(cls, res: SimulationResult, s_end: float = -0.3) -> EngagementReference:
        """The reference of a simulated launch (its slip set to ``s_end`` from its lock-up on)."""
        t_lock = res.lockup_time()
        if t_lock is None:
            raise ModelError("the reference launch never locks up")
        slip = np.where(res.t >= t_lock, s_end, res.y["slip"])
        return cls(np.asarray(res.t, float), slip, np.asarray(res.y["a_passenger"], float),
                   np.asarray(res.y["p_cmd"], float), float(t_lock))

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(slip, accel, command)`` at times ``t`` (held after the end)."""
        return (np.interp(t, self.t, self.slip), np.interp(t, self.t, self.accel),
                np.interp(t, self.t, self.command))


def nominal_reference(sc: Scenario, s_end: float = -0.3, t_max: float | None = None
                      ) -> tuple[EngagementReference, Any]:
    """The replay of the nominal car's pressure-only optimum (within ``t_max``, default the scenario's) as a
    reference, and the optimum itself.

    The engine-speed request is not an input of the closed loop (the ECU sets the pressure only), so the
    reference is the optimum without engine coordination."""
    from dmu_control.design.ocp import optimize_schedule

    o = sc.optimization
    sc_p = dc.replace(sc, optimization=dc.replace(o, coordinate_engine=False)) if o is not None else sc
    opt = optimize_schedule(sc_p, t_max=t_max)
    return EngagementReference.from_result(opt.result, s_end), opt


class PredictionModel:
    """The slip phase's model as the controller uses it, in scaled coordinates.

    ``z`` is :class:`~dmu_control.design.problem.Coordinates`' state divided by
    its scale, the command in bar, and ``d = (pressure offset in bar, load
    torque in kN m)``.  :meth:`step` is one RK4 step over ``h`` (sub-stepped to
    at most :data:`MAX_RK4_STEP`) with its sensitivities, :meth:`outputs` the
    measured and tracked outputs with theirs; both are compiled where a C
    compiler is available.
    """

    #: Rows of :meth:`outputs`: engine speed (rad/s), slip (rad/s), vehicle speed (m/s), chamber pressure
    #: (bar), passenger acceleration (m/s^2).
    OUTPUTS: tuple[str, ...] = ("w_engine", "slip", "v", "p", "a")

    def __init__(self, drive: Drive, limits: EngagementLimits, steps: Sequence[float]) -> None:
        self.drive, self.limits = drive, limits
        self.command = pressure_command(drive, limits)
        self.coords = Coordinates(drive, [self.command])
        f, out = phase_model(drive, self.coords, False, extra=(LOAD_INPUT,))
        c = self.coords
        self.nz, self.ic = c.nz, c.i_cmd
        self.scale = np.array(c.scale, float)
        sc_dm = ca.DM(self.scale)
        z, p, d = ca.SX.sym("z", c.nz), ca.SX.sym("p"), ca.SX.sym("d", 2)

        def rhs(zz: Any) -> Any:  # the command held, plus the offset; scaled
            zi = ca.vertcat(zz[: self.ic], p + d[0]) * sc_dm
            return f(zi, 0.0, d[1] * LOAD_SCALE)[0] / sc_dm

        # one RK4 substep per distinct length, compiled (small: a few seconds), composed into the steps
        subs = {h: (max(1, math.ceil(h / MAX_RK4_STEP - 1e-9))) for h in steps}
        lengths = sorted({round(h / n, 12) for h, n in subs.items()})
        funcs = []
        for k, dt in enumerate(lengths):
            k1 = rhs(z)
            k2 = rhs(z + dt / 2 * k1)
            k3 = rhs(z + dt / 2 * k2)
            k4 = rhs(z + dt * k3)
            x = ca.vertcat((z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))[: self.ic], p)
            funcs.append(ca.Function(f"nmpc_substep{k}", [z, p, d],
                                     [x, ca.jacobian(x, z), ca.jacobian(x, p), ca.jacobian(x, d)]))
        yo = out(z * sc_dm, 0.0, d[1] * LOAD_SCALE)
        y = ca.vertcat(yo[ROW["w_engine"]], yo[ROW["slip"]], yo[ROW["v"]], yo[ROW["p"]] / BAR, yo[ROW["a"]])
        funcs.append(ca.Function("nmpc_outputs", [z, d], [y, ca.jacobian(y, z), ca.jacobian(y, d)]))
        built = compile_functions(funcs, "nmpc_" + drive.scenario.name)
        funcs = built or funcs
        sub = dict(zip(lengths, funcs[:-1], strict=True))
        self._out = funcs[-1]
        self._steps = {h: self._composed(sub[round(h / n, 12)], n, h) for h, n in subs.items()}
        self._rollouts: dict[tuple[float, int], ca.Function] = {}

    def _composed(self, sub: ca.Function, n: int, h: float) -> ca.Function:
        """``n`` calls of the substep ``sub`` and the chain rule of their sensitivities, as one function."""
        z, p, d = ca.MX.sym("z", self.nz), ca.MX.sym("p"), ca.MX.sym("d", 2)
        x, A, B, E = z, ca.MX.eye(self.nz), ca.MX.zeros(self.nz, 1), ca.MX.zeros(self.nz, 2)
        for _ in range(n):
            x, Ai, Bi, Ei = sub(x, p, d)
            A, B, E = ca.mtimes(Ai, A), ca.mtimes(Ai, B) + Bi, ca.mtimes(Ai, E) + Ei
        return ca.Function(f"nmpc_step_{round(1e3 * h)}ms", [z, p, d], [x, A, B, E])

    def step(self, h: float, z: np.ndarray, p: float, d: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(z_next, dz/dz, dz/dp, dz/dd)`` over ``h`` (one of the steps the model was built for)."""
        r = self._steps[h](z, p, d)
        return (np.asarray(r[0]).ravel(), np.asarray(r[1]), np.asarray(r[2]).ravel(), np.asarray(r[3]))

    def rollout(self, h: float, z0: np.ndarray, plan: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``Y`` (M x 5) after each of the ``M = len(plan)`` steps of ``h`` and their sensitivities
        to the plan ``dY/dplan`` (M x 5 x M): one call of a ``mapaccum`` over the step (the forward
        sensitivities ``G_k = A_k G_(k-1) + B_k e_k^T`` carried along), not M calls from Python."""
        M = len(plan)
        F = self._rollouts.get((h, M))
        if F is None:
            F = self._rollouts[(h, M)] = self._rollout_function(h, M)
        Y, dY = F(z0, np.zeros((self.nz, M)), np.asarray(plan, float)[None, :], np.eye(M), np.tile(d[:, None], M))
        Y, dY = np.asarray(Y), np.asarray(dY)
        return Y.T, dY.reshape(5, M, M, order="F").transpose(2, 0, 1)

    def _rollout_function(self, h: float, M: int) -> ca.Function:
        z, G = ca.MX.sym("z", self.nz), ca.MX.sym("G", self.nz, M)
        p, e, d = ca.MX.sym("p"), ca.MX.sym("e", M), ca.MX.sym("d", 2)
        zn, A, B, _ = self._steps[h](z, p, d)
        Gn = ca.mtimes(A, G) + ca.mtimes(B, e.T)
        y, C, _ = self._out(zn, d)
        one = ca.Function("nmpc_fold", [z, G, p, e, d], [zn, Gn, y, ca.mtimes(C, Gn)])
        acc = one.mapaccum("nmpc_rollout", M, 2)
        z0, G0 = ca.MX.sym("z0", self.nz), ca.MX.sym("G0", self.nz, M)
        P, E, Dm = ca.MX.sym("P", 1, M), ca.MX.sym("E", M, M), ca.MX.sym("D", 2, M)
        r = acc(z0, G0, P, E, Dm)
        return ca.Function("nmpc_horizon", [z0, G0, P, E, Dm], [r[2], r[3]])

    def outputs(self, z: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(y, dy/dz, dy/dd)`` (:data:`OUTPUTS`)."""
        r = self._out(z, d)
        return np.asarray(r[0]).ravel(), np.asarray(r[1]), np.asarray(r[2])

    @property
    def start_command(self) -> float:
        """The command the plant holds before the first sample, bar (the drive's nominal ``p_cmd``)."""
        return float(self.drive.chain.inputs[self.command.input]) / BAR

    def scaled_start(self) -> np.ndarray:
        """The nominal plant's initial state (car at rest, engine in equilibrium), scaled."""
        c = self.coords
        x0 = self.drive.chain.x0()[: c.nd]
        return c.z(x0, [self.start_command * BAR]) / self.scale


class Estimator:
    """Extended Kalman filter of the scaled state and ``d`` (pressure offset, load) from the sensors.

    Process noise: the speeds (model error, ``speed_walk`` rad/s per sample), the parameters (random walks
    of 0.02 bar and 50 N m per sample); the initial spread ``offset_sigma`` bar and ``load_sigma`` kN m;
    measurement noise from :meth:`Sensors.sigma`.
    """

    def __init__(self, model: PredictionModel, sensors: Sensors, sample_time: float,
                 offset_sigma: float = 0.3, load_sigma: float = 2.0, speed_walk: float = 0.005) -> None:
        self.model, self.sensors, self.ts = model, sensors, sample_time
        nz = model.nz
        self.n = nz + 2
        q = np.full(self.n, 1e-10)
        c = model.coords
        q[c.i_om:c.i_om + c.nc] = (speed_walk / 10.0) ** 2  # cluster speeds, rad/s per sample (scaled by 10)
        q[nz:] = (0.02, 0.05)  # bar^2/sample, (kN m)^2/sample
        q[nz:] = q[nz:] ** 2
        self.Q = np.diag(q)
        self.R = np.diag(sensors.sigma() ** 2)
        self.rows = [0, 1, 2] + ([3] if sensors.pressure_sensor else [])
        self.P0 = np.diag([1e-8] * nz + [offset_sigma**2, (load_sigma) ** 2])
        #: The pressure offset a launch starts from, bar (learnt from earlier launches: :func:`adapt_launches`).
        self.prior_offset = 0.0
        #: Its standard deviation, bar (smaller once learnt).
        self.prior_sigma = offset_sigma
        self.reset()

    def forget(self) -> None:
        """Drop what earlier launches taught (:func:`~dmu_control.studies.adaptation.adapt_launches`): the
        pressure-offset prior back to 0 with its initial spread."""
        self.prior_offset, self.prior_sigma = 0.0, float(self.P0[self.model.nz, self.model.nz]) ** 0.5

    def reset(self) -> None:
        self.x = np.r_[self.model.scaled_start(), self.prior_offset, 0.0]
        self.P = self.P0.copy()
        self.P[self.model.nz, self.model.nz] = self.prior_sigma**2

    @property
    def z(self) -> np.ndarray:
        return self.x[: self.model.nz]

    @property
    def d(self) -> np.ndarray:
        return self.x[self.model.nz:]

    def predict(self, p_valve: float) -> None:
        """Advance one sample with the valve command ``p_valve`` (bar)."""
        nz = self.model.nz
        zn, A, _, E = self.model.step(self.ts, self.z, p_valve, self.d)
        F = np.eye(self.n)
        F[:nz, :nz], F[:nz, nz:] = A, E
        self.x = np.r_[zn, self.d]
        self.P = F @ self.P @ F.T + self.Q

    def update(self, meas: np.ndarray) -> None:
        """Correct with a measurement vector (:meth:`Sensors.measure`)."""
        nz = self.model.nz
        y, C, D = self.model.outputs(self.z, self.d)
        H = np.hstack([C, D])[self.rows]
        S = H @ self.P @ H.T + self.R
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ (meas - y[self.rows])
        I_KH = np.eye(self.n) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ self.R @ K.T  # Joseph form: stays symmetric positive
        self.x[nz] = float(np.clip(self.x[nz], -2.0, 2.0))  # bar: a physical range of the offset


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
        n = 2 * M
        opts: dict[str, Any] = {"error_on_fail": False}
        if settings.qp_solver == "qpoases":
            opts.update(printLevel="none")
        elif settings.qp_solver == "osqp":
            opts.update(osqp={"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7})
        elif settings.qp_solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False)
        with _c_stdout_silenced():  # qpOASES prints its licence banner on the C stdout when it is created
            self.qp = ca.conic("nmpc_qp", settings.qp_solver, {"h": ca.Sparsity.dense(n, n),
                                                               "a": ca.Sparsity.dense(2 * M, n)}, opts)
            self.qp(h=np.eye(n), g=np.zeros(n), a=np.zeros((2 * M, n)), lba=-np.ones(2 * M), uba=np.ones(2 * M),
                    lbx=-np.ones(n), ubx=np.ones(n))
        D = np.eye(M) - np.eye(M, k=-1)  # command differences (the first against the previous command)
        self.D = D
        self.plan: np.ndarray | None = None
        self.solved = np.zeros(M)

    def reset(self) -> None:
        self.plan = None

    def _rollout(self, z0: np.ndarray, plan: np.ndarray, d: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``Y`` (M x 5) along the plan and their sensitivities ``dY/dp`` (M x 5 x M)."""
        return self.model.rollout(self.h, z0, plan, d)

    def solve(self, t0: float, z0: np.ndarray, p_prev: float, d: np.ndarray) -> tuple[float, int, str]:
        """The command (bar) for the interval from ``t0`` (valve time), the iterations and the status."""
        s, M, h = self.s, self.M, self.h
        tt = t0 + h * np.arange(1, M + 1)
        s_ref, a_ref, p_ref = self.ref.at(tt)
        p_ref = p_ref / BAR
        if self.plan is None:
            self.plan = np.full(M, p_prev)
        plan, status, it = self.plan.copy(), "success", 0
        ps = s.pressure_scale / BAR
        for it in range(1, s.iterations + 1):  # noqa: B007 - the count is reported
            Y, dY = self._rollout(z0, plan, d)
            if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(dY))):
                status = "model not finite"
                break
            # residuals r + J dp, J over (dp, slack)
            diff = self.D @ plan - np.r_[p_prev, np.zeros(M - 1)]
            wr = s.rate_weight / self.dp_max
            r = np.r_[(Y[:, 1] - s_ref) / s.slip_scale, (Y[:, 4] - a_ref) / s.accel_scale,
                      (plan - p_ref) / ps, wr * diff, np.zeros(M)]
            Z = np.zeros((M, M))
            J = np.block([[dY[:, 1, :] / s.slip_scale, Z], [dY[:, 4, :] / s.accel_scale, Z],
                          [np.eye(M) / ps, Z], [wr * self.D, Z], [Z, s.slack_weight * np.eye(M)]])
            H = J.T @ J + 1e-8 * np.eye(2 * M)
            g = J.T @ r
            # rows: stall margin (w + dw - w_min) / 10 + slack >= 0; command rate
            A = np.block([[dY[:, 0, :] / 10.0, np.eye(M)], [self.D, Z]])
            lba = np.r_[-(Y[:, 0] - self.w_min) / 10.0, -self.dp_max - diff]
            uba = np.r_[np.full(M, np.inf), self.dp_max - diff]
            lbx = np.r_[self.p_lo - plan, np.zeros(M)]
            ubx = np.r_[self.p_hi - plan, np.full(M, np.inf)]
            try:
                sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
                ok = bool(self.qp.stats().get("success", False))
            except RuntimeError:
                ok = False
            if not ok:
                status = f"qp failed: {self.qp.stats().get('return_status', 'error')}"
                break
            step = np.asarray(sol["x"]).ravel()[:M]
            plan = np.clip(plan + step, self.p_lo, self.p_hi)
            if np.max(np.abs(step)) < 1e-4:
                break
        if status == "success":
            self.plan = plan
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
    _locked: int = field(default=0, repr=False)
    _ramping: bool = field(default=False, repr=False)
    _rng: np.random.Generator = field(default_factory=np.random.default_rng, repr=False)

    @property
    def sample_time(self) -> float:
        return self.nmpc.s.sample_time

    def reset(self) -> None:
        self.nmpc.reset()
        self.estimator.reset()
        self.steps.clear()
        self.predictions.clear()
        self._sent.clear()
        self._locked, self._ramping = 0, False
        self._rng = np.random.default_rng(self.estimator.sensors.seed)

    def _valve(self, j: int) -> float:
        """The command (bar) at the valve during sample ``j`` (the dead time's queue)."""
        i = max(j - self.dead_samples, 0)
        if i < len(self._sent):
            return self._sent[i]
        return self._sent[-1] if self._sent else self.nmpc.model.start_command

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]:
        est, s = self.estimator, self.nmpc.s
        j = len(self._sent)
        meas = est.sensors.measure(self._rng, y)
        if not self._ramping:  # the slip phase's model: after lock-up the estimate is frozen
            if j > 0:
                est.predict(self._valve(j - 1))
            est.update(meas)
        p_last = self._sent[-1] if self._sent else self.nmpc.model.start_command
        ok = abs(meas[1]) <= s.lock_slip and meas[0] >= self.stall_speed
        self._locked = self._locked + 1 if ok else 0
        overdue = t >= self.nmpc.ref.lockup_time + s.t_force
        if self._ramping or self._locked >= s.lock_samples or overdue:
            self._ramping = True
            p = min(self.nmpc.p_hi, p_last + self.nmpc.model.command.rate / BAR * s.sample_time)
        else:
            # the state when this command reaches the valve: the queued commands, predicted
            z = est.z.copy()
            for i in range(self.dead_samples):
                z = self.nmpc.model.step(s.sample_time, z, self._valve(j + i), est.d)[0]
            tc = time.perf_counter()
            t0 = t + self.dead_samples * s.sample_time
            p, it, status = self.nmpc.solve(t0, z, p_last, est.d)
            self.steps.append(MpcStep(t, time.perf_counter() - tc, it, status))
            if j % self.keep_every == 0:
                m = self.nmpc
                self.predictions.append((t0, t0 + m.h * np.arange(m.M + 1), self._predicted_slip(z, est.d)))
        self._sent.append(p)
        return {"p_cmd": p * BAR}

    def _predicted_slip(self, z: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The slip now and along the plan just solved (before its shift), rad/s."""
        m = self.nmpc
        Y, _ = m.model.rollout(m.h, z, m.solved, d)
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
    """An NMPC for the nominal scenario ``sc`` (its reference the nominal pressure-only optimum unless given).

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
        reference, _ = nominal_reference(sc, settings.s_end, reference_t_max(sc, settings))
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

