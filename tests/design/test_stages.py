"""The stage-wise NLP assembly: its derivatives equal CasADi's own of the same NLP, compiled or not."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from dmu_control.config.scenario import load, resolve
from dmu_control.design import ocp as O
from dmu_control.design.stages import Stage, StageNLP


def _reference_derivatives(nlp: StageNLP):
    ref = nlp.reference()
    x, p = ref["x"], ref["p"]
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", ref["g"].shape[0])
    grad = ca.Function("ref_grad", [x, p], [ref["f"], ca.gradient(ref["f"], x)])
    jac = ca.Function("ref_jac", [x, p], [ref["g"], ca.jacobian(ref["g"], x)])
    hess = ca.Function("ref_hess", [x, p, lf, lg], [ca.triu(ca.hessian(lf * ref["f"] + ca.dot(lg, ref["g"]), x)[0])])
    return grad, jac, hess


def _compare(nlp: StageNLP, xs: list[np.ndarray], p: np.ndarray, rng: np.random.Generator) -> None:
    grad, jac, hess = _reference_derivatives(nlp)
    for x in xs:
        lam = rng.standard_normal(nlp.ng)
        f0, g0 = grad(x, p)
        f1, g1 = nlp.grad_f(x, p)
        assert float(f1) == pytest.approx(float(f0), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(np.array(g1), np.array(g0), rtol=1e-10, atol=1e-10)
        c0, J0 = jac(x, p)
        c1, J1 = nlp.jac_g(x, p)
        np.testing.assert_allclose(np.array(c1), np.array(c0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(ca.densify(J1)), np.array(ca.densify(J0)), rtol=1e-10, atol=1e-10)
        H0 = np.array(ca.densify(hess(x, p, 0.7, lam)))
        H1 = np.array(ca.densify(nlp.hess_lag(x, p, 0.7, lam)))
        assert np.allclose(np.tril(H1, -1), 0.0)  # the upper triangle, as nlpsol's own nlp_hess_l
        np.testing.assert_allclose(H1, H0, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(H0).max()))


def test_toy_stages_sharing_variables():
    # two stage types on a chain x0 - x1 - x2 - x3: overlapping Hessian entries must add up
    v, c, p = ca.SX.sym("v", 2), ca.SX.sym("c", 1), ca.SX.sym("p", 1)
    link = ca.Function("link", [v, c, p], [ca.vertcat(v[1] - v[0] ** 2 * c[0]), p[0] * ca.sin(v[0] * v[1])])
    w, c0 = ca.SX.sym("w", 1), ca.SX.sym("c0", 0)
    end = ca.Function("end", [w, c0, p], [ca.vertcat(w[0] ** 3), (w[0] - 1.0) ** 2])
    stages = [Stage("link", link, np.array([[0, 1, 2], [1, 2, 3]]), np.array([[1.0, 2.0, 0.5]])),
              Stage("end", end, np.array([[3]]), np.zeros((0, 1)))]
    rng = np.random.default_rng(1)
    for compiled in (False, True):
        nlp = StageNLP(4, 1, stages, compiled=compiled)
        assert nlp.ng == 4
        _compare(nlp, [rng.standard_normal(4) for _ in range(3)], np.array([1.3]), rng)


def test_repeated_indices_in_an_instance_are_rejected():
    v, c, p = ca.SX.sym("v", 2), ca.SX.sym("c", 0), ca.SX.sym("p", 0)
    F = ca.Function("s", [v, c, p], [v[0] - v[1], v[0] * v[1]])
    with pytest.raises(ValueError, match="repeated"):
        StageNLP(2, 0, [Stage("s", F, np.array([[0], [0]]), np.zeros((0, 1)))])


@pytest.mark.parametrize("compiled", [False, True])
def test_pressure_ocp_derivatives_equal_casadis(compiled):
    sc = load(resolve("railcar_laden"))
    P = O.PressureOCP(sc, N=12, compiled=compiled)
    rng = np.random.default_rng(5)
    g = P.initial_guess()
    xs = [g, np.clip(g * (1 + 0.05 * rng.standard_normal(g.size)), P.layout.lbx, P.layout.ubx)]
    _compare(P.stage_nlp, xs, np.array([1.0, 0.01, 0.2]), rng)


def test_compiled_and_vm_ocp_reach_the_same_optimum():
    sc = load(resolve("railcar_laden"))
    w = O.weights_of(sc)
    r = [O.PressureOCP(sc, N=30, compiled=c).solve(w) for c in (False, True)]
    # the default uses the library now cached, without a compiler run
    assert O.PressureOCP(sc, N=30).stage_nlp.compiled
    assert r[0].success and r[1].success
    assert r[1].f == pytest.approx(r[0].f, rel=1e-9)
    assert r[1].iterations == r[0].iterations
