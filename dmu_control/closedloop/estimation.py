"""What the NMPC knows of the car: the prediction model (the chain's own equations, RK4, scaled) and an
extended Kalman filter of its states, the load and the kiss-point offset from noisy, quantised sensors.

:mod:`dmu_control.closedloop.nmpc` builds the controller on them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.core.compiled import compile_functions
from dmu_control.core.units import BAR, RPM
from dmu_control.design.limits import EngagementLimits
from dmu_control.design.problem import ROW, Coordinates, phase_model, pressure_command
from dmu_control.model.engine import SPEED_REQUEST
from dmu_control.model.powertrain import Drive

__all__ = ["LOAD_INPUT", "LOAD_SCALE", "MAX_RK4_STEP", "Estimator", "PredictionModel", "Sensors"]

#: The chain input the estimator's load term drives (N m on the clutch output shaft).
LOAD_INPUT = "Mr"
#: Largest RK4 step, s: the engine-drum mode (about 50 Hz, damping ratio 0.3 on railcar_laden) needs
#: |lambda h| within RK4's stability region.
MAX_RK4_STEP = 0.005
#: Scale of the load term in the estimator, N m.
LOAD_SCALE = 1e3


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


class PredictionModel:
    """The slip phase's model as the controller uses it, in scaled coordinates.

    ``z`` is :class:`~dmu_control.design.problem.Coordinates`' state divided by
    its scale, the command in bar, ``d = (pressure offset in bar, load
    torque in kN m)`` and ``r`` the engine-speed request in rad/s (default the
    set-point).  :meth:`step` is one RK4 step over ``h`` (sub-stepped to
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
        f, out = phase_model(drive, self.coords, False, extra=(LOAD_INPUT, SPEED_REQUEST))
        c = self.coords
        self.nz, self.ic = c.nz, c.i_cmd
        self.scale = np.array(c.scale, float)
        #: The engine-speed request when none is given, rad/s.
        self.setpoint = float(drive.chain.inputs[SPEED_REQUEST])
        sc_dm = ca.DM(self.scale)
        z, p, d, r = ca.SX.sym("z", c.nz), ca.SX.sym("p"), ca.SX.sym("d", 2), ca.SX.sym("r")

        def rhs(zz: Any) -> Any:  # the command held, plus the offset; scaled
            zi = ca.vertcat(zz[: self.ic], p + d[0]) * sc_dm
            return f(zi, 0.0, ca.vertcat(d[1] * LOAD_SCALE, r))[0] / sc_dm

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
            funcs.append(ca.Function(f"nmpc_substep{k}", [z, p, d, r],
                                     [x, ca.jacobian(x, z), ca.jacobian(x, p), ca.jacobian(x, d),
                                      ca.jacobian(x, r)]))
        yo = out(z * sc_dm, 0.0, ca.vertcat(d[1] * LOAD_SCALE, r))
        y = ca.vertcat(yo[ROW["w_engine"]], yo[ROW["slip"]], yo[ROW["v"]], yo[ROW["p"]] / BAR, yo[ROW["a"]])
        funcs.append(ca.Function("nmpc_outputs", [z, d, r], [y, ca.jacobian(y, z), ca.jacobian(y, d)]))
        built = compile_functions(funcs, "nmpc_" + drive.scenario.name)
        funcs = built or funcs
        sub = dict(zip(lengths, funcs[:-1], strict=True))
        self._out = funcs[-1]
        self._steps = {h: self._composed(sub[round(h / n, 12)], n, h) for h, n in subs.items()}
        self._rollouts: dict[tuple[float, int], ca.Function] = {}

    def _composed(self, sub: ca.Function, n: int, h: float) -> ca.Function:
        """``n`` calls of the substep ``sub`` and the chain rule of their sensitivities, as one function."""
        z, p, d, r = ca.MX.sym("z", self.nz), ca.MX.sym("p"), ca.MX.sym("d", 2), ca.MX.sym("r")
        x, A, B, E = z, ca.MX.eye(self.nz), ca.MX.zeros(self.nz, 1), ca.MX.zeros(self.nz, 2)
        Rq = ca.MX.zeros(self.nz, 1)
        for _ in range(n):
            x, Ai, Bi, Ei, Ri = sub(x, p, d, r)
            A, B, E, Rq = ca.mtimes(Ai, A), ca.mtimes(Ai, B) + Bi, ca.mtimes(Ai, E) + Ei, ca.mtimes(Ai, Rq) + Ri
        return ca.Function(f"nmpc_step_{round(1e3 * h)}ms", [z, p, d, r], [x, A, B, E, Rq])

    def step(self, h: float, z: np.ndarray, p: float, d: np.ndarray, r: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(z_next, dz/dz, dz/dp, dz/dd)`` over ``h`` (one of the steps the model was built for), the
        request ``r`` (rad/s) held."""
        o = self._steps[h](z, p, d, self.setpoint if r is None else r)
        return (np.asarray(o[0]).ravel(), np.asarray(o[1]), np.asarray(o[2]).ravel(), np.asarray(o[3]))

    def rollout(self, h: float, z0: np.ndarray, plan: np.ndarray, d: np.ndarray,
                request: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Outputs ``Y`` (M x outputs) after each of the ``M = len(plan)`` steps of ``h`` (the request of each
        step ``request``, default the set-point), their sensitivities to the plan ``dY/dplan``
        (M x outputs x M) and to an offset of the whole request ``dY/dr`` (M x outputs): one call of a ``mapaccum``
        over the step (the forward sensitivities ``G_k = A_k G_(k-1) + B_k e_k^T`` carried along), not
        M calls from Python."""
        M = len(plan)
        F = self._rollouts.get((h, M))
        if F is None:
            F = self._rollouts[(h, M)] = self._rollout_function(h, M)
        req = np.full(M, self.setpoint) if request is None else np.asarray(request, float)
        Y, dY = F(z0, np.zeros((self.nz, M + 1)), np.asarray(plan, float)[None, :],
                      np.vstack([np.eye(M), np.zeros((1, M))]), np.tile(d[:, None], M), req[None, :])
        # dY: per step k an outputs x (M + 1) block, side by side -> [output, column, step]
        Y, dY = np.asarray(Y), np.asarray(dY).reshape(len(self.OUTPUTS), M + 1, M, order="F")
        return Y.T, dY[:, :M, :].transpose(2, 0, 1), dY[:, M, :].T

    def _rollout_function(self, h: float, M: int) -> ca.Function:
        # G: the sensitivities to the M commands and (last column) to the request offset
        z, G = ca.MX.sym("z", self.nz), ca.MX.sym("G", self.nz, M + 1)
        p, e, d, r = ca.MX.sym("p"), ca.MX.sym("e", M + 1), ca.MX.sym("d", 2), ca.MX.sym("r")
        zn, A, B, _, Rq = self._steps[h](z, p, d, r)
        Gn = ca.mtimes(A, G) + ca.horzcat(ca.mtimes(B, e[:M].T), Rq)
        y, C, _ = self._out(zn, d, r)
        one = ca.Function("nmpc_fold", [z, G, p, e, d, r], [zn, Gn, y, ca.mtimes(C, Gn)])
        acc = one.mapaccum("nmpc_rollout", M, 2)
        z0, G0 = ca.MX.sym("z0", self.nz), ca.MX.sym("G0", self.nz, M + 1)
        P, E = ca.MX.sym("P", 1, M), ca.MX.sym("E", M + 1, M)
        Dm, Rm = ca.MX.sym("D", 2, M), ca.MX.sym("R", 1, M)
        o = acc(z0, G0, P, E, Dm, Rm)
        return ca.Function("nmpc_horizon", [z0, G0, P, E, Dm, Rm], [o[2], o[3]])

    def outputs(self, z: np.ndarray, d: np.ndarray, r: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(y, dy/dz, dy/dd)`` (:data:`OUTPUTS`) with the request ``r`` (rad/s, default the set-point)."""
        o = self._out(z, d, self.setpoint if r is None else r)
        return np.asarray(o[0]).ravel(), np.asarray(o[1]), np.asarray(o[2])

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
        #: The load term a launch starts from, kN m (what the control unit knows of the car's load).
        self.load_prior = 0.0
        self.reset()

    def forget(self) -> None:
        """Drop what earlier launches taught (:func:`~dmu_control.studies.adaptation.adapt_launches`): the
        pressure-offset prior back to 0 with its initial spread."""
        self.prior_offset, self.prior_sigma = 0.0, float(self.P0[self.model.nz, self.model.nz]) ** 0.5

    def reset(self) -> None:
        self.x = np.r_[self.model.scaled_start(), self.prior_offset, self.load_prior]
        self.P = self.P0.copy()
        self.P[self.model.nz, self.model.nz] = self.prior_sigma**2

    @property
    def z(self) -> np.ndarray:
        return self.x[: self.model.nz]

    @property
    def d(self) -> np.ndarray:
        return self.x[self.model.nz:]

    def predict(self, p_valve: float, request: float | None = None) -> None:
        """Advance one sample with the valve command ``p_valve`` (bar) and the engine-speed request (rad/s,
        default the set-point)."""
        nz = self.model.nz
        zn, A, _, E = self.model.step(self.ts, self.z, p_valve, self.d, request)
        F = np.eye(self.n)
        F[:nz, :nz], F[:nz, nz:] = A, E
        self.x = np.r_[zn, self.d]
        self.P = F @ self.P @ F.T + self.Q

    def update(self, meas: np.ndarray, request: float | None = None) -> None:
        """Correct with a measurement vector (:meth:`Sensors.measure`)."""
        nz = self.model.nz
        y, C, D = self.model.outputs(self.z, self.d, request)
        H = np.hstack([C, D])[self.rows]
        S = H @ self.P @ H.T + self.R
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ (meas - y[self.rows])
        I_KH = np.eye(self.n) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ self.R @ K.T  # Joseph form: stays symmetric positive
        self.x[nz] = float(np.clip(self.x[nz], -2.0, 2.0))  # bar: a physical range of the offset
