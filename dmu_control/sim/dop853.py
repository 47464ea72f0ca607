"""Dormand-Prince 8(5,3): explicit Runge-Kutta integration of one mode, with dense output, as C.

Between events a mode's right-hand side is smooth and, for the drivelines
this package models, not stiff: its fastest poles lie at a few hundred rad/s.
There an explicit method of order 8 takes few, long steps (measured on the
``railcar_laden`` start-up at ``rtol = 1e-10``: about 620 accepted steps
against CVODES's 2200), restarts at an event or a new integrator call without
building up its order again, and -- run as compiled C -- calls the
right-hand side without the per-call bookkeeping that CasADi's integrator
interface adds to each of CVODES's calls (a timer read per call, which was
about half of CVODES's time there).

The method is Hairer's DOP853 (E. Hairer, S. P. Norsett, G. Wanner, *Solving
Ordinary Differential Equations I*, 2nd ed., Springer 1993, section II.10),
with the coefficients, the error estimate (the 5th- and 3rd-order embedded
estimators), the step-size control, the initial step and the 7th-order dense
output as SciPy's :class:`scipy.integrate.DOP853` uses them, Hairer's
stiffness test (``h |lambda| > 6.1`` on 15 accepted steps; it stops a call
only once the call has cost :data:`STIFF_BUDGET` steps) and a longest step
(the caller's: the embedded estimate fails for steps far longer than the
dynamics, see :data:`dmu_control.sim.simulate.MAX_STEP_OUTPUTS`).

:func:`compiled_driver` generates one C library per mode: CasADi's code for
the mode's right-hand side (the one definition of the dynamics) and the
driver loop (:data:`_C_DRIVER`, the stages written out with their non-zero
coefficients), called through :mod:`ctypes`.  A driver returns a status
instead of raising: the integrators (:mod:`dmu_control.sim.integrators`)
then redo the call with CVODES, which also names the likely cause of a
failure.
"""

from __future__ import annotations

import ctypes
import functools
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.core.compiled import compiled_symbol

OK, STIFF, TOO_SMALL, TOO_MUCH_WORK = 0, 1, 2, 3

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
ERROR_EXPONENT = -1.0 / 8.0  # -1 / (order of the error estimator + 1)
STIFF_LIMIT, STIFF_STEPS, NONSTIFF_STEPS = 6.1, 15, 6  # Hairer's stiffness test
#: Accepted steps of a call before a positive stiffness test stops it: at the stability limit of a
#: mildly stiff mode (a driveline's torsional poles) DOP853 is still the cheaper method; it stops when
#: the limit makes it costly.
STIFF_BUDGET = 1000
MAX_STEPS = 200_000  # per call, as CVODES's max_num_steps

N_STAGES = 12


@functools.cache
def _tables() -> SimpleNamespace:
    """The coefficients: SciPy's tables of Hairer's DOP853 (imported when a driver is first generated:
    ``scipy.integrate`` costs about 0.2 s to import, which ``validate`` and ``--help`` need not pay)."""
    from scipy.integrate import DOP853

    t = SimpleNamespace(**{k: np.asarray(getattr(DOP853, k), float)
                           for k in ("A", "B", "C", "E3", "E5", "D", "A_EXTRA", "C_EXTRA")})
    # the last stage is evaluated at the end of the step: the stiffness estimate compares it with the
    # first-same-as-last evaluation there
    if not (t.C[N_STAGES - 1] == 1.0 and t.A.shape == (N_STAGES, N_STAGES) and t.D.shape == (4, 16)):
        raise RuntimeError("scipy.integrate.DOP853's tables are not the expected 12-stage ones")
    return t


def _terms(coeffs: np.ndarray, rows: str = "K") -> str:
    """The C expression ``sum_i coeffs[i] K[i][j]`` over the non-zero coefficients."""
    return " + ".join(f"{float(c)!r} * {rows}[{i}][j]" for i, c in enumerate(coeffs) if c != 0.0) or "0.0"


def _step_code() -> str:
    """C statements of one step attempt (stages, solution, error and stiffness estimates)."""
    T = _tables()
    lines = []
    for s in range(1, N_STAGES):
        lines.append(f"for (j = 0; j < DOP_N; ++j) ys[j] = y[j] + h * ({_terms(T.A[s, :s])});")
        lines.append(f"if (dop_f(t + {float(T.C[s])!r} * h, ys, p, K[{s}], arg, res, iw, w)) goto reject;")
    lines.append(f"for (j = 0; j < DOP_N; ++j) y_new[j] = y[j] + h * ({_terms(T.B)});")
    lines.append(f"if (dop_f(t + h, y_new, p, K[{N_STAGES}], arg, res, iw, w)) goto reject;")
    lines.append(f"""e5 = 0.0; e3 = 0.0; sn = 0.0; sd = 0.0;
for (j = 0; j < DOP_N; ++j) {{
  sc = atol + fmax(fabs(y[j]), fabs(y_new[j])) * rtol;
  v = ({_terms(T.E5)}) / sc; e5 += v * v;
  v = ({_terms(T.E3)}) / sc; e3 += v * v;
  v = K[{N_STAGES}][j] - K[{N_STAGES - 1}][j]; sn += v * v;
  v = y_new[j] - ys[j]; sd += v * v;
}}
err = (e5 + 0.01 * e3 > 0.0) ? fabs(h) * e5 / sqrt((e5 + 0.01 * e3) * DOP_N) : 0.0;
hl = sd > 0.0 ? fabs(h) * sqrt(sn / sd) : 0.0;""")
    return "\n      ".join(lines)


def _dense_code() -> str:
    """C statements of the dense output's three extra stages and its seven coefficient vectors."""
    T = _tables()
    lines = []
    for a, c in zip(T.A_EXTRA, T.C_EXTRA):
        s = len(lines) // 2 + N_STAGES + 1
        lines.append(f"for (j = 0; j < DOP_N; ++j) ys[j] = y[j] + h * ({_terms(a[:s])});")
        lines.append(f"if (dop_f(t + {float(c)!r} * h, ys, p, K[{s}], arg, res, iw, w)) "
                     "{ status = @TOO_SMALL@; goto done; }")
    rows = [f"F[{3 + i}][j] = h * ({_terms(T.D[i])});" for i in range(T.D.shape[0])]
    lines.append("for (j = 0; j < DOP_N; ++j) {")
    lines.append("  F[0][j] = y_new[j] - y[j]; F[1][j] = h * K[0][j] - F[0][j];")
    lines.append("  F[2][j] = 2.0 * F[0][j] - h * (K[12][j] + K[0][j]);")
    lines += ["  " + r for r in rows]
    lines.append("}")
    return "\n        ".join(lines)


#: ``fmin``/``fmax`` inlined (libm's are calls the compiler may not inline without ``-ffinite-math-only``;
#: the right-hand side's tables make a hundred of them per evaluation), with C99's treatment of NaN.
_INLINE_MINMAX = """
static inline double dmu_fmax(double x, double y) { return (x > y || y != y) ? x : y; }
static inline double dmu_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
#define fmax(x, y) dmu_fmax(x, y)
#define fmin(x, y) dmu_fmin(x, y)
"""

#: The driver: integrate from 0 over ``grid`` (increasing, > 0), the states at the grid points as the
#: columns of ``out``; ``@...@`` are filled in per mode.
_C_DRIVER = r"""
#define DOP_N @N@

static int dop_f(double t, const double* y, const double* p, double* f, const casadi_real** arg,
                 casadi_real** res, casadi_int* iw, casadi_real* w) {
  int j;
  arg[0] = &t; arg[1] = y; arg[2] = p; res[0] = f;
  if (dop_rhs(arg, res, iw, w, 0)) return 1;
  for (j = 0; j < DOP_N; ++j) if (!isfinite(f[j])) return 1;
  return 0;
}

CASADI_SYMBOL_EXPORT int dmu_dop853(const double* y0, const double* p, const double* tol, const double* grid,
                                    int ng, double* out, double* counts) {
  const casadi_real* arg[@SZ_ARG@];
  casadi_real* res[@SZ_RES@];
  casadi_int iw[@SZ_IW@];
  casadi_real w[@SZ_W@];
  double y[DOP_N], ys[DOP_N], y_new[DOP_N], K[16][DOP_N], F[7][DOP_N];
  double rtol = tol[0], atol = tol[1];
  double t = 0.0, t_new, h, h_abs, err, hl, factor, min_step, t_bound, theta, omt, v, sc, e5, e3, sn, sd;
  double d0 = 0.0, d1 = 0.0, d2 = 0.0, h0, h1;
  int k = 0, j, rejected, n_stiff = 0, n_nonstiff = 0, status = @OK@, dense;
  long n_acc = 0, n_rej = 0;
  for (j = 0; j < DOP_N; ++j) y[j] = y0[j];
  t_bound = grid[ng - 1];
  if (dop_f(t, y, p, K[0], arg, res, iw, w)) { status = @TOO_SMALL@; goto done; }
  /* Hairer's initial step (as SciPy's select_initial_step) */
  for (j = 0; j < DOP_N; ++j) {
    sc = atol + fabs(y[j]) * rtol;
    d0 += (y[j] / sc) * (y[j] / sc);
    d1 += (K[0][j] / sc) * (K[0][j] / sc);
  }
  d0 = sqrt(d0 / DOP_N); d1 = sqrt(d1 / DOP_N);
  h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
  if (h0 > t_bound) h0 = t_bound;
  for (j = 0; j < DOP_N; ++j) ys[j] = y[j] + h0 * K[0][j];
  if (dop_f(t + h0, ys, p, K[1], arg, res, iw, w)) { status = @TOO_SMALL@; goto done; }
  for (j = 0; j < DOP_N; ++j) {
    sc = atol + fabs(y[j]) * rtol;
    d2 += ((K[1][j] - K[0][j]) / sc) * ((K[1][j] - K[0][j]) / sc);
  }
  d2 = sqrt(d2 / DOP_N) / h0;
  h1 = (d1 <= 1e-15 && d2 <= 1e-15) ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / fmax(d1, d2), 1.0 / 8.0);
  h_abs = fmin(fmin(fmin(100.0 * h0, h1), t_bound), tol[2]);
  while (k < ng) {
    min_step = 10.0 * (nextafter(t, INFINITY) - t);
    rejected = 0;
    for (;;) {
      if (!(h_abs >= min_step)) { status = @TOO_SMALL@; goto done; }
      t_new = t + h_abs;
      if (t_new > t_bound) t_new = t_bound;
      h = t_new - t;
      @STEP@
      if (err < 1.0) {
        factor = err == 0.0 ? @MAX_FACTOR@ : @SAFETY@ * pow(err, @ERROR_EXPONENT@);
        if (factor > @MAX_FACTOR@) factor = @MAX_FACTOR@;
        if (rejected && factor > 1.0) factor = 1.0;
        h_abs *= factor;
        if (h_abs > tol[2]) h_abs = tol[2];
        break;
      }
      factor = @SAFETY@ * pow(err, @ERROR_EXPONENT@);
      if (!(factor > @MIN_FACTOR@)) factor = @MIN_FACTOR@;
      h_abs *= factor;
      rejected = 1;
      ++n_rej;
      continue;
    reject:  /* the right-hand side is not finite there: a shorter step */
      h_abs *= @MIN_FACTOR@;
      rejected = 1;
      ++n_rej;
    }
    ++n_acc;
    if (hl > @STIFF_LIMIT@) {
      n_nonstiff = 0;
      if (++n_stiff >= @STIFF_STEPS@ && n_acc >= @STIFF_BUDGET@) { status = @STIFF@; goto done; }
    } else if (++n_nonstiff >= @NONSTIFF_STEPS@) {
      n_stiff = 0;
    }
    dense = 0;
    while (k < ng && grid[k] <= t_new) {
      if (grid[k] == t_new) {
        for (j = 0; j < DOP_N; ++j) out[k * DOP_N + j] = y_new[j];
      } else {
        if (!dense) {
          @DENSE@
          dense = 1;
        }
        theta = (grid[k] - t) / h;
        omt = 1.0 - theta;
        for (j = 0; j < DOP_N; ++j) {
          v = F[6][j] * theta;
          v = (v + F[5][j]) * omt;
          v = (v + F[4][j]) * theta;
          v = (v + F[3][j]) * omt;
          v = (v + F[2][j]) * theta;
          v = (v + F[1][j]) * omt;
          v = (v + F[0][j]) * theta;
          out[k * DOP_N + j] = v + y[j];
        }
      }
      ++k;
    }
    t = t_new;
    for (j = 0; j < DOP_N; ++j) { y[j] = y_new[j]; K[0][j] = K[12][j]; }
    if (n_acc >= @MAX_STEPS@ && k < ng) { status = @TOO_MUCH_WORK@; goto done; }
  }
done:
  counts[0] = (double)n_acc;
  counts[1] = (double)n_rej;
  return status;
}
"""


class CompiledDriver:
    """The DOP853 loop compiled to C with a mode's right-hand side (see :func:`compiled_driver`)."""

    def __init__(self, fn: Any, n: int) -> None:
        self._fn, self.n = fn, n
        self._counts = np.zeros(2)

    def __call__(self, y0: np.ndarray, p: np.ndarray, tol: np.ndarray,
                 grid: np.ndarray) -> tuple[int, np.ndarray, int, int]:
        """Integrate from 0 with ``y0`` (parameters ``p``, ``tol = (rtol, atol, longest step)``); the
        states at ``grid`` (increasing, > 0) as the columns of the result.

        Returns the status (:data:`OK`, :data:`STIFF`, :data:`TOO_SMALL`, :data:`TOO_MUCH_WORK`), the
        states, and the accepted and rejected steps.
        """
        out = np.empty((self.n, len(grid)), order="F")
        y0 = np.ascontiguousarray(y0, float)
        p = np.ascontiguousarray(p, float)
        status = self._fn(y0.ctypes.data, p.ctypes.data, tol.ctypes.data, grid.ctypes.data, len(grid),
                          out.ctypes.data, self._counts.ctypes.data)
        return int(status), out, int(self._counts[0]), int(self._counts[1])


def compiled_driver(dae: dict[str, Any], name: str = "mode_dop853") -> CompiledDriver | None:
    """The C driver of ``dae``'s DOP853 integration, or ``None`` without a compiler (as
    :func:`dmu_control.core.compiled.compile_functions`).

    Parameters
    ----------
    dae : dict
        ``{"t", "x", "p", "ode"}`` (SX): the integration variable, the state,
        the parameters and the right-hand side.
    name : str
        Base name of the library.
    """
    rhs = ca.Function("dop_rhs", [dae["t"], dae["x"], dae["p"]], [dae["ode"]])
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    cg.add(rhs)
    subst = {"N": dae["x"].shape[0], "SZ_ARG": max(rhs.sz_arg(), 3), "SZ_RES": max(rhs.sz_res(), 1),
             "SZ_IW": max(rhs.sz_iw(), 1), "SZ_W": max(rhs.sz_w(), 1), "OK": OK, "STIFF": STIFF,
             "TOO_MUCH_WORK": TOO_MUCH_WORK, "SAFETY": repr(SAFETY), "MIN_FACTOR": repr(MIN_FACTOR),
             "MAX_FACTOR": repr(MAX_FACTOR), "ERROR_EXPONENT": repr(ERROR_EXPONENT),
             "STIFF_LIMIT": repr(STIFF_LIMIT), "STIFF_STEPS": STIFF_STEPS, "STIFF_BUDGET": STIFF_BUDGET,
             "NONSTIFF_STEPS": NONSTIFF_STEPS, "MAX_STEPS": MAX_STEPS}
    driver = _C_DRIVER.replace("@STEP@", _step_code()).replace("@DENSE@", _dense_code())
    driver = driver.replace("@TOO_SMALL@", str(TOO_SMALL))
    for key, value in subst.items():
        driver = driver.replace(f"@{key}@", str(value))
    src = cg.dump()
    head = src.index("#include <math.h>") + len("#include <math.h>")
    fn = compiled_symbol(src[:head] + _INLINE_MINMAX + src[head:] + driver, name, "dmu_dop853",
                         [ctypes.c_void_p] * 4 + [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p])
    return None if fn is None else CompiledDriver(fn, int(dae["x"].shape[0]))
