"""Compiled evaluation of CasADi functions: same numbers as the VM, a disk cache, a quiet fallback."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from dmu_control.core import compiled as compiled

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler on this machine")


def _function(name: str = "f") -> ca.Function:
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    return ca.Function(name, [x, y], [ca.vertcat(ca.sin(x[0]) * y + ca.sqrt(x[1] ** 2 + 1), ca.fmax(x[2], y) / 3,
                                                 ca.exp(-x[0] * x[1]) - ca.atan2(y, x[2]))])


@needs_cc
def test_compiled_function_equals_the_vm_bit_for_bit_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path))
    F = _function("f_exact").map(64)
    C = compiled.compile_function(F)
    assert C is not None
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(3, 64)) * 10, rng.normal(size=(1, 64))
    np.testing.assert_array_equal(np.array(C(X, Y)), np.array(F(X, Y)))
    libs = list(tmp_path.glob("*.so"))
    assert len(libs) == 1 and libs[0].name.startswith(F.name())
    # the same source again: the loaded library, no second compile
    assert compiled.compile_function(F) is C
    # a new process (empty in-memory table) loads the cached file instead of compiling
    compiled._loaded.clear()
    mtime = libs[0].stat().st_mtime_ns
    C2 = compiled.compile_function(F)
    assert C2 is not None and libs[0].stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(np.array(C2(X, Y)), np.array(F(X, Y)))


def test_no_compiler_or_disabled_means_none(tmp_path, monkeypatch):
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert compiled.compile_function(_function("f_nocc")) is None
    monkeypatch.delenv("CC")
    monkeypatch.setenv("DMU_CONTROL_COMPILE", "0")
    assert not compiled.enabled()
    assert compiled.compile_function(_function("f_off")) is None
    assert list(tmp_path.iterdir()) == []


def test_a_failing_compiler_leaves_nothing_behind(tmp_path, monkeypatch):
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # exists, always fails
    assert compiled.compile_function(_function("f_fail")) is None
    assert list(tmp_path.glob("*.so")) == [] and list(tmp_path.iterdir()) == []


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path / "c"))
    assert compiled.cache_dir() == tmp_path / "c"
    monkeypatch.delenv("DMU_CONTROL_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert compiled.cache_dir() == tmp_path / "x" / "dmu-control"


@needs_cc
def test_a_broken_cached_library_is_replaced(tmp_path, monkeypatch):
    F = _function("f_broken")
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path / "a"))
    assert compiled.compile_function(F) is not None
    (good,) = (tmp_path / "a").glob("*.so")
    # the same library name in another cache, broken (say, copied from another machine)
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path / "b"))
    (tmp_path / "b").mkdir()
    lib = tmp_path / "b" / good.name
    lib.write_bytes(b"not a shared object")
    compiled._loaded.clear()
    assert compiled.compile_function(F) is None  # falls back to the VM this time ...
    assert not lib.exists()  # ... and the next process compiles it afresh
    compiled._failed.clear()
    assert compiled.compile_function(F) is not None and lib.exists()


@needs_cc
def test_a_sample_loop_equals_the_vm_bit_for_bit_at_any_length_and_layout(tmp_path, monkeypatch):
    """compile_loop: one call over n samples; C-ordered, sliced and empty inputs; a function named like the
    loop's own variables (``out``)."""
    monkeypatch.setenv("DMU_CONTROL_CACHE", str(tmp_path))
    x, y, z = ca.SX.sym("x", 3), ca.SX.sym("y"), ca.SX.sym("z", 0)
    F = ca.Function("out", [x, y, z], [ca.vertcat(ca.sin(x[0]) * y, ca.fmax(x[2], y) / 3, ca.fmin(x[1], 0.5))])
    L = compiled.compile_loop(F)
    assert L is not None
    rng = np.random.default_rng(2)
    for n in (1, 7, 1000):
        big = rng.normal(size=(5, n)) * 10  # C order: the rows 1..3 are a strided view
        X, Y, Z = big[1:4], rng.normal(size=(1, n)), np.zeros((0, n))
        np.testing.assert_array_equal(L(X, Y, Z), np.array(F.map(n)(X, Y, Z)))
    with pytest.raises(ValueError, match="column-vector"):
        compiled.compile_loop(ca.Function("m", [x], [ca.repmat(x, 1, 2)]))
