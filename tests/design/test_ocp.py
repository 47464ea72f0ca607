"""The optimal pressure schedule: optimality vs the best ramp, replay validation, refinement, warm start,
infeasible designs and the optimize CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dmu_control import build_drive
from dmu_control.cli import main
from dmu_control.config.scenario import load, resolve
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.units import BAR, RPM
from dmu_control.design import ocp as O
from dmu_control.design.baselines import best_ramp
from dmu_control.design.limits import evaluate_at_rest
from dmu_control.design.problem import ROW, state_bound
from dmu_control.model.chain import NUMPY
from dmu_control.model.schedule import read_csv
from dmu_control.studies.compare import run_case


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


@pytest.fixture(scope="module")
def ramp(laden):
    return best_ramp(laden)


@pytest.fixture(scope="module")
def optimum(laden, ramp):
    # "at no more slip energy": the ramp's slip energy caps the optimum's
    return O.optimize_schedule(laden, energy_limit=ramp.metrics["slip_energy_J"])


def test_optimum_halves_the_best_ramps_peak_jerk_at_no_more_slip_energy(optimum, ramp):
    rep, rm = optimum.replay, ramp.metrics_summary
    assert rep["peak_abs_jerk_m_s3"] <= 0.5 * rm["peak_abs_jerk_m_s3"]
    assert rep["slip_energy_J"] <= rm["slip_energy_J"] * (1 + 1e-6)
    assert rep["accel_step_at_lockup_m_s2"] <= 0.05


def test_all_constraints_hold_in_the_replay(optimum, laden):
    full, res = optimum.replay_full, optimum.result
    o = laden.optimization
    assert optimum.validation["ok"], optimum.validation["failures"]
    assert full["lockup_time_s"] <= o.t_max + optimum.validation["interval_s"]
    assert full["min_engine_speed_rpm"] >= (laden.engine.stall_speed + o.stall_margin) / RPM - 1.0
    assert full["adhesion_utilisation"] <= 1.0 + 1e-3
    assert full["slip_energy_J"] <= O.slip_energy_limit(laden) * (1 + 1e-6)
    assert np.all(res.y["v"] >= -1e-9)
    assert np.all(res.y["p_cmd"] <= laden.clutch.max_pressure * (1 + 1e-9))
    assert np.all(res.y["p_cmd"] >= 0.0)
    # pressure rate within the valve limit (piecewise linear schedule: slopes between knots)
    s = optimum.schedule
    slopes = np.diff(s.p_pa) / np.diff(s.t_s)
    assert np.max(np.abs(slopes)) <= laden.clutch.max_pressure_rate * (1 + 1e-6)
    # the clutch locks up once and stays stuck
    clutch_events = [e for e in res.events if e.element == "clutch"]
    assert [e.mode for e in clutch_events] == ["stuck"]
    # the held command covers the peak full-load torque with the margin
    assert s.p_pa[-1] >= O.hold_pressure(res.drive) * (1 - 1e-9)


def test_prediction_agrees_with_the_replay(optimum):
    pred, rep = optimum.metrics, optimum.replay
    assert abs(rep["slip_energy_J"] - pred["slip_energy_J"]) <= 0.02 * pred["slip_energy_J"]
    assert abs(rep["engagement_time_s"] - pred["engagement_time_s"]) <= pred["max_interval_s"]
    # jerk is exact from the dynamics in both: node values agree with the replay's peak
    assert rep["peak_abs_jerk_m_s3"] == pytest.approx(pred["peak_abs_jerk_m_s3"], rel=0.05)
    # no lurch at lock-up: equal accelerations in the OCP, and a negligible step in the replay
    assert pred["accel_step_at_lockup_m_s2"] < 1e-6


def test_replay_mismatch_fails_loudly(laden, monkeypatch):
    P = O.PressureOCP(laden, N=40)
    sol = P.solve(O.Weights())
    assert sol.success
    real = O.replay

    def wrong(sc, gear, schedule, t_end):  # a valve that delivers 10 % less pressure than commanded
        return real(sc, gear, type(schedule)(schedule.t_s, tuple(0.9 * p for p in schedule.p_pa)), t_end)

    monkeypatch.setattr(O, "replay", wrong)
    with pytest.raises(O.ReplayMismatch, match="replay does not confirm"):
        O.finish(P, sol, O.Weights())


def test_refining_N_changes_the_cost_little(laden):
    c = {}
    for n in (50, 100):
        c[n] = O.optimize_schedule(laden, N=n).stats["cost"]
    assert abs(c[100] - c[50]) <= 0.01 * c[100]


def test_refining_N_100_to_400_changes_the_cost_below_one_percent(laden):
    c = {n: O.optimize_schedule(laden, N=n).stats["cost"] for n in (100, 400)}
    assert abs(c[400] - c[100]) <= 0.01 * c[100]


def test_warm_start_after_a_mass_change(laden):
    P = O.PressureOCP(laden, N=50)
    cold = P.solve(O.Weights())
    again = P.solve(O.Weights(), cold.w, cold.lam_x, cold.lam_g)
    assert again.iterations <= 5 and again.f == pytest.approx(cold.f, rel=1e-6)
    heavier = dataclasses.replace(laden, vehicle=dataclasses.replace(laden.vehicle, mass=1.05 * laden.vehicle.mass))
    P2 = O.PressureOCP(heavier, N=50)
    warm = P2.solve(O.Weights(), cold.w, cold.lam_x, cold.lam_g)
    cold2 = P2.solve(O.Weights())
    assert warm.usable and cold2.usable
    assert warm.warm and warm.iterations < cold2.iterations and warm.iterations <= 10
    # the problem has several local optima (engine lugging near the full-load curve or not); the warm start
    # stays in the basin of the previous optimum, which need not be the cold start's
    assert warm.f == pytest.approx(cold2.f, rel=0.15)
    # same basin, more mass to bring to engine speed: more slip energy (physics, not only numerics)
    e = [P.cost_terms(cold.w)["slip_energy_J"], P2.cost_terms(warm.w)["slip_energy_J"]]
    assert e[1] > e[0]


@pytest.mark.parametrize("noise", [1e-12, 1e-6, 1e-2])
def test_optimum_does_not_depend_on_small_changes_of_the_seed(laden, noise):
    # Before the mu table was evaluated piece by piece per sub-phase, last-bit changes of the seeding ramp
    # sent IPOPT to another local optimum or into restoration failure.
    P = O.PressureOCP(laden, N=50)
    g = P.initial_guess()
    ref = P.solve(O.Weights(), g)
    rng = np.random.default_rng(7)
    r = P.solve(O.Weights(), np.clip(g * (1 + noise * rng.standard_normal(g.size)), P.layout.lbx, P.layout.ubx))
    assert ref.success and r.success
    # rel 1e-2, not 1e-7: with the carbody, the drag map and the dead time the problem has neighbouring
    # local optima 0.3 % apart, and a 1e-12 change of the seed can land in the other one (measured:
    # 1.6142 vs 1.6088); a change of basin of the old kind (restoration failure, another lugging regime)
    # still fails this
    assert r.f == pytest.approx(ref.f, rel=1e-2)
    # (the coordinated problem, two commands and the governor kept in its linear range, takes 55-70
    # iterations from the ramp at N = 50, up to ~110 with the carbody and dead time, measured; the
    # pressure-only one 11 before the governor rows)
    assert r.iterations <= 150


def test_collocation_degree_2_and_3_agree(laden):
    # degree 2 is the default for speed; the cost changes by well under the N-refinement tolerance (1 %).
    # Measured at N = 50: 0.10 % without the settle window's capacity reserve, 0.24 % with it (it binds at
    # degree 2's one inner point, not at degree 3's two)
    c = {}
    for deg in (2, 3):
        sc = dataclasses.replace(laden, optimization=dataclasses.replace(laden.optimization, collocation_degree=deg))
        P = O.PressureOCP(sc, N=50)
        r = P.solve(O.Weights())
        assert r.success and P.d == deg
        c[deg] = r.f
    assert abs(c[2] - c[3]) <= 4e-3 * c[3]


def test_breakaway_pressure_balances_the_rolling_resistance(laden):
    d = build_drive(laden, "lamellar")
    p0 = O.breakaway_pressure(d)
    ev = evaluate_at_rest(d, p0)
    # clutch torque = Davis A at the wheel, reflected through the gear; the car just does not accelerate
    assert float(d.outputs(NUMPY, ev)["a"]) == pytest.approx(0.0, abs=1e-9)
    assert float(ev["torque"][d.names["clutch"]]) == pytest.approx(laden.vehicle.davis_a * laden.vehicle.wheel_radius
                                                          / d.i_t, rel=1e-6)
    assert laden.clutch.kiss_pressure < p0 < laden.clutch.kiss_pressure + 0.2 * BAR


def test_an_active_thermal_limit_keeps_its_reserve_and_the_replay_stays_within_it(optimum, laden):
    """The optimum keeps ``energy_reserve`` (1 %) of an active thermal limit for the replay's difference
    (before, a sampled car's optimum sat on the limit and its replay ended 0.3 % above it); an explicit
    ``energy_limit`` (a baseline's energy, a Pareto bound) stays exact."""
    free = optimum.metrics["slip_energy_J"]
    cap = 0.97 * free  # binds: the free optimum dissipates more
    hot = dataclasses.replace(laden, clutch=dataclasses.replace(laden.clutch, max_slip_energy=cap))
    assert O.slip_energy_limit(hot) == cap
    o = O.optimize_schedule(hot)
    e_pred, e_rep = o.metrics["slip_energy_J"], o.replay["slip_energy_J"]
    assert e_pred == pytest.approx(0.99 * cap, rel=1e-4)  # active, with the reserve
    assert e_rep <= cap
    assert o.validation["ok"], o.validation["failures"]


def test_infeasible_design_names_the_limit(laden):
    with pytest.raises(InfeasibleDesign, match="t_max"):
        O.optimize_schedule(laden, N=50, t_max=1.0)


def test_cli_infeasible_exit_3_writes_nothing(tmp_path, capsys):
    out = tmp_path / "opt"
    rc = main(["optimize", "railcar_laden", "--t-max", "1.0", "--N", "50", "--no-baseline", "--out", str(out),
               "--quiet"])
    assert rc == 3
    err = capsys.readouterr().err.strip().splitlines()
    # the advice is verified before it is printed: an optimisation at the advised t_max was replay-confirmed
    assert len(err) == 1 and "verified: t_max = " in err[0] and "--t-max" in err[0]
    assert not out.exists()


def test_cli_optimize_exports_a_schedule_simulate_reproduces(tmp_path):
    out = tmp_path / "opt"
    rc = main(["optimize", "railcar_laden", "--N", "40", "--w-energy", "0.02", "--no-baseline", "--out", str(out),
               "--quiet"])
    assert rc == 0
    doc = json.loads((out / "schedule.json").read_text())
    for k in ("status", "solver", "N", "iterations", "solve_time_s", "engagement_time_s", "slip_energy_J",
              "peak_abs_jerk_m_s3", "rms_jerk_m_s3", "accel_step_at_lockup_m_s2", "replay", "baseline_ramp",
              "weights", "active_constraints", "scenario_hash", "versions", "solver_options"):
        assert k in doc
    assert doc["N"] == 40 and doc["weights"]["w_energy"] == 0.02 and doc["solver_options"] == {}
    sc = load(resolve("railcar_laden"))
    lim = doc["limits"]
    assert lim["min_engine_speed_rpm"] == pytest.approx((sc.engine.stall_speed + sc.optimization.stall_margin) / RPM)
    assert lim["max_pressure_rate_bar_s"] == pytest.approx(sc.clutch.max_pressure_rate / BAR)
    for f in ("schedule.csv", "trajectory.csv", "pressure.png", "speeds.svg", "jerk.png", "slip_power.png"):
        assert (out / f).is_file()
    sched = read_csv(out / "schedule.csv")
    assert sched.p_pa[0] == pytest.approx(doc["limits"]["breakaway_pressure_bar"] * BAR, rel=1e-6)
    # one window per metric: simulate --pressure (its default t_end covers the schedule) and a comparison
    # case of the same schedule (a longer run) agree with schedule.json's replay to 1e-6
    sim = tmp_path / "sim"
    assert main(["simulate", "railcar_laden", "--pressure", str(out / "schedule.csv"), "--out", str(sim),
                 "--quiet"]) == 0
    m = json.loads((sim / "metrics.json").read_text())
    case = run_case(sc, "lamellar_optimal", sc.gearbox.gear, sched, 12.0).metrics
    keys = ("engagement_time_s", "slip_energy_J", "peak_abs_jerk_m_s3", "rms_jerk_m_s3",
            "passenger_peak_abs_jerk_m_s3", "passenger_rms_jerk_m_s3", "accel_step_at_lockup_m_s2",
            "min_engine_speed_rpm")
    for k in keys:
        got = "lockup_time_s" if k == "engagement_time_s" else k
        assert m[got] == pytest.approx(doc["replay"][k], rel=1e-6), k
        assert case[got] == pytest.approx(doc["replay"][k], rel=1e-6), k
    assert m["jerk_window_end_s"] == pytest.approx(m["lockup_time_s"] + doc["limits"]["settle_time_s"])


@pytest.mark.xfail(strict=True, reason="with the governor kept in its linear range (torque-reserve rows) fatrop "
                   "ends in another local optimum (cost 2.2286 vs IPOPT's 2.1949 at N = 50, measured); IPOPT is "
                   "the default")
def test_fatrop_solves_the_stage_wise_nlp_to_the_same_optimum(laden):
    # the stage-wise reordering (sub-phase durations as states copied stage to stage) is the same problem
    sc = dataclasses.replace(laden, optimization=dataclasses.replace(laden.optimization, coordinate_engine=False))
    ref = O.PressureOCP(sc, N=50)
    fat = O.PressureOCP(sc, N=50, solver="fatrop")
    g = ref.initial_guess()
    r_ref, r_fat = ref.solve(O.Weights(), g), fat.solve(O.Weights(), g)
    assert r_fat.success and r_fat.status == "Solve_Succeeded"
    assert r_fat.f == pytest.approx(r_ref.f, rel=1e-6)
    np.testing.assert_allclose(fat.unpack(r_fat.w)["T_phases"], ref.unpack(r_ref.w)["T_phases"], rtol=1e-4)
    # the block <-> stage maps are inverse on the block variables
    assert np.array_equal(fat.ordering.to_block(fat.ordering.from_block(r_ref.w)), r_ref.w)
    assert ref.ordering is None
    # a primal re-start after a 5 % mass change converges in a few iterations (fatrop's interface takes no
    # multipliers; the node limits are on the stage states, as fatrop needs to converge from there)
    heavier = dataclasses.replace(laden, vehicle=dataclasses.replace(laden.vehicle, mass=1.05 * laden.vehicle.mass))
    warm = O.PressureOCP(heavier, N=50, solver="fatrop").solve(O.Weights(), r_fat.w, r_fat.lam_x, r_fat.lam_g)
    assert warm.success and warm.warm and warm.iterations <= 10


def test_cli_optimize_with_fatrop(tmp_path):
    out = tmp_path / "f"
    assert main(["optimize", "railcar_laden", "--N", "50", "--solver", "fatrop", "--no-baseline", "--out", str(out),
                 "--quiet"]) == 0
    doc = json.loads((out / "schedule.json").read_text())
    assert doc["solver"] == "fatrop" and doc["status"] == "Solve_Succeeded" and doc["replay"]


def test_speed_limits_are_state_bounds_equal_to_the_rows_they_replace(laden):
    # engine speed and vehicle speed are multiples of one state: their node limits are variable bounds
    P = O.PressureOCP(laden, N=20)
    prob, co = P.problem, P.problem.coords
    assert set(prob.node_bounds) == {"v", "w_engine"} and set(prob.node_bounds_settle) == {"w_engine"}
    rng = np.random.default_rng(3)
    for ph in prob.slip_phases:
        for row, (j, c) in prob.node_bounds.items():
            for _ in range(3):
                s = rng.standard_normal(co.nz) * co.scale
                y = float(np.array(ph.out(s, 0.3)).ravel()[ROW[row]])
                assert y == pytest.approx(c * s[j], rel=1e-12)
    # the bound sits on every node after the start (the last collocation point of each interval)
    j, c = prob.node_bounds["w_engine"]
    nodes = P.layout.node_states("C1", j)
    assert len(nodes) == P.N
    assert np.allclose(P.layout.lbx[nodes] * co.scale[j] * c, O.min_engine_speed(laden))
    assert all(np.isin(nodes, P.layout.node(k)).any() for k in range(1, P.N + 1))
    # a linear output of two states (slip) or a nonlinear one (adhesion) stays a constraint row
    assert state_bound(prob.slip_phases[0].out, "slip") is None
    assert state_bound(prob.slip_phases[0].out, "adhesion") is None


def test_the_engine_limits_are_reported_active_where_they_bind(laden):
    # a short engagement needs the engine's full torque: the governor's reserve binds, and the
    # engine-speed request sits on its bounds (idle while the clutch slips most, to save slip energy)
    P = O.PressureOCP(laden, N=50, t_max=3.0)
    r = O.optimize_schedule(laden, N=50, t_max=3.0, ocp=P)
    active = r.active_constraints
    assert "engine torque reserve (governor below full load)" in active
    assert "idle <= n_set <= rated" in active
    # the engine never runs below stall + margin, nor the governor on its full-load curve
    tr = r.trajectory
    assert np.min(tr["w_engine"]) >= O.min_engine_speed(laden) - 1e-6
    slip = tr["phase"] == 1
    assert np.all(tr["gov_reserve"][slip] >= -1e-3)
    # the slip energy stays far below its limit: its bound is not reported (E >= 0 at the start is no limit)
    assert P.cost_terms(r.solution.w)["slip_energy_J"] < 0.8 * P.limits.slip_energy
    assert "slip energy <= limit" not in active


@pytest.mark.parametrize("argv, key", [
    (["optimize", "railcar_laden", "--t-max", "1e9"], "--t-max"),
    (["optimize", "railcar_laden", "--N", "100000"], "--N"),
    (["pareto", "railcar_laden", "--points", "100000"], "--points"),
])
def test_oversized_optimisations_are_refused_before_any_work(tmp_path, capsys, argv, key):
    import time

    t0 = time.perf_counter()
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert time.perf_counter() - t0 < 5.0
    assert key in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_oversized_problems_are_refused_by_the_api_and_the_scenario(laden, tmp_path):
    from dmu_control.core.errors import InputError, ScenarioError

    with pytest.raises(InputError, match="t_max"):
        O.PressureOCP(laden, t_max=1e9)
    with pytest.raises(InputError, match="intervals"):
        O.PressureOCP(laden, N=10**6)
    text = resolve("railcar_laden").read_text().replace("t_max = ", "t_max = 1e9 #", 1)
    bad = tmp_path / "big.toml"
    bad.write_text(text)
    with pytest.raises(ScenarioError, match=r"optimization\.t_max"):
        load(bad)


@pytest.fixture(scope="module")
def filled(laden):
    """railcar_laden with a fill phase (an empty piston at the start) and its optimum."""
    sc = dataclasses.replace(laden, hydraulics=dataclasses.replace(laden.hydraulics, fill_time=0.12,
                                                                   fill_pressure=4e5))
    return sc, O.optimize_schedule(sc, N=40)


def test_with_a_fill_phase_the_approach_is_the_analytic_lag_of_a_ramp_from_the_kiss_point(filled):
    from dmu_control.design.limits import engagement_limits

    sc, _ = filled
    drive = build_drive(sc, "lamellar")
    lim = engagement_limits(drive)
    ap = lim.approach
    h, pk = sc.hydraulics, sc.clutch.kiss_pressure
    # after the fill pulse the chamber is at the kiss point; the command ramps at the approach rate from it,
    # so the first-order lag gives p = pk + r (t - tau (1 - exp(-t / tau))), t from the pulse's end
    t = ap.time - h.dead_time - h.fill_time
    tau = h.time_constant
    p = pk + ap.rate * (t - tau * (1.0 - np.exp(-t / tau)))
    i = 2 * drive.chain.n_clusters + [a.name for a in drive.chain.aux].index("p_clutch")
    assert ap.state[i] == pytest.approx(p, rel=1e-6)
    # the car breaks away when the chamber reaches (about) the break-away pressure; the clutch slipped meanwhile
    assert ap.state[i] == pytest.approx(lim.breakaway_pressure, rel=0.02)
    assert ap.slip_energy > 1.0 and ap.command == pytest.approx(pk + ap.rate * t)
    assert lim.start_time == ap.time and lim.slip_time_max == pytest.approx(lim.t_max - ap.time)


def test_with_a_fill_phase_the_schedule_starts_at_the_command_and_the_replay_confirms_it(filled):
    sc, r = filled
    h, pk = sc.hydraulics, sc.clutch.kiss_pressure
    s = r.schedule
    assert s.t_s[0] == 0.0 and s.p_pa[0] == pytest.approx(pk)  # from the command (hidden by the pulse), not p0
    assert r.validation["ok"], r.validation["failures"]
    # the approach's slip energy is in the prediction: the replay (from the empty piston) agrees to < 2 J
    assert r.limits.approach.slip_energy > 10.0
    assert abs(r.replay_full["slip_energy_J"] - r.metrics["slip_energy_J"]) < 2.0
    # the engagement counts from the command: after the approach, and the replay locks up within an interval
    assert r.metrics["engagement_time_s"] > r.limits.approach.time > h.dead_time + h.fill_time


def test_optimize_writes_the_optimum_when_no_linear_ramp_meets_the_limits(tmp_path, monkeypatch):
    """On a 2 % grade every linear ramp of the grid lugs the engine below its stall margin, while the optimum
    (its engine-speed request raised) launches within the limits: the optimum is written, exit 0, and the
    missing baseline is null with its reason (it was an exit 3 after a confirmed optimum)."""
    from dmu_control.design import baselines as B

    text = (resolve("railcar_laden")).read_text()
    assert "\ngrade = 0.0" in text
    f = tmp_path / "grade.toml"
    f.write_text(text.replace("\ngrade = 0.0", "\ngrade = 0.02"))
    real = B.best_ramp
    monkeypatch.setattr(B, "best_ramp",  # a coarser grid: the same verdict, in 6 simulations instead of 56
                        lambda sc, gear=None, *, t_max=None: real(sc, gear, t_max=t_max, rates=3, offsets=(0.0, 0.5e5)))
    with pytest.raises(InfeasibleDesign, match="no linear ramp of the grid"):
        B.best_ramp(load(f), None)
    out = tmp_path / "o"
    assert main(["optimize", str(f), "--N", "60", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "schedule.json").read_text())
    assert doc["baseline_ramp"] is None and "no linear ramp of the grid" in doc["baseline_ramp_note"]
    assert doc["validation"]["ok"] and doc["replay"]["min_engine_speed_rpm"] >= doc["limits"]["min_engine_speed_rpm"]
