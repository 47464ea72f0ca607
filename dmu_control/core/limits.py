"""The documented size limits of every input, checked before any work is done.

An input that implies more than these is refused with one line (exit 2)
instead of running for hours or filling the memory; each number is the limit
named in the README's "Limits" table, and each check says which key or flag
to change.  The figures are set from measurements on a 2-core machine: a
simulation costs about 0.1 ms per output sample, mostly for writing the
time series; a sweep point or a robustness sample about 0.05-0.5 s.
"""

from __future__ import annotations

import os

#: Longest simulated time, s (a start-up settles in seconds; 10 minutes of running is not a start-up).
MAX_T_END_S = 600.0
#: Output samples of one simulation, ``t_end / output_step`` (about 25 s and 40 MB of timeseries.csv).
MAX_OUTPUT_SAMPLES = 200_000
#: Shortest output step, s (below it the event location tolerance is no longer small against it).
MIN_OUTPUT_STEP_S = 1e-6
#: Rows of a pressure-schedule CSV file (read in about 3 s, simulated in about 4 s).
MAX_TABLE_ROWS = 1_000_000
#: Rows of a scenario's ``[pressure]`` table (TOML is parsed at about 1 MB/s: longer schedules go in a CSV).
MAX_TOML_TABLE_ROWS = 100_000
#: Values of any other list in a scenario file (full-load curve, mu table, gear ratios).
MAX_LIST_LENGTH = 10_000
#: Size of a scenario or sweep file, bytes (a 10^5-row ``[pressure]`` table with units is about 3.3 MB).
MAX_SCENARIO_BYTES = 8 * 2**20
#: Size of a pressure-schedule CSV file, bytes.
MAX_CSV_BYTES = 128 * 2**20
#: Points of a sweep (grid product or random samples) and points x kinds.
MAX_SWEEP_POINTS = 10_000
MAX_SWEEP_TASKS = 20_000
#: Sampled vehicles of a robustness study (about 0.4 s of CPU each).
MAX_ROBUSTNESS_SAMPLES = 10_000
#: Longest engagement-time limit ``t_max`` of an optimisation, s.  No launch clutch is rated to slip for
#: a minute (clutch makers rate seconds, and the slip energy grows with every second of it); above this
#: the OCP's guess simulation and the advice search would grow without use.
MAX_ENGAGEMENT_TIME_S = 60.0
#: Collocation intervals of the slip phase (``--N``, ``optimization.intervals``) and of the settle window:
#: about 2.5 MB and 25 ms of IPOPT per iteration per 100 intervals; beyond 2000 the mesh is finer than
#: the 2 ms sample grid the replay compares it on.
MAX_OCP_INTERVALS = 2000
#: Points of a Pareto front (each one an optimisation and a replay, about 1-3 s).
MAX_PARETO_POINTS = 400
#: Frequency points of a Bode diagram.
MAX_FREQUENCY_POINTS = 100_000


def cpu_count() -> int:
    """CPUs this process may run on (the affinity mask where the platform has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def worker_count(requested: int | None, n_tasks: int) -> tuple[int, str | None]:
    """Worker processes for ``n_tasks`` tasks: at most the CPU count and the number of tasks.

    More processes than CPUs only share the same cores (and each costs its
    memory); more than tasks would idle.

    Parameters
    ----------
    requested : int or None
        ``--workers`` (``None``: the CPU count).
    n_tasks : int
        Tasks to distribute.

    Returns
    -------
    tuple of int and str or None
        The number of workers (>= 1) and, when a requested number was
        lowered, a note saying so (for stderr).
    """
    cpus = cpu_count()
    want = cpus if requested is None else int(requested)
    n = max(1, min(want, cpus, max(n_tasks, 1)))
    note = None
    if requested is not None and n < requested:
        why = f"the CPU count {cpus}" if n == cpus else f"the number of tasks ({n_tasks})"
        note = f"--workers {requested} lowered to {n} ({why})"
    return n, note


def simulation_size_problem(t_end: float, output_step: float) -> str | None:
    """Why a simulation of ``t_end`` s sampled every ``output_step`` s is refused, or ``None``."""
    if t_end > MAX_T_END_S:
        return f"{t_end:g} s is longer than the {MAX_T_END_S:g} s a simulation may cover"
    if output_step < MIN_OUTPUT_STEP_S:
        return f"output step {output_step:g} s is below the smallest allowed, {MIN_OUTPUT_STEP_S:g} s"
    n = t_end / output_step
    if n > MAX_OUTPUT_SAMPLES:
        return (f"{t_end:g} s at an output step of {output_step:g} s are {n:.3g} samples, more than the "
                f"{MAX_OUTPUT_SAMPLES} allowed (raise simulation.output_step or shorten the run)")
    return None
