"""Locating events: where an event function of the current mode reaches zero.

An event is bracketed on the output grid (or, when a detector saw it begin
and end between two samples, on a finer grid of that interval) and its time
found by a safeguarded Newton method on the step integrator (the event
function's time derivative comes from the model; not interpolated, not
smoothed), to ~1e-14 s in typically three integrator calls; the state at the
event is the integrator's.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from dmu_control.core.errors import ModelError

if TYPE_CHECKING:
    from dmu_control.sim.modes import Mode


def locate(m: Mode, step: Any, ta: float, xa: np.ndarray, uh: np.ndarray, w: tuple[float, float], i: int,
           ga: float, Hb: float, gb: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Offset ``H`` in ``(0, Hb]`` at which event function ``i`` reaches zero.

    ``ga >= 0`` at ``ta`` and ``gb < 0`` at ``ta + Hb``.  Newton's method on
    the integrated trajectory (``g`` and ``dg/dt`` from the model, the state
    from the integrator), started from the secant and kept inside the
    bracket; a step that leaves it, or a slow one, falls back to bisection.
    Typically three integrator calls reach ~1e-14 s.

    Returns
    -------
    H, x, dq
        The offset, the integrator's state there and the quadratures gained.
    """
    lo, hi, glo, ghi = 0.0, Hb, ga, gb
    xtol = 1e-14 * max(1.0, ta)
    H = lo + (hi - lo) * glo / (glo - ghi)
    # Guard against stagnation: the integrated g is continuous in H only to the integrator's accuracy
    # (a variable-length call), so near the root it may jump by ~1e-5 and Newton or the secant then creeps
    # towards it by steps far below the bracket (measured: 100 iterations short of 5e-14 s in an NMPC launch).
    # When four iterations have not halved the bracket, the next point is its midpoint (Newton converges in
    # about three, so the usual path is unchanged).
    width, since = hi - lo, 0
    for _ in range(200):
        if not lo < H < hi:
            H = 0.5 * (lo + hi)
        xe, dq = step(ta, xa, H, uh, w)
        g, gd = m.g_and_rate(min(max(ta + H, w[0]), w[1]), xe, uh)
        gi, gdi = float(g[i]), float(gd[i])
        if gi >= 0:
            lo, glo = H, gi
        else:
            hi, ghi = H, gi
        dH = -gi / gdi if gdi != 0.0 and math.isfinite(gdi) else math.inf
        # converged: the next Newton step (or the bracket) is below the time resolution; the
        # evaluated point is the event (its state is the integrator's, |g| ~ |g'| * xtol)
        if gi == 0.0 or hi - lo <= xtol or abs(dH) <= xtol:
            return H, xe, dq
        H_new = H + dH
        since += 1
        if hi - lo <= 0.5 * width:
            width, since = hi - lo, 0
        if since >= 4 or not lo < H_new < hi:  # no progress, or Newton left the bracket: bisect
            H_new = 0.5 * (lo + hi)
            since = 0 if since >= 4 else since
        elif abs(dH) > 0.5 * (hi - lo):  # a long Newton step: the secant on the bracket instead
            H_new = lo + (hi - lo) * glo / (glo - ghi)
        H = H_new
    raise ModelError(f"event location did not converge at t = {ta:.6g} s")  # pragma: no cover


def time_to_zero(T: np.ndarray, G: np.ndarray) -> float | None:
    """Shortest time after ``T[-1]`` at which a falling event function reaches zero (parabolic extrapolation)."""
    j = max(1, (G.shape[1] - 1) // 4)
    t0, t1, t2 = T[-1 - 2 * j], T[-1 - j], T[-1]
    best = None
    # only functions falling monotonically over the fitted window: an oscillating one (a stuck clutch's
    # torque margin while the coupling rings after lock-up) is not extrapolated
    mono = np.all(np.diff(G[:, -1 - 2 * j:], axis=1) < 0, axis=1)
    for g0, g1, g2, ok in zip(G[:, -1 - 2 * j], G[:, -1 - j], G[:, -1], mono):
        if not ok or not g2 > 0:
            continue
        tau = _parabola_zero(t0 - t2, t1 - t2, g0, g1, g2)
        if tau is not None and (best is None or tau < best):
            best = tau
    return best


def _parabola_zero(s0: float, s1: float, g0: float, g1: float, g2: float) -> float | None:
    """First positive zero of ``g(s) = g2 + b s + c s^2`` through ``(s0, g0), (s1, g1), (0, g2)``."""
    d0, d1 = (g0 - g2) / s0, (g1 - g2) / s1
    c = (d0 - d1) / (s0 - s1)
    b = d1 - c * s1
    disc = b * b - 4 * c * g2
    if c != 0 and disc >= 0:
        roots = [(-b - math.sqrt(disc)) / (2 * c), (-b + math.sqrt(disc)) / (2 * c)]
    else:
        roots = [-g2 / b] if b < 0 else []
    pos = [r for r in roots if r > 0]
    if not pos and b < 0:
        pos = [-g2 / b]  # decelerating: the tangent's zero is a lower bound
    return min(pos) if pos else None
