"""Trade-offs of the launch: Pareto fronts of passenger jerk, slip energy and engagement time.

A calibration engineer trades comfort (the passengers' jerk), clutch life
(the slip energy) and the timetable (the engagement time).  Two fronts are
offered:

* :func:`pareto_study` -- the *epsilon-constraint* method over any two or
  three of :data:`OBJECTIVES`: the first selected objective (in the order
  jerk, energy, time) is minimised, the others become upper bounds swept
  evenly between their anchors (their value at the unconstrained optimum and
  their least attainable value).  Only bounds of the one built NLP change
  from point to point (``PressureOCP.solve(t_max=..., energy_limit=...)``),
  so each point is warm-started from its neighbour; unlike a sweep of
  weights it spreads the points evenly along the objectives and reaches
  non-convex parts of the front.
* :func:`pareto_front` -- the older sweep of the slip-energy weight at
  ``w_jerk = 1`` (kept for scripts that use it).

Every point is replayed by the event-exact simulator; a point the replay does
not confirm is recorded in ``rejected`` and left out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign, InputError, ModelError
from dmu_control.design.ocp import (
    OptimalSchedule,
    PressureOCP,
    ReplayMismatch,
    Solution,
    finish,
    optimize_schedule,
    shortest_engagement,
)
from dmu_control.design.problem import Weights, weights_of
from dmu_control.design.solvers import OptionValue

#: The objectives a front can trade, in the order of priority (the first selected one is minimised).
OBJECTIVES = ("jerk", "energy", "time")
#: Each objective's replayed measure (a key of ``OptimalSchedule.replay``) and its unit.
MEASURES = {"jerk": ("passenger_rms_jerk_m_s3", "m/s^3"), "energy": ("slip_energy_J", "J"),
            "time": ("engagement_time_s", "s")}
#: Weight of an objective that is not traded (a regularisation that keeps the minimiser unique: without
#: any jerk weight the energy optimum is a bang-bang pressure the collocation resolves poorly).
SMALL_WEIGHT = 1e-2
#: Relative tolerance (of each objective's range on the front) of the dominance test.
DOMINANCE_TOL = 1e-3
#: The sweep stops this share of an objective's range short of its least value (the problem is barely
#: feasible there and the replay of a schedule at the edge of feasibility is the most fragile).
EDGE = 0.03


def parse_objectives(text: str | Sequence[str], source: str = "command line",
                     key: str = "--objectives") -> tuple[str, ...]:
    """Two or three distinct names of :data:`OBJECTIVES` (comma-separated or a sequence), in their
    canonical order; a one-line :class:`InputError` otherwise."""
    names = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    bad = [n for n in names if n not in OBJECTIVES]
    if bad:
        raise InputError(source, key, f"unknown objective {bad[0]!r} (use two or three of {','.join(OBJECTIVES)})")
    if len(set(names)) != len(names) or not 2 <= len(names) <= 3:
        raise InputError(source, key, f"needs two or three distinct objectives of {','.join(OBJECTIVES)}, "
                                      f"got {','.join(names) or 'none'}")
    return tuple(o for o in OBJECTIVES if o in names)


@dataclass(frozen=True)
class ParetoPoint:
    """One replay-validated point of a front: its bounds and its optimal schedule."""

    index: int
    #: The epsilon-bounds of the point: ``{"energy": J, "time": s}`` (the traded objectives only).
    bounds: dict[str, float]
    schedule: OptimalSchedule

    def value(self, objective: str) -> float:
        """The replayed value of an objective (:data:`MEASURES`), SI."""
        return float(self.schedule.replay[MEASURES[objective][0]])


@dataclass(frozen=True)
class ObjectiveSpan:
    """The range an objective covers on a front (replayed values)."""

    objective: str
    key: str
    unit: str
    minimum: float
    maximum: float

    @property
    def span_rel(self) -> float:
        """``(max - min) / max``: the share of the objective that the front trades."""
        return (self.maximum - self.minimum) / self.maximum if self.maximum > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "unit": self.unit, "min": self.minimum, "max": self.maximum,
                "span_rel": self.span_rel}


@dataclass
class ParetoFront:
    """A Pareto front: the objectives, the validated points and the rejected ones."""

    objectives: tuple[str, ...]
    points: list[ParetoPoint]
    rejected: list[dict[str, Any]] = field(default_factory=list)
    #: Validated points that another point dominates (no better in any objective, and worse in one by more
    #: than :data:`DOMINANCE_TOL` of its range): left out of ``points``.
    dominated: list[ParetoPoint] = field(default_factory=list)
    #: The anchors of the sweep: each traded objective's least value and its value at the unconstrained
    #: optimum of the first objective (SI).
    anchors: dict[str, dict[str, float]] = field(default_factory=dict)
    method: str = "epsilon-constraint"

    def spans(self) -> dict[str, ObjectiveSpan]:
        """The range of every objective over the validated points (also those not traded)."""
        out = {}
        for o in OBJECTIVES:
            vals = [p.value(o) for p in self.points]
            if vals:
                out[o] = ObjectiveSpan(o, MEASURES[o][0], MEASURES[o][1], min(vals), max(vals))
        return out


def _least(ocp: PressureOCP, objective: str, weights: Weights, seed: Solution | None,
           bounds: dict[str, float]) -> float | None:
    """The least value of a bound objective (``energy``: a slip-energy minimisation within the other
    bounds; ``time``: the shortest engagement), predicted by the OCP, or None when the solve fails."""
    if objective == "time":
        found = shortest_engagement(ocp.sc, ocp.gear, ocp.N, ocp.limits.t_max, None, bounds.get("energy"))
        return None if found is None else found[0]
    w = Weights(SMALL_WEIGHT * weights.w_jerk, 1.0, 0.0)
    sol = _solve(ocp, w, seed, bounds)
    return float(ocp.cost_terms(sol.w)["slip_energy_J"]) if sol.usable else None


def _solve(ocp: PressureOCP, weights: Weights, seed: Solution | None, bounds: dict[str, float]) -> Solution:
    """One point: warm from its neighbour (primal and dual: the same NLP, other bounds), cold if that
    fails."""
    kw = {"t_max": bounds.get("time"), "energy_limit": bounds.get("energy")}
    if seed is not None:
        sol = ocp.solve(weights, w0=seed.w, lam_x0=seed.lam_x, lam_g0=seed.lam_g, **kw)
        if sol.usable:
            return sol
    return ocp.solve(weights, **kw)


def _point_weights(objectives: tuple[str, ...]) -> Weights:
    """Weight 1 on the minimised (first) objective and :data:`SMALL_WEIGHT` on the bounded ones (the
    augmented epsilon-constraint method: without them a bound that is not active leaves the bounded
    objective free, and the point can be only weakly efficient -- measured on railcar_laden, where the
    optimised engine speed moves the slip energy by 30 % at an unchanged jerk); the jerk keeps
    :data:`SMALL_WEIGHT` when it is not traded at all."""
    first = objectives[0]

    def w(o: str) -> float:
        return 1.0 if o == first else (SMALL_WEIGHT if o in objectives or o == "jerk" else 0.0)

    return Weights(w("jerk"), w("energy"), w("time"))


def pareto_study(sc: Scenario, objectives: str | Sequence[str] = ("jerk", "energy"), *, gear: int | None = None,
                 n_points: int = 12, N: int | None = None, t_max: float | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 solver_options: Mapping[str, OptionValue] | None = None, compiled: bool | None = True) -> ParetoFront:
    """A replay-validated Pareto front of two or three objectives by the epsilon-constraint method.

    Parameters
    ----------
    sc : Scenario
    objectives : str or sequence of str
        Two or three of :data:`OBJECTIVES` (``"jerk,time"``, ...).  The first in the order jerk, energy,
        time is minimised; the others are bounded.
    gear : int, optional
    n_points : int
        Points of a two-objective front; a three-objective front uses ``ceil(sqrt(n_points))`` bounds per
        traded objective (a grid; its infeasible corner is skipped, not rejected).
    N : int, optional
        Slip-phase intervals.
    t_max : float, optional
        The longest engagement time, s (the upper end of a time sweep).
    progress : callable, optional
        ``progress(done, total)`` after each point.
    solver_options : mapping, optional
        As for :func:`~dmu_control.design.ocp.optimize_schedule` (IPOPT; bounds change per point).
    compiled : bool, optional
        As for :class:`~dmu_control.design.ocp.PressureOCP`; default ``True``: a front solves one design
        tens of times, which repays one compiler run.

    Returns
    -------
    ParetoFront

    Raises
    ------
    InputError
        For unknown objectives or fewer than 2 points.
    InfeasibleDesign
        When not even the unconstrained optimum exists (as :func:`optimize_schedule` says).
    """
    objs = parse_objectives(objectives, "pareto_study", "objectives")
    if n_points < 2:
        raise InputError("pareto_study", "n_points", f"needs at least 2 points, got {n_points}")
    traded = objs[1:]
    weights = _point_weights(objs)
    try:
        ocp = PressureOCP(sc, gear, N=N, t_max=t_max, solver="ipopt", solver_options=solver_options,
                          compiled=compiled)
    except InfeasibleDesign:  # say why, with the verified advice
        optimize_schedule(sc, gear, N=N, weights=weights, t_max=t_max, solver="ipopt", solver_options=solver_options)
        raise
    base = optimize_schedule(sc, weights=weights, ocp=ocp)
    front = ParetoFront(objs, [])
    m = n_points if len(traded) == 1 else max(2, math.ceil(math.sqrt(n_points)))
    # the outer sweep: the last traded objective (time when it is traded) from its value at the
    # unconstrained optimum down to its least; the inner one (energy, with three objectives) likewise,
    # within each outer bound
    outer, inner = traded[-1], (traded[0] if len(traded) == 2 else None)
    combos: list[dict[str, float]] = []
    top = _predicted(base, outer)
    low = _least(ocp, outer, weights, base.solution, {})
    low = top if low is None or not low < top else low
    front.anchors[outer] = {"least": low, "at_optimum": top}
    for b in _bounds(low, top, m):
        if inner is None:
            combos.append({outer: b})
            continue
        at = _solve(ocp, weights, base.solution, {outer: b})
        if not at.usable:
            front.rejected.append({"bounds": {_bound_key(outer): b}, "reason": f"no optimum ({at.status})"})
            continue
        e_top = float(ocp.cost_terms(at.w)["slip_energy_J"])
        e_low = _least(ocp, inner, weights, at, {outer: b})
        e_low = e_top if e_low is None or not e_low < e_top else e_low
        front.anchors.setdefault(inner, {"least": e_low, "at_optimum": e_top})
        front.anchors[inner]["least"] = min(front.anchors[inner]["least"], e_low)
        front.anchors[inner]["at_optimum"] = max(front.anchors[inner]["at_optimum"], e_top)
        combos += [{outer: b, inner: e} for e in _bounds(e_low, e_top, m)]
    seed: Solution | None = base.solution
    for k, bounds in enumerate(combos):
        try:
            sol = _solve(ocp, weights, seed, bounds)
            if not sol.usable:
                raise ModelError(f"the NLP solver stopped without an optimum ({sol.status})")
            opt = finish(ocp, sol, weights, validate=True,
                         attempts=[{"start": "epsilon", "bounds": {_bound_key(o): v for o, v in bounds.items()},
                                    "status": sol.status, "iterations": sol.iterations}])
        except (ReplayMismatch, ModelError) as exc:
            front.rejected.append({"point": k, "bounds": {_bound_key(o): v for o, v in bounds.items()},
                                   "reason": str(exc)})
        else:
            front.points.append(ParetoPoint(k, dict(bounds), opt))
            seed = sol
        if progress is not None:
            progress(k + 1, len(combos))
    front.points, front.dominated = _efficient(front.points, objs)
    return front


def _efficient(points: list[ParetoPoint], objectives: tuple[str, ...]) -> tuple[list[ParetoPoint], list[ParetoPoint]]:
    """The points no other point dominates, and the others (replayed values)."""
    if len(points) < 2:
        return points, []
    vals = np.array([[p.value(o) for o in objectives] for p in points])
    tol = DOMINANCE_TOL * np.maximum(vals.max(axis=0) - vals.min(axis=0), 1e-12)
    keep, out = [], []
    for i, p in enumerate(points):
        better = np.all(vals <= vals[i] + 1e-9 * np.abs(vals[i]), axis=1) & np.any(vals < vals[i] - tol, axis=1)
        (out if np.any(better) else keep).append(p)
    return keep, out


def _predicted(opt: OptimalSchedule, objective: str) -> float:
    return float(opt.metrics[MEASURES[objective][0]])


def _bounds(lo: float, hi: float, m: int) -> list[float]:
    """``m`` bounds from the top (the unconstrained optimum's value) down to just above the least value."""
    if hi <= lo:
        return [hi]
    return [float(v) for v in np.linspace(hi, lo + EDGE * (hi - lo), m)]


def _bound_key(objective: str) -> str:
    return {"energy": "slip_energy_J", "time": "engagement_time_s"}[objective]


def pareto_front(sc: Scenario, gear: int | None = None, *, n_points: int = 12, N: int | None = None,
                 w_energy: Sequence[float] | None = None, t_max: float | None = None, solver: str | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 rejected: list[dict[str, Any]] | None = None,
                 warm: OptimalSchedule | None = None,
                 solver_options: Mapping[str, OptionValue] | None = None) -> list[OptimalSchedule]:
    """Jerk vs slip-energy trade-off: a warm-started sweep of ``w_energy`` at ``w_jerk = 1``.

    Every point is replay-validated.  A point whose replay does not confirm
    it raises :class:`ReplayMismatch`, unless a list ``rejected`` is given:
    then it is recorded there (weight and reason) and left out of the front.
    Points are returned in increasing ``w_energy``.  ``warm``, an optimum of
    the same problem size (e.g. at the default weights), warm-starts the first
    point too, which saves its cold solve.  ``solver_options`` as for
    :func:`optimize_schedule` (one problem is built for all points).
    """
    if w_energy is None:
        w_energy = list(np.geomspace(1e-3, 0.3, n_points))
    ws = sorted(float(v) for v in w_energy)
    ocp = PressureOCP(sc, gear, N=N, t_max=t_max, solver=solver, solver_options=solver_options)
    # start where the default weights are (a well-tried problem), then continue warm both ways
    w_def = weights_of(sc).w_energy
    i0 = int(np.argmin([abs(math.log(max(v, 1e-12) / max(w_def, 1e-12))) for v in ws]))
    res: dict[int, OptimalSchedule] = {}
    done = 0
    for order in (range(i0, len(ws)), range(i0 - 1, -1, -1)):
        prev = res.get(i0, warm) if order.start == i0 - 1 else warm
        for i in order:
            try:
                cur = optimize_schedule(sc, weights=Weights(1.0, ws[i], 0.0), ocp=ocp, warm=prev)
            except (ReplayMismatch, ModelError) as exc:
                if rejected is None:
                    raise
                rejected.append({"w_energy": ws[i], "reason": str(exc)})
            else:
                res[i] = prev = cur
            done += 1
            if progress is not None:
                progress(done, len(ws))
    return [res[i] for i in range(len(ws)) if i in res]


__all__ = [
    "MEASURES",
    "OBJECTIVES",
    "ObjectiveSpan",
    "ParetoFront",
    "ParetoPoint",
    "pareto_front",
    "pareto_study",
    "parse_objectives",
]
