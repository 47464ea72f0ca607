"""Frequency responses of a linear model: a grid dense around the modes, Bode data, resonance peaks."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import control
import numpy as np

from dmu_control.core.errors import ModelError
from dmu_control.linear.modal import modal_analysis
from dmu_control.linear.statespace import LinearModel

__all__ = ["BODE_PAIRS", "frequency_grid", "frequency_response_columns", "frequency_response_data",
           "resonance_peaks", "transfer_at"]

#: Input -> output pairs of the Bode analysis (docs/linear.md).
BODE_PAIRS: tuple[tuple[str, str], ...] = (("Mk", "dphi"), ("Mk", "n2"), ("Mk", "a"), ("Mr", "dphi"))


def frequency_grid(
    modes_hz: Sequence[float],
    damping: Sequence[float] | None = None,
    n: int = 2000,
    f_min: float | None = None,
    f_max: float | None = None,
) -> np.ndarray:
    """A frequency grid (rad/s) of ``n`` points, dense around the modal frequencies.

    Half of the points form a logarithmic base grid over ``f_min..f_max``
    (default two decades below / one above the modes); the other half are
    shared among the modes, linearly spaced over ``f (1 +- 6 zeta)`` (zeta at
    least 0.5 %), where the peak of a lightly damped mode lies.
    """
    fm = [f for f in modes_hz if f > 0]
    zs = list(damping) if damping is not None else [0.05] * len(fm)
    zs = [max(z if z is not None else 0.05, 0.005) for z in zs][: len(fm)] + [0.05] * (len(fm) - len(zs))
    lo = f_min if f_min is not None else (min(fm) / 100 if fm else 0.01)
    hi = f_max if f_max is not None else (max(fm) * 10 if fm else 100.0)
    if not (0 < lo < hi):
        raise ModelError(f"bad frequency range {lo:g}..{hi:g} Hz")
    n_dense = (n // 2) // max(len(fm), 1) if fm else 0
    dense = [np.linspace(f * max(1 - 6 * z, 0.05), f * (1 + 6 * z), n_dense) for f, z in zip(fm, zs)]
    dense_f = np.unique(np.concatenate(dense)) if dense else np.zeros(0)
    dense_f = dense_f[(dense_f > lo) & (dense_f < hi)]
    base = np.geomspace(lo, hi, n - len(dense_f))
    f = np.unique(np.concatenate([base, dense_f]))
    while len(f) < n:  # coincident points (measure zero): fill the widest gaps
        k = int(np.argmax(np.diff(np.log(f))))
        f = np.insert(f, k + 1, math.sqrt(f[k] * f[k + 1]))
    return 2 * math.pi * f


def transfer_at(lm: LinearModel, omega: np.ndarray, pair: tuple[str, str]) -> np.ndarray:
    """``C (j w I - A)^-1 B + D`` of one pair at frequencies ``omega`` (rad/s), batched.

    Used for peak refinement and sweeps, where calling the system object per
    point costs more than the whole grid; it agrees with
    ``control.frequency_response`` to rounding (tested).
    """
    sys = lm.sys
    i, o = sys.input_labels.index(pair[0]), sys.output_labels.index(pair[1])
    w = np.atleast_1d(np.asarray(omega, float))
    n = sys.nstates
    Z = 1j * w[:, None, None] * np.eye(n)[None] - sys.A[None]
    X = np.linalg.solve(Z, np.broadcast_to(sys.B[:, [i]], (len(w), n, 1)))
    return (sys.C[o] @ X)[..., 0] + sys.D[o, i]


def frequency_response_data(
    lm: LinearModel,
    omega: np.ndarray | None = None,
    pairs: Sequence[tuple[str, str]] = BODE_PAIRS,
    n: int = 2000,
) -> dict[str, Any]:
    """Bode data of input -> output pairs, from ``control.frequency_response``.

    Parameters
    ----------
    lm : LinearModel
    omega : ndarray, optional
        Frequencies, rad/s (default :func:`frequency_grid` around the modes).
    pairs : sequence of (input, output)
    n : int
        Grid size when ``omega`` is not given.

    Returns
    -------
    dict
        ``omega`` (rad/s), ``f_hz``, ``pairs`` and ``H`` (dict ``(input, output)``
        -> complex ndarray, SI units of output per input), ``mag_db``,
        ``phase_deg`` (unwrapped) per pair.
    """
    if omega is None:
        modes = modal_analysis(lm)
        el = [m for m in modes if not m["rigid_body"]]
        omega = frequency_grid([m["freq_hz"] for m in el], [m["damping_ratio"] for m in el], n)
    omega = np.asarray(omega, float)
    resp = control.frequency_response(lm.sys, omega)
    fr = np.asarray(resp.frdata)
    ins, outs = list(lm.sys.input_labels), list(lm.sys.output_labels)
    H, mag, ph = {}, {}, {}
    for i, o in pairs:
        if i not in ins or o not in outs:
            raise ModelError(f"no transfer {i} -> {o} in the model (inputs {ins}, outputs {outs})")
        h = fr[outs.index(o), ins.index(i)]
        H[(i, o)] = h
        with np.errstate(divide="ignore"):
            mag[(i, o)] = 20 * np.log10(np.abs(h))
        ph[(i, o)] = np.degrees(np.unwrap(np.angle(h)))
    return {"omega": omega, "f_hz": omega / (2 * math.pi), "pairs": list(pairs), "H": H, "mag_db": mag,
            "phase_deg": ph}


def frequency_response_columns(data: Mapping[str, Any]) -> dict[str, list[Any]]:
    """``frequency_response.csv`` columns: ``f_hz, input, output, mag_db, phase_deg``."""
    cols: dict[str, list[Any]] = {"f_hz": [], "input": [], "output": [], "mag_db": [], "phase_deg": []}
    for pr in data["pairs"]:
        nf = len(data["f_hz"])
        cols["f_hz"] += [float(f) for f in data["f_hz"]]
        cols["input"] += [pr[0]] * nf
        cols["output"] += [pr[1]] * nf
        cols["mag_db"] += [float(v) for v in data["mag_db"][pr]]
        cols["phase_deg"] += [float(v) for v in data["phase_deg"][pr]]
    return cols


#: A resonance peak rises at least this far above the higher of its two troughs (its prominence), dB: a
#: rounding-size bump on a flat curve stands 1e-5 dB high, the weakest genuine peak of the shipped scenarios 0.23 dB.
MIN_PROMINENCE_DB = 0.01


def _prominence_db(g: np.ndarray, k: int) -> float:
    """Height of the local maximum ``g[k]`` above the higher of the lowest points between it and the nearest
    higher value on each side (or the end of the grid), dB."""
    left = g[:k][::-1]
    i = np.nonzero(left > g[k])[0]
    lo_l = float(np.min(left[:i[0]] if i.size else left))
    right = g[k + 1:]
    i = np.nonzero(right > g[k])[0]
    lo_r = float(np.min(right[:i[0]] if i.size else right))
    base = max(lo_l, lo_r)
    return math.inf if base <= 0 else 20.0 * math.log10(g[k] / base)


def resonance_peaks(lm: LinearModel, data: Mapping[str, Any], modes: list[dict[str, Any]] | None = None
                    ) -> list[dict[str, Any]]:
    """Local maxima of ``|H|`` on the grid at least :data:`MIN_PROMINENCE_DB` above their troughs, refined by
    a bounded 1-D search.

    Returns
    -------
    list of dict
        ``input, output, f_hz, gain`` (SI output per input), ``mag_db`` and
        ``mode`` (index of the nearest elastic mode, or None).
    """
    from scipy.optimize import minimize_scalar  # only here: scipy.optimize is slow to import

    modes = modal_analysis(lm) if modes is None else modes
    el = [m for m in modes if not m["rigid_body"]]
    w = data["omega"]
    peaks = []
    for pr in data["pairs"]:
        g = np.abs(data["H"][pr])
        for k in range(1, len(g) - 1):
            if not (g[k] > g[k - 1] and g[k] >= g[k + 1]) or g[k] <= 0:
                continue
            if _prominence_db(g, k) < MIN_PROMINENCE_DB:  # a bump of rounding size on a flat curve
                continue

            def neg(lw: float, pr: tuple[str, str] = pr) -> float:
                return -float(np.abs(transfer_at(lm, np.array([math.exp(lw)]), pr))[0])

            r = minimize_scalar(neg, bounds=(math.log(w[k - 1]), math.log(w[k + 1])), method="bounded",
                                options={"xatol": 1e-10})
            wp, gp = (math.exp(r.x), -r.fun) if -r.fun >= g[k] else (float(w[k]), float(g[k]))
            fp = wp / (2 * math.pi)
            near = min(el, key=lambda m: abs(math.log(m["freq_hz"] / fp))) if el else None
            peaks.append({"input": pr[0], "output": pr[1], "f_hz": fp, "gain": gp, "mag_db": 20 * math.log10(gp),
                          "mode": near["index"] if near else None})
    return peaks
