"""Event-exact hybrid simulation of any plant (stick-slip clutches and brakes).

A plant (:mod:`dmu_control.sim.plant`) is a chain with inputs and named
outputs: a :class:`~dmu_control.model.powertrain.Drive`, a bare
:class:`~dmu_control.model.chain.Chain` or a user object.  Between events the
clutch modes are fixed and the right-hand side is smooth; it is compiled from
the one definition in :mod:`dmu_control.model.chain` (CasADi ``SX``,
:mod:`dmu_control.sim.modes`) and integrated by CVODES on the output grid.
Mode changes are located as events (:mod:`dmu_control.sim.events`):

* a sliding clutch's slip reaches zero -> it sticks if the torque needed to
  keep both sides together is within the static capacity, else it slips on in
  the other direction;
* a stuck clutch's transmitted torque reaches +-static capacity -> break-away.

An event is seen at the output samples (an event function below zero) or, for
a break-away that begins and ends between two samples, at the integrator step
where it begins (a detector carried by the stuck element's energy state,
:class:`~dmu_control.sim.modes.Mode`; the interval is then searched on finer
grids).  Its time is located by a safeguarded Newton method on an integrator
of variable length; the state at the event is the integrator's, not an
interpolation.

Integrator calls end at the plant's declared discontinuities of the inputs
(``time_events()``): on each side the inputs are evaluated as their limit from
that side (:mod:`dmu_control.sim.modes`), the discontinuity appears as two
samples (before and after) and the modes are made consistent after it, so an
input step never produces a mode change just before it.  Adaptive simulators
also end them at isolated kinks of the inputs (``kinks()``) on the output grid.

Each integrator call restarts CVODES, which costs about as much as a few
tenths of a second of steady integration; so an event-free call is followed by
one twice as long, aimed short of the next event that the event functions'
parabolic extrapolation predicts (integrating on past an event is wasted, and
costly, since the mode's physics no longer holds there).  One-shot simulators
(``adaptive=False``) keep calls of one length: each length is an integrator to
build.  At lock-up the speeds are projected onto the constraint with a
momentum-conserving (mass-weighted) projection.
Several clutches and brakes may stick and slip at once; after each event the
mode set is made consistent (stuck clutches over capacity are released one at
a time, the worst first).

Derived series (a drive's jerk ``da/dt``) are evaluated from the model:
``(d y / d x) xdot + d y / d t`` (a CasADi Jacobian-times-vector), never by
differencing samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from dmu_control.core.errors import ModelError
from dmu_control.model.chain import BACKWARD, FORWARD, MODE_NAMES, NUMPY, STUCK
from dmu_control.model.powertrain import DRIVE_OUTPUTS
from dmu_control.sim.events import locate, time_to_zero
from dmu_control.sim.integrators import CvodesBackend, Dop853Backend, RK4Backend
from dmu_control.sim.modes import EV_TOL, NO_WINDOW, Mode
from dmu_control.sim.plant import ChainPlant, Plant, as_plant, plant_derivatives, plant_kinks
from dmu_control.sim.results import Event, Segment, SimulationResult
from dmu_control.sim.settings import SimSettings

__all__ = ["OUTPUT_KEYS", "ChainPlant", "Controller", "Event", "Plant", "SimSettings", "SimulationResult",
           "Simulator", "simulate"]

#: Output names of a :class:`~dmu_control.model.powertrain.Drive` (its results also have ``jerk``).
OUTPUT_KEYS: tuple[str, ...] = DRIVE_OUTPUTS
_KINK_SPACING = 0.1  # s: a kink this far from the others and from t = 0 ends an integrator call
_ZOOM = 16  # samples of a finer look between two samples where the detector fired
_ZOOM_DEPTH = 6  # finer looks at most (an interval of 1 ms down to 0.06 ns)
#: DOP853's longest step, in output steps: its embedded error estimate holds for steps short against the
#: dynamics; far longer ones (measured: 0.28 s on the paper's governed engine, where the first-order
#: governor pole is 33 rad/s) left 170 times the tolerance at the step's end and more in the dense output
#: between (paper_dmmu's engine speed: 1.4e-4 rad/s off RK4 uncapped, 2.9e-8 with this cap, 1.1e-7 CVODES).
MAX_STEP_OUTPUTS = 20
Window = tuple[float, float]


class Controller(Protocol):
    """A sampled controller for :meth:`Simulator.run`.

    Every ``sample_time`` seconds it receives the time and the measured outputs
    (a dict of the plant's output values at that instant, SI) and returns new
    values for the simulator's held inputs (zero-order hold until the next
    sample).
    """

    sample_time: float

    def __call__(self, t: float, y: dict[str, float]) -> dict[str, float]: ...


@dataclass
class _Run:
    """The state of one :meth:`Simulator.run` between integrator calls."""

    t: float
    x: np.ndarray
    q: np.ndarray
    modes: list[int]
    seg: Segment
    segs: list[Segment]
    events: list[Event]
    t_end: float
    controller: Controller | None = None
    sample_time: float = math.inf
    next_sample: float = math.inf
    n_len: int = 1  # output steps of the next integrator call
    aimed: bool = False  # the next call is aimed at a predicted event
    n_same: int = 0  # events without progress in time (chatter)
    t_last_event: float = -1.0
    n_between: int = 0  # events found between two samples by the detector
    n_acc: int = 0  # samples of the current integrator call kept so far
    calls0: dict[str, int] | None = None  # the backend's call counts at the start of the run


def default_settings(plant: Any) -> SimSettings:
    """The plant's ``default_settings()`` (a drive's scenario ``[simulation]``), else :class:`SimSettings`'s."""
    f = getattr(plant, "default_settings", None)
    return SimSettings() if f is None else SimSettings.from_scenario(f())


class Simulator:
    """A compiled plant: build once, simulate many times.

    Parameters
    ----------
    plant : Plant or Chain
        What to simulate: a :class:`~dmu_control.model.powertrain.Drive`, a
        bare chain (outputs of :class:`~dmu_control.sim.plant.ChainPlant`) or
        any object with the members of :class:`~dmu_control.sim.plant.Plant`.
    settings : SimSettings, optional
        End time, output step, tolerance (default the plant's
        ``default_settings()``, e.g. a drive's scenario, else
        :class:`SimSettings`'s defaults).
    rtol, output_step : float, optional
        Override the settings' values.
    method : {"dop853", "cvodes", "rk4"}
        ``dop853`` (default): Dormand-Prince 8(5,3) with dense output, CVODES
        where it finds the mode stiff (:class:`~dmu_control.sim.integrators.Dop853Backend`);
        ``cvodes``: CVODES (Adams-Moulton) throughout; ``rk4``: a fixed-step
        reference with step ``dt``.
    dt : float
        RK4 step, s.
    chunk : float
        Length of an integrator call, s; with ``adaptive`` the first one after
        the start or an event, event-free calls then doubling up to
        ``max_chunk``.
    max_chunk : float
        Longest integrator call, s.
    adaptive : bool
        Integrator calls of varying length (doubling, aimed at predicted
        events; fewer CVODES restarts), each length an integrator built once
        (~0.7 ms).  ``False``: calls of ``chunk`` s only and one integrator
        per mode, for one-shot simulators (sweep samples, ramp grids) whose
        build time matters more than their run time.
    held_inputs : sequence of str
        Inputs (e.g. ``"p_cmd"``) that are *not* taken from the plant's
        ``inputs`` but held between samples and set by a :class:`Controller`
        (closed loop) or by ``run(..., u_held=...)``.  They are parameters of
        the compiled integrators, so changing them costs no recompilation.
    compiled : bool or None
        Evaluate the output and event functions on the samples, and the
        integrators' right-hand side and Jacobian, as compiled C
        (:mod:`dmu_control.core.compiled`; cached on disk, about 0.5 s per
        mode the first time on a machine): ``None`` (default) from the
        second :meth:`run` on for an ``adaptive`` simulator (one built to be
        run repeatedly), never for ``adaptive=False`` ones (sweep samples, the
        per-sample plants of a robustness study: each vehicle is new code, its
        compile would cost more than it saves: measured +25 % on a 6-sample
        robustness study); ``True`` from the first run; ``False`` never.
        Without a C compiler the VM evaluates them, with the same results.

    Examples
    --------
    >>> from dmu_control import ChainBuilder, Table1D, Simulator, SimSettings
    >>> b = ChainBuilder()
    >>> b.inertia("a", J=1.0, omega0=10.0)
    >>> b.brake("brake", "a", normal_force=lambda bk, env: 100.0 + 0.0 * env.t, mu=Table1D.constant(0.5), cgeo=0.1)
    >>> res = Simulator(b.build(), settings=SimSettings(t_end=0.5)).run()
    >>> round(res.events[0].t, 9)  # 10 rad/s at 5 rad/s^2
    0.2
    """

    def __init__(self, plant: Plant | Any, settings: SimSettings | None = None, *, rtol: float | None = None,
                 output_step: float | None = None, method: str = "dop853", dt: float = 1e-5, chunk: float = 0.25,
                 max_chunk: float = 2.0, adaptive: bool = True, held_inputs: Sequence[str] = (),
                 compiled: bool | None = None) -> None:
        self.plant = as_plant(plant)
        self.chain = self.plant.chain
        base = settings if settings is not None else default_settings(self.plant)
        self.settings = base.with_(rtol=rtol, output_step=output_step)
        self.held = tuple(held_inputs)
        for name in self.held:
            if name not in self.chain.inputs:
                raise ValueError(f"unknown input {name!r} (inputs: {', '.join(self.chain.inputs)})")
        self.output_names = tuple(self.plant.output_names)
        self.derivatives = plant_derivatives(self.plant)
        self.series_names = (*self.output_names, *self.derivatives)
        self.nd = 2 * self.chain.n_clusters + len(self.chain.aux)
        self.nq = len(self.chain.energy_keys)
        self.h = self.settings.output_step
        self.K = max(1, round(chunk / self.h))
        self.K_max = max(self.K, round(max_chunk / self.h))
        self.K_min = min(self.K, 16)
        self.adaptive = bool(adaptive) and method in ("dop853", "cvodes")
        rtol_ = self.settings.rtol
        if method == "dop853":
            self.backend: Any = Dop853Backend(rtol_, 0.01 * rtol_, self._energy_scale(), MAX_STEP_OUTPUTS * self.h)
        elif method == "cvodes":
            # atol = rtol / 100: states that start at zero (vehicle speed, angles) are resolved
            # relatively from the first steps, as the analytic tests demand
            self.backend = CvodesBackend(rtol_, 0.01 * rtol_, self._energy_scale())
        elif method == "rk4":
            self.backend = RK4Backend(dt)
        else:
            raise ValueError(f"unknown method {method!r}")
        self._breaks = np.array(sorted({float(t) for t in self.plant.time_events()
                                        if math.isfinite(t) and t > 0}), float)
        self._kinks = self._kink_stops()
        self.compiled = compiled
        self._runs = 0
        self.compile_now = compiled is True
        self._modes: dict[tuple[int, ...], Mode] = {}
        self._uh = np.array([self.chain.inputs[n] for n in self.held], dtype=float)
        self._w: Window = NO_WINDOW

    @property
    def drive(self) -> Any:
        """The simulated plant (the name from when only drives were simulated)."""
        return self.plant

    @property
    def discontinuities(self) -> np.ndarray:
        """Declared discontinuities of the inputs (``time_events()``), s: every one ends an integrator call."""
        return self._breaks.copy()

    @property
    def kink_stops(self) -> np.ndarray:
        """Kinks of the inputs at which this simulator's integrator calls end, s.

        Only for adaptive simulators (a restart on the kink instead of
        CVODES's order and step cuts across it; fixed-length calls integrate
        through them, since a call cut short at a kink would waste the rest of
        its length), only isolated ones (a restart costs about as much as
        0.1-0.3 s of steady integration, and an optimised schedule's dense
        knots, every 20 ms at N = 200, are small kinks each: measured, a
        replay stopping at all 202 took 1.5 s instead of 0.13 s) and only on
        the output grid (a stop between samples would add a sample that is no
        event).  Kinks of an input that is held are not the plant's.
        """
        return self._kinks.copy()

    def _kink_stops(self) -> np.ndarray:
        held_scheduled = set(self.held) & set(self.plant.inputs(NUMPY, 0.0))
        tk = np.array(sorted(plant_kinks(self.plant)) if self.adaptive and not held_scheduled else [], float)
        gaps = np.diff(np.concatenate([[0.0], tk, [np.inf]]))
        on_grid = np.abs(tk / self.h - np.round(tk / self.h)) <= 1e-9 * np.maximum(1.0, tk / self.h)
        return tk[(gaps[:-1] >= _KINK_SPACING) & (gaps[1:] >= _KINK_SPACING) & on_grid]

    def _energy_scale(self) -> float:
        """Energy scale of the start-up, J: the initial kinetic energy (at least 1 J).

        The integrated energies carry the absolute tolerance ``atol`` times this;
        the energy balance is relative to the engine work, which is of this order
        or larger.
        """
        x = self.chain.x0()[: self.nd]
        return max(1.0, float(self.chain.kinetic_energy(x)))

    # -- modes -----------------------------------------------------------------

    def mode(self, modes: Sequence[int]) -> Mode:
        """The compiled functions of a mode set (built on first use)."""
        key = tuple(int(m) for m in modes)
        if key not in self._modes:
            self._modes[key] = Mode(self, key)
        return self._modes[key]

    def _tm(self, t: float) -> float:
        """The plant's time for ``t``: inside the current input window."""
        return min(max(t, self._w[0]), self._w[1])

    def _eval_num(self, t: float, x: np.ndarray, modes: Sequence[int]) -> dict[str, Any]:
        tm = self._tm(t)
        u = self.plant.inputs(NUMPY, tm)
        u.update({n: float(v) for n, v in zip(self.held, self._uh)})
        return self.chain.evaluate(NUMPY, tm, list(x), u, modes)

    def _project(self, x: np.ndarray, modes: Sequence[int]) -> np.ndarray:
        """Mass-weighted projection of the speeds onto the stuck constraints.

        This is the momentum-conserving (plastic) projection; at a located
        lock-up it removes a residual slip of integrator-tolerance size only.
        """
        ch = self.chain
        stuck = [c.name for c, m in zip(ch.clutches, modes) if m == STUCK]
        if not stuck:
            return x
        nc = ch.n_clusters
        G = ch.constraint_rows(stuck)
        Minv = 1.0 / ch.cluster_mass
        w = x[nc:2 * nc]
        # lstsq: redundant stuck constraints (two brakes on one inertia, clutch
        # loops) make the Schur complement singular but the projection unique
        lam = np.linalg.lstsq((G * Minv) @ G.T, G @ w, rcond=None)[0]
        x = x.copy()
        x[nc:2 * nc] = w - Minv * (G.T @ lam)
        return x

    def _holding(self, t: float, x: np.ndarray, modes: Sequence[int]) -> dict[int, tuple[float, float, float]]:
        """``j -> (lam, cap, |lam| - cap)`` for each stuck clutch ``j`` of ``modes`` at ``(t, x)``.

        From the mode set's compiled event functions (:meth:`Mode.holding`) once that set is built --
        about 40 times cheaper -- else from the chain evaluated numerically.
        """
        m = self._modes.get(tuple(int(v) for v in modes))
        if m is not None:
            return m.holding(self._tm(t), x, self._uh)
        out: dict[int, tuple[float, float, float]] = {}
        ev = self._eval_num(t, x, modes)
        for j, c in enumerate(self.chain.clutches):
            if modes[j] == STUCK:
                lam, cap = float(ev["lam"][c.name]), float(ev["cap"][c.name])
                out[j] = (lam, cap, abs(lam) - cap)
        return out

    def consistent_modes(self, t: float, x: np.ndarray, modes: Sequence[int]) -> list[int]:
        """Release stuck clutches whose needed torque exceeds the static capacity."""
        modes = list(modes)
        for _ in range(len(modes) + 1):
            worst, excess = None, 0.0
            held = self._holding(t, x, modes)
            for j, (_, cap, over) in held.items():
                if over > EV_TOL * (1.0 + cap) and over > excess:
                    worst, excess = j, over
            if worst is None:
                return modes
            modes[worst] = FORWARD if held[worst][0] > 0 else BACKWARD
        raise ModelError("no consistent clutch mode set found")

    def initial_modes(self, t: float, x: np.ndarray) -> list[int]:
        """Modes at ``(t, x)``: sliding by the sign of the slip, else stuck if the capacity holds."""
        forward = (FORWARD,) * len(self.chain.clutches)
        m = self._modes.get(forward)
        if m is not None:
            slips = m.slips(self._tm(t), x, self._uh)
        else:
            ev = self._eval_num(t, x, list(forward))
            slips = np.array([float(ev["slip"][c.name]) for c in self.chain.clutches])
        modes = []
        for s in slips:
            s = float(s)
            modes.append(STUCK if abs(s) <= 1e-12 * (1 + abs(s)) else (FORWARD if s > 0 else BACKWARD))
        return self.consistent_modes(t, x, modes)

    def measure(self, t: float, x: np.ndarray, modes: Sequence[int]) -> dict[str, float]:
        """Output quantities at one instant (what a controller's sensors see)."""
        Y = self.mode(modes).outputs(np.array([self._tm(t)]), x[:, None], self._uh[:, None])
        return {k: float(Y[i, 0]) for i, k in enumerate(self.series_names)}

    # -- the event loop ------------------------------------------------------------

    def run(self, t_end: float | None = None, x0: np.ndarray | None = None, *,
            controller: Controller | None = None, u_held: dict[str, float] | None = None) -> SimulationResult:
        """Simulate from the chain's initial state (paper eq. 11 for the paper scenario).

        Parameters
        ----------
        t_end : float, optional
            End time, s (default ``settings.t_end``).
        x0 : ndarray, optional
            Initial dynamic state (default :meth:`Chain.x0`).
        controller : Controller, optional
            Sets the held inputs every ``controller.sample_time`` s (a multiple
            of the output step), from the outputs measured at that instant.
        u_held : dict, optional
            Constant values of held inputs (without a controller).

        Returns
        -------
        SimulationResult
        """
        t_end = float(self.settings.t_end if t_end is None else t_end)
        if not t_end > 0:
            raise ValueError(f"t_end must be positive, got {t_end}")
        compile_now = self.compiled is True or (self.compiled is None and self.adaptive and self._runs >= 1)
        if compile_now and not self.compile_now:
            for m in self._modes.values():  # the integrators of the first run called CasADi's VM
                m.forget_integrators()
        self.compile_now = compile_now
        self._runs += 1
        self._uh = np.array([self.chain.inputs[n] for n in self.held], dtype=float)
        if u_held:
            self._set_held(u_held)
        calls0 = dict(getattr(self.backend, "calls", {}))
        st = self._start(t_end, x0, controller)
        st.calls0 = calls0
        while st.t < t_end - 1e-12:
            if st.t >= st.next_sample - 1e-9 * self.h:
                self._controller_tick(st)
            self._cross_discontinuity(st)
            self._advance(st)
        st.segs.append(st.seg)
        return self._assemble(st)

    def _start(self, t_end: float, x0: np.ndarray | None, controller: Controller | None) -> _Run:
        ts = math.inf
        if controller is not None:
            if not self.held:
                raise ValueError("a controller needs held_inputs")
            ts = float(controller.sample_time)
            if ts < self.h * (1 - 1e-9) or abs(ts / self.h - round(ts / self.h)) > 1e-6:
                raise ValueError("controller.sample_time must be a multiple of the output step")
        self._w = self._window(0.0)
        x = (self.chain.x0()[: self.nd] if x0 is None else np.asarray(x0, float)).copy()
        q = np.zeros(self.nq)
        modes = self.initial_modes(0.0, x)
        x = self._project(x, modes)
        st = _Run(0.0, x, q, modes, Segment(tuple(modes), self._w), [], [], t_end, controller, ts, math.inf, self.K)
        if controller is None:
            st.seg.add_point(0.0, x, q, self._uh)
            return st
        self._set_held(controller(0.0, self.measure(0.0, x, modes)))
        st.next_sample = ts
        st.modes = self.consistent_modes(0.0, x, modes)
        st.seg = Segment(tuple(st.modes), self._w)
        st.seg.add_point(0.0, x, q, self._uh)
        return st

    def _window(self, t: float) -> Window:
        """The input window of the interval between declared discontinuities that starts at or before ``t``."""
        b = self._breaks
        i = int(np.searchsorted(b, t + 1e-12 * max(1.0, t), side="right"))
        lo = math.nextafter(float(b[i - 1]), math.inf) if i > 0 else -math.inf
        hi = math.nextafter(float(b[i]), -math.inf) if i < b.size else math.inf
        return lo, hi

    def _controller_tick(self, st: _Run) -> None:
        assert st.controller is not None
        self._set_held(st.controller(st.t, self.measure(st.t, st.x, st.modes)))
        st.next_sample += st.sample_time
        new = self.consistent_modes(st.t, st.x, st.modes)
        if new != st.modes:  # e.g. a pressure step below what a stuck clutch needs
            self._new_segment(st, new, st.t)

    def _cross_discontinuity(self, st: _Run) -> None:
        """At a declared discontinuity: the inputs' limit from the right, modes consistent with it."""
        if not (st.t > self._w[1]):
            return
        self._w = self._window(st.t)
        new = self.consistent_modes(st.t, st.x, st.modes)  # evaluated in the new window
        if new != st.modes:
            self._record_change(st.events, st.t, st.modes, new)
            st.modes = new
            st.x = self._project(st.x, new)
        self._new_segment(st, st.modes, st.t, record=False)

    def _new_segment(self, st: _Run, modes: list[int], t: float, *, record: bool = True) -> None:
        """Close the current segment and start one in ``modes`` (and the current window) at ``t``."""
        if record and list(modes) != list(st.seg.modes):
            self._record_change(st.events, t, st.seg.modes, modes)
        st.segs.append(st.seg)
        st.modes = list(modes)
        st.seg = Segment(tuple(st.modes), self._w)
        st.seg.add_point(t, st.x, st.q, self._uh)

    def _t_stop(self, st: _Run) -> float:
        """End of the next integrator call: the end time, a controller sample, a discontinuity or a kink."""
        hi = self._w[1]  # the next discontinuity is the window's end (its nextafter)
        t_stop = min(st.t_end, st.next_sample, hi if math.isinf(hi) else math.nextafter(hi, math.inf))
        if self._kinks.size:
            i_k = np.searchsorted(self._kinks, st.t + 1e-12 * max(1.0, st.t), side="right")
            if i_k < self._kinks.size:
                t_stop = min(t_stop, float(self._kinks[i_k]))
        return t_stop

    def _integrate(self, m: Mode, st: _Run, t_stop: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """One integrator call from ``st``: sample times, states and quadratures gained (from 0), chunked."""
        h = self.h
        k = math.floor(st.t / h + 1e-9)
        off_grid = st.t > k * h + 1e-12 * max(1.0, st.t)
        if off_grid or (k + 1) * h > t_stop + 1e-9 * h:
            # off the grid after an event, or the stop (t_end, a sample, a discontinuity) comes
            # before the next grid point: one step of exactly the needed length
            H = min((k + 1) * h, t_stop) - st.t
            xf, dq = m.step()(st.t, st.x, H, self._uh, self._w)
            return np.array([st.t + H]), xf[:, None], dq[:, None], False
        n_left = max(1, math.floor((t_stop - st.t) / h + 1e-9))
        # a short rest up to a kink, a sample or a discontinuity is taken in the same call (a restart costs
        # more than the extra length); not up to t_end: the calls, and so the solution, must not depend on
        # where the run stops (a longer run of the same schedule reproduces a shorter one, and the metrics
        # of their common window agree to the last digits)
        rest = n_left <= 2 * st.n_len and not st.aimed and self.adaptive and t_stop < st.t_end
        T, X, dQ = m.chunk(min(n_left if rest else st.n_len, self.K_max))(st.t, st.x, self._uh, self._w)
        keep = T <= t_stop + 1e-9 * h  # samples past the stop are discarded, never relabelled
        return T[keep], X[:, keep], dQ[:, keep], True

    def _advance(self, st: _Run) -> None:
        """One integrator call and, when an event function crossed zero, the event."""
        m = self.mode(st.modes)
        T, X, dQ, chunked = self._integrate(m, st, self._t_stop(st))
        G, k_s, k_d = None, None, None
        if self.chain.clutches:
            G = m.events(np.clip(T, *self._w), X, np.repeat(self._uh[:, None], len(T), axis=1))
            k_s, k_d = _first_negative(G), _first_fired(dQ, m.detector_rows)
            dQ[m.detector_rows] = 0.0  # a stuck element dissipates nothing: its row only carries the detector
        Q = st.q[:, None] + dQ
        st.n_acc = 0
        if k_d is not None and (k_s is None or k_d < k_s) and self._between(m, st, T, X, Q, k_d, k_s):
            return
        if k_s is None:
            self._accept(st, T, X, Q, len(T))
            if chunked and self.adaptive:
                st.n_len, st.aimed = self._next_length(st.n_len, G, T)
            return
        assert G is not None
        self._accept(st, T, X, Q, k_s)  # the bracket [st.t, T[k_s]] starts at the last sample before it
        self._switch(st, *self._locate_on_sample(m, st.t, st.x, st.q, float(T[k_s]), G[:, k_s]))

    def _accept(self, st: _Run, T: np.ndarray, X: np.ndarray, Q: np.ndarray, n: int) -> None:
        """Keep the samples of the current integrator call up to (not including) index ``n``."""
        i = st.n_acc
        if n <= i:
            return
        st.seg.add(T[i:n], X[:, i:n], Q[:, i:n], self._uh)
        st.t, st.x, st.q = float(T[n - 1]), X[:, n - 1].copy(), Q[:, n - 1].copy()
        st.n_acc = n

    def _between(self, m: Mode, st: _Run, T: np.ndarray, X: np.ndarray, Q: np.ndarray, k_d: int,
                 k_s: int | None) -> bool:
        """The detector fired at sample ``k_d`` before any sample is negative: is there a crossing?

        The detector fires at an integrator step where a stuck element's
        margin is negative; the step may end past the sample, so the crossing
        lies in the alarm's interval or the next one.  When the next sample is
        negative the alarm is taken as that crossing's (the usual bracket);
        otherwise the two intervals are searched on a finer grid
        (:meth:`_zoom`).  Returns ``True`` when handled here (a crossing that
        begins and ends between two samples, located, or none), ``False`` when
        the crossing is the usual one bracketed by sample ``k_s``.
        """
        if k_s is not None and k_s == k_d + 1:
            return False
        self._accept(st, T, X, Q, k_d)  # the samples before the alarm stand
        k_end = min(k_d + 1, len(T) - 1) if k_s is None else min(k_d + 1, k_s - 1)
        found = self._zoom(m, st.t, st.x, st.q, float(T[k_end]), depth=0)
        if found is not None:
            # samples after the bracket start and before the event stand
            self._accept(st, T, X, Q, int(np.searchsorted(T, found[0], side="left")))
            st.n_between += 1
            self._switch(st, *found)
            return True
        if k_s is not None:
            return False
        self._accept(st, T, X, Q, len(T))  # no crossing at any resolution: the alarm was not one
        return True

    def _zoom(self, m: Mode, ta: float, xa: np.ndarray, qa: np.ndarray, tb: float,
              depth: int) -> tuple[float, int, np.ndarray, np.ndarray] | None:
        """The first crossing in ``(ta, tb]``, looked for on :data:`_ZOOM` samples (and again, finer, where
        the detector fires); ``None`` when there is none down to ``_ZOOM ** -_ZOOM_DEPTH`` of the interval."""
        T, X, dQ = m.fine(_ZOOM)(ta, xa, tb - ta, self._uh, self._w)
        G = m.events(np.clip(T, *self._w), X, np.repeat(self._uh[:, None], len(T), axis=1))
        k_s, k_d = _first_negative(G), _first_fired(dQ, m.detector_rows)
        dQ[m.detector_rows] = 0.0
        Q = qa[:, None] + dQ
        if k_d is not None and (k_s is None or k_s > k_d + 1) and depth < _ZOOM_DEPTH:
            j = k_d - 1  # the alarm's interval and the next one, finer
            t0, x0, q0 = (ta, xa, qa) if j < 0 else (float(T[j]), X[:, j], Q[:, j])
            found = self._zoom(m, t0, x0, q0, float(T[min(k_d + 1, len(T) - 1)]), depth + 1)
            if found is not None or k_s is None:
                return found
        if k_s is None:
            return None
        t0, x0, q0 = (ta, xa, qa) if k_s == 0 else (float(T[k_s - 1]), X[:, k_s - 1], Q[:, k_s - 1])
        return self._locate_on_sample(m, t0, x0, q0, float(T[k_s]), G[:, k_s])

    def _locate_on_sample(self, m: Mode, ta: float, xa: np.ndarray, qa: np.ndarray, tb: float,
                          Gb: np.ndarray) -> tuple[float, int, np.ndarray, np.ndarray]:
        """The first crossing in ``(ta, tb]`` of the event functions that are negative at ``tb``.

        Returns the event time, the event function, the state and the quadratures there.
        """
        ga = m.events(np.array([self._tm(ta)]), xa[:, None], self._uh[:, None])[:, 0]
        best: tuple[float, int, np.ndarray, np.ndarray] | None = None
        for i in np.nonzero(Gb < -EV_TOL * (1 + np.abs(Gb)))[0]:
            if ga[i] < 0:  # already violated at the bracket start (grazing): switch now
                r: tuple[float, np.ndarray, np.ndarray] = (0.0, xa.copy(), np.zeros_like(qa))
            else:
                # (the step integrator is built here, not for a grazing switch at the bracket start)
                r = locate(m, m.step(), ta, xa, self._uh, self._w, int(i), float(ga[i]), tb - ta, float(Gb[i]))
            if best is None or ta + r[0] < best[0]:
                best = (ta + r[0], int(i), r[1], qa + r[2])
        assert best is not None  # a bracketed root is always found
        return best

    def _switch(self, st: _Run, te: float, gi_idx: int, xe: np.ndarray, qe: np.ndarray) -> None:
        """The mode change of event function ``gi_idx`` at ``te`` (state ``xe``, quadratures ``qe``)."""
        j, second = divmod(gi_idx, 2)
        new = list(st.modes)
        if st.modes[j] == STUCK:
            new[j] = FORWARD if second == 0 else BACKWARD
        else:
            new[j] = STUCK
        new = self.consistent_modes(te, self._project(xe, new) if new[j] == STUCK else xe, new)
        if new == st.modes:
            # the slip crossed zero but the clutch cannot hold: it slips on the other way
            new[j] = -st.modes[j]
        st.seg.add_point(te, xe, qe, self._uh)
        st.segs.append(st.seg)
        self._record_change(st.events, te, st.modes, new)
        st.n_same = st.n_same + 1 if te - st.t_last_event < 1e-9 else 0
        st.t_last_event = te
        if st.n_same > 20:
            name = self.chain.clutches[j].name
            raise ModelError(f"clutch {name!r} chatters at t = {te:.6g} s (mode changes without progress)")
        st.modes = new
        st.t, st.x, st.q = te, self._project(xe, new), qe
        st.n_len, st.aimed = self.K, False
        st.seg = Segment(tuple(new), self._w)
        st.seg.add_point(st.t, st.x, st.q, self._uh)

    def _next_length(self, n: int, G: np.ndarray | None, T: np.ndarray) -> tuple[int, bool]:
        """Output steps of the next integrator call after one without an event.

        Each call restarts CVODES (order 1, a tiny first step), which costs
        about as much as 0.3 s of steady integration: an event-free call is
        followed by one twice as long (up to ``max_chunk``), but not much past
        the time at which an event function, extrapolated by a parabola through
        three recent samples, would reach zero (samples past an event are
        discarded, and integrating on past one costs more: the mode's physics
        no longer holds there).  Returns the length and whether it was aimed
        at a predicted event (an aimed call is not stretched to the stop).
        """
        n = min(2 * n, self.K_max)
        if G is not None and G.shape[0] and G.shape[1] >= 3:
            tau = time_to_zero(T, G)
            # far ahead the extrapolation is rough (a slip falling ever faster reaches zero sooner than
            # predicted): aim short of it and predict again; close by, just past it
            if tau is not None:
                reach = 0.7 * tau if tau > 0.25 else 1.1 * tau
                m = max(self.K_min, math.ceil(reach / self.h) + 2)
                if m < n:
                    return m, True
        return n, False

    def _set_held(self, values: dict[str, float]) -> None:
        for n, v in values.items():
            self._uh[self.held.index(n)] = float(v)

    def _record_change(self, events: list[Event], t: float, old: Sequence[int], new: Sequence[int]) -> None:
        for jj, c in enumerate(self.chain.clutches):
            if new[jj] != old[jj]:
                events.append(Event(t, c.name, MODE_NAMES[new[jj]]))

    def _assemble(self, st: _Run) -> SimulationResult:
        Ts, Xs, Qs, Ys, Ms, Us = [], [], [], [], [], []
        for sg in st.segs:
            T, X, Q, U = sg.arrays()
            Ts.append(T)
            Xs.append(X)
            Qs.append(Q)
            Us.append(U)
            Ys.append(self.mode(sg.modes).outputs(np.clip(T, *sg.window), X, U))
            Ms.append(np.tile(np.array(sg.modes, dtype=int), (len(T), 1)))
        T = np.concatenate(Ts)
        Y = np.concatenate(Ys, axis=1)
        Q = np.concatenate(Qs, axis=1)
        y = {k: Y[i] for i, k in enumerate(self.series_names)}
        energy = {k: Q[i] for i, k in enumerate(self.chain.energy_keys)}
        modes = np.concatenate(Ms, axis=0) if Ms else np.zeros((len(T), 0), int)
        calls = {k: v - (st.calls0 or {}).get(k, 0) for k, v in getattr(self.backend, "calls", {}).items()}
        used = [k for k, v in calls.items() if v] or [self.backend.name]
        stats: dict[str, Any] = {
            # the integrators this run called (a DOP853 simulator's first run is CVODES's, see Dop853Backend)
            "method": "+".join(used), "integrator_calls": calls,
            "n_samples": len(T), "events_between_samples": st.n_between,
            "compiled_outputs": self.compile_now and any(
                C is not None for m in self._modes.values() for C in m._compiled_maps.values()),
            "compiled_integrators": self.compile_now and any(
                C is not None for m in self._modes.values() for C in (*m._dae_c.values(), *m._drivers.values()))}
        if self.held:
            Uall = np.concatenate(Us, axis=1)
            stats["held_inputs"] = {n: Uall[i] for i, n in enumerate(self.held)}
        return SimulationResult(T, y, np.concatenate(Xs, axis=1), energy, modes, st.events, self.plant, stats)


def _first_negative(G: np.ndarray) -> int | None:
    """First sample at which an event function is negative (beyond the event tolerance)."""
    neg = np.nonzero((G < -EV_TOL * (1 + np.abs(G))).any(axis=0))[0]
    return int(neg[0]) if neg.size else None


def _first_fired(dQ: np.ndarray, detector_rows: np.ndarray) -> int | None:
    """First sample at which a stuck element's break-away detector is non-zero."""
    if not detector_rows.size:
        return None
    fired = np.nonzero((dQ[detector_rows] != 0.0).any(axis=0))[0]
    return int(fired[0]) if fired.size else None


def simulate(plant: Plant | Any, t_end: float | None = None, **kw: Any) -> SimulationResult:
    """Build a :class:`Simulator` for ``plant`` and run it once."""
    return Simulator(plant, **kw).run(t_end)
