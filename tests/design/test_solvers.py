"""Solver options: tuned defaults per start, overrides from the API and from [optimization] solver_options,
and one-line errors for options the solver does not know."""

from __future__ import annotations

import dataclasses

import pytest

from dmu_control.cli import main
from dmu_control.config.scenario import load, resolve
from dmu_control.core.errors import EXIT_BAD_INPUT, InputError, ScenarioError
from dmu_control.design.ocp import PressureOCP, Weights, optimize_schedule
from dmu_control.design.solvers import IPOPT_OPTIONS, IPOPT_WARM, solver_options


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


def _with_options(sc, opts):
    return dataclasses.replace(sc, optimization=dataclasses.replace(sc.optimization, solver_options=opts))


def test_overrides_are_merged_over_every_start():
    cold = solver_options("ipopt", "cold", 100)
    assert cold == {**IPOPT_OPTIONS, "max_wall_time": 25.0}  # a cold start that goes wrong is cut short too
    warm = solver_options("ipopt", "warm", 100, {"tol": 1e-7, "mu_init": 1e-6})
    assert warm["tol"] == 1e-7 and warm["mu_init"] == 1e-6
    assert warm["warm_start_init_point"] == IPOPT_WARM["warm_start_init_point"] and warm["max_wall_time"] == 15.0
    assert solver_options("ipopt", "robust", 100, {"max_iter": 7})["max_iter"] == 7
    assert solver_options("fatrop", "warm", 100)["mu_init"] == 1e-5
    with pytest.raises(ValueError, match="unknown NLP solver"):
        solver_options("snopt", "cold", 100)


def test_api_options_reach_ipopt(laden):
    P = PressureOCP(laden, N=30, solver_options={"max_iter": 2})
    sol = P.solve(Weights())
    assert sol.status == "Maximum_Iterations_Exceeded" and sol.iterations == 2 and not sol.success


def test_scenario_options_reach_ipopt_and_the_api_wins(laden):
    sc = _with_options(laden, {"max_iter": 2})
    assert PressureOCP(sc, N=30).solve(Weights()).iterations == 2
    sol = PressureOCP(sc, N=30, solver_options={"max_iter": 200}).solve(Weights())
    assert sol.success and sol.iterations > 2


def test_the_optimum_records_its_solver_options(laden):
    opt = optimize_schedule(laden, N=30, solver_options={"tol": 1e-9})
    assert opt.stats["solver_options"] == {"tol": 1e-9} and opt.validation["ok"]


def test_unknown_options_are_one_line_input_errors(laden):
    with pytest.raises(InputError, match="ipopt has no option 'max_itr'") as exc:
        PressureOCP(laden, N=12, solver_options={"max_itr": 5})
    assert exc.value.source == "solver_options" and exc.value.key == "max_itr"
    with pytest.raises(InputError, match="type mismatch") as exc:
        PressureOCP(_with_options(laden, {"tol": "tight"}), N=12)
    assert exc.value.source == laden.source and exc.value.key == "optimization.solver_options.tol"
    with pytest.raises(InputError, match="fatrop has no option 'bogus'"):
        PressureOCP(laden, N=12, solver="fatrop", solver_options={"bogus": 1})


def _scenario_with(tmp_path, line):
    text = resolve("railcar_laden").read_text()
    assert text.count("\n[optimization]") == 1
    path = tmp_path / "opts.toml"
    path.write_text(text.replace("\n[optimization]", f"\n[optimization]\n{line}", 1))
    return path


def test_cli_unknown_option_exits_2_with_one_line(tmp_path, capsys):
    path = _scenario_with(tmp_path, "solver_options = { max_itr = 5 }")
    out = tmp_path / "opt"
    rc = main(["optimize", str(path), "--N", "12", "--no-baseline", "--out", str(out), "--quiet"])
    assert rc == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "optimization.solver_options.max_itr" in err[0] and str(path) in err[0]
    assert not out.exists()


def test_scenario_options_must_be_a_table_of_scalars(tmp_path):
    with pytest.raises(ScenarioError, match=r"optimization\.solver_options\.max_iter"):
        load(_scenario_with(tmp_path, "solver_options = { max_iter = [1, 2] }"))
    with pytest.raises(ScenarioError, match="expected a table"):
        load(_scenario_with(tmp_path, "solver_options = 3"))
    assert load(_scenario_with(tmp_path, 'solver_options = { max_iter = 50, mu_strategy = "monotone" }')
                ).optimization.solver_options == {"max_iter": 50, "mu_strategy": "monotone"}


def test_an_option_ipopt_accepts_then_stops_on_is_named(tmp_path, capsys):
    """IPOPT takes ``linear_solver = "ma27"`` when the problem is built and stops at its start-up
    (Invalid_Option) without the HSL library: the error names the option, not only the status."""
    path = _scenario_with(tmp_path, 'solver_options = { linear_solver = "ma27" }')
    out = tmp_path / "opt"
    rc = main(["optimize", str(path), "--N", "12", "--no-baseline", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    if rc == 0:  # an HSL library is installed on this machine: nothing to name
        pytest.skip("IPOPT found MA27 here")
    assert rc == EXIT_BAD_INPUT
    assert len(err) == 1 and "optimization.solver_options.linear_solver" in err[0] and str(path) in err[0]
    assert "Invalid_Option" in err[0] and not out.exists()
