"""NLP solvers of the OCP: the tuned IPOPT and fatrop options, user overrides, the calls and their statuses.

Three starts, each one solver instance built on first use:

* ``cold`` -- from the simulated-ramp guess (adaptive barrier);
* ``warm`` -- primal and dual start from a previous optimum (monotone barrier from 1e-9);
* ``robust`` -- IPOPT's fallback for a failed cold start (monotone barrier from 0.1).

User options (``solver_options`` of :class:`dmu_control.design.ocp.PressureOCP`
or ``[optimization] solver_options`` of a scenario) are merged over the tuned
options of every start; names the solver does not know end as an
:class:`~dmu_control.core.errors.InputError` naming the option.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from typing import Any, Literal

import casadi as ca
import numpy as np

from dmu_control.core.errors import InputError

SolverName = Literal["ipopt", "fatrop"]
SOLVERS: tuple[str, ...] = ("ipopt", "fatrop")
Start = Literal["cold", "warm", "robust"]

#: IPOPT options of the cold start, measured on railcar_laden (N = 50..800, the same optima).
IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0, "sb": "yes", "tol": 1e-8, "acceptable_tol": 1e-5, "acceptable_iter": 10, "max_iter": 200,
    "linear_solver": "mumps", "mu_strategy": "adaptive",
    # MUMPS's own (permuting) scaling of the KKT matrix: off.  It took ~2/3 of each factorisation and made
    # IPOPT's path worse (N = 50 cold from the ramp: 10 instead of 127 iterations with it off).
    "mumps_permuting_scaling": 0, "mumps_scaling": 0,
    # AMF ordering: the two-phase transcription at N = 200 (4463 variables, its global durations and energy
    # dense columns of the KKT matrix) solved cold in 0.72 s and warm in 0.18 s with it, 1.0 s and 0.31 s with
    # QAMD (6), 1.2 s and 0.32 s with AMD (0); orders 4, 5 and 7 were slower still
    "mumps_pivot_order": 2,
    # no least-squares estimate of the constraint multipliers at the start (one KKT factorisation less) and no
    # residual checks of the search direction (MUMPS solves the exact-Hessian KKT systems accurately; the
    # iterates are the same without the checks).  Bound multipliers from mu as well saved another iteration
    # but sent 3 of 21 perturbed seeds to another local optimum (N = 50).
    "constr_mult_init_max": 0.0, "fast_step_computation": "yes",
}

#: Changes for a warm start: push 1e-8 and a monotone barrier from mu = 1e-9.  A 5 % mass change re-solves in
#: 4-6 iterations (N = 50..800: as many as with the adaptive barrier from 1e-5, whose quality-function search
#: costs extra back-solves: N = 200 warm 38.5 -> 34.5 ms; the monotone barrier from 1e-5 took 6-11 iterations).
IPOPT_WARM: dict[str, Any] = {
    "warm_start_init_point": "yes", "warm_start_bound_push": 1e-8, "warm_start_mult_bound_push": 1e-8,
    "warm_start_slack_bound_push": 1e-8, "mu_init": 1e-9, "mu_strategy": "monotone",
}

#: Changes for the fallback after a failed cold start.
IPOPT_ROBUST: dict[str, Any] = {"mu_strategy": "monotone", "mu_init": 0.1, "max_iter": 300}

#: Fatrop options.  Fatrop 3.8.2 through CasADi has no warm_start_init_point: a re-solve starts from the
#: previous primal point, with a small initial barrier (:data:`FATROP_WARM`).
FATROP_OPTIONS: dict[str, Any] = {"print_level": 0, "tol": 1e-8, "max_iter": 300}
FATROP_WARM: dict[str, Any] = {"mu_init": 1e-5}

OptionValue = float | int | str | bool


def solver_options(solver: str, start: Start, N: int,
                   overrides: Mapping[str, OptionValue] | None = None) -> dict[str, Any]:
    """The options of one solver instance: the tuned ones of ``start``, then ``overrides``.

    Parameters
    ----------
    solver : {"ipopt", "fatrop"}
    start : {"cold", "warm", "robust"}
    N : int
        Slip-phase intervals (a warm start that goes wrong is cut short after ``10 + 0.05 N`` s).
    overrides : mapping, optional
        Options merged over the tuned ones (for every start).
    """
    if solver == "ipopt":
        opts = dict(IPOPT_OPTIONS)
        if start == "warm":
            # a warm start that goes wrong is cut short; the caller retries cold
            opts.update(IPOPT_WARM, max_wall_time=10.0 + 0.05 * N)
        elif start == "robust":
            opts.update(IPOPT_ROBUST)
        else:
            # a cold start that goes wrong (an ill-conditioned KKT system: MUMPS then takes ~1 s an iteration)
            # is cut short too: the homotopy fallback of dmu_control.design.ocp solves such designs in < 1 s
            opts.update(max_wall_time=20.0 + 0.05 * N)
    elif solver == "fatrop":
        opts = dict(FATROP_OPTIONS)
        if start == "warm":
            opts.update(FATROP_WARM)
    else:
        raise ValueError(f"unknown NLP solver {solver!r} (use {', '.join(SOLVERS)})")
    opts.update(overrides or {})
    return opts


#: Where a user option came from: option name -> (source, key) for the one-line error naming it.
Origins = Mapping[str, tuple[str, str]]


def _probe(solver: str, name: str, value: OptionValue) -> str | None:
    """The solver's complaint about one option on a one-variable NLP, or None when it accepts it."""
    x = ca.MX.sym("x")
    quiet = {"print_level": 0} if solver == "fatrop" else {"print_level": 0, "sb": "yes"}
    try:
        S = ca.nlpsol("probe", solver, {"x": x, "f": (x - 1) ** 2}, {"print_time": False,
                                                                    solver: {**quiet, name: value}})
        S(x0=0.0)  # fatrop reads its options only when it solves
        if S.stats().get("return_status") == "Invalid_Option":  # IPOPT accepts some options, then stops on them
            return ("it stops at its start-up on it: Invalid_Option, e.g. a linear solver whose library is "
                    "not installed or a value outside the option's range")
    except RuntimeError as exc:
        # the last line of CasADi's message, without its ".../file.cpp:123: " location
        return re.sub(r"^\S*\.\w+:\d+:\s*", "", str(exc).strip().splitlines()[-1].strip())
    return None


def _rejected(solver: str, user: Mapping[str, OptionValue], origins: Origins) -> InputError | None:
    """An :class:`InputError` naming the first user option the solver rejects, or None."""
    for name, value in user.items():
        why = _probe(solver, name, value)
        if why is not None:
            src, key = origins.get(name, ("solver_options", name))
            known = "no such" not in why.lower() and "not supported" not in why
            reason = (f"{solver} rejects {name} = {value!r} ({why})" if known else f"{solver} has no option {name!r}")
            return InputError(src, key, reason)
    return None


def _option_error(exc: RuntimeError, solver: str, user: Mapping[str, OptionValue], origins: Origins) -> Exception:
    """The :class:`InputError` of a user option behind a solver error, else ``exc`` itself (a bug)."""
    return _rejected(solver, user, origins) or exc


class SolverSet:
    """The solver instances of one NLP, built on first use per start.

    Parameters
    ----------
    solver : {"ipopt", "fatrop"}
    nlp : dict
        ``x``, ``p``, ``f``, ``g`` for ``nlpsol``.
    N : int
        Slip-phase intervals (for the warm start's time limit).
    nlpsol_options : dict
        CasADi options besides the solver's own (IPOPT: the stage-wise derivatives; fatrop: its structure).
    overrides : mapping, optional
        User options of the solver (:func:`solver_options`).
    origins : mapping, optional
        Where each of them came from (``name -> (source, key)``), for error messages.
    """

    def __init__(self, solver: str, nlp: dict[str, Any], N: int, nlpsol_options: dict[str, Any],
                 overrides: Mapping[str, OptionValue] | None = None, origins: Origins | None = None) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"unknown NLP solver {solver!r} (use {', '.join(SOLVERS)})")
        self.solver, self.nlp, self.N = solver, nlp, N
        self.nlpsol_options = nlpsol_options
        self.overrides = dict(overrides or {})
        self.origins = dict(origins or {})
        self._instances: dict[str, ca.Function] = {}
        if solver == "fatrop" and self.overrides:  # fatrop reads its options only when it solves: check them now
            bad = _rejected(solver, self.overrides, self.origins)
            if bad is not None:
                raise bad

    def get(self, start: Start) -> ca.Function:
        """The solver instance of ``start`` (built on first use)."""
        if start not in self._instances:
            opts = {"print_time": False, **self.nlpsol_options,
                    self.solver: solver_options(self.solver, start, self.N, self.overrides)}
            try:
                self._instances[start] = ca.nlpsol("ocp", self.solver, self.nlp, opts)
            except RuntimeError as exc:
                raise _option_error(exc, self.solver, self.overrides, self.origins) from None
        return self._instances[start]

    def call(self, start: Start, args: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any], float]:
        """Solve: the solution (``x``, ``lam_x``, ``lam_g``, ``f`` as arrays), the statistics, the wall time."""
        S = self.get(start)
        t0 = time.perf_counter()
        try:
            r = S(**args)
        except RuntimeError as exc:  # fatrop checks its options only when it solves
            raise _option_error(exc, self.solver, self.overrides, self.origins) from None
        dt = time.perf_counter() - t0
        if self.overrides and S.stats().get("return_status") == "Invalid_Option":
            bad = _rejected(self.solver, self.overrides, self.origins)  # the user's option, named
            if bad is not None:
                raise bad
        out = {k: np.array(r[k]).ravel() for k in ("x", "lam_x", "lam_g", "f")}
        return out, S.stats(), dt

    def status(self, stats: dict[str, Any]) -> tuple[str, bool]:
        """``(status, converged)``; fatrop's integer return code is reported as IPOPT's words."""
        status = str(stats.get("return_status", ""))
        if self.solver == "fatrop":  # (0: converged)
            status = "Solve_Succeeded" if stats.get("success", False) else f"fatrop return code {status}"
        return status, bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
