"""Closed-loop clutch engagement: sampled slip-speed tracking through the hydraulic lag.

The controller runs in an ECU that samples the clutch input and output speeds
every ``sample_time`` (10 ms by default) and sets the *commanded* pressure,
which the valve holds until the next sample (zero-order hold) and the piston
follows through the hydraulic lag of the scenario.  It never sees the
actual clutch pressure, the vehicle mass, the friction coefficient or the
engine torque.

Control law, per sample ``k`` (slip ``s = omega_in - omega_out``, rad/s)::

    e_k   = s_k - s_ref(t_k)                    slip too high -> more pressure
    p_k   = p_ff(t_k) + K_p e_k + K_i sum(e) T_s - K_n max(n_protect - n1_k, 0)
    p_k   = clip(p_k, p_min, p_max),  |p_k - p_{k-1}| <= pdot_max T_s

* ``s_ref`` is a *jerk-limited* slip profile from the initial slip to a small
  negative target (so lock-up happens with a small, bounded slip rate -- close
  to the no-lurch condition, docs/sources.md section 6 -- and is certain to happen):
  the slip acceleration ramps with the comfort jerk to the comfort
  acceleration, holds, and ramps back.
* ``p_ff`` is the feedforward.  It is *learned on the nominal model*: one
  closed-loop run on the nominal scenario starting from the open-loop
  schedule as feedforward, whose recorded command becomes the feedforward of
  every later run (one iteration of iterative learning control).  On the
  nominal plant the feedback then has almost nothing to do; on a sampled one
  it corrects only the deviation.  No equation is written twice: the inverse
  model is the simulator itself.
* Anti-windup: the integrator only integrates while the command is not
  saturated by the range or the rate limit (conditional integration).
* Engine protection: below ``n_protect`` the command is reduced in
  proportion to the speed deficit (the engine's governor is at full load
  there), which prevents stalls on heavy cars and weak engines.
* After lock-up (measured slip ``<= lock_slip`` for ``lock_samples``
  consecutive samples) the command ramps with the valve's rate limit to
  ``p_max`` for a static torque margin, and the integrator is frozen.  If the
  clutch has not locked ``t_force`` seconds after the profile's end, the
  command also ramps up (lock-up guarantee).

:class:`SchedulePlayer` plays an open-loop schedule through the same ECU
(sampled, held), so that an open-loop vs closed-loop comparison differs only
in the control law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import ModelError
from dmu_control.core.units import RPM
from dmu_control.model.powertrain import build_drive, default_schedule
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.simulate import SimulationResult, Simulator

#: Default ECU sample time, s.
SAMPLE_TIME = 0.01


@dataclass(frozen=True)
class SlipProfile:
    """Jerk-limited slip reference from ``s0`` to ``s_end`` (rad/s).

    The slip acceleration ``ds/dt`` ramps linearly from 0 to ``-r_max`` in
    ``t_ramp``, holds and ramps back to 0 at ``t_end``.

    Attributes
    ----------
    s0, s_end : float
        Initial and final slip, rad/s.
    t_start : float
        Start of the profile, s (the fill phase before it keeps ``s0``).
    r_max : float
        Peak slip deceleration, rad/s^2 (> 0).
    t_ramp : float
        Duration of each jerk ramp, s.
    """

    s0: float
    s_end: float
    t_start: float
    r_max: float
    t_ramp: float

    @classmethod
    def comfort(cls, s0: float, s_end: float, t_start: float, accel: float, jerk: float,
                ratio_per_m: float) -> SlipProfile:
        """Profile whose vehicle acceleration and jerk are ``accel`` (m/s^2) and ``jerk`` (m/s^3).

        ``ratio_per_m`` = ``i_t / R`` converts vehicle to clutch-output
        quantities (rad/s per m/s); with the engine speed held by its governor
        the slip changes as the output speed does.  When the slip to remove is
        too small for the full acceleration, the peak is lowered.
        """
        r, q = accel * ratio_per_m, jerk * ratio_per_m
        t_ramp = r / q
        ds = s0 - s_end
        if ds < r * t_ramp:  # triangle profile: lower the peak
            r = math.sqrt(max(ds, 0.0) * q)
            t_ramp = r / q if q > 0 else 0.0
        return cls(s0, s_end, t_start, r, t_ramp)

    @property
    def duration(self) -> float:
        """Time from ``t_start`` to the end of the profile, s."""
        ds = self.s0 - self.s_end
        if self.r_max <= 0:
            return 0.0
        return ds / self.r_max + self.t_ramp

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration

    def __call__(self, t: float) -> float:
        """Reference slip at time ``t``, rad/s."""
        tau = t - self.t_start
        T, t1, r = self.duration, self.t_ramp, self.r_max
        if tau <= 0:
            return self.s0
        if tau >= T:
            return self.s_end
        # removed slip d(tau): integral of the trapezoidal deceleration
        if t1 <= 0:
            d = r * tau
        elif tau < t1:
            d = r * tau**2 / (2 * t1)
        elif tau < T - t1:
            d = r * t1 / 2 + r * (tau - t1)
        else:
            rem = T - tau
            d = (self.s0 - self.s_end) - r * rem**2 / (2 * t1)
        return self.s0 - d


@dataclass
class SchedulePlayer:
    """Open loop: the schedule sampled by the ECU and held (zero-order hold)."""

    schedule: PressureSchedule
    sample_time: float = SAMPLE_TIME
    dead_time: float = 0.0

    def reset(self) -> None:
        """Nothing to reset (the player has no state)."""

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]:
        return {"p_cmd": float(self.schedule.sample(np.array([t]), self.dead_time)[0])}


@dataclass
class SlipController:
    """Sampled slip-speed tracking controller (see the module docstring).

    Attributes
    ----------
    profile : SlipProfile
        Slip reference.
    feedforward : PressureSchedule
        Feedforward command vs time.
    kp : float
        Proportional gain, Pa per rad/s.
    ki : float
        Integral gain, Pa per rad.
    kn : float
        Engine-protection gain, Pa per rad/s below ``n_protect``.
    n_protect : float
        Engine speed below which the command is reduced, rad/s.
    p_min, p_max : float
        Command range, Pa.
    rate_max : float
        Command rate limit, Pa/s (0 = none).
    sample_time : float
        ECU sample time, s.
    lock_slip : float
        |slip| at or below which the clutch counts as locked, rad/s.
    lock_samples : int
        Consecutive locked samples before the post-lock-up ramp starts.
    t_force : float
        Time after the profile's end at which an unlocked clutch is forced
        closed by ramping the command, s.
    speed_filter : float
        Time constant of the ECU's low-pass filter on the engine speed, s.
    n_relax : float
        Engine speed (rad/s) below which the profile's time runs slower, in
        proportion to the margin above ``n_protect`` (it stops there).
    """

    profile: SlipProfile
    feedforward: PressureSchedule
    kp: float
    ki: float
    kn: float
    n_protect: float
    p_min: float
    p_max: float
    rate_max: float = 0.0
    sample_time: float = SAMPLE_TIME
    lock_slip: float = 0.05
    lock_samples: int = 3
    t_force: float = 0.3
    speed_filter: float = 0.5
    n_relax: float = 0.0
    _tau: float = field(default=0.0, init=False, repr=False)
    _w1f: float | None = field(default=None, init=False, repr=False)
    _integral: float = field(default=0.0, init=False, repr=False)
    _p_last: float | None = field(default=None, init=False, repr=False)
    _locked: int = field(default=0, init=False, repr=False)
    _forcing: bool = field(default=False, init=False, repr=False)

    def reset(self) -> None:
        """Clear the controller's state before a new run."""
        self._integral, self._p_last, self._locked, self._forcing = 0.0, None, 0, False
        self._w1f = None
        self._tau = 0.0

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]:
        s = float(y["slip"])
        ts = self.sample_time
        ff = float(self.feedforward.sample(np.array([t]))[0])
        # locked = no slip at an engine speed the engine can hold (a slip that vanished
        # because the engine was dragged down is no lock-up to close on)
        ok = abs(s) <= self.lock_slip and float(y["n1"]) >= self.n_protect
        self._locked = self._locked + 1 if ok else 0
        dp_max = self.rate_max * ts if self.rate_max > 0 else math.inf
        p_last = ff if self._p_last is None else self._p_last
        n1 = float(y["n1"])
        # Time scaling: when the engine lugs below n_relax (its governor at full load),
        # the profile advances more slowly, down to a standstill at n_protect: the car
        # then accelerates with what the engine can give instead of dragging it down.
        kappa = min(max((n1 - self.n_protect) / max(self.n_relax - self.n_protect, 1e-9), 0.0), 1.0)
        tau = self._tau
        self._tau += kappa * ts
        if self._locked >= self.lock_samples or self._forcing or tau >= self.profile.t_end + self.t_force:
            # locked (or overdue): ramp to the static margin at the valve's rate
            self._forcing = self._forcing or self._locked < self.lock_samples
            p = min(self.p_max, p_last + dp_max) if math.isfinite(dp_max) else self.p_max
            self._p_last = p
            return {"p_cmd": p}
        # The output-speed reference follows the profile's shape towards the (low-pass
        # filtered) engine speed: engine-speed dips under the governor then do not
        # reach the car, and at the profile's end the reference is ``-s_end`` above
        # the engine speed, so the clutch closes with a small slip rate.
        a_f = ts / (self.speed_filter + ts)
        self._w1f = n1 if self._w1f is None else self._w1f + a_f * (n1 - self._w1f)
        prof = self.profile
        g = (prof.s0 - prof(tau)) / (prof.s0 - prof.s_end)
        w2_ref = g * (self._w1f - prof.s_end)
        e = s - (n1 - w2_ref)
        deficit = max(self.n_protect - float(y["n1"]), 0.0)
        p_unsat = ff + self.kp * e + self.ki * (self._integral + e * ts) - self.kn * deficit
        p = min(max(p_unsat, self.p_min), self.p_max)
        p = min(max(p, p_last - dp_max), p_last + dp_max)
        # conditional integration: integrate only when the command is not held by a limit
        # (or the error drives it back from the limit) and the engine protection is idle
        if deficit == 0.0 and kappa == 1.0 and (abs(p - p_unsat) < 1e-9 * max(1.0, abs(p)) or (p - p_unsat) * e > 0):
            self._integral += e * ts
        self._p_last = p
        return {"p_cmd": p}


@dataclass(frozen=True)
class ControllerDesign:
    """Tuning of :class:`SlipController` (defaults work for the shipped railcars).

    Attributes
    ----------
    sample_time : float
        ECU sample time, s.
    accel_frac, jerk_frac : float
        Fractions of the scenario's comfort acceleration and jerk limits used
        by the slip profile.
    s_end : float
        Final slip target, rad/s (negative: lock-up is certain).
    t_start : float
        Start of the slip profile, s (the fill phase first brings the
        pressure to the kiss point).
    kp_bar, ki_bar : float
        Gains in bar per rad/s and bar per rad (per rad/s s).
    kn_bar : float
        Engine-protection gain, bar per rad/s.
    protect_frac : float
        ``n_protect = stall + protect_frac * (idle - stall)``.
    relax_margin_rpm : float
        ``n_relax = n_protect + relax_margin_rpm``: below it the profile slows down.
    ff_iterations : int
        Learning iterations of the feedforward on the nominal model.
    """

    sample_time: float = SAMPLE_TIME
    accel_frac: float = 0.9
    jerk_frac: float = 0.5
    s_end: float = -0.5
    t_start: float = 0.2
    kp_bar: float = 0.4
    ki_bar: float = 1.0
    kn_bar: float = 2.0
    protect_frac: float = 1.25
    relax_margin_rpm: float = 100.0
    ff_iterations: int = 2


def initial_slip(sc: Scenario) -> float:
    """Slip at t = 0 of the lamellar drive (engine at its initial speed, car at rest), rad/s."""
    return float(sc.engine.initial_speed)


def make_controller(sc: Scenario, schedule: PressureSchedule | None = None,
                    design: ControllerDesign = ControllerDesign(),
                    feedforward: PressureSchedule | None = None) -> SlipController:
    """A slip controller for scenario ``sc`` (feedforward = ``feedforward`` or the schedule).

    Only *nominal* data of ``sc`` is used (ratio, wheel radius, comfort limits,
    pressure range, engine speeds): a controller built from the nominal
    scenario is the one run on every sampled vehicle.
    """
    cl = sc.clutch
    if cl is None:
        raise ModelError(f"{sc.name}: closed-loop clutch control needs a [clutch] section")
    if sc.engine.initial_speed <= 0:
        raise ModelError(f"{sc.name}: closed-loop slip control engages a clutch behind a turning engine; "
                         "engine.initial_speed is 0 (the paper's start from rest, eq. 11)")
    schedule = schedule or default_schedule(sc)
    ratio = sc.i_t() / sc.vehicle.wheel_radius
    prof = SlipProfile.comfort(initial_slip(sc), design.s_end, design.t_start,
                               design.accel_frac * sc.comfort.accel_limit,
                               design.jerk_frac * sc.comfort.jerk_limit, ratio)
    e = sc.engine
    n_protect = e.stall_speed + design.protect_frac * (e.idle_speed - e.stall_speed)
    return SlipController(
        profile=prof,
        feedforward=feedforward or schedule,
        kp=design.kp_bar * 1e5,
        ki=design.ki_bar * 1e5,
        kn=design.kn_bar * 1e5,
        n_protect=n_protect,
        n_relax=n_protect + design.relax_margin_rpm * RPM,
        p_min=0.0,
        p_max=cl.max_pressure,
        rate_max=cl.max_pressure_rate,
        sample_time=design.sample_time,
    )


def closed_loop_simulator(sc: Scenario, *, rtol: float | None = None, sample_time: float = SAMPLE_TIME,
                          output_step: float | None = None) -> Simulator:
    """A simulator of the lamellar drive whose command ``p_cmd`` (and engine-speed request) is held (set by
    an ECU).

    The integrator chunk is one sample long: with a controller each
    integrator call ends at the next sample anyway.  ``output_step`` must
    divide ``sample_time``.
    """
    drive = build_drive(sc, "lamellar")
    request = drive.names.get("speed_request")  # held too: an ECU may set it (the NMPC does)
    return Simulator(drive, held_inputs=("p_cmd", request) if request else ("p_cmd",), rtol=rtol,
                     chunk=sample_time, adaptive=False, output_step=output_step)


@dataclass
class DeadTime:
    """The ECU's command reaches the valve ``samples`` sample periods late (the hydraulics' dead time).

    Wraps a controller: each sample it measures and decides now, and the valve receives the command it
    decided ``samples`` samples ago (before that, its first command, as a schedule's value before its start).
    """

    controller: Any
    samples: int
    _queue: list[dict[str, float]] = field(default_factory=list, repr=False)

    @property
    def sample_time(self) -> float:
        return float(self.controller.sample_time)

    def reset(self) -> None:
        self._queue.clear()
        self.controller.reset()

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]:
        u = self.controller(t, y)
        if not self._queue:
            self._queue.extend([u] * self.samples)
        self._queue.append(u)
        return self._queue.pop(0)


def dead_time_samples(sc: Scenario | None, sample_time: float) -> int:
    """The hydraulics' dead time in whole ECU samples (rounded to the nearest; 0 without a scenario)."""
    if sc is None or sample_time <= 0:
        return 0
    return round(sc.hydraulics.dead_time / sample_time)


def run_closed_loop(sim: Simulator, ctrl: Any, t_end: float | None = None) -> SimulationResult:
    """Reset ``ctrl`` and run ``sim`` under it; the plant's hydraulic dead time delays the held command
    (:class:`DeadTime`, whole samples), as it delays a schedule in an open-loop simulation."""
    k = dead_time_samples(getattr(sim.plant, "scenario", None), float(getattr(ctrl, "sample_time", 0.0)))
    loop = DeadTime(ctrl, k) if k > 0 else ctrl
    loop.reset()
    return sim.run(t_end, controller=loop)


def learn_feedforward(sc: Scenario, schedule: PressureSchedule | None = None,
                      design: ControllerDesign = ControllerDesign(), *, rtol: float | None = None,
                      t_end: float | None = None, output_step: float | None = None) -> PressureSchedule:
    """Feedforward learned on the nominal model (``design.ff_iterations`` closed-loop runs).

    Each iteration runs the closed loop on the nominal scenario and takes the
    command it applied (one value per sample) as the next feedforward.
    """
    ff = schedule or default_schedule(sc)
    if design.ff_iterations <= 0:
        return ff
    sim = closed_loop_simulator(sc, rtol=rtol, sample_time=design.sample_time, output_step=output_step)
    for _ in range(design.ff_iterations):
        ctrl = make_controller(sc, schedule, design, feedforward=ff)
        res = run_closed_loop(sim, ctrl, t_end)
        u = res.stats["held_inputs"]["p_cmd"]
        t = res.t
        # one value per sample: the command held from each sample instant on
        ts = design.sample_time
        grid = np.arange(0.0, float(t[-1]) + 0.5 * ts, ts)
        idx = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, len(t) - 1)
        # the learned command belongs to the locked phase too; keep it only up to lock-up
        lock = res.lockup_time()
        vals = u[idx]
        if lock is not None:
            keep = grid <= lock
            grid, vals = grid[keep], vals[keep]
        ff = PressureSchedule(tuple(float(v) for v in grid), tuple(float(v) for v in vals))
    return ff


def with_design(design: ControllerDesign, **kw: Any) -> ControllerDesign:
    """A copy of ``design`` with some fields changed."""
    return replace(design, **kw)
