"""The collocation (CasADi's coefficients against the Lagrange basis), the decision layout and the stage order."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from dmu_control.config.scenario import load, resolve
from dmu_control.design.ocp import PressureOCP
from dmu_control.design.transcription import (
    RADAU_TAU,
    DecisionLayout,
    allocate_intervals,
    collocation,
    radau_coefficients,
)


def _lagrange(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand-built Radau IIA coefficients: derivatives and end values of the Lagrange basis through the start
    and the collocation points, and the integrals of the basis through the collocation points only."""
    tau = RADAU_TAU[d]
    C, D = np.zeros((d + 1, d + 1)), np.zeros(d + 1)
    for j in range(d + 1):
        p = np.poly1d([1.0])
        for r in range(d + 1):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        D[j] = p(1.0)
        C[j] = np.polyder(p)(tau)
    B = np.zeros(d)
    for j in range(1, d + 1):
        p = np.poly1d([1.0])
        for r in range(1, d + 1):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        P = np.polyint(p)
        B[j - 1] = P(1.0) - P(0.0)
    return C[:, 1:], D, B


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5])
def test_casadi_collocation_coefficients_equal_the_lagrange_basis(d):
    C, D, b = radau_coefficients(d)
    C0, D0, B0 = _lagrange(d)
    assert np.array_equal(C, C0)  # CasADi's derivative matrix: bit-identical to the Lagrange basis
    np.testing.assert_allclose(D, D0, rtol=1e-12, atol=1e-13)
    assert np.array_equal(b, B0)
    # the Radau weights sum to 1 and are the last row of the Butcher matrix (stiff accuracy), to rounding
    assert b.sum() == pytest.approx(1.0, rel=1e-14)
    np.testing.assert_allclose(np.linalg.inv(C[1:, :].T)[-1], b, rtol=1e-13)
    # CasADi's own quadrature output interpolates through the start too: the Radau weights from d = 2 on
    B_casadi = np.array(ca.collocation_coeff(ca.collocation_points(d, "radau"))[2]).ravel()
    if d >= 2:
        np.testing.assert_allclose(B_casadi, b, rtol=1e-12)
    else:
        assert B_casadi[0] == pytest.approx(0.5) and b[0] == pytest.approx(1.0)


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_collocation_quadrature_is_the_radau_rule(d):
    """The cost integrals use the collocation's own weights: exact for polynomials up to degree 2d - 2
    (Radau), and a collocated quadrature state would give the same value."""
    s, u = ca.SX.sym("s", 1), ca.SX.sym("u")
    f = ca.Function("f", [s, u], [ca.vertcat(1.0 + 0 * s), ca.vertcat(s, s)])  # s = t, q = s
    G = collocation(f, d)
    tau = np.array(RADAU_TAU[d][1:])
    for m in range(2 * d - 1):
        _res, q = G(0.0, tau**m, 0.0, 1.0)
        assert float(q[0]) == pytest.approx(1.0 / (m + 1), rel=1e-12)
    # h scales the integral; the collocated dynamics ds/dt = 1 hold at these points (zero residuals)
    res, q = G(0.0, 2.0 * tau, 0.0, 2.0)
    np.testing.assert_allclose(np.array(res).ravel(), 0.0, atol=1e-12)
    if d >= 2:  # the integral of t over [0, 2] (degree 1: exact from d = 2 on)
        assert float(q[0]) == pytest.approx(2.0, rel=1e-12)


def test_intervals_are_shared_by_slip_span_with_a_minimum():
    n = allocate_intervals([40.0, 15.0, 5.0], 100)
    assert sum(n) == 100 and n[0] > n[1] > n[2] >= 12
    assert allocate_intervals([1.0, 1000.0], 24) == [3, 21]


def test_layout_pack_get_and_node_indices():
    L = DecisionLayout(nz=3, nu=1, d=2, n_sub=2, N=4, N2=2)
    assert L.n == 2 + 3 + 3 * 2 * 4 + 4 + 3 * 2 * 2 + 5
    rng = np.random.default_rng(0)
    w = rng.standard_normal(L.n)
    parts = {name: L.get(w, name) for name in L.blocks}
    assert np.array_equal(L.pack(parts), w)
    # node k >= 1 is the last collocation point of interval k - 1 (slip, then settle)
    assert np.array_equal(w[L.node(2)], L.get(w, "C1")[L.last, 1])
    assert np.array_equal(w[L.node(5)], L.get(w, "C2")[L.last, 0])
    assert np.array_equal(L.node_states("C1", 1), [L.node(k)[1] for k in range(1, 5)])
    # fatrop's stage order covers every variable; the controls are used once, the durations in every stage
    xs = np.concatenate([L.stage_state(k) for k in range(L.K + 1)])
    us = np.concatenate([L.stage_control(k) for k in range(L.K + 1)])
    assert set(np.concatenate([xs, us]).tolist()) == set(range(L.n))
    assert len(set(us.tolist())) == len(us)
    assert all(set(L.durations()) <= set(L.stage_state(k).tolist()) for k in range(L.K + 1))


@pytest.fixture(scope="module")
def fat():
    return PressureOCP(load(resolve("railcar_laden")), N=12, solver="fatrop")


def test_stage_order_gaps_and_path_rows(fat):
    od, L = fat.ordering, fat.layout
    st = od.structure
    assert st["N"] == L.K and sum(st["nx"]) + sum(st["nu"]) == len(od.idx)
    # per stage: the gap of every next-state component first, then the path constraints; all rows placed
    assert sum(st["nx"][1:]) + sum(st["ng"]) == len(od.lbg) == len(od.g_tags)
    # the stage rows once each (the N slip-energy rows are gaps), plus a gap per copied component
    assert len(od.lbg) == len(fat.transcription.lbg) + sum(st["nx"][1:]) - fat.N
    off = 0
    for k in range(L.K):
        gaps = slice(off, off + st["nx"][k + 1])
        assert np.all(od.lbg[gaps] == 0.0) and np.all(od.ubg[gaps] == 0.0)
        off += st["nx"][k + 1] + st["ng"][k]
    # the same constraint values as the block NLP at a guess, rearranged
    w = fat.initial_guess()
    g_block = np.array(ca.Function("g", [fat.stage_nlp.nlp["x"], fat.stage_nlp.nlp["p"]],
                                   [fat.stage_nlp.nlp["g"]])(w, [1.0, 0.01, 0.0])).ravel()
    g_stage = np.array(ca.Function("g", [od.nlp["x"], od.nlp["p"]], [od.nlp["g"]])(od.from_block(w),
                                                                                   [1.0, 0.01, 0.0])).ravel()
    n_copies = len(g_stage) - len(g_block)
    assert n_copies == sum(st["nx"][1:]) - fat.N
    np.testing.assert_allclose(np.sort(g_stage), np.sort(np.concatenate([g_block, np.zeros(n_copies)])),
                               rtol=1e-12, atol=1e-12)
    f_block = float(fat.stage_nlp.grad_f(w, [1.0, 0.01, 0.0])[0])
    f_stage = float(ca.Function("f", [od.nlp["x"], od.nlp["p"]], [od.nlp["f"]])(od.from_block(w), [1.0, 0.01, 0.0]))
    assert f_stage == pytest.approx(f_block, rel=1e-12)


def test_lifted_durations_are_the_same_nlp_without_a_dense_column():
    """IPOPT's layout gives each slip interval a copy of its sub-phase duration: the same constraints and cost at
    a point (plus the copies' zero rows), no dense Jacobian column, and the same optimum as the durations
    themselves."""
    from dmu_control.design.problem import N_PARAMS, Weights
    from dmu_control.design.solvers import SolverSet
    from dmu_control.design.stages import StageNLP
    from dmu_control.design.transcription import Transcription

    P = PressureOCP(load(resolve("railcar_laden")), N=24)
    tr = P.transcription
    assert P.layout.lifted and P.layout.get(P.initial_guess(), "TK").shape == (1, 24)
    flat = Transcription(P.problem, P.N, P.N2, P.d, lifted=False)
    nlp_flat = StageNLP(flat.layout.n, N_PARAMS, [s.stage for s in flat.stages], compiled=False)
    w_lift = P.initial_guess()
    w_flat = flat.guess_from_simulation(*_guess_simulation(P))
    keep = np.setdiff1d(np.arange(P.layout.n), P.layout.index("TK", 0, np.arange(P.N)))
    np.testing.assert_array_equal(w_lift[keep], w_flat)
    # every slip interval's copy is its sub-phase's duration
    T = P.layout.get(w_lift, "T")[:, 0]
    np.testing.assert_array_equal(P.layout.get(w_lift, "TK")[0], T @ (tr.A > 0))
    p = Weights().vector()
    g_lift = np.array(P.stage_nlp.jac_g(w_lift, p)[0]).ravel()
    g_flat = np.array(nlp_flat.jac_g(w_flat, p)[0]).ravel()
    np.testing.assert_allclose(np.sort(g_lift), np.sort(np.concatenate([g_flat, np.zeros(P.N)])), rtol=1e-13,
                               atol=1e-13)
    # the dense columns: each duration's in every row of its sub-phase; lifted, a copy is in the rows of its
    # interval (and two copy rows) only
    counts = [np.diff(np.array(nlp.jac_g.sparsity_out(1).colind())).max() for nlp in (nlp_flat, P.stage_nlp)]
    rows_per_interval = P.transcription.stages[0].stage.fun.size1_out(0)
    assert counts[0] > 10 * rows_per_interval and counts[1] <= rows_per_interval + 2, counts
    # the same optimum: the lifted optimum (without its copies and their rows) is one of the flat NLP, which
    # IPOPT started from it primal and dual confirms at once
    sol = P.solve(Weights())
    assert sol.success
    n_slip_rows = sum(s.stage.fun.size1_out(0) * s.stage.n for s in tr.stages[:len(tr.n_ph)])
    rows = np.r_[0:n_slip_rows, n_slip_rows + P.N:len(sol.lam_g)]
    solver = SolverSet("ipopt", nlp_flat.nlp, P.N, {"expand": False, **nlp_flat.options}, {}, {})
    r, st, _dt = solver.call("warm", {"x0": sol.w[keep], "lam_x0": sol.lam_x[keep], "lam_g0": sol.lam_g[rows],
                                      "p": p, "lbx": flat.layout.lbx, "ubx": flat.layout.ubx, "lbg": flat.lbg,
                                      "ubg": flat.ubg})
    assert st["success"] and st["iter_count"] <= 2, st["iter_count"]
    # (to the tolerances of both solves: tol 1e-8, the warm start's barrier 1e-9 and bound push 1e-8)
    assert float(r["f"][0]) == pytest.approx(sol.f, rel=1e-7)
    np.testing.assert_allclose(r["x"], sol.w[keep], atol=1e-5)  # (scaled: rates at their limit moved by the push)


def _guess_simulation(P):
    from dmu_control.design.baselines import guess_ramp

    _sched, res, t_lock = guess_ramp(P.drive, P.limits)
    return res, t_lock
