"""Figures of a closed-loop NMPC launch: predicted vs actual slip, the command and the passenger acceleration."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from dmu_control.closedloop.nmpc import MpcRun
from dmu_control.core.units import BAR
from dmu_control.report.figures import STYLE, save


def mpc_figure_of(run: MpcRun, title: str = "") -> Figure:
    """Three panels: the slip (actual, reference and the horizon's predictions), the commanded pressure (actual
    and the reference's) and the passenger acceleration (actual and reference)."""
    res, ref = run.result, run.reference
    with plt.style.context(STYLE):
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        ax = axes[0]
        ax.plot(res.t, res.y["slip"], color="tab:blue", label="actual")
        ax.plot(ref.t, ref.slip, color="k", linestyle=":", label="reference (nominal optimum)")
        for i, (_, times, slip) in enumerate(run.predictions):
            ax.plot(times, slip, color="tab:red", linewidth=0.8, alpha=0.7, label="predicted" if i == 0 else None)
        ax.set_ylabel("clutch slip [rad/s]")
        ax.legend(loc="best")
        ax = axes[1]
        ax.plot(res.t, res.y["p_cmd"] / BAR, color="tab:blue", label="commanded at the valve")
        ax.plot(res.t, res.y["p"] / BAR, color="tab:cyan", linewidth=0.8, label="chamber")
        ax.plot(ref.t, ref.command / BAR, color="k", linestyle=":", label="reference command")
        ax.set_ylabel("pressure [bar]")
        ax.legend(loc="best")
        ax = axes[2]
        ax.plot(res.t, res.y["a_passenger"], color="tab:blue", label="actual")
        ax.plot(ref.t, ref.accel, color="k", linestyle=":", label="reference")
        ax.set_ylabel("passenger accel. [m/s$^2$]")
        ax.set_xlabel("time [s]")
        ax.legend(loc="best")
        t_end = float(res.t[-1])
        for a in axes:
            a.set_xlim(0.0, t_end)
        st = run.step_times()
        fig.suptitle(f"{title}NMPC launch: step median {1e3 * st['median_step_s']:.1f} ms, "
                     f"p99 {1e3 * st['p99_step_s']:.1f} ms, {run.fallbacks} fallbacks")
        fig.tight_layout()
    return fig


def mpc_figure(run: MpcRun, stem: Path, title: str = "") -> list[Path]:
    """Write :func:`mpc_figure_of` as ``stem.png`` / ``stem.svg``."""
    return save(mpc_figure_of(run, title), Path(stem))

