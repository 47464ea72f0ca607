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

import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
from pathlib import Path

import casadi as ca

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
    lib = compile_source(src, name, build=build)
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


def compile_source(src: str, name: str, build: bool = True) -> Path | None:
    """The shared library of the C source ``src`` (compiled once per machine, cached), or ``None``.

    Parameters
    ----------
    src : str
        C source (e.g. CasADi-generated code and a driver calling it).
    name : str
        Base name of the library.
    build : bool
        False: only a library this machine has already compiled is returned.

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
    key = _key(src)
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
