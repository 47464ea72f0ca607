"""Launch schedules: the clutch pressure command p(t) and, optionally, the engine-speed request
n_set(t), piecewise-linear tables read from and written to CSV (``t_s,p_bar[,n_set_rpm]``)."""

from __future__ import annotations

import csv
import difflib
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from dmu_control.core import limits
from dmu_control.core.errors import InputError
from dmu_control.core.inputs import read_text
from dmu_control.core.units import BAR, RPM
from dmu_control.model.chain import Backend
from dmu_control.model.table import Table1D


@dataclass(frozen=True)
class PressureSchedule:
    """Commanded clutch pressure (and optionally the engine-speed request), piecewise linear in time,
    held outside its range.

    Attributes
    ----------
    t_s : tuple of float
        Strictly increasing times, s.
    p_pa : tuple of float
        Pressures, Pa.
    w_set : tuple of float or None
        Engine-speed request of the governor at the same times, rad/s; ``None``:
        the scenario's constant ``engine.speed_setpoint``.
    """

    t_s: tuple[float, ...]
    p_pa: tuple[float, ...]
    w_set: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        _ = self.table  # validates monotonicity and lengths (and keeps the table: a long one is costly)
        if self.w_set is not None:
            _ = self._speed_table

    def speed_request(self, bk: Backend, t: Any) -> Any:
        """Engine-speed request at time ``t``, rad/s (only when :attr:`w_set` is given)."""
        if self.w_set is None:
            raise ValueError("this schedule carries no engine-speed request")
        return self._speed_table(bk, t)

    @cached_property
    def table(self) -> Table1D:
        """The pressure table (built once)."""
        return Table1D(self.t_s, self.p_pa)

    @cached_property
    def _speed_table(self) -> Table1D:
        assert self.w_set is not None
        return Table1D(self.t_s, self.w_set)

    def __call__(self, bk: Backend, t: Any, delay: float = 0.0) -> Any:
        """Pressure at time ``t`` (backend-generic), optionally delayed."""
        return self.table(bk, t - delay)

    def sample(self, t: np.ndarray, delay: float = 0.0) -> np.ndarray:
        """Numeric samples, Pa."""
        return np.interp(np.asarray(t) - delay, self.t_s, self.p_pa)

    @classmethod
    def ramp(cls, t_start: float, p_start: float, rate: float, p_end: float) -> PressureSchedule:
        """0 until ``t_start``, a step to ``p_start``, then a ramp at ``rate`` Pa/s to ``p_end``."""
        t1 = t_start + max(p_end - p_start, 0.0) / rate
        if t_start <= 0:
            return cls((0.0, t1 - t_start), (p_start, p_end)) if t1 > 0 else cls((0.0,), (p_end,))
        eps = 1e-6
        return cls((0.0, t_start, t_start + eps, t1 + eps), (0.0, 0.0, p_start, p_end))


#: Columns of a schedule CSV: the two required ones and the optional engine-speed request.
COLUMNS = ("t_s", "p_bar", "n_set_rpm")
#: Plausible ranges of the values (the overflow-free working range of the tables and the simulator).
MAX_ABS_TIME_S = 1.0e6
#: Shortest step between two times of a schedule, s (no control unit commands a valve faster; below it
#: the slopes of the piecewise-linear command lose every digit and the command is silently wrong).
MIN_TIME_STEP_S = 1.0e-6
MAX_PRESSURE_BAR = 1.0e4
MAX_SPEED_RPM = 1.0e5
# A plain decimal number: Python's float() also reads "1_0" (as 10), " 1", "infinity" and "0x1p3".
_NOT_PLAIN = re.compile(r"[^0-9eE.+\-,\n \t]")
_NUMBER = re.compile(r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.IGNORECASE)


def read_csv(path: str | Path, p_max: float | None = None) -> PressureSchedule:
    """Read a ``t_s,p_bar[,n_set_rpm]`` CSV into a schedule.

    Other columns are ignored (a ``note`` column), except a misspelling of
    one of these (``n_set_rmp``) and a column given twice.  Reading costs
    a few microseconds per row: 10^6 rows (the limit,
    :data:`~dmu_control.core.limits.MAX_TABLE_ROWS`) in about two seconds.

    Raises
    ------
    InputError
        Naming the file, the line and the reason (missing, repeated or
        misspelt columns, a value that is not a plain finite number, times not
        strictly increasing, negative pressure, pressure above ``p_max``, a
        non-positive speed request, values out of their plausible range, too
        many rows, not a regular file).
    """
    p = Path(path)
    src = str(p)
    header, numbers, rows = _csv_rows(p)
    cols = _columns(src, header)
    if len(rows) == 0:
        raise InputError(src, None, "no data rows")
    if len(rows) > limits.MAX_TABLE_ROWS:
        raise InputError(src, None, f"{len(rows)} data rows, more than the {limits.MAX_TABLE_ROWS} allowed")
    t, pb, w = _values(src, header, numbers, rows, cols)
    first = _first_bad_row(t, pb, w, p_max)
    if first is not None:
        i, reason = first
        raise InputError(src, f"line {numbers[i]}", reason)
    ts = tuple(t.tolist())
    ps = tuple((pb * BAR).tolist())
    return PressureSchedule(ts, ps, tuple((w * RPM).tolist()) if w is not None else None)


def _csv_rows(p: Path) -> tuple[list[str], Sequence[int], list[list[str]] | np.ndarray]:
    """Header, line numbers and fields of the data rows (blank and ``#`` comment lines skipped).

    A plain numeric file (only the known columns, no quotes) is checked by one regular expression
    over the whole text and parsed by numpy: the data rows are then a float array.
    """
    # -sig: spreadsheet exports start with a byte-order mark
    text = read_text(p, max_bytes=limits.MAX_CSV_BYTES, encoding="utf-8-sig")
    lines = text.splitlines()
    if "#" not in text and all(lines) and lines:  # nothing to skip (the common, long case): no copies
        keep: Sequence[tuple[int, str]] = _Numbered(lines)
        numbers: Sequence[int] = range(2, len(lines) + 1)
    else:
        keep = [(n, ln) for n, ln in enumerate(lines, start=1) if ln.strip() and not ln.startswith("#")]
        numbers = [n for n, _ in keep[1:]]
    if not keep:
        raise InputError(str(p), None, "empty file; expected a header t_s,p_bar")
    header = [h.strip() for h in next(csv.reader([keep[0][1]]))]
    if '"' not in text and header and all(h in COLUMNS for h in header) and len(set(header)) == len(header):
        body = "\n".join(lines[1:]) if isinstance(keep, _Numbered) else "\n".join(ln for _, ln in keep[1:])
        cells = body.replace("\n", ",").split(",") if body else []
        # with these characters only, float() reads exactly the plain numbers of _NUMBER (no "1_0",
        # "infinity", "nan"); anything else, or a cell float() refuses, takes the row-by-row path
        if len(cells) == len(numbers) * len(header) and not _NOT_PLAIN.search(body):
            try:
                return header, numbers, np.array(cells, dtype=float).reshape(-1, len(header))
            except ValueError:
                pass
    if '"' in text:  # quoted fields: the csv module's reading (slower, rare)
        fields = list(csv.reader(ln for _, ln in keep))
    else:
        fields = [ln.split(",") for _, ln in keep]
    return header, numbers, fields[1:]


class _Numbered(Sequence[tuple[int, str]]):
    """``lines`` as ``(line number, line)`` pairs, without building the pairs."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines

    def __len__(self) -> int:
        return len(self.lines)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [(n + 1, ln) for n, ln in list(enumerate(self.lines))[i]]
        return (i + 1 if i >= 0 else len(self.lines) + i + 1), self.lines[i]


def _columns(src: str, header: list[str]) -> tuple[int, int, int | None]:
    """Indices of ``t_s``, ``p_bar`` and ``n_set_rpm`` (or ``None``) in the header."""
    for h in header:
        if header.count(h) > 1 and h in COLUMNS:
            raise InputError(src, "line 1", f"column {h!r} appears {header.count(h)} times")
        if h not in COLUMNS:
            close = difflib.get_close_matches(h, COLUMNS, n=1, cutoff=0.8)
            if close:
                raise InputError(src, "line 1", f"unknown column {h!r} (did you mean {close[0]!r}?)")
    for col in COLUMNS[:2]:
        if col not in header:
            raise InputError(src, "line 1", f"missing column {col!r} (header is {','.join(header)})")
    return header.index("t_s"), header.index("p_bar"), header.index("n_set_rpm") if "n_set_rpm" in header else None


def _values(src: str, header: list[str], numbers: Sequence[int], rows: list[list[str]] | np.ndarray,
            cols: tuple[int, int, int | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The three columns as arrays; a row with the wrong field count or a non-number is named."""
    if isinstance(rows, np.ndarray):  # already parsed (a plain numeric file)
        it, ip, iw = cols
        return rows[:, it].copy(), rows[:, ip].copy(), rows[:, iw].copy() if iw is not None else None
    width = len(header)
    for i, row in enumerate(rows):
        if len(row) != width:
            raise InputError(src, f"line {numbers[i]}", f"expected {width} fields, got {len(row)}")
    out: list[np.ndarray | None] = []
    for j, name in zip(cols, COLUMNS):
        if j is None:
            out.append(None)
            continue
        cells = [row[j].strip() for row in rows]
        match = _NUMBER.fullmatch
        for i, c in enumerate(cells):
            if match(c) is None:
                what = "not a number" if name != "n_set_rpm" else "n_set_rpm is not a number"
                raise InputError(src, f"line {numbers[i]}", f"{what}: {','.join(rows[i])}"[:240])
        out.append(np.array(cells, dtype=float))
    t, pb, w = out
    assert t is not None and pb is not None
    return t, pb, w


def _first_bad_row(t: np.ndarray, pb: np.ndarray, w: np.ndarray | None,
                   p_max: float | None) -> tuple[int, str] | None:
    """The first data row (index) that breaks a rule and why: the checks of each row in order, rows in order."""
    with np.errstate(all="ignore"):
        checks: list[tuple[np.ndarray, Callable[[int], str]]] = [
            (~(np.isfinite(t) & np.isfinite(pb)), lambda i: "values must be finite"),
            (np.abs(t) > MAX_ABS_TIME_S, lambda i: f"t_s {t[i]:g} s is outside +-{MAX_ABS_TIME_S:g} s"),
            (pb < 0, lambda i: f"negative pressure {pb[i]:g} bar"),
            (pb > MAX_PRESSURE_BAR, lambda i: f"pressure {pb[i]:g} bar is not plausible (above "
                                              f"{MAX_PRESSURE_BAR:g} bar)"),
        ]
        if p_max is not None:
            checks.append((pb * BAR > p_max * (1 + 1e-9),
                           lambda i: f"pressure {pb[i]:g} bar above p_max {p_max / BAR:g} bar"))
        if w is not None:
            checks.append((~np.isfinite(w) | (w <= 0), lambda i: f"n_set_rpm must be a positive speed, got {w[i]:g}"))
            checks.append((w > MAX_SPEED_RPM, lambda i: f"n_set_rpm {w[i]:g} is not plausible (above "
                                                        f"{MAX_SPEED_RPM:g} rpm)"))
        inc = np.zeros(t.shape, dtype=bool)
        inc[1:] = ~(t[1:] > t[:-1])
        checks.append((inc, lambda i: f"t_s must be strictly increasing ({t[i]:g} after {t[i - 1]:g})"))
        tiny = np.zeros(t.shape, dtype=bool)
        tiny[1:] = (t[1:] > t[:-1]) & (t[1:] - t[:-1] < MIN_TIME_STEP_S)
        checks.append((tiny, lambda i: f"t_s steps by {t[i] - t[i - 1]:g} s ({t[i]:g} after {t[i - 1]:g}), less than "
                                       f"the {MIN_TIME_STEP_S:g} s a schedule may resolve"))
    best: tuple[int, str] | None = None
    for bad, why in checks:  # the earliest row wins; within a row, the order above
        idx = np.flatnonzero(bad)
        if idx.size and (best is None or idx[0] < best[0]):
            best = (int(idx[0]), why(int(idx[0])))
    return best


def as_exported(s: PressureSchedule) -> PressureSchedule:
    """The schedule exactly as :func:`read_csv` reads back its :func:`to_csv_text` (the unit conversions
    to bar and rpm and back can move a value by an ulp, which an event-exact simulation can tell): what a
    replay of an exported schedule must simulate."""
    p = np.asarray(s.p_pa, dtype=float) / BAR * BAR
    w = None if s.w_set is None else tuple((np.asarray(s.w_set, dtype=float) / RPM * RPM).tolist())
    return PressureSchedule(tuple(float(v) for v in s.t_s), tuple(p.tolist()), w)


def _num(v: float) -> str:
    return repr(float(v))


def to_csv_text(s: PressureSchedule) -> str:
    """The schedule as ``t_s,p_bar[,n_set_rpm]`` CSV text (round-trips through :func:`read_csv`: each value
    in its shortest exact form, so that a simulation of the file is a simulation of this schedule, to the
    last digit of the unit conversion)."""
    if s.w_set is not None:
        lines = ["t_s,p_bar,n_set_rpm"] + [f"{_num(t)},{_num(p / BAR)},{_num(w / RPM)}"
                                           for t, p, w in zip(s.t_s, s.p_pa, s.w_set)]
        return "\n".join(lines) + "\n"
    lines = ["t_s,p_bar"] + [f"{_num(t)},{_num(p / BAR)}" for t, p in zip(s.t_s, s.p_pa)]
    return "\n".join(lines) + "\n"
