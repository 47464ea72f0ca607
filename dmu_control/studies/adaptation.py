"""Adaptation across launches: the kiss-point offset the NMPC's estimator finds in one launch is the prior of
the next, as a transmission control unit adapts its kiss point between launches (docs/nmpc.md)."""

from __future__ import annotations

from dataclasses import dataclass

from dmu_control.closedloop.nmpc import MpcRun, NmpcController, run_nmpc
from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import ModelError
from dmu_control.studies.robustness import Criteria, engagement_metrics

__all__ = ["LEARNING_GAIN", "Adaptation", "Launch", "adapt_launches", "next_prior"]

#: Share of the difference between a launch's estimate and its prior that the next prior takes.
LEARNING_GAIN = 0.7


def next_prior(prior: float, estimate: float, gain: float = LEARNING_GAIN) -> float:
    """The next launch's pressure-offset prior, bar: ``prior + gain (estimate - prior)``."""
    return prior + gain * (estimate - prior)


@dataclass(frozen=True)
class Launch:
    """One launch of a sequence (:func:`adapt_launches`): a row of ``launches.csv``."""

    launch: int
    prior_offset_bar: float
    estimated_offset_bar: float
    estimated_load_Nm: float
    lockup_time_s: float | None
    passenger_filtered_peak_abs_jerk_m_s3: float
    slip_energy_J: float
    success: bool


@dataclass
class Adaptation:
    """A sequence of launches (:func:`adapt_launches`): a :class:`Launch` each, and the last launch's run."""

    launches: list[Launch]
    last: MpcRun


def adapt_launches(plant: Scenario, controller: NmpcController, n: int, t_end: float, *,
                   gain: float = LEARNING_GAIN, learnt_sigma: float = 0.1) -> Adaptation:
    """``n`` launches of one car, the kiss-point (pressure) offset learnt from one launch to the next.

    After each launch the estimator's offset at lock-up updates the prior of the next one,
    ``prior <- prior + gain (estimate - prior)`` (parameter adaptation, as a TCU adapts its kiss point
    between launches), with a smaller initial spread ``learnt_sigma`` bar.  The load term is not carried
    over: passengers and grade change from one launch to the next."""
    if n < 1:
        raise ModelError("adapt_launches: at least one launch")
    est = controller.estimator
    est.forget()
    out = []
    for k in range(n):
        prior = est.prior_offset
        run = run_nmpc(plant, controller, t_end)
        m = engagement_metrics(run.result, plant, Criteria())
        e = run.estimates
        out.append(Launch(k + 1, prior, e["pressure_offset_bar"], e["load_torque_Nm"], m["lockup_time_s"],
                          m["passenger_filtered_peak_abs_jerk_m_s3"], m["slip_energy_J"], bool(m["success"])))
        est.prior_offset = next_prior(prior, e["pressure_offset_bar"], gain)
        est.prior_sigma = learnt_sigma
    return Adaptation(out, run)
