"""Piecewise-linear tables: the sum of ramps (short tables) and the interpolant (long ones) agree."""

from __future__ import annotations

import pickle

import casadi as ca
import numpy as np
import pytest

from dmu_control.model import table as table_mod
from dmu_control.model.chain import CASADI, NUMPY
from dmu_control.model.table import LONG_TABLE, Table1D


def _tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.cumsum(np.r_[0.0, np.random.default_rng(3).uniform(0.01, 0.2, n - 1)])
    y = np.sin(3 * x) + 0.1 * x
    return x, y


@pytest.mark.parametrize("extrapolate_below", [False, True])
def test_a_long_table_evaluates_as_the_sum_of_ramps(monkeypatch, extrapolate_below):
    x, y = _tables(LONG_TABLE + 40)
    long = Table1D(tuple(x), tuple(y))
    q = ca.SX.sym("q")
    e_long = long(CASADI, q, extrapolate_below)
    assert "table" in str(e_long)  # the interpolant is called from the SX graph
    f_long = ca.Function("f", [q], [e_long, ca.jacobian(e_long, q)])
    qs = np.r_[-1.0, np.linspace(x[0], x[-1], 997), x[-1] + 1.0] + 1e-7
    num_long = long(NUMPY, qs, extrapolate_below)
    monkeypatch.setattr(table_mod, "LONG_TABLE", 10**9)  # the same table as a sum of ramps
    ramps = Table1D(tuple(x), tuple(y))
    f_ramps = ca.Function("g", [q], [ramps(CASADI, q, extrapolate_below),
                                     ca.jacobian(ramps(CASADI, q, extrapolate_below), q)])
    for qv in qs:
        (a, da), (b, db) = (np.array(v).item() for v in f_long(qv)), (np.array(v).item() for v in f_ramps(qv))
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9)
        assert da == pytest.approx(db, rel=1e-6, abs=1e-6)  # the slope: what CVODES's Newton iteration uses
    np.testing.assert_allclose(num_long, ramps(NUMPY, qs, extrapolate_below), rtol=1e-9, atol=1e-9)


def test_short_tables_keep_the_sum_of_ramps():
    """Bit-identical results for the shipped (short) tables: no interpolant below LONG_TABLE breakpoints."""
    t = Table1D((0.0, 1.0, 3.0), (1.0, 5.0, 9.0))
    expr = t(CASADI, ca.SX.sym("q"))
    assert "table" not in str(expr) and "fmax" in str(expr)
    assert float(t(NUMPY, 2.0)) == 1.0 + 4.0 * 2.0 + (2.0 - 4.0) * (2.0 - 1.0)  # the ramp sum, exactly


def test_a_long_table_pickles_without_its_interpolant():
    x, y = _tables(LONG_TABLE + 1)
    t = Table1D(tuple(x), tuple(y))
    t(CASADI, ca.SX.sym("q"))
    t(NUMPY, 0.5)
    back = pickle.loads(pickle.dumps(t))
    assert back == t and not [k for k in back.__dict__ if k.startswith("_cache")]
    assert float(back(NUMPY, 0.5)) == float(t(NUMPY, 0.5))


def test_long_tables_are_validated():
    with pytest.raises(ValueError, match="strictly increasing"):
        Table1D((*range(LONG_TABLE + 5), 3.0), tuple(range(LONG_TABLE + 6)))


def test_rounded_corners_are_smooth_and_leave_the_straight_pieces():
    t = Table1D((0.0, 1.0, 3.0, 4.0), (0.0, 2.0, 3.0, 0.0), corner=0.1)
    exact = Table1D(t.x, t.y)
    # at a breakpoint the curve moves by 3 ds eps / 16 (eps = corner x the shorter segment)
    ds, eps = 0.5 - 2.0, 0.1 * 1.0
    assert t.numeric(1.0) == pytest.approx(2.0 + 3.0 * ds * eps / 16, rel=1e-12)
    # outside the blends it is the exact table, also beyond the ends
    qs = np.array([-0.5, 0.0, 0.5, 0.85, 1.15, 2.0, 2.85, 3.15, 4.0, 4.5])
    assert np.allclose(t.numeric(qs), exact.numeric(qs), rtol=0, atol=1e-12)
    # value, slope and curvature continuous; the slope is the mean of the pieces' at the breakpoint
    q = ca.SX.sym("q")
    f = t(CASADI, q)
    d1 = ca.Function("d1", [q], [ca.jacobian(f, q)])
    d2 = ca.Function("d2", [q], [ca.hessian(f, q)[0]])
    for edge in (1.0 - eps, 1.0 + eps, 3.0 - eps, 3.0 + eps):
        assert abs(float(d1(edge + 1e-9)) - float(d1(edge - 1e-9))) < 1e-6
        assert abs(float(d2(edge + 1e-9)) - float(d2(edge - 1e-9))) < 1e-6
    assert float(d1(1.0)) == pytest.approx((2.0 + 0.5) / 2, rel=1e-9)
    # numpy and CasADi evaluate the same expression
    qs = np.linspace(-0.5, 4.5, 41)
    fn = ca.Function("f", [q], [f])
    assert np.allclose([float(fn(v)) for v in qs], t.numeric(qs), rtol=0, atol=1e-12)


def test_corner_rounding_is_validated():
    with pytest.raises(ValueError, match="corner"):
        Table1D((0.0, 1.0, 2.0), (0.0, 1.0, 0.0), corner=0.8)
