"""The compiled DOP853 integrator (sim.dop853): accuracy against analytic solutions, the stiff fallback."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from dmu_control import ChainBuilder, SimSettings, Simulator
from dmu_control.core.errors import IntegratorError

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="DOP853 runs as compiled C")


def _oscillator(J: float, k: float, d: float, w0: float) -> tuple[ChainBuilder, float, float]:
    b = ChainBuilder()
    b.inertia("a", J=J, omega0=w0)
    b.spring_damper("k", "a", None, k=k, d=d)
    return b, math.sqrt(k / J - (d / (2 * J)) ** 2), d / (2 * J)


def test_a_damped_oscillator_matches_its_analytic_solution():
    """omega(t) = w0 e^(-z t) (cos(wd t) - z / wd sin(wd t)) for phi(0) = 0: 20 periods to 1e-8."""
    b, wd, z = _oscillator(J=2.0, k=2000.0, d=4.0, w0=3.0)
    sim = Simulator(b.build(), settings=SimSettings(t_end=4.0, output_step=1e-3, rtol=1e-10), compiled=True)
    res = sim.run()
    assert res.stats["method"] == "dop853" and res.stats["compiled_integrators"] is True
    t = res.t
    exact = 3.0 * np.exp(-z * t) * (np.cos(wd * t) - z / wd * np.sin(wd * t))
    assert np.max(np.abs(res.y["omega:a"] - exact)) < 1e-8 * 3.0
    # the dissipated energy: the kinetic energy lost, to the same accuracy
    phi = res.y["phi:a"]
    lost = 0.5 * 2.0 * 9.0 - (0.5 * 2.0 * res.y["omega:a"] ** 2 + 0.5 * 2000.0 * phi**2)
    assert np.max(np.abs(res.energy["D:k"] - lost)) < 1e-7 * 9.0


def test_the_compiled_runs_agree_with_cvodes_to_the_tolerance():
    """The first run (CVODES, CasADi's VM) and the compiled ones (DOP853): the same trajectory."""
    b, _, _ = _oscillator(J=0.5, k=800.0, d=0.3, w0=10.0)
    sim = Simulator(b.build(), settings=SimSettings(t_end=2.0, rtol=1e-10))
    r1, r2 = sim.run(), sim.run()
    assert (r1.stats["method"], r2.stats["method"]) == ("cvodes", "dop853")
    np.testing.assert_allclose(r2.y["omega:a"], r1.y["omega:a"], rtol=0, atol=1e-7)


def test_a_stiff_mode_is_integrated_by_cvodes_bdf():
    """Two inertias joined by a very stiff damper (a pole at -4e7 rad/s): DOP853's stiffness test hands the
    call to CVODES (BDF); the pair then turns as one body under the torque, as the analytic solution."""
    b = ChainBuilder()
    b.inertia("a", J=0.5, omega0=10.0)
    b.inertia("b", J=0.5, omega0=0.0)
    b.spring_damper("d", "a", "b", k=0.0, d=1e7)
    b.torque("m", "a", lambda bk, env: 4.0 + 0.0 * env.t)
    sim = Simulator(b.build(), settings=SimSettings(t_end=0.5, output_step=1e-3, rtol=1e-8), compiled=True)
    res = sim.run()
    assert res.stats["integrator_calls"]["cvodes"] > 0 and "cvodes" in res.stats["method"]
    t = res.t
    common = 5.0 + 4.0 * t  # momentum 5 kg m^2/s shared by 1 kg m^2, 4 N m
    late = t > 1e-3
    assert np.max(np.abs(res.y["omega:a"][late] - common[late])) < 1e-6
    assert np.max(np.abs(res.y["omega:b"][late] - common[late])) < 1e-6


def test_a_failure_of_the_fallback_names_its_cause():
    """Too stiff for either integrator: the one-line IntegratorError of CVODES, from a compiled run too."""
    b = ChainBuilder()
    b.inertia("a", J=1e-6, omega0=10.0)
    b.inertia("b", J=1e-6)
    b.spring_damper("k", "a", "b", k=1e12, d=0.0)
    sim = Simulator(b.build(), settings=SimSettings(t_end=0.5, output_step=0.25, rtol=1e-10), compiled=True)
    with pytest.raises(IntegratorError, match=r"CV_TOO_MUCH_WORK") as ei:
        sim.run()
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize(("name", "variant", "index"),
                         [("railcar_laden", "lamellar", 3), ("railcar_laden", "flexible", 5),
                          ("railcar_dhmu", "converter", 7)])
def test_a_sampled_vehicle_launches_alike_with_both_integrators(name, variant, index):
    """A vehicle of the robustness study's fleet: the first run (CVODES) and the compiled ones (DOP853) see the
    same events at the same times and the same speeds (benchmarks/sim_integrators.py runs the fleet)."""
    from dmu_control.config.scenario import load, resolve
    from dmu_control.model.powertrain import build_drive
    from dmu_control.studies.robustness import apply_sample, draw_samples

    sc = load(resolve(name))
    s = draw_samples(sc, index + 1, 0)[index]
    sim = Simulator(build_drive(apply_sample(sc, s), variant))
    r1, r2 = sim.run(8.0), sim.run(8.0)
    assert (r1.stats["method"], r2.stats["method"]) == ("cvodes", "dop853")
    assert [(e.element, e.mode) for e in r1.events] == [(e.element, e.mode) for e in r2.events]
    assert max(abs(a.t - b.t) for a, b in zip(r1.events, r2.events)) < 1e-6
    assert r1.t.shape == r2.t.shape and np.max(np.abs(r1.t - r2.t)) < 1e-6  # the grid and the event samples
    for k in ("n1", "n2", "v"):
        assert np.max(np.abs(r1.y[k] - r2.y[k])) < 1e-6 * np.max(np.abs(r1.y[k]))
