"""The hill-start brake: it holds a car on an uphill grade, lets it move off from zero acceleration and is
not applied again once released."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import shipped

from dmu_control import Simulator, build_drive
from dmu_control.model.powertrain import hill_release_at_rest
from dmu_control.model.resistance import grade_force
from dmu_control.sim.metrics import compute_metrics


def _on_grade(grade: float, hold: bool, **kw: float) -> object:
    sc = shipped("railcar_laden")
    return dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, grade=grade, hill_hold=hold, **kw))


def _release(res: object) -> np.ndarray:
    ch = res.drive.chain
    return res.x[2 * ch.n_clusters + [a.name for a in ch.aux].index("hill_release")]


@pytest.fixture(scope="module")
def steep() -> tuple[object, object]:
    """railcar_laden on 35 per mille, without and with the hill-start brake (8 s)."""
    return tuple(Simulator(build_drive(_on_grade(0.035, hold), "lamellar")).run(8.0) for hold in (False, True))


def test_without_the_brake_the_car_rolls_back_with_it_it_does_not(steep):
    free, held = steep
    assert free.y["v"].min() < -0.05  # the grade exceeds the rolling resistance: the test can fail
    assert held.y["v"].min() > -1e-9
    assert "hill_hold" in held.drive.names and "hill_hold" not in free.drive.names


def test_the_car_moves_off_from_zero_acceleration(steep):
    held = steep[1]
    k = int(np.argmax(held.y["v"] > 1e-6))  # the first sample the car moves
    assert 0 < k and held.t[k] > 0.2  # held while the clutch builds up its force
    # the brake's sliding force and the clutch force grow together: no step in acceleration at move-off
    assert np.max(np.abs(held.y["a"][k - 1:k + 2])) < 0.02
    assert np.all(held.y["a"][:k - 1] == pytest.approx(0.0, abs=1e-9))  # (the move-off's event sample at k - 1)


def test_the_brake_is_released_once_and_never_applied_again(steep):
    r = _release(steep[1])
    assert np.all(np.diff(r) >= -1e-7)  # (the integrator's interpolation at the kink of the rate)
    res = steep[1]
    k = int(np.argmax(r >= 1.0))
    assert 0 < k and res.t[k] < res.lockup_time()  # fully released during the slip phase, in finite time
    e = res.energy["D:hill_hold"]
    assert e[-1] == pytest.approx(e[k], abs=1e-9)  # no braking afterwards, whatever the governor does later


def test_the_energy_balance_covers_the_brake(steep):
    held = steep[1]
    eb = compute_metrics(held)["energy_balance_J"]
    assert abs(eb["residual_J"]) <= 1e-6 * eb["engine_work_J"]
    assert held.energy["D:hill_hold"][-1] > 0  # the brake slides while it lets go: a loss of the balance


def test_flat_track_and_downhill_build_no_brake():
    for grade in (0.0, -0.01):
        d = build_drive(_on_grade(grade, True), "lamellar")
        assert "hill_hold" not in d.names and "hill_release" not in [a.name for a in d.chain.aux]


def test_capacity_and_start_state():
    sc = _on_grade(0.02, True, hill_hold_margin=1.5)
    d = build_drive(sc, "lamellar")
    brake = next(c for c in d.chain.clutches if c.name == "hill_hold")
    assert brake.b is None and brake.role == "resistance"
    f = grade_force(sc.vehicle)
    # the released share at rest is the engine torque's wheel force over the capacity
    assert hill_release_at_rest(sc, 100.0, d.i_t) == pytest.approx(100.0 * d.i_t / sc.vehicle.wheel_radius
                                                                   / (1.5 * f))
    assert hill_release_at_rest(sc, 1e6, d.i_t) == 2.0  # (the demand's cap: the brake is off from 1 on)
    assert hill_release_at_rest(sc, -5.0, d.i_t) == 0.0
