"""Optimal clutch-pressure schedule p(t) for the lamellar launch clutch: the entry points.

The optimisation is split by concern:

=========================  =====================================================
:mod:`.limits`             engagement limits (rate, stall margin, hold and
                           break-away pressure, slip-energy limit), once
:mod:`.problem`            the problem statement: phases, dynamics from the
                           chain, path and end constraints, cost
:mod:`.transcription`      Radau collocation, the decision layout, the stages
:mod:`.stages`             stage-wise exact derivatives (IPOPT)
:mod:`.stage_order`        the same stages in fatrop's stage order
:mod:`.solvers`            IPOPT / fatrop options (overridable) and calls
:mod:`.results`            :class:`Solution`, :class:`OptimalSchedule`
:mod:`.baselines`          best linear ramp, scipy single shooting
=========================  =====================================================

This module puts them together: :class:`PressureOCP` (a problem built once,
solved many times), :func:`optimize_schedule` (solve, replay the optimum in
the event-exact simulator, export nothing unless the replay confirms it),
:func:`pareto_front` and the one-line diagnosis of infeasible designs.  The
names of the pieces are re-exported here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from dmu_control.config.scenario import Scenario
from dmu_control.core import limits
from dmu_control.core.errors import InfeasibleDesign, InputError, ModelError, UndersizedClutch
from dmu_control.core.units import BAR, RPM
from dmu_control.design.baselines import guess_ramp
from dmu_control.design.converter_ocp import AdviceSolvers, converter_advice, converter_guess, device_drive
from dmu_control.design.diagnosis import Remedy, diagnose
from dmu_control.design.limits import (
    EngagementLimits,
    breakaway_pressure,
    engagement_limits,
    hold_pressure,
    min_engine_speed,
    settings,
    slip_energy_limit,
)
from dmu_control.design.problem import (
    N_PARAMS,
    TAG_ENGAGEMENT,
    EngagementProblem,
    Weights,
    engagement_problem,
    weights_of,
)
from dmu_control.design.results import SUMMARY_KEYS, OptimalSchedule, ReplayMismatch, Solution, summary
from dmu_control.design.solvers import SOLVERS, OptionValue, SolverName, SolverSet
from dmu_control.design.stage_order import StageOrder
from dmu_control.design.stages import StageNLP
from dmu_control.design.transcription import E_SC, DecisionLayout, Transcription
from dmu_control.model.powertrain import build_drive
from dmu_control.model.schedule import PressureSchedule, as_exported
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.simulate import SimulationResult, Simulator

__all__ = [
    "SOLVERS", "SUMMARY_KEYS", "OptimalSchedule", "PressureOCP", "ReplayMismatch", "Solution", "SolverName",
    "Weights", "breakaway_pressure", "check_replay", "finish", "hold_pressure", "min_engine_speed",
    "optimize_schedule", "replay", "settings", "slip_energy_limit", "summary", "weights_of",
]

_KJ = 1e3


def _settle_intervals(sc: Scenario) -> int:
    o = settings(sc)
    return int(o.settle_intervals or max(10, math.ceil(o.settle_time / 0.02)))


def _user_options(sc: Scenario, solver_options: Mapping[str, OptionValue] | None
                  ) -> tuple[dict[str, OptionValue], dict[str, tuple[str, str]]]:
    """The scenario's ``[optimization] solver_options`` with the API's over them, and where each came from."""
    opts: dict[str, OptionValue] = dict(settings(sc).solver_options)
    origins = {k: (sc.source, f"optimization.solver_options.{k}") for k in opts}
    for k, v in (solver_options or {}).items():
        opts[k] = v
        origins[k] = ("solver_options", k)
    return opts, origins


def _check_size(sc: Scenario, N: int | None, t_max: float | None) -> None:
    """Refuse, before anything is allocated, a problem larger than the documented limits
    (:mod:`dmu_control.core.limits`): the scenario's are checked when it is read, these are the API's."""
    if N is not None and not 1 <= int(N) <= limits.MAX_OCP_INTERVALS:
        raise InputError(sc.source, "N", f"{N} intervals: must lie in 1 .. {limits.MAX_OCP_INTERVALS}")
    if t_max is not None and not 0.0 < float(t_max) <= limits.MAX_ENGAGEMENT_TIME_S:
        raise InputError(sc.source, "t_max", f"{t_max:g} s: must lie in (0, {limits.MAX_ENGAGEMENT_TIME_S:g}] s")


class PressureOCP:
    """The pressure-schedule problem of one scenario and gear, built once, solved many times.

    Parameters
    ----------
    sc : Scenario
    gear : int, optional
        Default the scenario's start-up gear.
    N : int, optional
        Intervals of the slip phase (default ``optimization.intervals``).
    t_max : float, optional
        Longest engagement time, s (default ``optimization.t_max``).
    solver : {"ipopt", "fatrop"}, optional
        Default ``optimization.solver``.
    energy_limit : float, optional
        Slip-energy limit, J (default :func:`slip_energy_limit`).
    objective : {"weighted", "time"}
        ``time`` minimises T only (used to diagnose infeasible designs).
    compiled : bool, optional
        Evaluate the stage functions and their derivatives as compiled C
        (default: when a C compiler is available, see
        :mod:`dmu_control.core.compiled`; ``False``: CasADi's VM, the same
        numbers to rounding).
    solver_options : mapping, optional
        Options of the NLP solver merged over the tuned ones (and over the
        scenario's ``[optimization] solver_options``), e.g. ``{"max_iter": 500}``.
    device : {"lamellar", "converter"}
        The clutch engaged: the lamellar launch clutch from break-away, or the converter drive's
        bridge clutch from its start (:mod:`dmu_control.design.converter_ocp`; ``t_max`` then bounds
        the engagement from the bridge start).
    bridge_start : float, optional
        The bridge engagement's start on the command clock, s (converter only; default where the
        scenario's ``[pressure]`` schedule leaves its initial value).

    Attributes
    ----------
    limits : EngagementLimits
    problem : EngagementProblem
    transcription : Transcription
    layout : DecisionLayout
        The decision vector (``layout.n`` variables, ``layout.lbx``/``ubx``).
    stage_nlp : StageNLP
        The block-ordered NLP with its stage-wise derivatives (IPOPT's).
    ordering : StageOrder or None
        The stage-ordered NLP (fatrop only).
    """

    def __init__(self, sc: Scenario, gear: int | None = None, *, N: int | None = None,
                 t_max: float | None = None, solver: str | None = None, energy_limit: float | None = None,
                 objective: str = "weighted", compiled: bool | None = None,
                 solver_options: Mapping[str, OptionValue] | None = None, device: str = "lamellar",
                 bridge_start: float | None = None) -> None:
        t_build = time.perf_counter()
        o = settings(sc)
        _check_size(sc, N, t_max)
        self.sc = sc
        self.device = device
        self.drive, lim = device_drive(sc, device, gear, t_max=t_max, energy_limit=energy_limit, t_b=bridge_start)
        self.limits: EngagementLimits = lim
        self.gear = self.drive.gear
        self.N = int(N or o.intervals)
        self.N2 = _settle_intervals(sc)
        self.d = int(o.collocation_degree)
        self.solver_name = solver or o.solver
        if self.solver_name not in SOLVERS:
            raise ModelError(f"unknown NLP solver {self.solver_name!r} (use {', '.join(SOLVERS)})")
        self.objective = objective
        self._check_lockup_bound()
        self.problem: EngagementProblem = engagement_problem(self.drive, self.limits, objective)
        # IPOPT gets the durations lifted (one copy per slip interval): no dense KKT column, whose minimum-degree
        # ordering cost MUMPS's analysis 33 ms of every call at N = 200 and 100 ms at N = 400 (6 and 8 ms
        # lifted); fatrop's stage order copies them from stage to stage itself
        tr = self.transcription = Transcription(self.problem, self.N, self.N2, self.d,
                                                lifted=self.solver_name == "ipopt")
        self.layout: DecisionLayout = tr.layout
        self.stage_nlp = StageNLP(self.layout.n, N_PARAMS, [s.stage for s in tr.stages], compiled=compiled)
        self.ordering: StageOrder | None = None
        user, origins = _user_options(sc, solver_options)
        if self.solver_name == "ipopt":
            # the stage-wise exact derivatives: small compiled functions instead of CasADi's derivatives of the
            # whole expanded NLP
            nlp, extra = self.stage_nlp.nlp, {"expand": False, **self.stage_nlp.options}
        else:
            self.ordering = StageOrder(self.layout, tr.stages, N_PARAMS)
            nlp = self.ordering.nlp
            extra = {"expand": True, "structure_detection": "manual", **self.ordering.structure,
                     "equality": [bool(v) for v in (self.ordering.lbg == self.ordering.ubg)]}
        self.solvers = SolverSet(self.solver_name, nlp, self.N, extra, user, origins)
        self.solvers.get("cold")
        self._gfun: ca.Function | None = None
        self.build_time_s = time.perf_counter() - t_build

    def _check_lockup_bound(self) -> None:
        lim = self.limits
        if self.objective == "weighted" and lim.lockup_time_bound > lim.slip_time_max:
            lower = f"; or use a lower gear (1..{self.gear - 1})" if self.gear > 1 else ""
            raise InfeasibleDesign(
                f"{self.sc.name}, gear {self.gear}: cannot lock up within t_max = {lim.t_max:g} s without stalling; "
                f"binding: engagement time vs engine full-load torque and stall margin; the shortest feasible "
                f"t_max is at least {lim.lockup_time_bound + lim.start_time:.2f} s{lower}")

    # -- the NLP as solved ----------------------------------------------------------

    @property
    def lbg(self) -> np.ndarray:
        """Constraint lower bounds in the row order of the solved NLP (block, or stage order for fatrop)."""
        return self.ordering.lbg if self.ordering is not None else self.transcription.lbg

    @property
    def ubg(self) -> np.ndarray:
        return self.ordering.ubg if self.ordering is not None else self.transcription.ubg

    @property
    def g_tags(self) -> list[str]:
        """Constraint names, row by row, in the order of :attr:`lbg`."""
        return self.ordering.g_tags if self.ordering is not None else self.transcription.g_tags

    def violation(self, w: np.ndarray) -> float:
        """Largest (scaled) violation of the constraints and bounds at ``w`` (block layout)."""
        if self._gfun is None:
            nlp = self.stage_nlp.nlp
            self._gfun = ca.Function("gfun", [nlp["x"], nlp["p"]], [nlp["g"]])
        tr, L = self.transcription, self.layout
        g = np.array(self._gfun(w, np.zeros(N_PARAMS))).ravel()
        vg = np.maximum(tr.lbg - g, g - tr.ubg)
        vx = np.maximum(L.lbx - w, w - L.ubx)
        return float(max(np.max(vg, initial=0.0), np.max(vx, initial=0.0), 0.0))

    # -- solving --------------------------------------------------------------------

    def initial_guess(self) -> np.ndarray:
        """The cold-start guess: a simulated linear ramp that locks up well within ``T_max``.

        With the mu table evaluated piece by piece per sub-phase and MUMPS's
        scaling off, IPOPT converges from it in 11-19 iterations for
        N = 50..800 (measured on railcar_laden; no mesh continuation needed).
        """
        guess = converter_guess if self.device == "converter" else guess_ramp
        _sched, res, t_lock = guess(self.drive, self.limits)
        return self.transcription.guess_from_simulation(res, t_lock)

    def _args(self, w0: np.ndarray, weights: Weights, lam_x0: np.ndarray | None, lam_g0: np.ndarray | None,
              warm: bool) -> dict[str, Any]:
        """``nlpsol`` arguments; for fatrop the vectors are mapped from the block layout to stage order."""
        L, tr, od = self.layout, self.transcription, self.ordering
        args: dict[str, Any] = {"p": weights.vector()}
        if od is None:
            args.update(x0=w0, lbx=L.lbx, ubx=L.ubx, lbg=tr.lbg, ubg=tr.ubg)
            if warm:
                args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        else:
            args.update(x0=od.from_block(w0), lbx=od.lbx, ubx=od.ubx, lbg=od.lbg, ubg=od.ubg)
            if warm:
                args["lam_g0"] = lam_g0
                if lam_x0 is not None:
                    args["lam_x0"] = od.from_block(lam_x0)
        return args

    def solve(self, weights: Weights, w0: np.ndarray | None = None, lam_x0: np.ndarray | None = None,
              lam_g0: np.ndarray | None = None, robust: bool = False, t_max: float | None = None,
              energy_limit: float | None = None) -> Solution:
        """Solve; a warm start (primal and dual) when constraint multipliers of this NLP are given.

        Parameters
        ----------
        weights : Weights
        w0 : ndarray, optional
            Primal start (block layout); default :meth:`initial_guess`.
        lam_x0, lam_g0 : ndarray, optional
            Multipliers of a previous :class:`Solution` of the same problem size.  Multipliers of the
            other ordering (IPOPT's given to fatrop) leave a primal start only.
        robust : bool
            IPOPT's monotone-barrier fallback for a failed cold start.
        t_max : float, optional
            Solve with this engagement-time limit instead of the problem's (a homotopy step: only the
            bounds change, the NLP is the same).
        energy_limit : float, optional
            Solve with this slip-energy limit, J, instead of the problem's (a bound too: the
            epsilon-constraints of :func:`dmu_control.design.pareto.pareto_study`).

        Returns
        -------
        Solution
        """
        warm = lam_g0 is not None and len(lam_g0) == len(self.lbg)
        start = "warm" if warm else ("robust" if robust and self.solver_name == "ipopt" else "cold")
        t_guess = time.perf_counter()
        if w0 is None:
            w0 = self.initial_guess()
        t_guess = time.perf_counter() - t_guess
        args = self._args(w0, weights, lam_x0, lam_g0, warm)
        if t_max is not None or energy_limit is not None:
            self._rebound(args, t_max, energy_limit)
        r, st, dt = self.solvers.call(start, args)
        w, lam_x = r["x"], r["lam_x"]
        if self.ordering is not None:
            w, lam_x = self.ordering.to_block(w), self.ordering.to_block(lam_x)
        viol = self.violation(w)
        status, ok = self.solvers.status(st)
        # The model has kinks (full-load curve, governor saturation): IPOPT can end up hopping across one with
        # the cost settled to many digits.  A primal-feasible last iterate is usable; the replay then decides.
        usable = ok or (status == "Maximum_Iterations_Exceeded" and viol <= 1e-5)
        t_solver = dt  # (CasADi records no t_wall_total unless asked to: the call's own wall time)
        dt += t_guess  # a cold solve's time includes building its guess
        return Solution(w=w, lam_x=lam_x, lam_g=r["lam_g"], f=float(r["f"][0]), status=status, success=ok,
                        usable=usable, violation=viol, iterations=int(st.get("iter_count", -1)), solve_time_s=dt,
                        t_wall_solver_s=float(st.get("t_wall_total", t_solver) or t_solver), warm=warm,
                        guess_time_s=t_guess)

    def _rebound(self, args: dict[str, Any], t_max: float | None, energy_limit: float | None) -> None:
        """Replace the engagement-time and/or slip-energy limit in the bounds of ``args`` (block layout
        only)."""
        if self.ordering is not None:
            raise ModelError("changing t_max or the slip-energy limit of a built problem needs the block "
                             "ordering (IPOPT)")
        ubx, ubg = np.array(args["ubx"], float), np.array(args["ubg"], float)
        if t_max is not None:
            t_slip = max(float(t_max) - self.limits.start_time, 1e-3)  # the OCP's clock starts later
            ubx[self.layout.durations()] = t_slip
            rows = [i for i, tag in enumerate(self.g_tags) if tag == TAG_ENGAGEMENT]
            ubg[rows] = t_slip
        if energy_limit is not None:
            ubx[self.layout.index("E", 0, np.arange(self.N + 1))] = float(energy_limit) / E_SC  # exact
        args.update(ubx=ubx, ubg=ubg)

    # -- post-processing ------------------------------------------------------------

    def unpack(self, w: np.ndarray) -> dict[str, Any]:
        """Physical values of a decision vector (:meth:`Transcription.unpack`)."""
        return self.transcription.unpack(w)

    def trajectory(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """Node values of both phases (SI): ``t`` (from the command: the OCP's valve clock plus the dead
        time), ``phase`` and the model outputs."""
        tr = self.transcription.trajectory(w)
        tr["t"] = tr["t"] + self.limits.start_time
        return tr

    def _min_engine_speed(self, tr: Mapping[str, np.ndarray]) -> float:
        """The lowest engine speed of the launch, rad/s: over the nodes and, with a fill phase, the approach."""
        w_min = float(np.min(tr["w_engine"]))
        lead = self.limits.approach
        return w_min if lead is None else min(w_min, lead.min_engine_speed)

    def cost_terms(self, w: np.ndarray) -> dict[str, float]:
        """The unweighted cost terms of a decision vector (``jerk_integral_m2_s5``, ``slip_energy_J``, ...)."""
        return self.transcription.cost_terms(w)

    def predicted_metrics(self, w: np.ndarray) -> dict[str, Any]:
        """OCP-predicted metrics (:data:`SUMMARY_KEYS` and ``max_interval_s``) from the node values."""
        tr = self.trajectory(w)
        d = self.unpack(w)
        T = d["T"]
        terms = self.cost_terms(w)
        Jj, E = terms["jerk_integral_m2_s5"], terms["slip_energy_J"]
        cl = self.sc.clutch
        assert cl is not None
        a2 = tr["a_drive"][self.N + 1]
        return {
            "engagement_time_s": T + self.limits.start_time,  # from the command, like the replay's lock-up
            "slip_energy_J": E,
            "peak_abs_jerk_m_s3": float(np.max(np.abs(tr["jerk_drive"]))),
            "rms_jerk_m_s3": _rms(tr["t"], tr["jerk_drive"], T + self.limits.settle_time),
            "passenger_peak_abs_jerk_m_s3": float(np.max(np.abs(tr["jerk"]))),
            "passenger_rms_jerk_m_s3": math.sqrt(max(Jj, 0.0) / (T + self.limits.settle_time)),
            "accel_step_at_lockup_m_s2": abs(float(a2 - tr["a_before_lockup"][0])),
            "min_engine_speed_rpm": self._min_engine_speed(tr) / RPM,
            "adhesion_utilisation": float(np.max(np.abs(tr["F_traction"]) / tr["adhesion"])),
            "clutch_temperature_rise_K": E / cl.thermal_mass if cl.thermal_mass > 0 else None,
            "max_interval_s": float(np.max(np.diff(d["t1"]))),
        }

    def active_constraints(self, sol: Solution, tol: float = 1e-6) -> list[str]:
        """Inequality constraints and bounds with non-zero multipliers at the optimum."""
        out: list[str] = []

        def add(tag: str) -> None:
            if tag not in out:
                out.append(tag)

        for tag, lam, lo, hi in zip(self.g_tags, sol.lam_g, self.lbg, self.ubg):
            if lo != hi and abs(lam) > tol:
                add(tag)
        L, lx = self.layout, sol.lam_x
        # (CasADi's sign convention: a negative bound multiplier is an active lower bound, positive upper)
        for pos, tag in self.transcription.bound_tags:  # lower bounds
            if np.any(lx[pos] < -tol):
                add(tag)
        Zl = L.get(lx, "C1")[L.last]  # the nodes after the start
        for j, cmd in enumerate(self.problem.commands):
            if np.any(np.abs(L.get(lx, "U")[j]) > tol):
                add(cmd.rate_tag)
            if np.any(np.abs(Zl[self.problem.coords.i_cmd + j]) > tol):
                add(cmd.bound_tag)
        if np.any(L.get(lx, "E")[0, 1:] > tol):  # the upper bound (E >= 0 near the start is not a limit)
            add("slip energy <= limit")
        return out

    def schedule(self, w: np.ndarray) -> PressureSchedule:
        """The exported commands: the nodes of the slip phase and of the settle window, then the continuation
        (:meth:`EngagementLimits.continued`); with the engine-speed request when it is optimised.  As
        ``schedule.csv`` reads back (:func:`~dmu_control.model.schedule.as_exported`): the replay simulates
        what is exported."""
        d = self.unpack(w)
        i = self.problem.coords.i_cmd
        t = np.concatenate([d["t1"], d["T"] + self.transcription.h2 * np.arange(1, self.N2 + 1)])
        Z1 = np.array(d["Z1"])
        for j, cmd in enumerate(self.problem.commands):
            # the node commands are bounds of the NLP, which IPOPT meets to its bound relaxation (1e-8 of the
            # bound: 1e-3 Pa at 1 bar); the command sent is the one within its range
            Z1[i + j] = np.clip(Z1[i + j], cmd.lower, cmd.upper)
        Z = np.column_stack([Z1, d["Z2"]])
        w_set = Z[i + 1] if len(self.problem.commands) > 1 else None
        return as_exported(_synchronised(self.limits.with_approach(self.limits.continued(t, Z[i], w_set)),
                                         self.limits.dead_time))


# --------------------------------------------------------------------------
# Replay and the public entry points
# --------------------------------------------------------------------------


def _synchronised(s: PressureSchedule, dead: float) -> PressureSchedule:
    """The engine-speed request delayed by the hydraulics' dead time, so that it meets the pressure the
    valve receives ``dead`` late as in the OCP (whose clock is the valve's); before it, its start value."""
    if s.w_set is None or dead <= 0:
        return s
    t = np.asarray(s.t_s, float)
    tn = np.concatenate([t, t + dead])
    tn = np.sort(tn)
    tn = tn[np.concatenate([[True], np.diff(tn) > 1e-9])]
    return PressureSchedule(tuple(float(v) for v in tn), tuple(float(v) for v in np.interp(tn, t, s.p_pa)),
                            tuple(float(v) for v in np.interp(tn - dead, t, s.w_set)))


def replay(sc: Scenario, gear: int, schedule: PressureSchedule, t_end: float,
           device: str = "lamellar") -> SimulationResult:
    """Simulate ``schedule`` on the device's drive (``lamellar`` or ``converter``) with the event-exact
    simulator."""
    drive = build_drive(sc, device, gear, schedule=schedule)
    return Simulator(drive).run(t_end)


def _rms(t: np.ndarray, y: np.ndarray, span: float) -> float:
    """RMS of node values over ``span`` (trapezoidal; the drivetrain's jerk is not a cost quadrature)."""
    return math.sqrt(max(float(np.trapezoid(np.asarray(y) ** 2, t)), 0.0) / span) if span > 0 else 0.0


def check_replay(ocp: PressureOCP, pred: dict[str, Any], res: SimulationResult, full: dict[str, Any],
                 tol: float = 0.02) -> dict[str, Any]:
    """Compare prediction and replay; the list ``failures`` is empty when the replay confirms the optimum."""
    lim = ocp.limits
    h = pred["max_interval_s"]
    e_ocp, e_rep = pred["slip_energy_J"], full["slip_energy_J"]
    lk = full["lockup_time_s"]
    fails: list[str] = []
    rel_e = abs(e_rep - e_ocp) / max(abs(e_ocp), 1.0)
    if rel_e > tol:
        fails.append(f"slip energy {e_rep / _KJ:.2f} kJ in the replay vs {e_ocp / _KJ:.2f} kJ predicted "
                     f"({100 * rel_e:.1f} % > {100 * tol:g} %)")
    dt = None if lk is None else lk - pred["engagement_time_s"]
    if lk is None:
        fails.append("the clutch does not lock up in the replay")
    elif abs(dt) > h:
        fails.append(f"lock-up at {lk:.4f} s in the replay vs {pred['engagement_time_s']:.4f} s predicted "
                     f"(more than one interval, {h * 1e3:.1f} ms)")
    if full.get("reslip_time_s") is not None:
        fails.append(f"the clutch slips again at {full['reslip_time_s']:.3f} s after lock-up")
    w_min = lim.min_engine_speed / RPM
    if full["min_engine_speed_rpm"] < w_min - 1.0:
        fails.append(f"engine speed {full['min_engine_speed_rpm']:.0f} rpm below stall + margin {w_min:.0f} rpm")
    if full["adhesion_utilisation"] > 1.0 + 1e-3:
        fails.append(f"traction exceeds adhesion ({full['adhesion_utilisation']:.3f})")
    if e_rep > lim.slip_energy * (1 + 1e-3):
        fails.append(f"slip energy {e_rep / _KJ:.1f} kJ above the limit {lim.slip_energy / _KJ:.1f} kJ")
    if float(np.min(res.y["v"])) < -1e-6:
        fails.append("the car rolls backwards")
    return {"slip_energy_rel_error": rel_e, "lockup_time_error_s": dt, "interval_s": h, "failures": fails,
            "ok": not fails}


def finish(ocp: PressureOCP, sol: Solution, weights: Weights, *, validate: bool = True,
           build_time_s: float | None = None, attempts: list[dict[str, Any]] | None = None) -> OptimalSchedule:
    """Replay a solution and assemble the :class:`OptimalSchedule` (raises on a failed replay)."""
    w = sol.w
    lim = ocp.limits
    pred = ocp.predicted_metrics(w)
    sched = ocp.schedule(w)
    # the replay covers the jerk metrics' window (the replayed lock-up plus the settle window) also when it
    # locks up up to an interval later than predicted
    kw = {"device": ocp.device} if ocp.device != "lamellar" else {}  # (the lamellar call as it always was)
    res = replay(ocp.sc, ocp.gear, sched, pred["engagement_time_s"] + lim.settle_time + 2.0 * pred["max_interval_s"],
                 **kw)
    full = compute_metrics(res)
    val = check_replay(ocp, pred, res, full)
    stats = {"status": sol.status, "success": sol.success, "solver": ocp.solver_name, "N": ocp.N,
             "N_settle": ocp.N2, "collocation": f"radau{ocp.d}", "iterations": sol.iterations,
             "solve_time_s": sol.solve_time_s,
             "build_time_s": ocp.build_time_s if build_time_s is None else build_time_s,
             "warm_start": sol.warm, "constraint_violation": sol.violation, "cost": sol.f,
             "cost_terms": ocp.cost_terms(w), "solver_options": dict(ocp.solvers.overrides),
             "breakaway_pressure_bar": lim.breakaway_pressure / BAR, "hold_pressure_bar": lim.hold_pressure / BAR,
             "t_max_s": lim.t_max, "settle_time_s": lim.settle_time, "attempts": list(attempts or []),
             "engine_speed_request": "optimised" if lim.speed_request is not None else "fixed",
             "cost_references": lim.references.as_dict() if lim.references is not None else None,
             "device": ocp.device}
    if ocp.device == "converter":
        stats["bridge_start_s"] = lim.schedule_shift
    out = OptimalSchedule(sched, pred, summary(full), full, stats, weights, ocp.active_constraints(sol),
                          ocp.trajectory(w), res, lim, val, sol)
    if validate and not val["ok"]:
        raise ReplayMismatch(f"{ocp.sc.name}: the replay does not confirm the optimal schedule: "
                             + "; ".join(val["failures"]) + " (nothing exported)")
    return out


def shortest_engagement(sc: Scenario, gear: int | None, N: int | None, t_hi: float,
                         solver_options: Mapping[str, OptionValue] | None,
                         energy_limit: float | None, fallbacks: bool = True) -> tuple[float, Solution] | None:
    """The shortest engagement time the limits allow, s, and its time-optimal solution (a solve within
    ``t_hi``; ``fallbacks=False``: the cold start only), or None."""
    try:
        P = PressureOCP(sc, gear, N=N, t_max=t_hi, objective="time", energy_limit=energy_limit,
                        solver_options=solver_options)
    except InfeasibleDesign:
        return None
    sol = _solve_with_fallbacks(P, weights_of(sc), None, [], homotopy=fallbacks)
    return (float(P.unpack(sol.w)["T"]) + P.limits.start_time, sol) if sol.usable else None


@dataclass
class _Seed:
    """A primal start for :func:`optimize_schedule` (``warm``): a solution of the same layout whose
    multipliers belong to another objective, so only its primal point is used, with the cold start's
    barrier.  (Zero multipliers with the warm start's barrier from 1e-9 failed where this solves:
    measured on a 46.7 t railcar_laden in gear 1 at t_max 2.5 s from its 2.37 s time optimum, 26
    iterations.)"""

    solution: Solution

    @classmethod
    def primal(cls, sol: Solution) -> _Seed:
        return cls(sol)


#: Longest engagement time the advice looks at, s (a launch that needs more is not one to advise).
ADVICE_T_MAX = 20.0


def _verified_advice(sc: Scenario, gear: int | None, N: int | None, weights: Weights, t_max: float | None,
                     solver_options: Mapping[str, OptionValue] | None, energy_limit: float | None,
                     why: str, t_ramp: float | None = None, binding: str | None = None,
                     remedies: Sequence[Remedy] = ()) -> str:
    """One line: why the design is infeasible and what makes it feasible, each proposal verified by an
    optimisation the replay confirms (``why`` is the diagnosis without a verified proposal, ``binding`` its
    binding-limit clause, which leads a verified proposal too; ``remedies`` its changes of the scenario's
    limits, tried last).  The order of the proposals is documented in docs/ocp.md ("Infeasible designs")."""
    adv = _Advisor(sc, gear, N, weights, t_max, solver_options, energy_limit)
    g, where = adv.gear, adv.where + (f" ({binding})" if binding else "")
    found = adv.above_shortest(g)
    if found is not None:
        return (f"{where} (the shortest engagement is {found[0]:.2f} s); verified: t_max = {found[1]:g} s "
                f"solves (--t-max {found[1]:g})")
    for lower in range(g - 1, 0, -1):
        if adv.solves(gear=lower, t_max=adv.t_max, fallbacks=True):
            return f"{where}; verified: gear {lower} solves with t_max = {adv.t_max:g} s (--gear {lower})"
    # a lower gear with a longer t_max (just above its own time optimum: cheap, from its primal point), before
    # the ladder in this gear (every fallback: minutes where this gear cannot launch the car at all)
    for lower in range(g - 1, 0, -1):
        found = adv.above_shortest(lower)
        if found is not None:
            return (f"{where}; verified: gear {lower} solves with t_max = {found[1]:g} s (its shortest "
                    f"engagement is {found[0]:.2f} s; --gear {lower} --t-max {found[1]:g})")
    found = adv.ladder(t_ramp)
    if found is not None:
        return (f"{where} (the engagement takes at least {found[0]:.2f} s at full load); verified: "
                f"t_max = {found[1]:g} s solves (--t-max {found[1]:g})")
    for rem in remedies:  # the limits themselves, as the ramp grid suggests them
        # (a remedy changes [clutch] only with a clutch; [optimization] may be left out of the file)
        changed = dataclasses.replace(sc, **{sec: dataclasses.replace(
            settings(sc) if sec == "optimization" else getattr(sc, sec), **kv) for sec, kv in rem.changes.items()})
        if _Advisor(changed, g, N, weights, rem.t_max or adv.t_max, solver_options, energy_limit).solves(
                gear=g, t_max=rem.t_max or adv.t_max, fallbacks=True):
            return f"{why}; verified: {rem.text} solves"
    tried = "; ".join(rem.text for rem in remedies)
    return (f"{why} (no verified remedy within t_max <= {ADVICE_T_MAX:g} s or a lower gear"
            + (f"; tried in vain: {tried}" if tried else "") + ")")


class _Advisor:
    """The verification of the advice's proposals for one infeasible design (:func:`_verified_advice`)."""

    def __init__(self, sc: Scenario, gear: int | None, N: int | None, weights: Weights, t_max: float | None,
                 solver_options: Mapping[str, OptionValue] | None, energy_limit: float | None) -> None:
        self.sc, self.N, self.weights = sc, N, weights
        self.solver_options, self.energy_limit = solver_options, energy_limit
        self.t_max = float(t_max or settings(sc).t_max)
        self.gear = gear if gear is not None else sc.gearbox.gear
        self.where = f"{sc.name}, gear {self.gear}: no schedule locks up within t_max = {self.t_max:g} s within " \
                     "the limits"
        self.t_hi = min(max(ADVICE_T_MAX, 2.0 * self.t_max), limits.MAX_ENGAGEMENT_TIME_S)
        self.tried: set[tuple[int, float]] = set()  # (gear, t_max) already verified in vain

    def solves(self, fallbacks: bool = False, **kw: Any) -> bool:
        """Whether ``optimize_schedule(**kw)`` returns a schedule the replay confirms.  A ``t_max`` proposal
        is verified from the time optimum's primal point only (feasible for it); a lower gear at the user's
        ``t_max`` has no such point, so it gets every fallback."""
        try:
            optimize_schedule(self.sc, N=self.N, weights=self.weights, solver_options=self.solver_options,
                              energy_limit=self.energy_limit, advise=False, fallbacks=fallbacks, **kw)
        except (InfeasibleDesign, ReplayMismatch, ModelError):
            return False
        return True

    def _first(self, gear: int, times: list[float], **kw: Any) -> float | None:
        """The first of ``times`` (above the user's ``t_max``, not tried yet) at which ``gear`` solves."""
        for t_try in times:
            if self.t_max < t_try <= ADVICE_T_MAX and (gear, t_try) not in self.tried:
                self.tried.add((gear, t_try))
                if self.solves(gear=gear, t_max=t_try, **kw):
                    return t_try
        return None

    def above_shortest(self, gear: int) -> tuple[float, float] | None:
        """``(t_min, t_max that solves)`` just above the time optimum of ``gear``, or None.  The time optimum
        comes from its cold start only: a minimum-time launch rides several limits at once and, where that
        start fails, its fallbacks took minutes (measured: 668 s on a 54 t car in gear 2)."""
        shortest = shortest_engagement(self.sc, gear, self.N, self.t_hi, self.solver_options, self.energy_limit,
                                       fallbacks=False)
        if shortest is None:
            return None
        t_min = shortest[0]  # the time optimum is feasible for any t >= t_min
        times = [math.ceil(f * t_min * 10.0) / 10.0 for f in (1.02, 1.1, 1.25)]
        t_ok = self._first(gear, times, warm=_Seed.primal(shortest[1]))
        return None if t_ok is None else (t_min, t_ok)

    def ladder(self, t_ramp: float | None) -> tuple[float, float] | None:
        """``(bound, t_max that solves)`` on a ladder in the design's gear: the fastest admissible linear
        ramp's time (a feasible point the OCP's ramp guess starts from), then multiples of the analytic
        lower bound of the engagement time (full load, stall margin)."""
        lim = engagement_limits(build_drive(self.sc, "lamellar", self.gear), t_max=self.t_max,
                                energy_limit=self.energy_limit)
        bound = lim.lockup_time_bound + lim.start_time
        times = ([math.ceil(1.02 * t_ramp * 10.0) / 10.0] if t_ramp is not None else []) + [
            math.ceil(max(f * bound, 1.1 * self.t_max) * 10.0) / 10.0 for f in (1.15, 1.4, 1.8)]
        t_ok = self._first(self.gear, times, fallbacks=True)
        return None if t_ok is None else (bound, t_ok)


def _solve_with_fallbacks(ocp: PressureOCP, weights: Weights, warm: OptimalSchedule | _Seed | None,
                          attempts: list[dict[str, Any]], homotopy: bool = True) -> Solution:
    """Solve with the documented fallbacks, each recorded in ``attempts`` (``schedule.json``):

    1. a warm start from ``warm`` when given (a :class:`_Seed`: its primal point only), retried cold if it
       fails;
    2. a cold start from the simulated ramp;
    3. a homotopy in ``t_max``: the same NLP solved with the engagement-time limit relaxed (x1.5, x2.5),
       then started from that solution's primal point at the limit asked for (the neighbour is an easy
       problem: the ramp guess locks up well within it);
    4. IPOPT's monotone-barrier start.
    """

    def run(kind: str, **kw: Any) -> Solution:
        sol = ocp.solve(weights, **kw)
        attempts.append({"start": kind, "t_max_s": kw.get("t_max") or ocp.limits.t_max, "status": sol.status,
                         "iterations": sol.iterations, "usable": sol.usable})
        return sol

    prev = warm.solution if warm is not None else None
    if prev is not None and len(prev.w) == ocp.layout.n:
        if isinstance(warm, _Seed):
            sol = run("primal", w0=prev.w)
        else:
            sol = run("warm", w0=prev.w, lam_x0=prev.lam_x, lam_g0=prev.lam_g)
        if sol.usable or not homotopy:  # without fallbacks a given start is the only one
            return sol
    sol = run("cold")
    if sol.usable or ocp.solver_name != "ipopt" or not homotopy:
        return sol
    for factor in (1.5, 2.5):
        near = run(f"homotopy: t_max x{factor:g}", t_max=factor * ocp.limits.t_max)
        if near.usable:
            # primal only: the neighbour's multipliers belong to another active set (measured: 166 iterations
            # warm vs 24 from its primal point at t_max 4.5 -> 3 s on railcar_laden)
            sol = run("homotopy: back to t_max", w0=near.w)
            if sol.usable:
                return sol
    return run("robust", robust=True)


def optimize_schedule(sc: Scenario, gear: int | None = None, *, N: int | None = None,
                      weights: Weights | None = None, t_max: float | None = None, solver: str | None = None,
                      warm: OptimalSchedule | _Seed | None = None, ocp: PressureOCP | None = None,
                      validate: bool = True, energy_limit: float | None = None,
                      solver_options: Mapping[str, OptionValue] | None = None,
                      advise: bool = True, fallbacks: bool = True, compiled: bool | None = None,
                      device: str = "lamellar", bridge_start: float | None = None) -> OptimalSchedule:
    """Optimal pressure schedule of a scenario, replay-validated.

    Parameters
    ----------
    sc : Scenario
    gear : int, optional
        Default the scenario's start-up gear.
    N : int, optional
        Slip-phase intervals (default ``optimization.intervals``).
    weights : Weights, optional
        Default from the scenario (:func:`weights_of`).
    t_max : float, optional
        Longest engagement time, s.
    solver : {"ipopt", "fatrop"}, optional
    warm : OptimalSchedule, optional
        A previous solution of the same problem size: warm start (primal and dual).
    ocp : PressureOCP, optional
        A built problem to reuse (sweeps); ``gear``, ``N``, ``t_max``, ``solver``, ``energy_limit`` and
        ``solver_options`` are then those it was built with.
    validate : bool
        Raise :class:`ReplayMismatch` when the replay disagrees.
    energy_limit : float, optional
        Slip-energy cap, J, tighter than the scenario's (e.g. a baseline's energy).
    solver_options : mapping, optional
        NLP solver options merged over the tuned ones and the scenario's ``[optimization] solver_options``.
    advise : bool
        On an infeasible design, find the shortest feasible ``t_max`` (a time-optimal solve) and verify it
        (an optimisation at the advised value that the replay confirms) before saying so.
    fallbacks : bool
        False: only the warm start when one is given (else the cold start), no ``t_max`` homotopy or
        robust restart (the verification of advice, which starts from the time optimum's primal point).
    compiled : bool, optional
        As for :class:`PressureOCP` (``True`` where the same design is solved again and again).
    device, bridge_start
        As for :class:`PressureOCP`; the converter's verified advice on infeasible designs is its own
        (:func:`~dmu_control.design.converter_ocp.converter_advice`).

    Returns
    -------
    OptimalSchedule

    Raises
    ------
    InfeasibleDesign
        One line naming the binding limit and what would make the design feasible.
    ReplayMismatch
        When the event-exact replay does not confirm the optimum.
    InputError
        When the solver rejects one of the ``solver_options``.
    """
    weights = weights or weights_of(sc)
    if ocp is None:
        try:
            ocp = PressureOCP(sc, gear, N=N, t_max=t_max, solver=solver, energy_limit=energy_limit,
                              solver_options=solver_options, compiled=compiled, device=device,
                              bridge_start=bridge_start)
        except InfeasibleDesign as exc:
            if not advise or device != "lamellar" or isinstance(exc, UndersizedClutch):
                raise
            raise InfeasibleDesign(_verified_advice(sc, gear, N, weights, t_max, solver_options, energy_limit,
                                                    str(exc))) from None
    attempts: list[dict[str, Any]] = []
    sol = _solve_with_fallbacks(ocp, weights, warm, attempts, homotopy=fallbacks)
    if not sol.usable and ocp.objective == "weighted":
        if advise and ocp.device == "converter":
            solvers = AdviceSolvers(PressureOCP, _solve_with_fallbacks, weights_of, optimize_schedule, _Seed.primal)
            raise InfeasibleDesign(converter_advice(ocp, weights, N, solver_options, energy_limit, solvers))
        if not advise or ocp.device != "lamellar":
            t_user = ocp.limits.t_max - (ocp.limits.schedule_shift if ocp.device == "converter" else 0.0)  # as given
            raise InfeasibleDesign(f"{sc.name}, gear {ocp.gear}: no schedule within t_max = {t_user:g} s")
        dg = diagnose(sc, ocp.gear, ocp.limits.t_max)
        if dg.line is not None:
            raise InfeasibleDesign(_verified_advice(sc, ocp.gear, N, weights, ocp.limits.t_max, solver_options,
                                                    energy_limit, dg.line, dg.t_ramp, dg.binding, dg.remedies))
    if not sol.usable:
        raise ModelError(f"{sc.name}: the NLP solver stopped without an optimum ({sol.status}, "
                         f"{sol.iterations} iterations)")
    return finish(ocp, sol, weights, validate=validate, attempts=attempts)
