"""Design studies: sweeps over scenario parameters, run in parallel, resumable.

A sweep file is TOML with a top-level ``[sweep]`` table (which is how it is
told apart from a scenario in ``scenarios/``)::

    [sweep]
    name = "gear_mass_mu"
    scenario = "railcar_laden"          # base scenario: shipped name or path (relative to this file)
    kinds = ["simulation", "modal"]     # what each point computes
    mode = "grid"                       # "grid" (cartesian product) or "random"
    samples = 20                        # random mode: number of points
    seed = 1                            # random mode: numpy Generator seed

    [sweep.parameters]                  # "section.key" of the scenario -> values
    "gearbox.gear" = [1, 2]
    "vehicle.mass" = ["40 t", "56 t"]   # grid: a list; random: a list (choice) or {min, max}
    "clutch.friction_coefficient" = {min = 0.08, max = 0.12}

Every value goes through the scenario loader (units, validation): a point is
the base scenario's TOML with its parameters replaced.  Point kinds:

* ``simulation``: event-exact start-up with the scenario's schedule ->
  the scalar metrics of :func:`dmu_control.sim.metrics.compute_metrics`;
* ``modal``: :func:`dmu_control.linear.statespace.linear_model` +
  :func:`~dmu_control.linear.modal.modal_analysis` of the flexible drive -> the
  first elastic modes' frequencies and damping ratios;
* ``optimisation``: :func:`dmu_control.design.ocp.optimize_schedule` -> the
  replayed metrics of the optimum and the solver status.

A point that raises is recorded (``status = "error"`` and the error text)
and the sweep goes on.  Each finished point is written at once, atomically,
to ``OUT/points/<id>.json`` (``id`` = index and a hash of the point's
definition); a rerun with the same ``--out`` skips the points already there,
so an interrupted sweep resumes where it stopped and gives the same
``results.csv`` as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from dmu_control.config.provenance import portable_path
from dmu_control.core import signals
from dmu_control.core.errors import InputError
from dmu_control.core.limits import cpu_count
from dmu_control.core.output import (
    MANIFEST,
    ProgressBar,
    canonical_json,
    check_output_folder,
    csv_text,
    json_text,
    manifest_text,
    publish,
    read_manifest,
    remove_stale,
    staging_folder,
    write_atomic,
)
from dmu_control.studies.sweep_file import (
    KIND_ALIASES,
    KINDS,
    Sweep,
    count_points,
    load_sweep,
    range_value,
    sweep_from_dict,
    sweep_key,
)

__all__ = ["BASE_COLUMNS", "KINDS", "Interrupted", "Sweep", "count_points", "evaluate_point", "load_sweep",
           "parallel_map", "point_id", "points_of", "run_sweep", "run_tasks", "scenario_of", "sweep_from_dict"]

_KIND_ALIASES = KIND_ALIASES
#: Leading columns of ``results.csv`` (then the parameters, then the kind's values).
BASE_COLUMNS: tuple[str, ...] = ("point", "kind", "status", "error")
#: Seconds to wait for a Dask scheduler to answer before ``--scheduler`` is refused.
DASK_CONNECT_TIMEOUT_S = 5.0
_ADDRESS = re.compile(r"(tcp|tls|ucx|ws|wss)://[A-Za-z0-9._\-\[\]:]+:\d{1,5}/?|inproc://\S+")


# --------------------------------------------------------------------------
# Parallel execution (process pool or Dask)
# --------------------------------------------------------------------------


def run_tasks(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None], *,
              workers: int = 1, scheduler: Any = None) -> None:
    """Call ``fn(item)`` for every item; ``on_done(index, result)`` as each finishes (any order).

    ``scheduler``: address of a Dask distributed scheduler (``tcp://host:port``)
    or a ``distributed.Client``; else local processes, at most ``workers``,
    the CPU count and the number of items (1 = in this process).  ``fn``
    must be a module-level function and must not raise for expected
    failures (wrap them in the result).  The worker processes die with this
    one (:func:`dmu_control.core.signals.worker_init`) and are killed when
    ``on_done`` raises or a signal ends the run.
    """
    if not items:
        return
    if scheduler is not None:
        _run_dask(fn, items, on_done, scheduler)
        return
    workers = max(1, min(int(workers), len(items), cpu_count()))
    if workers <= 1:
        for i, it in enumerate(items):
            on_done(i, fn(it))
        return
    import multiprocessing as mp

    # fork: workers inherit the imported package (CasADi import costs ~1 s per spawned process)
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=signals.worker_init,
                             initargs=(os.getpid(),))

    def pids() -> list[int]:
        return list(getattr(ex, "_processes", None) or {})

    ok = False
    try:
        with signals.kill_on_signal(pids):
            _pool_loop(ex, fn, items, on_done, workers)
        ok = True
    finally:
        if not ok:  # an error in on_done: no waiting for the tasks in flight
            for pid in pids():
                with contextlib.suppress(OSError):
                    os.kill(pid, 9)
        ex.shutdown(wait=ok, cancel_futures=not ok)


def _pool_loop(ex: ProcessPoolExecutor, fn: Callable[[Any], Any], items: Sequence[Any],
               on_done: Callable[[int, Any], None], workers: int) -> None:
    # at most a few tasks in flight per worker, so an interrupt loses little work
    pending: dict[Any, int] = {}
    it = iter(enumerate(items))
    done_all = False
    while True:
        while not done_all and len(pending) < 4 * workers:
            try:
                i, item = next(it)
            except StopIteration:
                done_all = True
                break
            pending[ex.submit(fn, item)] = i
        if not pending:
            break
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for f in done:
            on_done(pending.pop(f), f.result())


def connect_scheduler(address: Any) -> Any:
    """A ``distributed.Client`` for ``address`` (or ``address`` itself when it is one), checked up front.

    Raises
    ------
    InputError
        ``command line: --scheduler: ...`` for an address that is not one, a
        missing dask.distributed, or a scheduler that does not answer within
        :data:`DASK_CONNECT_TIMEOUT_S` (nothing has been written then).
    """
    try:
        from distributed import Client
    except ImportError:
        raise InputError("command line", "--scheduler",
                         "needs dask.distributed (pip install 'dmu-control[dask]')") from None
    if isinstance(address, Client):
        return address
    if not isinstance(address, str) or not _ADDRESS.fullmatch(address.strip()):
        raise InputError("command line", "--scheduler",
                         f"{address!r} is not a scheduler address (expected tcp://HOST:PORT)"[:240])
    import logging

    quiet = [logging.getLogger(n) for n in ("distributed", "tornado", "asyncio")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:  # a refused connection is our one line, not distributed's retry log
        lg.setLevel(logging.CRITICAL)
    try:
        return _client_within(Client, address.strip(), 2.0 * DASK_CONNECT_TIMEOUT_S)
    except Exception as exc:  # noqa: BLE001 - whatever answers there, it is not a scheduler: one line
        why = type(exc).__name__
        raise InputError("command line", "--scheduler",
                         f"no Dask scheduler answers at {address} within {DASK_CONNECT_TIMEOUT_S:g} s ({why})"
                         ) from None
    finally:
        for lg, lv in zip(quiet, levels):
            lg.setLevel(lv)


def _client_within(Client: Any, address: str, limit: float) -> Any:
    """``Client(address)`` in a daemon thread, given up after ``limit`` s: the connect timeout does not
    bound the handshake, and a server that accepts and stays silent would hold the command forever."""
    import threading

    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S}s")
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc

    th = threading.Thread(target=connect, name="dask-connect", daemon=True)
    th.start()
    th.join(limit)
    if th.is_alive():
        raise TimeoutError(f"no handshake within {limit:g} s")
    if "error" in box:
        raise box["error"]
    return box["client"]


def _run_dask(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None],
              scheduler: Any) -> None:
    from distributed import Client, as_completed

    own = not isinstance(scheduler, Client)
    client = connect_scheduler(scheduler)
    try:
        futs = client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        for f in as_completed(futs):
            on_done(index[f.key], f.result())
    finally:
        if own:
            client.close()


def _apply_batch(task: tuple[Callable[[Any], Any], Sequence[Any]]) -> list[Any]:
    fn, batch = task
    return [fn(x) for x in batch]


def parallel_map(fn: Callable[[Any], Any], items: Sequence[Any], *, workers: int = 1, scheduler: str | None = None,
                 progress: Callable[[int, int], None] | None = None, batch: int | None = None) -> list[Any]:
    """``[fn(x) for x in items]`` on ``workers`` processes or a Dask cluster (results in order).

    Items travel in batches (default: about 16 batches per worker, at most
    16 items each) so that inter-process traffic does not cost more than
    small tasks.
    """
    n = len(items)
    workers = max(1, min(int(workers), cpu_count()))  # more processes than CPUs only share the same cores
    if batch is None:
        batch = max(1, min(16, n // (16 * max(workers, 1)))) if scheduler is None and workers > 1 else 1
    chunks = [(fn, items[i:i + batch]) for i in range(0, n, batch)]
    out: list[Any] = [None] * n
    count = [0]

    def done(j: int, rs: list[Any]) -> None:
        out[j * batch:j * batch + len(rs)] = rs
        count[0] += len(rs)
        if progress is not None:
            progress(count[0], n)

    run_tasks(_apply_batch, chunks, done, workers=workers, scheduler=scheduler)
    return out


# --------------------------------------------------------------------------
# Sweep points (the file is read by dmu_control.studies.sweep_file)
# --------------------------------------------------------------------------


def points_of(sw: Sweep) -> list[dict[str, Any]]:
    """The sweep's points: dicts ``"section.key"`` -> raw value (as the scenario file would hold it)."""
    keys = list(sw.parameters)
    if sw.mode == "grid":
        return [dict(zip(keys, combo)) for combo in itertools.product(*(sw.parameters[k] for k in keys))]
    rng = np.random.default_rng(sw.seed)
    u = rng.random((sw.samples, len(keys)))
    pts = []
    for row in u:
        pt: dict[str, Any] = {}
        for x, k in zip(row, keys):
            v = sw.parameters[k]
            if isinstance(v, dict):  # a checked range; the value is SI (the loader takes it as such)
                pt[k] = range_value(v, float(x))
            else:
                pt[k] = v[min(int(x * len(v)), len(v) - 1)]
        pts.append(pt)
    return pts


def point_id(index: int, point: dict[str, Any], kinds: Sequence[str], base: dict[str, Any]) -> str:
    """File name stem of a point: its index and a hash of what defines it."""
    h = hashlib.sha256(canonical_json([point, list(kinds), base]).encode()).hexdigest()
    return f"{index:05d}-{h[:12]}"


# --------------------------------------------------------------------------
# Point evaluation (runs in the workers)
# --------------------------------------------------------------------------


def scenario_of(base: dict[str, Any], point: dict[str, Any], source: str = "<sweep point>") -> Any:
    """The base scenario with the point's parameters, through the scenario loader."""
    from dmu_control.config.scenario import from_dict

    raw = copy.deepcopy(base)
    for key, v in point.items():
        sec, _, fld = key.partition(".")
        raw.setdefault(sec, {})[fld] = v
    return from_dict(raw, source)


def _scalars(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, bool) or v is None or isinstance(v, (int, float, str)):
            out[prefix + k] = v
        elif isinstance(v, (np.floating, np.integer)):
            out[prefix + k] = v.item()
    return out


def _simulation(sc: Any) -> dict[str, Any]:
    from dmu_control.model.powertrain import build_drive
    from dmu_control.sim.metrics import compute_metrics
    from dmu_control.sim.simulate import Simulator

    variant = "lamellar" if sc.clutch is not None else "flexible"
    m = compute_metrics(Simulator(build_drive(sc, variant), adaptive=False).run())
    return _scalars(m)


def _modal(sc: Any, n_modes: int = 3) -> dict[str, Any]:
    from dmu_control.linear.design_chart import coupling_mode
    from dmu_control.linear.modal import modal_analysis
    from dmu_control.linear.statespace import linear_model

    variant = "flexible" if sc.coupling is not None else "lamellar"
    modes = [m for m in modal_analysis(linear_model(sc, variant=variant)) if not m["rigid_body"]]
    cm = coupling_mode(modes) or {}
    out: dict[str, Any] = {"n_elastic_modes": len(modes), "coupling_mode_freq_hz": cm.get("freq_hz"),
                           "coupling_mode_damping_ratio": cm.get("damping_ratio")}
    for i in range(n_modes):
        m = modes[i] if i < len(modes) else {}
        out[f"mode{i + 1}_freq_hz"] = m.get("freq_hz")
        out[f"mode{i + 1}_damping_ratio"] = m.get("damping_ratio")
    return out


def _optimisation(sc: Any) -> dict[str, Any]:
    from dmu_control.design.ocp import optimize_schedule

    opt = optimize_schedule(sc)
    out = _scalars(opt.replay)
    out.update({f"ocp_{k}": v for k, v in _scalars(opt.metrics).items()})
    out["solver_status"] = str(opt.stats.get("status"))
    out["iterations"] = opt.stats.get("iterations")
    return out


_KIND_FN = {"simulation": _simulation, "modal": _modal, "optimisation": _optimisation}


def evaluate_point(task: tuple[dict[str, Any], str, dict[str, Any], Sequence[str]]) -> dict[str, Any]:
    """Evaluate one point (every kind); errors are recorded, never raised."""
    base, source, point, kinds = task
    t0 = time.perf_counter()
    rows = []
    try:
        sc = scenario_of(base, point, source)
    except Exception as exc:  # noqa: BLE001 - a bad point is recorded, the sweep goes on
        sc, err = None, _err(exc)
    for kind in kinds:
        row: dict[str, Any] = {"kind": kind}
        if sc is None:
            row.update(status="error", error=err)
        else:
            try:
                row.update(status="ok", error="", **_KIND_FN[kind](sc))
            except Exception as exc:  # noqa: BLE001 - recorded per point and kind
                row.update(status="error", error=_err(exc))
        rows.append(row)
    return {"point": point, "rows": rows, "elapsed_s": time.perf_counter() - t0}


def _err(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ").strip()


# --------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------


def _finished_points(pdir: Path, ids: Sequence[str]) -> dict[int, dict[str, Any]]:
    """The point files an earlier run left (a damaged one is recomputed)."""
    done: dict[int, dict[str, Any]] = {}
    for i, pid in enumerate(ids):
        f = pdir / f"{pid}.json"
        if f.exists():
            with contextlib.suppress(OSError, json.JSONDecodeError):
                done[i] = json.loads(f.read_text(encoding="utf-8"))
    return done


def _results_table(sw: Sweep, points: Sequence[dict[str, Any]]) -> tuple[dict[str, list[Any]], int]:
    """``results.csv`` columns: one row per point and kind, parameters as the file gave them."""
    param_cols = list(sw.parameters)
    rows = []
    value_cols: list[str] = []
    for i, r in enumerate(points):
        for row in r["rows"]:
            flat = {"point": i, "kind": row["kind"], "status": row["status"], "error": row.get("error", "")}
            flat.update({k: r["point"][k] for k in param_cols})
            for k, v in row.items():
                if k not in ("kind", "status", "error"):
                    flat[k] = v
                    if k not in value_cols:
                        value_cols.append(k)
            rows.append(flat)
    cols = [*BASE_COLUMNS, *param_cols, *value_cols]
    return {c: ["" if r.get(c) is None else r.get(c) for r in rows] for c in cols}, len(rows)


class Interrupted(Exception):
    """Raised by :func:`run_sweep` when ``stop_after`` points are done (tests: a simulated interrupt)."""


def run_sweep(sw: Sweep, out_dir: str | Path, *, workers: int = 1, scheduler: Any = None,
              progress: Callable[[int, int], None] | None = None, stop_after: int | None = None,
              fn: Callable[[Any], Any] = evaluate_point) -> dict[str, Any]:
    """Run (or resume) a sweep into ``out_dir``; returns the ``sweep.json`` object.

    The output folder is checked first and a Dask scheduler connected
    before anything is written.  A new or empty folder, or the folder of
    an earlier run of *the same* sweep, is worked in directly: each
    finished point is written at once to ``points/`` (so an interrupted
    sweep resumes).  The folder of any other run is replaced as a whole
    only when this sweep has finished (it is computed in a staging folder
    beside it; an interrupt leaves the old folder as it was).

    ``stop_after``: raise :class:`Interrupted` after that many *new* points
    (everything finished so far is kept), to test resumption.
    """
    out = check_output_folder(out_dir)
    client = connect_scheduler(scheduler) if scheduler is not None else None
    try:
        return _run_sweep(sw, out, workers, client, progress, stop_after, fn)
    finally:
        if client is not None and client is not scheduler:
            client.close()


def _work_in_place(out: Path, key: str) -> bool:
    """Whether a sweep with definition ``key`` works directly in ``out`` (resumable) or in a staging folder."""
    if not out.exists() or next(out.iterdir(), None) is None:
        return True
    man = read_manifest(out)
    return man is not None and man.get("command") == "sweep" and man.get("sweep") == key


def _run_sweep(sw: Sweep, out: Path, workers: int, scheduler: Any, progress: Callable[[int, int], None] | None,
               stop_after: int | None, fn: Callable[[Any], Any]) -> dict[str, Any]:
    key = sweep_key(sw)
    in_place = _work_in_place(out, key)
    work = out if in_place else staging_folder(out)
    note = (f"finished points are kept in {out}: rerun the same command to resume" if in_place
            else f"{out} is as it was")
    with contextlib.ExitStack() as stack:
        stack.enter_context(signals.note_on_signal(note))
        if not in_place:
            stack.enter_context(signals.remove_on_signal(work))
            stack.callback(shutil.rmtree, work, True)
        pdir = work / "points"
        pdir.mkdir(parents=True, exist_ok=True)
        remove_stale(pdir)  # temporary files of a killed run
        if in_place:
            write_atomic(work / MANIFEST, manifest_text("sweep", sweep=key, complete=False))
        meta, ids = _compute(sw, pdir, workers, scheduler, progress, stop_after, fn)
        table, _ = _results_table(sw, meta.pop("_points"))
        for f in pdir.iterdir():  # an earlier, damaged or foreign file: not this sweep's
            if f.is_file() and f.suffix == ".json" and f.stem not in ids:
                f.unlink()
        if in_place:
            write_atomic(work / "results.csv", csv_text(table))
            write_atomic(work / "sweep.json", json_text(meta))
            write_atomic(work / MANIFEST, manifest_text("sweep", sweep=key, complete=True))
        else:
            (work / "results.csv").write_text(csv_text(table), encoding="utf-8")
            (work / "sweep.json").write_text(json_text(meta), encoding="utf-8")
            (work / MANIFEST).write_text(manifest_text("sweep", sweep=key, complete=True), encoding="utf-8")
            publish(work, out)
    return meta


def _compute(sw: Sweep, pdir: Path, workers: int, scheduler: Any, progress: Callable[[int, int], None] | None,
             stop_after: int | None, fn: Callable[[Any], Any]) -> tuple[dict[str, Any], set[str]]:
    """Evaluate the points not yet in ``pdir``; the ``sweep.json`` object (with the points under ``_points``)."""
    pts = points_of(sw)
    ids = [point_id(i, p, sw.kinds, sw.base) for i, p in enumerate(pts)]
    done = _finished_points(pdir, ids)
    resumed = len(done)
    todo = [i for i in range(len(pts)) if i not in done]
    t0 = time.perf_counter()
    bar = progress
    new = [0]

    def on_done(j: int, r: dict[str, Any]) -> None:
        i = todo[j]
        r = {"index": i, "id": ids[i], **r}
        text = json_text(r)
        write_atomic(pdir / f"{ids[i]}.json", text)
        done[i] = json.loads(text)  # exactly what a resumed run reads back
        new[0] += 1
        if isinstance(bar, ProgressBar):
            bar.failed += any(row["status"] != "ok" for row in r["rows"])
        if bar is not None:
            bar(len(done), len(pts))
        if stop_after is not None and new[0] >= stop_after and len(done) < len(pts):
            raise Interrupted(f"stopped after {new[0]} new points")

    if bar is not None and resumed:
        bar(len(done), len(pts))
    tasks = [(sw.base, sw.base_source, pts[i], sw.kinds) for i in todo]
    n_workers = max(1, min(workers, len(tasks), cpu_count()))
    run_tasks(fn, tasks, on_done, workers=n_workers, scheduler=scheduler)
    wall = time.perf_counter() - t0
    points = [done[i] for i in range(len(pts))]
    failed = [{"point": i, "kind": row["kind"], "error": row["error"]}
              for i in range(len(pts)) for row in done[i]["rows"] if row["status"] != "ok"]
    meta = {
        "name": sw.name,
        "sweep_file": portable_path(sw.source),
        "base_scenario": portable_path(sw.base_source),
        "mode": sw.mode,
        "seed": sw.seed if sw.mode == "random" else None,
        "kinds": list(sw.kinds),
        "parameters": sw.parameters,
        "n_points": len(pts),
        "n_rows": sum(len(r["rows"]) for r in points),
        "n_resumed": resumed,
        "n_computed": len(todo),
        "n_failed_rows": len(failed),
        "failures": failed,
        "executor": ("dask" if scheduler is not None else ("process-pool" if n_workers > 1 else "serial")),
        "workers": n_workers if scheduler is None else None,
        "wall_time_s": wall,
        "point_time_s": {ids[i]: done[i].get("elapsed_s") for i in range(len(pts))},
        "_points": points,
    }
    return meta, set(ids)


def iter_kinds() -> Iterable[str]:
    """The point kinds this installation can compute (``optimisation`` needs :mod:`dmu_control.design.ocp`)."""
    import importlib.util

    for k in KINDS:
        mod = {"modal": "dmu_control.linear.modal", "optimisation": "dmu_control.design.ocp"}.get(k)
        if mod is None or importlib.util.find_spec(mod) is not None:
            yield k
