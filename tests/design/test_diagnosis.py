"""The binding limit of an infeasible lamellar design, from its grid of simulated ramps."""

from __future__ import annotations

import math

import pytest

from dmu_control.config.scenario import load, resolve
from dmu_control.core.units import RPM
from dmu_control.design.diagnosis import _binding


def _row(T, energy_kJ, n_min, adhesion, violations):
    return {"engagement_time_s": T, "slip_energy_J": energy_kJ * 1e3, "min_engine_speed_rpm": n_min,
            "adhesion_utilisation": adhesion, "violations": violations}


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


def test_the_single_limit_that_keeps_ramps_out_is_named_with_its_numbers(laden):
    grid = [_row(2.0, 250.0, 300.0, 0.5, ["engine speed"]),  # pulls the engine below its stall speed: no margin helps
            _row(3.0, 280.0, 560.0, 0.6, ["engine speed"]),
            _row(8.35, 702.0, 700.0, 0.7, ["no lock-up within t_max", "slip energy"]),
            _row(9.0, 750.0, 710.0, 0.7, ["slip energy"]),
            _row(1.0, 200.0, 400.0, 1.2, ["engine speed", "adhesion"])]
    msg, remedies = _binding(laden, grid, t_max=6.0, t_big=24.0)
    assert msg.startswith("binding: slip energy / clutch temperature: the least of a ramp within the other limits "
                          "is 702 kJ against the 300 kJ the clutch allows and locks up in 8.35 s")
    # the ramp at 560 rpm (stall speed 500 rpm) names the stall margin; the one at 300 rpm could not pass
    assert "pulls the engine down to 560 rpm against 600 rpm" in msg
    assert "adhesion:" not in msg  # no ramp breaks the adhesion alone
    energy, margin = remedies
    # the energy limit 10 % above the ramp's beyond the OCP's 1 % reserve, the time 5 % above its lock-up
    kJ = energy.changes["clutch"]["max_slip_energy"] / 1e3
    assert 1.1 * 702.0 / 0.99 - 1e-6 <= kJ <= 1.1 * 702.0 / 0.99 + 1.0
    assert energy.changes["clutch"]["max_temperature_rise"] == math.ceil(kJ * 1e3 / laden.clutch.thermal_mass)
    assert energy.t_max == pytest.approx(8.8) and energy.text.startswith(f"clutch.max_slip_energy = {kJ:.0f} kJ")
    assert margin.changes == {"optimization": {"stall_margin": pytest.approx(50 * RPM)}} and margin.t_max is None


def test_ramps_that_each_break_two_limits_say_so(laden):
    grid = [_row(2.0, 450.0, 550.0, 0.5, ["engine speed", "slip energy"]),
            _row(1.0, 200.0, 400.0, 1.2, ["engine speed", "adhesion"])]
    msg, remedies = _binding(laden, grid, t_max=6.0, t_big=24.0)
    assert remedies == []
    assert msg.startswith("no linear ramp locks up within 24 s keeping all but one of the limits")
    assert "the stall margin (600 rpm)" in msg and "the slip-energy limit (300 kJ)" in msg and "adhesion" in msg


def test_the_binding_clause_leads_a_verified_proposal(monkeypatch):
    """The diagnosis's binding limit is said with the verified remedy (a lower gear), not only without one."""
    from dmu_control.design import ocp as O

    laden = load(resolve("railcar_laden"))
    monkeypatch.setattr(O._Advisor, "above_shortest", lambda self, gear: None)
    monkeypatch.setattr(O._Advisor, "solves", lambda self, fallbacks=False, **kw: kw.get("gear") == 1)
    msg = O._verified_advice(laden, 2, 50, O.Weights(), 5.9, None, None, "why", None,
                             "binding: slip energy / clutch temperature: ...")
    assert msg == ("railcar_laden, gear 2: no schedule locks up within t_max = 5.9 s within the limits (binding: "
                   "slip energy / clutch temperature: ...); verified: gear 1 solves with t_max = 5.9 s (--gear 1)")
