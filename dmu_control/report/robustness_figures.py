"""Figures of an uncertainty study: metric distributions, open vs closed loop."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..scenario import Scenario  # noqa: E402
from .figures import STYLE, save  # noqa: E402

#: (metric column, axis label, scale) of the distribution panels.
PANELS: tuple[tuple[str, str, float], ...] = (
    ("lockup_time_s", "lock-up time [s]", 1.0),
    ("peak_abs_jerk_m_s3", "peak |jerk| during engagement [m/s$^3$]", 1.0),
    ("min_engine_speed_rpm", "minimum engine speed [rpm]", 1.0),
    ("slip_energy_J", "slip energy [kJ]", 1e-3),
)
_COLORS = {"open": "tab:orange", "closed": "tab:blue"}


def _values(rows: Sequence[dict[str, Any]], col: str) -> np.ndarray:
    v = [r.get(col) for r in rows]
    return np.array([float(x) for x in v if x is not None and x != "" and math.isfinite(float(x))])


def distribution_figure_of(rows: Sequence[dict[str, Any]], sc: Scenario | None = None,
                           loops: Sequence[str] = ("open", "closed")) -> Figure:
    """Histograms of the engagement metrics over the samples, one colour per loop."""
    with plt.style.context(STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
        for ax, (key, label, scale) in zip(axes.flat, PANELS):
            data = {loop: _values(rows, f"{loop}_{key}") * scale for loop in loops}
            allv = np.concatenate([d for d in data.values() if d.size] or [np.zeros(1)])
            lo, hi = float(allv.min()), float(allv.max())
            if key == "peak_abs_jerk_m_s3" and hi > 0:
                bins = np.geomspace(max(lo, 1e-3), hi * 1.001, 25)
                ax.set_xscale("log")
            else:
                bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 25)
            for loop, d in data.items():
                if d.size:
                    ax.hist(d, bins=bins, alpha=0.55, color=_COLORS.get(loop), label=f"{loop} loop (n={d.size})")
            if sc is not None and key == "peak_abs_jerk_m_s3":
                ax.axvline(sc.comfort.jerk_limit, color="k", linestyle=":", linewidth=0.8, label="comfort limit")
            ax.set_xlabel(label)
            ax.set_ylabel("samples")
        axes[0, 0].legend(loc="best")
        fails = []
        for loop in loops:
            f = [bool(r.get(f"{loop}_failed")) for r in rows]
            fails.append(f"{loop}: {sum(f) / max(len(f), 1):.0%} failed")
        fig.suptitle(f"{sc.name if sc else 'uncertainty study'}: {len(rows)} samples ({', '.join(fails)})")
        fig.tight_layout()
    return fig


def distribution_figure(rows: Sequence[dict[str, Any]], stem: Path, sc: Scenario | None = None) -> list[Path]:
    """Write :func:`distribution_figure_of` as ``stem.png`` / ``stem.svg``."""
    return save(distribution_figure_of(rows, sc), Path(stem))


def scatter_figure(rows: Sequence[dict[str, Any]], stem: Path, loops: Sequence[str] = ("open", "closed")) -> list[Path]:
    """Lock-up time vs vehicle mass, one colour per loop (failed samples hollow)."""
    with plt.style.context(STYLE):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for loop in loops:
            for failed, face in ((False, _COLORS.get(loop)), (True, "none")):
                sel = [r for r in rows if bool(r.get(f"{loop}_failed")) == failed
                       and r.get(f"{loop}_lockup_time_s") not in (None, "")]
                if sel:
                    ax.scatter([r["mass_kg"] / 1e3 for r in sel], [r[f"{loop}_lockup_time_s"] for r in sel],
                               s=14, facecolors=face, edgecolors=_COLORS.get(loop),
                               label=f"{loop} loop" + (" (failed)" if failed else ""))
        ax.set_xlabel("vehicle mass [t]")
        ax.set_ylabel("lock-up time [s]")
        ax.legend(loc="best")
        fig.tight_layout()
    return save(fig, Path(stem))
