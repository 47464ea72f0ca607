"""Piecewise-linear tables over an array backend (numpy or CasADi), short or long.

:class:`Table1D` is re-exported by :mod:`dmu_control.model.chain` (and the
package root); it lives here so that the chain module holds the equations of
motion and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

Backend = SimpleNamespace

#: The numpy operations :meth:`Table1D.__call__` needs (the chain's full backend imports this module).
_NUMPY_MIN = SimpleNamespace(name="numpy", fmin=np.minimum, fmax=np.maximum)

#: Breakpoints above which a :class:`Table1D` is evaluated by an interpolant instead of a sum of ramps.
LONG_TABLE = 64


def _rounded_ramp(bk: Backend, d: Any, eps: float) -> Any:
    """``max(d, 0)`` with its corner rounded over ``|d| < eps``: ``2 eps (s^3 - s^4 / 2)`` with
    ``s = (d + eps) / (2 eps)`` clipped to [0, 1], plus ``max(d - eps, 0)``.  Value, slope and curvature
    are continuous at ``d = +-eps`` (the slope is the smoothstep ``3 s^2 - 2 s^3``)."""
    s = bk.fmin(bk.fmax((d + eps) / (2.0 * eps), 0.0), 1.0)
    return 2.0 * eps * (s**3 - 0.5 * s**4) + bk.fmax(d - eps, 0.0)


@dataclass(frozen=True)
class Table1D:
    """Piecewise-linear table, held constant outside its range.

    Written as a sum of ramps so that the same expression evaluates with
    numpy and with CasADi symbols (no interpolant object needed).  A table
    of more than :data:`LONG_TABLE` breakpoints (a measured or optimised
    pressure schedule of 10^4..10^6 rows) would make that expression, and
    every evaluation of it, as long as the table: it is evaluated by a
    CasADi ``linear`` interpolant (a binary search, called from the ``SX``
    graph) and by ``np.interp``, at a cost independent of its length.

    Parameters
    ----------
    x, y : sequence of float
        Strictly increasing breakpoints and the values at them.
    corner : float
        Rounded corners (0: none, the exact piecewise-linear table; at most
        0.5).  Each inner kink ``ds * max(q - x_i, 0)`` is blended over
        ``|q - x_i| < eps``, ``eps = corner * (the shorter neighbouring
        segment)``, by the quartic of :func:`_rounded_ramp`: twice continuously
        differentiable, the exact table outside the blends, ``3 ds eps / 16``
        off at the breakpoint itself.  For curves a data sheet samples at a few speeds
        (an engine's full-load and drag torque): their kinks are an artefact
        of the linear interpolation, and inside a collocation interval they
        stall the optimiser's Newton method (:mod:`dmu_control.model.engine`).
        Ignored by long tables.
    """

    x: tuple[float, ...]
    y: tuple[float, ...]
    corner: float = 0.0

    def __post_init__(self) -> None:
        if len(self.x) != len(self.y) or len(self.x) < 1:
            raise ValueError("table needs equally many x and y values (at least one)")
        if not 0.0 <= self.corner <= 0.5:
            raise ValueError("table corner rounding must lie in [0, 0.5]")
        if len(self.x) > LONG_TABLE:
            if not np.all(np.diff(np.asarray(self.x, dtype=float)) > 0):
                raise ValueError("table breakpoints must be strictly increasing")
        elif any(b <= a for a, b in zip(self.x, self.x[1:])):
            raise ValueError("table breakpoints must be strictly increasing")

    def __getstate__(self) -> dict[str, Any]:
        # the cached interpolant is rebuilt where it is needed (a worker process), not pickled
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_cache")}

    def _long(self, bk: Backend, qc: Any) -> Any:
        """A long table at the clipped argument ``qc`` (linear below ``x[0]`` when ``qc`` is not clipped there)."""
        if bk.name == "numpy":
            x, y = self.x, self.y
            xa = self.__dict__.get("_cache_x")
            if xa is None:  # converting a long tuple costs more than the interpolation: once
                xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
                self.__dict__["_cache_x"], self.__dict__["_cache_y"] = xa, ya
            out = np.interp(qc, xa, self.__dict__["_cache_y"])
            s0 = (y[1] - y[0]) / (x[1] - x[0])
            return np.where(np.asarray(qc) < x[0], y[0] + s0 * (np.asarray(qc) - x[0]), out)
        fn = self.__dict__.get("_cache_interpolant")
        if fn is None:
            fn = ca.interpolant("table", "linear", [np.asarray(self.x, dtype=float)], np.asarray(self.y, dtype=float))
            self.__dict__["_cache_interpolant"] = fn  # frozen dataclass: the cache is not a field
        return fn(qc)

    @classmethod
    def constant(cls, value: float) -> Table1D:
        """A table with a single value."""
        return cls((0.0,), (float(value),))

    def __call__(self, bk: Backend, q: Any, extrapolate_below: bool = False) -> Any:
        x, y = self.x, self.y
        if len(x) == 1:
            return y[0] + 0.0 * q
        qc = bk.fmin(q, x[-1]) if extrapolate_below else bk.fmin(bk.fmax(q, x[0]), x[-1])
        if len(x) > LONG_TABLE:
            return self._long(bk, qc)
        slopes = [(y[i + 1] - y[i]) / (x[i + 1] - x[i]) for i in range(len(x) - 1)]
        out = y[0] + slopes[0] * (qc - x[0])
        for i in range(1, len(slopes)):
            ds = slopes[i] - slopes[i - 1]
            if ds == 0.0:
                continue
            if self.corner > 0.0:
                out = out + ds * _rounded_ramp(bk, qc - x[i], self.corner * min(x[i] - x[i - 1], x[i + 1] - x[i]))
            else:
                out = out + ds * bk.fmax(qc - x[i], 0.0)
        return out

    def piece(self, q: Any, i: int) -> Any:
        """The ``i``-th linear piece (between breakpoints ``i`` and ``i + 1``), continued on both sides.

        An optimiser that keeps ``q`` inside one piece (e.g. the OCP's
        sub-phases between the mu-table breakpoints) evaluates it smoothly up
        to and across the piece's ends, where the table itself has kinks.
        """
        x, y = self.x, self.y
        if len(x) == 1:
            return y[0] + 0.0 * q
        i = min(max(int(i), 0), len(x) - 2)
        return y[i] + (y[i + 1] - y[i]) / (x[i + 1] - x[i]) * (q - x[i])

    def numeric(self, q: float | np.ndarray) -> float | np.ndarray:
        """Evaluate with numpy (``np.interp`` inside the range when the corners are not rounded)."""
        if self.corner > 0.0 and 2 < len(self.x) <= LONG_TABLE:
            return self(_NUMPY_MIN, np.asarray(q, dtype=float))
        return np.interp(q, self.x, self.y)


__all__ = ["LONG_TABLE", "Table1D"]
