"""Figures of an optimal pressure schedule: pressure, speeds, jerk, slip power, Pareto front.

Each figure overlays the OCP prediction (node values, markers), the
event-exact replay (lines) and, when given, the best linear ramp (dashed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from dmu_control.core.units import BAR, RPM
from dmu_control.report.figures import STYLE


def _lockup(ax: Any, t: float | None) -> None:
    if t is not None:
        ax.axvline(t, color="k", linewidth=0.6, linestyle=":")


def _base(opt: Any, ramp: Any, key: str, scale: float, ylabel: str, title: str,
          ocp_key: str | None = None, ramp_style: str = "--") -> Figure:
    res = opt.result
    tr = opt.trajectory
    with plt.style.context(STYLE):
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(res.t, res.y[key] * scale, label="optimal (replay)")
        if ocp_key is not None:
            ax.plot(tr["t"], tr[ocp_key] * scale, linestyle="none", marker=".", markersize=3,
                    label="optimal (OCP nodes)")
        if ramp is not None:
            r = ramp.result
            ax.plot(r.t, r.y[key] * scale, linestyle=ramp_style, color="tab:gray", label="best linear ramp")
            _lockup(ax, ramp.metrics.get("lockup_time_s"))
        _lockup(ax, opt.replay.get("engagement_time_s"))
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(loc="best")
        fig.tight_layout()
    return fig


def pressure_figure(opt: Any, ramp: Any = None) -> Figure:
    """Commanded and actual clutch pressure, bar."""
    fig = _base(opt, ramp, "p_cmd", 1.0 / BAR, "pressure [bar]", "clutch pressure command (actual dotted)",
                "p_cmd")
    ax = fig.axes[0]
    with plt.style.context(STYLE):
        ax.plot(opt.result.t, opt.result.y["p"] / BAR, linestyle=":", color="tab:blue", label="actual (replay)")
        ax.legend(loc="best")
    return fig


def speeds_figure(opt: Any, ramp: Any = None) -> Figure:
    """Clutch input and output speeds, rpm."""
    res = opt.result
    with plt.style.context(STYLE):
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(res.t, res.y["n1"] / RPM, label="$n_1$ engine (optimal)")
        ax.plot(res.t, res.y["n2"] / RPM, label="$n_2$ clutch output (optimal)")
        if ramp is not None:
            r = ramp.result
            ax.plot(r.t, r.y["n1"] / RPM, linestyle="--", color="tab:gray", label="$n_1$, $n_2$ best ramp")
            ax.plot(r.t, r.y["n2"] / RPM, linestyle="--", color="tab:gray")
        _lockup(ax, opt.replay.get("engagement_time_s"))
        ax.set_xlabel("time [s]")
        ax.set_ylabel("speed [rpm]")
        ax.set_title("clutch speeds")
        ax.legend(loc="best")
        fig.tight_layout()
    return fig


def jerk_figure(opt: Any, ramp: Any = None) -> Figure:
    """Vehicle jerk, m/s^3 (exact from the dynamics)."""
    return _base(opt, ramp, "jerk", 1.0, "jerk [m/s$^3$]", "vehicle jerk", "jerk")


def slip_power_figure(opt: Any, ramp: Any = None) -> Figure:
    """Clutch slip power, kW."""
    return _base(opt, ramp, "P_slip", 1e-3, "slip power [kW]", "clutch slip power", "P_slip")


def pareto_figure(rows: Sequence[dict[str, Any]], ramp: dict[str, Any] | None = None) -> Figure:
    """Replayed peak |jerk| vs slip energy of the Pareto sweep (and the best ramp)."""
    with plt.style.context(STYLE):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        e = [r["replay_slip_energy_J"] / 1e3 for r in rows]
        j = [r["replay_rms_jerk_m_s3"] for r in rows]
        pk = [r["replay_peak_abs_jerk_m_s3"] for r in rows]
        ax.plot(e, j, marker="o", label="optimal: RMS jerk")
        ax.plot(e, pk, marker="s", linestyle="--", label="optimal: peak |jerk|")
        if ramp is not None:
            ax.plot([ramp["slip_energy_J"] / 1e3], [ramp["peak_abs_jerk_m_s3"]], marker="x", color="k",
                    linestyle="none", label="best linear ramp: peak |jerk|")
        ax.set_xlabel("slip energy [kJ]")
        ax.set_ylabel("jerk [m/s$^3$]")
        ax.set_title("jerk vs slip energy (replayed)")
        ax.legend(loc="best")
        fig.tight_layout()
    return fig


#: How each objective of a front is plotted: ``pareto.csv`` column, scale, axis label.
_AXES = {"jerk": ("replay_passenger_rms_jerk_m_s3", 1.0, "passenger RMS jerk [m/s$^3$]"),
         "energy": ("replay_slip_energy_J", 1e-3, "slip energy [kJ]"),
         "time": ("replay_engagement_time_s", 1.0, "engagement time [s]")}


def front_figure(rows: Sequence[dict[str, Any]], objectives: Sequence[str], spans: dict[str, dict[str, Any]],
                 ramp: dict[str, Any] | None = None) -> Figure:
    """A Pareto front over its real range: axes from zero, each traded objective's span in its label.

    Two objectives: the minimised one against the bounded one.  Three: jerk against engagement time,
    coloured by the slip energy.  ``rows`` are ``pareto.csv`` rows, ``spans`` the ``pareto.json`` spans."""
    objs = list(objectives)
    y_obj, x_obj = objs[0], objs[-1]
    c_obj = objs[1] if len(objs) == 3 else None

    def label(o: str) -> str:
        sp = spans.get(o)
        extra = f" (front spans {100 * sp['span_rel']:.0f} %)" if sp else ""
        return _AXES[o][2] + extra

    def col(o: str) -> list[float]:
        key, scale, _ = _AXES[o]
        return [r[key] * scale for r in rows]

    with plt.style.context(STYLE):
        fig, ax = plt.subplots(figsize=(6.4, 4.6))
        x, y = col(x_obj), col(y_obj)
        if c_obj is None:
            ax.plot(x, y, marker="o", label="optimal (replayed)")
        else:
            sc = ax.scatter(x, y, c=col(c_obj), cmap="viridis", label="optimal (replayed)")
            fig.colorbar(sc, ax=ax, label=label(c_obj))
        if ramp is not None:
            rk = {"jerk": "passenger_rms_jerk_m_s3", "energy": "slip_energy_J", "time": "engagement_time_s"}
            rx, ry = ramp.get(rk[x_obj]), ramp.get(rk[y_obj])
            if rx is not None and ry is not None:
                ax.plot([rx * _AXES[x_obj][1]], [ry * _AXES[y_obj][1]], marker="x", color="k", linestyle="none",
                        label="best linear ramp")
        ax.set_xlim(left=0.0)
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel(label(x_obj))
        ax.set_ylabel(label(y_obj))
        ax.set_title(f"Pareto front: {' vs '.join(objs)} (epsilon-constraint, replayed)")
        ax.legend(loc="best")
        fig.tight_layout()
    return fig
