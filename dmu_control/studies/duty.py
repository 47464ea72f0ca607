"""Repeated launches: the clutch's plate and oil temperatures over a duty cycle (``dmu-control duty``).

One launch is simulated (the event-exact start-up of the ``lamellar`` drive)
and its slip power heats the two-node thermal model
(:class:`~dmu_control.model.thermal.ThermalModel`: plate pack; oil and
housing) launch after launch, ``interval`` seconds apart, with the pack
cooling in between.  The launches are identical: the friction here does not
depend on the temperature, so the mechanics of launch ``i`` are those of the
first; only the starting temperatures differ.  The thermal model is linear
and solved exactly, within the launch (the slip power linear between the
samples) and between launches (``exp(A t)``).

Per launch (one row of ``duty.csv``): ``launch`` (1-based), ``t_start_s``,
``slip_energy_J``, ``plate_temperature_K`` (the plates' peak during the
launch) and ``oil_temperature_K`` (the oil's peak until the next launch: it
keeps taking heat from the plates after the slip ends).  ``duty.json``:
``peak_plate_temperature_K`` over all launches and ``limit_exceeded`` against
``clutch.max_plate_temperature``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign, InputError, ScenarioError
from dmu_control.model.powertrain import build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.model.thermal import ThermalModel
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.simulate import SimulationResult, Simulator

#: Columns of ``duty.csv`` (a public contract).
DUTY_COLUMNS: tuple[str, ...] = ("launch", "t_start_s", "slip_energy_J", "plate_temperature_K", "oil_temperature_K")
#: Points on which a cooling interval's oil peak is looked for (the exact solution, sampled).
COOLING_SAMPLES = 400


@dataclass
class DutyCycle:
    """The temperatures of a duty cycle.

    Attributes
    ----------
    rows : list of dict
        One per launch, keys :data:`DUTY_COLUMNS` and ``plate_peak_t_s`` (when the plates peak).
    t, plate, oil : ndarray
        The temperature histories over the whole cycle (s, K), for the figure.
    limit_K : float or None
        ``clutch.max_plate_temperature`` (None when the scenario gives none).
    launch : SimulationResult
        The simulated launch.
    metrics : dict
        Its :func:`~dmu_control.sim.metrics.compute_metrics`.
    model : ThermalModel
    interval_s : float
    """

    rows: list[dict[str, Any]]
    t: np.ndarray
    plate: np.ndarray
    oil: np.ndarray
    limit_K: float | None
    launch: SimulationResult
    metrics: dict[str, Any]
    model: ThermalModel
    interval_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def peak_plate_temperature_K(self) -> float:
        return max(r["plate_temperature_K"] for r in self.rows)

    @property
    def limit_exceeded(self) -> bool:
        return self.limit_K is not None and self.peak_plate_temperature_K > self.limit_K

    def to_json(self) -> dict[str, Any]:
        """``duty.json``: the peak, the limit check and what the cycle was."""
        over = [r["launch"] for r in self.rows if self.limit_K is not None and r["plate_temperature_K"] > self.limit_K]
        m = self.model
        return {
            "peak_plate_temperature_K": self.peak_plate_temperature_K,
            "limit_exceeded": self.limit_exceeded,
            "max_plate_temperature_K": self.limit_K,
            "first_launch_over_limit": over[0] if over else None,
            "launches": len(self.rows),
            "interval_s": self.interval_s,
            "slip_energy_per_launch_J": self.rows[0]["slip_energy_J"],
            "lockup_time_s": self.metrics["lockup_time_s"],
            "final_plate_temperature_K": float(self.plate[-1]),
            "final_oil_temperature_K": float(self.oil[-1]),
            "thermal_model": {"plate_heat_capacity_J_K": m.C_plate, "oil_heat_capacity_J_K": m.C_oil,
                              "plate_oil_conductance_W_K": m.G_plate_oil, "cooling_conductance_W_K": m.G_cooling,
                              "oil_temperature_K": m.T_ref, "two_node": m.two_node},
        }


def _model(sc: Scenario) -> ThermalModel:
    model = ThermalModel.of_clutch(sc.clutch)
    if model is None:
        raise ScenarioError(sc.source, "clutch.thermal_mass", "the duty cycle needs the plate pack's heat "
                            "capacity (clutch.thermal_mass > 0)")
    return model


def simulate_launch(sc: Scenario, gear: int | None = None, schedule: PressureSchedule | None = None,
                    t_end: float | None = None) -> tuple[SimulationResult, dict[str, Any]]:
    """One ``lamellar`` launch and its metrics.

    Raises
    ------
    InfeasibleDesign
        When the launch stalls the engine or does not lock up (a duty cycle of it means nothing).
    """
    drive = build_drive(sc, "lamellar", gear, schedule=schedule)
    res = Simulator(drive).run(t_end)
    m = compute_metrics(res)
    if m["stalled"]:
        lower = f" or a lower gear than {drive.gear}" if drive.gear > 1 else ""
        raise InfeasibleDesign(f"{sc.name}: the launch stalls the engine at t = {m['stall_time_s']:.3f} s: "
                               f"no duty cycle of it (use a gentler schedule{lower})")
    if m["lockup_time_s"] is None:
        raise InfeasibleDesign(f"{sc.name}: the clutch does not lock up within {res.t[-1]:g} s: no duty cycle of it "
                               "(a longer --t-end or a steeper schedule)")
    return res, m


def duty_cycle(sc: Scenario, launches: int, interval: float, *, gear: int | None = None,
               schedule: PressureSchedule | None = None, launch: tuple[SimulationResult, dict[str, Any]] | None = None,
               t_end: float | None = None) -> DutyCycle:
    """``launches`` identical launches, ``interval`` s from start to start, with cooling in between.

    Parameters
    ----------
    sc : Scenario
    launches : int
        Number of launches (>= 1).
    interval : float
        Time from one launch's start to the next's, s; at least the launch's slip phase (its lock-up time).
    gear, schedule, t_end
        Of the launch (default the scenario's).
    launch : (SimulationResult, dict), optional
        An already simulated launch and its metrics (the report reuses its comparison's).

    Raises
    ------
    ScenarioError
        Without the plate pack's heat capacity.
    InputError
        An interval shorter than the slip phase, a launch count below 1.
    InfeasibleDesign
        When the launch stalls or does not lock up (:func:`simulate_launch`).
    """
    model = _model(sc)
    if not (isinstance(launches, int) and launches >= 1):
        raise InputError("command line", "--launches", f"must be a positive integer, got {launches!r}")
    res, m = launch if launch is not None else simulate_launch(sc, gear, schedule, t_end)
    lock = float(m["lockup_time_s"])
    if not interval >= lock:
        raise InputError("command line", "--interval", f"{interval:g} s is shorter than the launch's slip phase "
                            f"({lock:.3f} s): the next launch would start before this one has locked up")
    keep = res.t <= interval + 1e-12  # the launch as far as the interval reaches (after lock-up P = 0)
    t_l, P = res.t[keep], np.maximum(res.y["P_slip"][keep], 0.0)
    rest = max(interval - float(t_l[-1]), 0.0)
    T = np.full(2, model.T_ref)
    ts, tp, to, rows = [], [], [], []
    for i in range(launches):
        t0 = i * interval
        Tp, To = model.response(t_l, P, T)
        T = np.array([Tp[-1], To[-1]])
        tc = np.linspace(0.0, rest, COOLING_SAMPLES) if rest > 0 else np.zeros(1)
        cool = np.array([model.cool(T, float(dt)) for dt in tc])
        ts += [t0 + t_l, t0 + float(t_l[-1]) + tc]
        tp += [Tp, cool[:, 0]]
        to += [To, cool[:, 1]]
        rows.append({"launch": i + 1, "t_start_s": t0, "slip_energy_J": m["slip_energy_J"],
                     "plate_temperature_K": float(np.max(Tp)), "plate_peak_t_s": t0 + float(t_l[int(np.argmax(Tp))]),
                     "oil_temperature_K": float(max(np.max(To), np.max(cool[:, 1])))})
        T = cool[-1]
    limit = sc.clutch.max_plate_temperature if sc.clutch is not None and sc.clutch.max_plate_temperature > 0 else None
    return DutyCycle(rows, np.concatenate(ts), np.concatenate(tp), np.concatenate(to), limit, res, m, model,
                     float(interval))


def duty_columns(dc: DutyCycle) -> dict[str, list[Any]]:
    """``duty.csv`` as columns (:data:`DUTY_COLUMNS`)."""
    return {k: [r[k] for r in dc.rows] for k in DUTY_COLUMNS}
