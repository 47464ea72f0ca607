"""Compiled evaluation of CasADi functions: generated C, the system C compiler, a disk cache.

CasADi's virtual machine evaluates an expression graph at about 2 ns per
instruction; the same graph as compiled C runs several times faster.  For
functions evaluated on thousands of samples per simulation (the outputs and
event functions of a mode) that is most of the post-processing time, so a
:class:`~dmu_control.sim.simulate.Simulator` that is run repeatedly compiles them,
as Modelica tools and Simscape's accelerator mode compile a model.

The compiled library is cached under ``$DMU_CONTROL_CACHE`` (default
``$XDG_CACHE_HOME/dmu-control`` or ``~/.cache/dmu-control``), keyed by a hash
of the generated source, the CasADi version, the platform and the compiler
command, so an identical function is compiled once per machine.  Without a
working compiler (``$CC``, default ``cc``), or with ``DMU_CONTROL_COMPILE=0``,
:func:`compile_function` returns ``None`` and callers keep CasADi's own
evaluation: compiling is an optimisation, never a requirement.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.core.output import atomic_file

log = logging.getLogger(__name__)

#: Flags: no fast-math and no FMA contraction, so the compiled code rounds as CasADi's VM does;
#: ``-fno-semantic-interposition`` lets the compiler inline CasADi's helpers (``casadi_sq``, ...) that
#: the generated code exports (measured: a third of a right-hand side's time was those calls).
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-semantic-interposition")

_loaded: dict[str, list[ca.Function]] = {}
_failed: set[str] = set()


def enabled() -> bool:
    """Whether compiling is allowed (``DMU_CONTROL_COMPILE`` not set to 0/false/no/off)."""
    return os.environ.get("DMU_CONTROL_COMPILE", "1").strip().lower() not in ("0", "false", "no", "off")


def cache_dir() -> Path:
    """The directory of compiled libraries (created on demand)."""
    env = os.environ.get("DMU_CONTROL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dmu-control"


def _compiler() -> list[str] | None:
    cmd = shlex.split(os.environ.get("CC", "cc"))
    if not cmd or shutil.which(cmd[0]) is None:
        return None
    return cmd


def compile_function(F: ca.Function) -> ca.Function | None:
    """``F`` as a compiled external function, or ``None`` where that is not possible.

    The same as ``compile_functions([F], F.name())[0]``.

    Parameters
    ----------
    F : casadi.Function
        A function that CasADi can generate C code for (SX or MX without
        external calls).

    Returns
    -------
    casadi.Function or None
        A function with the same name, inputs and outputs, evaluating compiled
        code; ``None`` when compiling is disabled, no compiler is found or the
        compiler fails (logged at debug level once per source).
    """
    out = compile_functions([F], F.name())
    return None if out is None else out[0]


def compile_functions(Fs: list[ca.Function], name: str, build: bool = True) -> list[ca.Function] | None:
    """Functions ``Fs`` compiled into one library (one compiler run), or ``None``.

    Parameters
    ----------
    Fs : list of casadi.Function
        Functions with distinct names that CasADi can generate C code for.
    name : str
        Base name of the library.
    build : bool
        False: only a library this machine has already compiled (cached) is used; ``None`` instead of
        running the compiler (for a function evaluated too few times to repay a compiler run).

    Returns
    -------
    list of casadi.Function or None
        The compiled functions in the order of ``Fs`` (same names, inputs
        and outputs), or ``None`` as for :func:`compile_function`.
    """
    if not enabled() or _compiler() is None:
        return None
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for F in Fs:
        cg.add(F)
    src = cg.dump()
    key = _key(src)
    if key in _loaded:
        return _loaded[key]
    lib = compile_source(src, name, build=build, key=key)
    if lib is None:
        return None
    try:
        G = [ca.external(F.name(), str(lib)) for F in Fs]
    except RuntimeError as exc:  # a cached library that does not load: not kept for the next run
        log.debug("loading %s failed (%s); CasADi's VM evaluates it", lib, exc)
        _failed.add(key)
        lib.unlink(missing_ok=True)
        return None
    _loaded[key] = G
    return G


def _key(src: str) -> str:
    """The cache key of a source: it, the CasADi version, the platform, the compiler and its flags."""
    cc = _compiler() or []
    return hashlib.sha256("\0".join([src, ca.__version__, platform.machine(), platform.system(),
                                     " ".join(cc), " ".join(CFLAGS)]).encode()).hexdigest()[:24]


def compile_source(src: str, name: str, build: bool = True, key: str | None = None) -> Path | None:
    """The shared library of the C source ``src`` (compiled once per machine, cached), or ``None``.

    Parameters
    ----------
    src : str
        C source (e.g. CasADi-generated code and a driver calling it).
    name : str
        Base name of the library.
    build : bool
        False: only a library this machine has already compiled is returned.
    key : str, optional
        The source's cache key if the caller has it already (:func:`_key`).

    Returns
    -------
    pathlib.Path or None
        The library; ``None`` when compiling is disabled, no compiler is found
        or the compiler fails (logged at debug level once per source).
    """
    if not enabled():
        return None
    cc = _compiler()
    if cc is None:
        return None
    key = key or _key(src)
    if key in _failed:
        return None
    lib = cache_dir() / f"{name}_{key}.so"
    if lib.exists():
        return lib
    if not build:
        return None
    try:
        # atomic: a concurrent process sees no half-written library
        with atomic_file(lib) as out:
            c_file = out.parent / f"{name}.c"  # scratch, removed with the temporary folder
            c_file.write_text(src)
            proc = subprocess.run([*cc, *CFLAGS, str(c_file), "-o", str(out), "-lm"],
                                  capture_output=True, text=True, timeout=120, check=False)
            if proc.returncode != 0:
                raise OSError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "compiler failed")
    except (OSError, subprocess.SubprocessError) as exc:
        log.debug("compiling %s failed (%s); CasADi's VM evaluates it", name, exc)
        _failed.add(key)
        return None
    return lib


#: A loop over the samples around one generated function: input ``i`` of sample ``k`` at
#: ``ins[i] + k * lds[i]``, the output at ``out + k * ldo`` (``dmu_`` names: the function's own name,
#: e.g. ``out``, must not be shadowed).
_LOOP = r"""
CASADI_SYMBOL_EXPORT int dmu_loop(const double** dmu_ins, const long long* dmu_lds, double* dmu_out,
                                  long long dmu_ldo, long long dmu_n) {
  const casadi_real* dmu_arg[@SZ_ARG@];
  casadi_real* dmu_res[@SZ_RES@];
  casadi_int dmu_iw[@SZ_IW@];
  casadi_real dmu_w[@SZ_W@];
  long long dmu_i, dmu_k;
  for (dmu_k = 0; dmu_k < dmu_n; ++dmu_k) {
    for (dmu_i = 0; dmu_i < @N_IN@; ++dmu_i)
      dmu_arg[dmu_i] = dmu_ins[dmu_i] ? dmu_ins[dmu_i] + dmu_k * dmu_lds[dmu_i] : 0;
    dmu_res[0] = dmu_out + dmu_k * dmu_ldo;
    if (@NAME@(dmu_arg, dmu_res, dmu_iw, dmu_w, 0)) return 1;
  }
  return 0;
}
"""


class SampleLoop:
    """A compiled function evaluated at ``n`` samples (the columns of its inputs) in one call.

    The generated code is CasADi's for the function itself, as in a
    ``map``: the results equal CasADi's VM to the last bit, with no block
    size to pad to and no copies of the inputs.
    """

    def __init__(self, fn: Any, n_in: int, n_out: int) -> None:
        self._fn, self.n_in, self.n_out = fn, n_in, n_out
        self._ptrs = (ctypes.c_void_p * n_in)()
        self._lds = (ctypes.c_longlong * n_in)()

    def __call__(self, *cols: np.ndarray) -> np.ndarray:
        """The output (rows) at the samples (columns of ``cols``, one array per input)."""
        n = cols[0].shape[1]
        keep = []
        for i, c in enumerate(cols):
            if c.shape[0] == 0:
                self._ptrs[i], self._lds[i] = None, 0
                continue
            if c.dtype != np.float64 or (c.shape[0] > 1 and c.strides[0] != 8):
                c = np.asfortranarray(c, dtype=np.float64)
            keep.append(c)  # a converted copy must outlive the call
            self._ptrs[i], self._lds[i] = c.ctypes.data, (c.strides[1] // 8 if n > 1 else c.shape[0])
        out = np.empty((self.n_out, n), order="F")
        if self._fn(self._ptrs, self._lds, out.ctypes.data, self.n_out, n):
            raise RuntimeError("the compiled function failed")
        return out


def compile_loop(F: ca.Function) -> SampleLoop | None:
    """``F`` (column-vector inputs, one dense column output) as a compiled :class:`SampleLoop`, or ``None``
    where compiling is not possible (as :func:`compile_function`)."""
    if F.n_out() != 1 or F.size2_out(0) != 1 or not F.sparsity_out(0).is_dense() \
            or any(F.size2_in(i) != 1 for i in range(F.n_in())):
        raise ValueError("compile_loop needs column-vector inputs and one dense column output")
    cg = ca.CodeGenerator(f"{F.name()}_loop.c", {"with_header": False})
    cg.add(F)
    loop = _LOOP
    for k, v in {"SZ_ARG": max(F.sz_arg(), 1), "SZ_RES": max(F.sz_res(), 1), "SZ_IW": max(F.sz_iw(), 1),
                 "SZ_W": max(F.sz_w(), 1), "N_IN": F.n_in(), "NAME": F.name()}.items():
        loop = loop.replace(f"@{k}@", str(v))
    fn = compiled_symbol(cg.dump() + loop, f"{F.name()}_loop", "dmu_loop",
                         [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong])
    return None if fn is None else SampleLoop(fn, F.n_in(), F.nnz_out(0))


def compiled_symbol(src: str, name: str, symbol: str, argtypes: list[Any]) -> Any:
    """The C function ``symbol`` (returning ``int``) of the library compiled from ``src``, through
    :mod:`ctypes`; ``None`` where compiling is not possible (as :func:`compile_source`)."""
    lib = compile_source(src, name)
    if lib is None:
        return None
    try:
        fn = getattr(ctypes.CDLL(str(lib)), symbol)
    except (OSError, AttributeError):  # a cached library that does not load: not kept for the next run
        lib.unlink(missing_ok=True)
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = argtypes
    return fn
