"""The binding limit of an infeasible lamellar design, from its grid of simulated ramps."""

from __future__ import annotations

import pytest

from dmu_control.config.scenario import load, resolve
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
    msg = _binding(laden, grid, t_max=6.0, t_big=24.0)
    assert msg.startswith("binding: slip energy / clutch temperature: the least of a ramp within the other limits "
                          "is 702 kJ against the 300 kJ the clutch allows")
    assert "clutch.max_slip_energy >= 709 kJ" in msg and "with t_max >= 8.4 s" in msg
    # the ramp at 560 rpm (stall speed 500 rpm): a stall margin of 60 rpm lets it pass
    assert "pulls the engine down to 560 rpm against 600 rpm (optimization.stall_margin <= 60 rpm)" in msg
    assert "adhesion:" not in msg  # no ramp breaks the adhesion alone


def test_ramps_that_each_break_two_limits_say_so(laden):
    grid = [_row(2.0, 450.0, 550.0, 0.5, ["engine speed", "slip energy"]),
            _row(1.0, 200.0, 400.0, 1.2, ["engine speed", "adhesion"])]
    msg = _binding(laden, grid, t_max=6.0, t_big=24.0)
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
