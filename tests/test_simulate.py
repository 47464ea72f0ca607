"""Event-exact start-up simulation of the shipped scenarios.

Energy balance, the paper's reported behaviour, no chatter at lock-up, jerk
from the model, and the acceleration step at lock-up.
"""

from __future__ import annotations

import functools
import shutil

import numpy as np
import pytest
from conftest import REQUIRED, SHIPPED, rigid_carbody, shipped

from dmu_control.core.units import RPM
from dmu_control.model.chain import STUCK
from dmu_control.model.powertrain import VARIANTS, build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics, energy_balance
from dmu_control.sim.simulate import Simulator


@functools.cache
def run(name: str, variant: str):
    """One simulation per (scenario, variant) and session; results are read-only."""
    sc = shipped(name)
    res = Simulator(build_drive(sc, variant)).run()
    return res, compute_metrics(res)


def _cases():
    for name in SHIPPED:
        sc = shipped(name)
        for v in VARIANTS:
            if v in ("flexible", "lamellar-paper") and sc.coupling is None:
                continue
            if v != "flexible" and sc.clutch is None:
                continue
            yield name, v


CASES = list(_cases())


def test_the_required_scenarios_have_all_three_variants():
    for name in REQUIRED:
        assert [v for n, v in CASES if n == name] == list(VARIANTS)


@pytest.mark.parametrize("name,variant", CASES)
def test_energy_balance(name, variant):
    res, m = run(name, variant)
    eb = energy_balance(res)
    assert m["energy_balance_rel_error"] == eb["rel_error"]
    assert eb["rel_error"] <= 1e-6
    # the terms are physical: losses dissipate, the engine does positive work
    assert eb["engine_work_J"] > 0
    assert eb["viscous_loss_J"] >= 0
    if variant != "lamellar-paper":  # eq. 10's signless M_c can do positive work: not physical
        assert eb["slip_energy_J"] >= -1e-9 * eb["engine_work_J"]
    assert eb["resistance_work_J"] >= 0
    assert eb["delta_kinetic_J"] > 0


@pytest.mark.parametrize("name,variant", CASES)
def test_samples_and_events_are_consistent(name, variant):
    res, _ = run(name, variant)
    t = res.t
    assert t[0] == 0.0
    assert t[-1] == pytest.approx(shipped(name).simulation.t_end, abs=1e-12)
    assert np.all(np.diff(t) >= 0)
    # every output-grid point is present
    h = shipped(name).simulation.output_step
    grid = np.arange(0.0, t[-1] + h / 2, h)
    k = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    assert np.all(np.minimum(np.abs(t[k] - grid), np.abs(t[k - 1] - grid)) < 1e-9)
    # an event appears twice (before/after the mode change), nothing else does
    dup = t[1:][np.diff(t) == 0]
    assert sorted(set(np.round(dup, 12))) == sorted(set(np.round([e.t for e in res.events], 12)))
    for k, y in res.y.items():
        assert np.all(np.isfinite(y)), k


def test_paper_initial_conditions_eq11():
    for v in VARIANTS:
        res, _ = run("paper_dmmu", v)
        assert np.all(res.x[: 2 * res.drive.chain.n_clusters, 0] == 0.0)


# ---------------------------------------------------------------------------
# Lock-up: once, no chatter, slip stays zero; the acceleration step is reported
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["railcar_laden", "paper_dmmu", "railcar_empty"])
def test_lockup_happens_once_in_a_normal_lamellar_startup(name):
    res, m = run(name, "lamellar")
    clutch_events = [e for e in res.events if e.element == "clutch"]
    assert [e.mode for e in clutch_events] == ["stuck"]
    t_lock = clutch_events[0].t
    assert m["lockup_time_s"] == t_lock == res.lockup_time()
    j = [c.name for c in res.drive.chain.clutches].index("clutch")
    after = res.t > t_lock
    assert np.all(res.modes[after, j] == STUCK)
    scale = np.max(np.abs(res.y["n1"]))
    assert np.max(np.abs(res.y["slip"][after])) <= 1e-9 * scale
    # before lock-up the clutch slips forward (engine faster than gearbox input)
    assert np.all(res.y["slip"][(res.t > 0) & (res.t < t_lock)] > 0)


@pytest.mark.parametrize("name", ["railcar_laden", "paper_dmmu"])
def test_accel_step_at_lockup_is_the_jump_of_a(name):
    # the carbody rigid on the bogies: the whole car's mass on the wheel, whose acceleration after the jump
    # then changes slowly against the 1 ms sample step (the bogies alone ring with the coupling at once)
    res = Simulator(build_drive(rigid_carbody(shipped(name)), "lamellar")).run()
    m = compute_metrics(res)
    t_lock = m["lockup_time_s"]
    idx = np.nonzero(res.t == t_lock)[0]
    assert len(idx) == 2
    jump = res.y["a"][idx[1]] - res.y["a"][idx[0]]
    assert m["accel_step_at_lockup_m_s2"] == pytest.approx(abs(jump), rel=1e-12, abs=1e-15)
    # a real lurch: the sliding torque (capacity) differs from what the locked clutch transmits
    assert abs(jump) > 1e-3
    # the jump is the model's: acceleration right before/after from the 1 ms neighbours agree with it
    a = res.y["a"]
    # (0.25: with mu_s = mu_k(0) the lurch is small, ~0.02 m/s^2, against ~0.003 m/s^2 per 1 ms sample)
    assert abs(a[idx[0]] - a[idx[0] - 1]) < 0.25 * abs(jump)
    assert abs(a[idx[1] + 1] - a[idx[1]]) < 0.25 * abs(jump)


@pytest.mark.parametrize("variant", ["flexible", "lamellar-paper"])
def test_no_lockup_metrics_without_a_stick_slip_clutch(variant):
    _, m = run("railcar_laden", variant)
    assert m["lockup_time_s"] is None
    assert m["accel_step_at_lockup_m_s2"] == 0.0


# ---------------------------------------------------------------------------
# Jerk comes from the model, not from differencing samples
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name,variant", [("paper_dmmu", "flexible"), ("paper_dmmu", "lamellar"),
                                          ("railcar_laden", "lamellar"), ("railcar_laden", "flexible"),
                                          ("railcar_empty", "lamellar-paper")])
def test_jerk_matches_central_difference_of_acceleration(name, variant):
    res, m = run(name, variant)
    t, a, jerk = res.t, res.y["a"], res.y["jerk"]
    i = np.arange(1, len(t) - 1)
    ok = (t[i + 1] > t[i]) & (t[i] > t[i - 1])
    for e in res.events:  # central differences across an event are meaningless
        ok &= np.abs(t[i] - e.t) > 2.5e-3
    i = i[ok]
    fd = (a[i + 1] - a[i - 1]) / (t[i + 1] - t[i - 1])
    err = np.abs(fd - jerk[i])
    jmax = np.max(np.abs(jerk))
    assert jmax > 0.1
    assert m["peak_abs_jerk_m_s3"] == jmax
    # O(h^2) differencing error plus kinks of the tables (engine curve, mu table)
    assert np.percentile(err, 99) <= 5e-3 * jmax
    assert np.max(err) <= 5e-2 * jmax
    assert np.median(err) <= 1e-4 * jmax


# ---------------------------------------------------------------------------
# The paper's reported behaviour (Fig. 4 / Fig. 5), paper_dmmu.toml
# ---------------------------------------------------------------------------


def test_paper_flexible_clutch_reproduction():
    res, m = run("paper_dmmu", "flexible")
    y = res.y
    assert y["Mk"][0] == pytest.approx(1500.0, rel=0.05)
    assert m["equilibrium_time_s"] == pytest.approx(1.15, abs=0.15)
    # the twist swings to both signs before it dies out
    d = y["dphi"]
    assert d.max() > 0 and d.min() < 0
    assert d.min() < -1e-4
    last = res.t > res.t[-1] - 1.0
    assert np.ptp(d[last]) < 0.05 * np.max(np.abs(d))
    assert res.events == []


def test_paper_lamellar_clutch_reproduction():
    res, m = run("paper_dmmu", "lamellar")
    assert m["lockup_time_s"] == pytest.approx(2.75, abs=0.2)
    assert m["equilibrium_time_s"] == pytest.approx(3.15, abs=0.3)
    i = res.t >= m["lockup_time_s"]
    np.testing.assert_allclose(res.y["n1"][i], res.y["n2"][i], rtol=1e-9, atol=1e-9)
    assert res.y["Mk"][0] == pytest.approx(1500.0, rel=0.05)


@pytest.mark.parametrize("name", ["railcar_laden", "paper_dmmu"])
def test_adaptive_call_lengths_change_nothing_but_the_restarts(name):
    """Doubling, event-aimed integrator calls vs calls of one length: the same trajectory to tolerance."""
    d = build_drive(shipped(name), "lamellar")
    ra = Simulator(d).run(5.0)
    rf = Simulator(d, adaptive=False).run(5.0)
    assert [(e.element, e.mode) for e in ra.events] == [(e.element, e.mode) for e in rf.events]
    for ea, ef in zip(ra.events, rf.events):
        assert ea.t == pytest.approx(ef.t, abs=2e-8)
    grid = np.round(np.arange(0.0, 5.0, 0.01), 9)

    def on_grid(r):
        i = np.searchsorted(np.round(r.t, 9), grid)
        return r.x[:, i]

    xa, xf = on_grid(ra), on_grid(rf)
    scale = np.max(np.abs(xf), axis=1, keepdims=True) + 1e-9
    assert np.max(np.abs(xa - xf) / scale) < 1e-7


def test_simulator_is_reusable_and_deterministic():
    """The first run integrates with CVODES on CasADi's VM, the later ones with compiled DOP853 (where a
    C compiler is found): runs with the same integrator are identical, and the two agree to the
    tolerance."""
    sim = Simulator(build_drive(shipped("paper_dmmu"), "lamellar"))
    r1 = sim.run(3.0)
    r2 = sim.run(3.0)
    r3 = sim.run(3.0)
    assert r1.stats["method"] == "cvodes"
    if shutil.which("cc"):
        assert r2.stats["method"] == "dop853" and r2.stats["integrator_calls"]["cvodes"] == 0
    np.testing.assert_array_equal(r2.t, r3.t)
    np.testing.assert_array_equal(r2.x, r3.x)
    assert r2.events == r3.events
    assert [(e.element, e.mode) for e in r1.events] == [(e.element, e.mode) for e in r2.events]
    assert max(abs(a.t - b.t) for a, b in zip(r1.events, r2.events)) < 1e-9
    k = np.searchsorted(r2.t, 2.5)
    np.testing.assert_allclose(r1.x[:, :k], r2.x[:, :k], rtol=1e-8, atol=1e-10)
    # and it matches the default-length run up to 3 s
    r0, _ = run("paper_dmmu", "lamellar")
    k = np.searchsorted(r0.t, 2.5)
    np.testing.assert_allclose(r1.x[:, :k], r0.x[:, :k], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("variant", ["lamellar", "flexible"])
def test_compiled_outputs_equal_the_vm_bit_for_bit(variant, monkeypatch):
    """With CVODES throughout, from the second run on the output and event maps and the integrators'
    right-hand side and Jacobian are compiled C: the result must not change."""
    d = build_drive(shipped("railcar_laden"), variant)
    sim = Simulator(d, method="cvodes")
    r1, r2 = sim.run(5.0), sim.run(5.0)
    assert r1.stats["compiled_outputs"] is False and r1.stats["compiled_integrators"] is False
    if shutil.which("cc"):
        assert r2.stats["compiled_outputs"] is True and r2.stats["compiled_integrators"] is True
    for k in r1.y:
        np.testing.assert_array_equal(r1.y[k], r2.y[k])
    for k in r1.energy:
        np.testing.assert_array_equal(r1.energy[k], r2.energy[k])
    assert r1.events == r2.events
    # never compiled, and without a compiler: the same numbers
    never = Simulator(d, compiled=False)
    assert [never.run(5.0).stats["compiled_outputs"] for _ in range(2)] == [False, False]
    np.testing.assert_array_equal(never.run(5.0).y["jerk"], r1.y["jerk"])  # the default method, never compiled
    one_shot = Simulator(d, adaptive=False)  # sweep samples, per-sample plants: never by default
    assert [one_shot.run(1.0).stats["compiled_outputs"] for _ in range(2)] == [False, False]
    monkeypatch.setenv("CC", "/nonexistent/cc")
    r3 = Simulator(d, compiled=True).run(5.0)
    assert r3.stats["compiled_outputs"] is False and r3.stats["compiled_integrators"] is False
    np.testing.assert_array_equal(r3.y["jerk"], r1.y["jerk"])


def test_integrator_calls_stop_at_isolated_schedule_kinks_only():
    sc = shipped("railcar_laden")
    dead = sc.hydraulics.dead_time
    ramp = PressureSchedule((0.0, 0.2, 5.0), (1e5, 1.5e5, 1e6))
    sim = Simulator(build_drive(sc, "lamellar", schedule=ramp))
    np.testing.assert_allclose(sim.kink_stops, [0.2 + dead, 5.0 + dead])
    assert Simulator(build_drive(sc, "lamellar", schedule=ramp), adaptive=False).kink_stops.size == 0
    # an optimised schedule's dense knots (every 20 ms) are integrated through, its isolated end is not
    t = np.r_[np.linspace(0.0, 3.0, 151), 4.0]
    dense = PressureSchedule(tuple(t), tuple(1e5 + 3e5 * t))
    np.testing.assert_allclose(Simulator(build_drive(sc, "lamellar", schedule=dense)).kink_stops, [4.0 + dead])
    # a kink between two output samples is integrated through (a stop there would add a sample)
    off = PressureSchedule((0.0, 0.2 + 0.4e-3 - dead, 5.0), (1e5, 1.5e5, 1e6))
    assert 0.2004 not in np.round(Simulator(build_drive(sc, "lamellar", schedule=off)).kink_stops, 6)


def test_railcar_launch_is_plausible():
    """The laden railcar launches in first gear without stalling and below the comfort limits' scale."""
    res, m = run("railcar_laden", "lamellar")
    sc = shipped("railcar_laden")
    assert m["min_engine_speed_rpm"] > sc.engine.stall_speed / RPM
    assert not m["stalled"]
    assert 0.0 < m["peak_abs_accel_m_s2"] < 2.5
    assert m["slip_energy_J"] == pytest.approx(np.trapezoid(res.y["P_slip"], res.t), rel=1e-3)
    assert 0 < m["slip_energy_J"] < sc.clutch.max_slip_energy * 2
    assert res.y["v"][-1] > 0


def test_rk4_reference_agrees_with_event_exact_result():
    """A short fixed-step RK4 run (dt = 1e-4 s) agrees on speeds to 1e-6 relative."""
    d = build_drive(shipped("paper_dmmu"), "lamellar")
    t_end = 3.0
    exact = Simulator(d).run(t_end)
    ref = Simulator(d, method="rk4", dt=1e-4).run(t_end)
    assert [(e.element, e.mode) for e in ref.events] == [(e.element, e.mode) for e in exact.events]
    assert ref.events[0].t == pytest.approx(exact.events[0].t, abs=1e-6)
    grid = np.round(np.arange(0.0, t_end + 5e-4, 1e-3), 9)
    for k in ("n1", "n2", "v"):
        ye = _on_grid(exact, k, grid)
        yr = _on_grid(ref, k, grid)
        assert np.max(np.abs(ye - yr)) <= 1e-6 * np.max(np.abs(ye)), k


def _on_grid(res, key, grid):
    """Samples of ``key`` at the grid times (first occurrence at an event time)."""
    t = np.round(res.t, 9)
    idx = np.searchsorted(t, grid)
    assert np.all(t[idx] == grid)
    return res.y[key][idx]


@pytest.mark.parametrize("gear", [2, 3])
def test_energy_balance_in_other_gears(gear):
    sc = shipped("railcar_laden")
    res = Simulator(build_drive(sc, "lamellar", gear=gear)).run(3.0)
    assert energy_balance(res)["rel_error"] <= 1e-6
    assert res.drive.gear == gear


def test_a_longer_run_reproduces_a_shorter_one():
    # the integrator calls do not depend on where the run stops, so the samples the runs share, and the
    # metrics of a common window, are the same to the last digit
    sc = shipped("railcar_laden")
    runs = [Simulator(build_drive(sc, "lamellar")).run(T) for T in (5.3, 6.0, 9.0)]
    n = len(runs[0].t)
    for r in runs[1:]:
        assert np.array_equal(r.t[:n], runs[0].t) and np.array_equal(r.y["jerk"][:n], runs[0].y["jerk"])
    ms = [compute_metrics(r) for r in runs]
    assert ms[0]["lockup_time_s"] + sc.optimization.settle_time < 5.3
    for k in ("lockup_time_s", "peak_abs_jerk_m_s3", "rms_jerk_m_s3", "passenger_rms_jerk_m_s3", "slip_energy_J"):
        assert ms[1][k] == ms[0][k] and ms[2][k] == ms[0][k], k


def test_event_location_converges_where_the_integrated_event_function_jumps():
    """Near a root the integrated event function is continuous only to the integrator's accuracy: a jump of
    1e-5 where it crosses made Newton creep by 9e-9 s per iteration (an NMPC launch: 'event location did not
    converge').  The bracket is halved when Newton stops halving it."""
    from dmu_control.sim.events import locate

    c, slope = 0.00075006541883333635, -11.59

    def g_of(H):  # the integrated g: a jump at its root and, past it, 1 % of the model's rate
        return 1e-5 + slope * (H - c) if H <= c else -1e-7 + 0.01 * slope * (H - c)

    class Mode:
        def g_and_rate(self, t, x, uh):
            return np.array([g_of(float(x[0]))]), np.array([slope])

    def step(ta, xa, H, uh, w):
        return np.array([H]), np.zeros(1)

    H, x, _ = locate(Mode(), step, 5.212, np.zeros(1), np.zeros(0), (-np.inf, np.inf), 0,
                     g_of(0.0), 0.002, g_of(0.002))
    assert abs(H - c) <= 1e-12 and x[0] == H
