"""Every input, every signal: bounded, interruptible, never a traceback.

Each case of the reliability attack is replayed as a user would run it (a
``dmu-control`` process, or ``main()`` where the process boundary does not
matter) and checked for its exit code, a one-line stderr without
"Traceback", the state of ``--out`` and, for signals, that no worker process
and no staging folder is left.  The slow cases (a sweep with optimisation
points, a full report) are marked; a faster test covers each path.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dmu_control.cli import main
from dmu_control.config.scenario import resolve
from dmu_control.core.limits import cpu_count
from dmu_control.core.output import MANIFEST, staged_output

LADEN = resolve("railcar_laden").read_text(encoding="utf-8")


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "dmu_control", *args]


def _run(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """A command as a user runs it (the timeout only guards against a hang)."""
    return subprocess.run(_cmd(*args), capture_output=True, text=True, cwd=cwd, timeout=timeout, check=False)


def _one_line(err: str, code: int, rc: int, *parts: str) -> str:
    """The stderr of a refused command: one line, no traceback, naming ``parts``."""
    assert rc == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for p in parts:
        assert p in lines[0], (p, lines[0])
    return lines[0]


def _main(capsys: pytest.CaptureFixture[str], *argv: str, code: int = 2) -> str:
    """``main(argv)`` in this process, refused with one line."""
    rc = main(list(argv))
    return _one_line(capsys.readouterr().err, code, rc)


def _scenario(tmp_path: Path, old: str, new: str, name: str = "s.toml") -> Path:
    """railcar_laden with one line changed: ``old`` is a regular expression matching exactly once."""
    import re

    assert len(re.findall(old, LADEN)) == 1, old
    p = tmp_path / name
    p.write_text(re.sub(old, new, LADEN), encoding="utf-8")
    return p


def _sweep(tmp_path: Path, body: str, params: str = '"vehicle.mass" = ["40 t"]', name: str = "sw.toml") -> Path:
    p = tmp_path / name
    p.write_text(f'[sweep]\nscenario = "railcar_laden"\n{body}\n[sweep.parameters]\n{params}\n', encoding="utf-8")
    return p


def _earlier_run(path: Path, files: dict[str, str] | None = None) -> dict[str, bytes]:
    """An output folder of an earlier run; returns its contents to compare with afterwards."""
    with staged_output(path, "simulate") as st:
        for name, text in (files or {"metrics.json": "{\"earlier\": true}\n"}).items():
            st.write_text(name, text)
    return _snapshot(path)


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _staging_left(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if ".staging-" in p.name or ".old-" in p.name or ".tmp-" in p.name]


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"  # a zombie is dead, only not yet reaped


def _no_workers_left(kids: list[int]) -> None:
    """The workers end with their parent: SIGKILLed by its handler, or by the kernel (PR_SET_PDEATHSIG)."""
    def left() -> list[str]:
        out = []
        for k in kids:
            if _alive(k):
                with contextlib.suppress(OSError):
                    out.append(f"{k}: {Path(f'/proc/{k}/cmdline').read_bytes()!r}")
        return out

    _wait_for(lambda: not left(), timeout=2.0, what="the workers to end")


def _wait_for(cond, timeout: float = 120.0, what: str = "condition") -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


# ---------------------------------------------------------------------------
# 1, 2. Signals: prompt, one line, 130/143, no workers, no staging, old --out untouched
# ---------------------------------------------------------------------------

POINTS8 = '"vehicle.mass" = ["40 t", "42 t", "44 t", "46 t", "48 t", "50 t", "52 t", "56 t"]'


def _signalled(tmp_path: Path, argv: list[str], sig: int, *, ready, out: Path | None = None,
               settle: float = 0.0) -> tuple[subprocess.CompletedProcess[str], list[int], float]:
    """Start ``argv``, wait until ``ready(pid)``, send ``sig``; returns the result, the children seen, the seconds
    from the signal to the exit."""
    proc = subprocess.Popen(_cmd(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        _wait_for(lambda: proc.poll() is not None or ready(proc.pid), what="the run to get going")
        assert proc.poll() is None, proc.communicate()
        time.sleep(settle)
        kids = _children(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
        dt = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr), kids, dt


@needs_proc
@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_a_signal_ends_a_sweep_and_its_workers_at_once(tmp_path, sig, code, word):
    sw = _sweep(tmp_path, 'kinds = ["simulation"]', POINTS8)
    out = tmp_path / "D"
    r, kids, dt = _signalled(tmp_path, ["sweep", str(sw), "--out", str(out), "--workers", "2", "--quiet"], sig,
                             ready=lambda pid: len(_children(pid)) >= min(2, cpu_count()), settle=0.5)
    line = _one_line(r.stderr, code, r.returncode, f"dmu-control: {word}")
    assert "resume" in line  # the sweep says what was kept
    assert dt < 10.0, dt  # a hang guard (the benchmark measures the latency: ~0.1 s)
    assert kids
    _no_workers_left(kids)
    assert not _staging_left(tmp_path)
    # what was kept resumes to the full result
    assert main(["sweep", str(sw), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert len(list((out / "points").glob("*.json"))) == 8


@needs_proc
def test_workers_die_with_a_killed_parent(tmp_path):
    sw = _sweep(tmp_path, 'kinds = ["simulation"]', POINTS8)
    proc = subprocess.Popen(_cmd("sweep", str(sw), "--out", str(tmp_path / "D"), "--workers", "2", "--quiet"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_children(proc.pid)) >= min(2, cpu_count()), what="workers")
        kids = _children(proc.pid)
        proc.kill()  # SIGKILL: nothing in the parent runs
        proc.wait(timeout=30)
        _no_workers_left(kids)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_signal_during_a_simulation_keeps_the_old_out(tmp_path):
    """One line, no solver output, the earlier result untouched, no staging folder (the report's path too)."""
    out = tmp_path / "old"
    before = _earlier_run(out)
    r, _, _ = _signalled(tmp_path, ["simulate", "railcar_laden", "--t-end", "150", "--out", str(out), "--quiet"],
                          signal.SIGINT, ready=lambda pid: True, settle=3.0)
    _one_line(r.stderr, 130, r.returncode, "dmu-control: interrupted (SIGINT)")
    assert _snapshot(out) == before
    assert not _staging_left(tmp_path)


def test_sigkill_leaves_a_staging_folder_that_the_next_run_removes(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_cmd("simulate", "railcar_laden", "--t-end", "150", "--out", str(out), "--quiet"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        _wait_for(lambda: bool(_staging_left(tmp_path)) or proc.poll() is not None, what="a staging folder")
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert _staging_left(tmp_path)  # SIGKILL cannot be caught
    assert main(["simulate", "railcar_laden", "--t-end", "0.5", "--out", str(out), "--quiet"]) == 0
    assert not _staging_left(tmp_path)


@needs_proc
def test_interrupted_starts_on_its_own_line_after_a_progress_bar(tmp_path):
    sw = _sweep(tmp_path, 'kinds = ["simulation"]', POINTS8)
    r, _, _ = _signalled(tmp_path, ["sweep", str(sw), "--out", str(tmp_path / "D"), "--workers", "1"],
                         signal.SIGINT, ready=lambda pid: (tmp_path / "D" / "points").is_dir()
                         and any((tmp_path / "D" / "points").glob("*.json")), settle=0.2)
    assert r.returncode == 130
    last = r.stderr.rstrip("\n").split("\n")[-1]
    assert last.startswith("dmu-control: interrupted (SIGINT)") and "\r" not in last
    assert "Traceback" not in r.stderr


@pytest.mark.slow
@needs_proc
def test_the_issue_sweep_with_optimisation_points_ends_on_sigint(tmp_path):
    """`timeout -s INT 25 dmu-control sweep BIG.toml --out D --workers 2`: printed interrupted, then hung."""
    sw = _sweep(tmp_path, 'kinds = ["simulation", "optimisation"]',
                '"gearbox.gear" = [1, 2]\n"vehicle.mass" = ["40 t", "44 t", "48 t", "52 t", "56 t"]\n'
                '"clutch.friction_coefficient" = [0.08, 0.10, 0.12]', name="BIG.toml")
    t0 = time.monotonic()
    r = subprocess.run(["timeout", "--preserve-status", "-s", "INT", "25", *_cmd("sweep", str(sw), "--out",
                        str(tmp_path / "D"), "--workers", "2", "--quiet")], capture_output=True, text=True,
                       timeout=120, check=False)
    assert time.monotonic() - t0 < 40
    _one_line(r.stderr, 130, r.returncode, "interrupted")
    assert not _staging_left(tmp_path)


@pytest.mark.slow
@needs_proc
@pytest.mark.parametrize("delay", [1.0, 4.0, 9.0, 15.0])
def test_sigint_in_report_is_never_ignored(tmp_path, delay):
    """16 tries of an interrupted report once gave 3 ignored (exit 0, the old report replaced), 3 tracebacks
    and solver lines; now every one ends the run cleanly."""
    out = tmp_path / "rep"
    before = _earlier_run(out, {"index.html": "<p>an earlier report</p>\n"})
    r, kids, _ = _signalled(tmp_path, ["report", "railcar_laden", "--quick", "--out", str(out), "--quiet"],
                            signal.SIGINT, ready=lambda pid: True, settle=delay)
    _one_line(r.stderr, 130, r.returncode, "dmu-control: interrupted (SIGINT)")
    assert _snapshot(out) == before
    assert not _staging_left(tmp_path)
    _no_workers_left(kids)


# ---------------------------------------------------------------------------
# 3. Bounded resources: refused before any work, workers capped
# ---------------------------------------------------------------------------


def test_a_huge_grid_and_a_huge_random_sweep_are_refused_up_front(tmp_path, capsys):
    """8 parameters x 20 values (2.56e10 points) used 18 GB in 100 s; refused before a point is built."""
    keys = [("vehicle.mass", 48, "t"), ("vehicle.wheel_radius", 0.4, "m"), ("coupling.stiffness", 40, "kN*m/rad"),
            ("coupling.damping", 70, "N*m*s/rad"), ("clutch.friction_coefficient", 0.1, ""),
            ("clutch.mean_radius", 0.12, "m"), ("engine.inertia", 3, "kg*m^2"), ("gearbox.input_inertia", 0.6,
                                                                                  "kg*m^2")]

    def values(base: float, unit: str) -> str:
        return ", ".join(f'"{base * (1 + i / 100):.5g} {unit}"' if unit else f"{base * (1 + i / 100):.5g}"
                         for i in range(20))

    grid = _sweep(tmp_path, 'kinds = ["modal"]', "\n".join(f'"{k}" = [{values(b, u)}]' for k, b, u in keys),
                  name="grid.toml")
    for cmd in (["sweep", str(grid), "--out", str(tmp_path / "o")], ["validate", str(grid)]):
        line = _main(capsys, *cmd)
        assert "sweep.parameters" in line and "points, more than the 10000" in line
    rnd = _sweep(tmp_path, 'mode = "random"\nsamples = 2000000000', name="rnd.toml")
    assert "sweep.samples" in _main(capsys, "sweep", str(rnd), "--out", str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()


def test_workers_are_capped_at_the_cpu_count_with_a_note(tmp_path, capsys):
    sw = _sweep(tmp_path, 'kinds = ["modal"]', '"vehicle.mass" = ["40 t", "48 t", "56 t"]')
    assert main(["sweep", str(sw), "--out", str(tmp_path / "D"), "--workers", "10000"]) == 0
    err = capsys.readouterr().err
    assert f"--workers 10000 lowered to {min(3, cpu_count())}" in err
    assert json.loads((tmp_path / "D" / "sweep.json").read_text())["workers"] <= cpu_count()


def test_robustness_caps_its_workers_too(tmp_path, capsys):
    sched = tmp_path / "s.csv"
    sched.write_text("t_s,p_bar\n0,1\n0.2,1.5\n5,10\n")
    assert main(["robustness", "railcar_laden", "--schedule", str(sched), "--samples", "2", "--workers", "10000",
                 "--out", str(tmp_path / "r")]) == 0
    assert "--workers 10000 lowered to" in capsys.readouterr().err
    assert (tmp_path / "r" / "samples.csv").read_text().count("\n") == 3
    assert "--samples" in _main(capsys, "robustness", "railcar_laden", "--samples", "2000000000",
                                "--out", str(tmp_path / "r2"))


@pytest.mark.parametrize("edit, key", [
    (None, "--t-end"),
    (('output_step = "[^"]*"', 'output_step = "1e-7 s"'), "simulation.output_step"),
    (('output_step = "[^"]*"', 'output_step = "1e-15 s"'), "simulation.output_step"),
])
def test_a_simulation_beyond_the_sample_limit_is_refused(tmp_path, capsys, edit, key):
    sc = "railcar_laden" if edit is None else str(_scenario(tmp_path, *edit))
    extra = ["--t-end", "1e4"] if edit is None else []
    line = _main(capsys, "simulate", sc, *extra, "--out", str(tmp_path / "o"))
    assert key in line and not (tmp_path / "o").exists()


def test_a_long_pressure_csv_is_read_and_simulated(tmp_path):
    """10^4 rows took 85 s; now the table is an interpolant (a 10^6-row file: benchmarks/reliability_speed.py)."""
    import numpy as np

    t = np.linspace(0.0, 6.0, 10_000)
    p = np.interp(t, [0.0, 0.2, 5.0], [1.0, 1.5, 10.0])
    f = tmp_path / "p.csv"
    f.write_text("t_s,p_bar\n" + "".join(f"{a:.12g},{b:.12g}\n" for a, b in zip(t, p)))
    short = tmp_path / "short.csv"
    short.write_text("t_s,p_bar\n0,1\n0.2,1.5\n5,10\n6,10\n")
    assert main(["simulate", "railcar_laden", "--pressure", str(f), "--out", str(tmp_path / "long"), "--quiet"]) == 0
    assert main(["simulate", "railcar_laden", "--pressure", str(short), "--out", str(tmp_path / "short"),
                 "--quiet"]) == 0
    a = json.loads((tmp_path / "long" / "metrics.json").read_text())
    b = json.loads((tmp_path / "short" / "metrics.json").read_text())
    assert a["lockup_time_s"] == pytest.approx(b["lockup_time_s"], abs=2e-3)  # the same schedule, sampled


def test_a_huge_scenario_file_is_refused_before_it_is_parsed(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.write(LADEN.encode())
        fh.write(b"# " + b"x" * (9 * 2**20) + b"\n")
    assert "too large" in _main(capsys, "validate", str(big))


# ---------------------------------------------------------------------------
# 4. --out checked up front by every command
# ---------------------------------------------------------------------------

COMMANDS = {
    "simulate": ["simulate", "railcar_laden"], "bode": ["bode", "railcar_laden"],
    "campbell": ["campbell", "railcar_laden"], "design-chart": ["design-chart", "railcar_laden"],
    "optimize": ["optimize", "railcar_laden"], "pareto": ["pareto", "railcar_laden"],
    "compare": ["compare", "railcar_laden"], "robustness": ["robustness", "railcar_laden"],
    "modal": ["modal", "railcar_laden"], "report": ["report", "railcar_laden"],
    "sweep": ["sweep", str(resolve("sweep_example"))],
}


@pytest.mark.parametrize("cmd", list(COMMANDS))
@pytest.mark.parametrize("case", ["file", "file/sub", "empty", "foreign", "current"])
def test_every_command_checks_out_before_any_work(tmp_path, capsys, monkeypatch, cmd, case):
    f = tmp_path / "EXISTING_FILE"
    f.write_text("precious\n")
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("keep\n")
    monkeypatch.chdir(tmp_path)
    out = {"file": str(f), "file/sub": str(f / "sub"), "empty": "", "foreign": str(foreign), "current": "."}[case]
    mods = set(sys.modules)
    line = _main(capsys, *COMMANDS[cmd], "--out", out, "--quiet")
    assert "command line: --out:" in line
    assert f.read_text() == "precious\n" and [p.name for p in foreign.iterdir()] == ["chapter1.tex"]
    assert not _staging_left(tmp_path)
    # nothing was computed: no numerical library was imported to get there
    assert not ({"casadi", "control"} & (set(sys.modules) - mods))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert "not writable" in _main(capsys, "simulate", "railcar_laden", "--out", str(ro / "x"))
    finally:
        ro.chmod(0o700)


def test_simulate_out_empty_does_not_write_into_the_current_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert "must not be empty" in _main(capsys, "simulate", "railcar_laden", "--t-end", "0.1", "--out", "")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------
# 5, 6. Sweep files and schedulers
# ---------------------------------------------------------------------------

RANDOM = 'mode = "random"\nsamples = 3'


@pytest.mark.parametrize("body, params, key, reason", [
    ("kinds = 5", None, "sweep.kinds", "point kind"),
    ('kinds = [["simulation"]]', None, "sweep.kinds[0]", "point kind name"),
    ("kinds = []", None, "sweep.kinds", "at least one"),
    ('mode = "random"\nsamples = "ten"', None, "sweep.samples", "integer"),
    ('mode = "random"\nsamples = 2.7', None, "sweep.samples", "integer"),
    (RANDOM + '\nseed = "x"', None, "sweep.seed", "integer"),
    (RANDOM + "\nseed = -1", None, "sweep.seed", "0.."),
    (RANDOM, '"vehicle.mass" = {min = "abc", max = 1}', "vehicle.mass.min", "cannot parse"),
    (RANDOM, '"vehicle.mass" = {min = "40 t", max = "5 m"}', "vehicle.mass.max", "wrong dimension"),
    (RANDOM, '"gearbox.gear" = {min = 1, max = 2}', "gearbox.gear", "integer"),
    (RANDOM, '"gearbox.ratios" = {min = 1, max = 2}', "gearbox.ratios", "a list"),
    (RANDOM, '"engine.governor" = {min = 1, max = 2}', "engine.governor", "a name"),
    ("", '"vehicle.mas" = ["40 t"]', "vehicle.mas", "did you mean 'vehicle.mass'"),
    ("", '"vehicle.mass" = [48]', "vehicle.mass[0]", "has no unit"),
    ("samples = 3", None, "sweep.samples", "random"),
    ('kindz = ["modal"]', None, "sweep.kindz", "did you mean 'kind'"),
])
def test_bad_sweep_files_are_one_line_exit_2(tmp_path, capsys, body, params, key, reason):
    sw = _sweep(tmp_path, body, params or '"vehicle.mass" = ["40 t"]')
    for argv in (["sweep", str(sw), "--out", str(tmp_path / "o")], ["validate", str(sw)]):
        line = _main(capsys, *argv)
        assert str(sw) in line and key in line and reason in line, line
    assert not (tmp_path / "o").exists()


def test_sweep_names_resolve_like_scenarios(tmp_path, capsys):
    line = _main(capsys, "sweep", "railcar_laden", "--out", str(tmp_path / "o"))
    assert "is a scenario, not a sweep file" in line and "sweep_example" in line
    assert main(["validate", "sweep_example"]) == 0
    assert "ok (sweep gear_mass_mu: 18 points" in capsys.readouterr().out
    assert "shipped sweep files: sweep_example" in _main(capsys, "sweep", "nosuch", "--out", str(tmp_path / "o"))


@pytest.mark.parametrize("address, reason", [("tcp://127.0.0.1:1", "no Dask scheduler answers"),
                                             ("not a url", "not a scheduler address")])
def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, capsys, address, reason):
    pytest.importorskip("distributed")
    out = tmp_path / "D"
    line = _main(capsys, "sweep", str(resolve("sweep_example")), "--out", str(out), "--scheduler", address)
    assert "--scheduler" in line and reason in line
    assert not out.exists() and not _staging_left(tmp_path)


def test_a_silent_server_as_scheduler_is_one_line_within_seconds(tmp_path, capsys):
    # a port that accepts and answers nothing (or garbage): the handshake, not only the connect, is bounded
    pytest.importorskip("distributed")
    import socket
    import threading
    import time

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    conns: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                c, _ = srv.accept()
                c.sendall(b"HTTP/1.0 200 OK\r\n")  # a few bytes that are not the Dask protocol
                conns.append(c)
            except OSError:
                pass

    th = threading.Thread(target=accept, daemon=True)
    th.start()
    try:
        t0 = time.perf_counter()
        out = tmp_path / "D"
        line = _main(capsys, "sweep", str(resolve("sweep_example")), "--out", str(out), "--scheduler",
                     f"tcp://127.0.0.1:{srv.getsockname()[1]}")
        assert time.perf_counter() - t0 < 30.0
        assert "--scheduler" in line and "no Dask scheduler answers" in line
        assert not out.exists()
    finally:
        stop.set()
        th.join(2)
        for c in conns:
            c.close()
        srv.close()


# ---------------------------------------------------------------------------
# 7. One folder, one run
# ---------------------------------------------------------------------------


def test_an_output_folder_holds_exactly_one_runs_files(tmp_path):
    out = tmp_path / "DIR"
    assert main(["bode", "railcar_laden", "--points", "50", "--out", str(out), "--quiet"]) == 0
    assert (out / "frequency_response.csv").exists()
    assert main(["simulate", "railcar_laden", "--t-end", "0.5", "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted([MANIFEST, "metrics.json", "startup.png", "startup.svg",
                                                            "timeseries.csv"])
    assert json.loads((out / MANIFEST).read_text())["command"] == "simulate"


@pytest.mark.slow
def test_report_of_another_scenario_replaces_the_folder(tmp_path):
    out = tmp_path / "DIR"
    assert main(["report", "railcar_laden", "--quick", "--out", str(out), "--quiet"]) == 0
    assert (out / "schedule.csv").exists()
    assert main(["report", "paper_dmmu", "--quick", "--out", str(out), "--quiet"]) == 0
    assert not (out / "schedule.csv").exists() and not (out / "pareto.csv").exists()
    assert json.loads((out / MANIFEST).read_text())["scenario"] == "paper_dmmu"
    assert not _staging_left(tmp_path)


# ---------------------------------------------------------------------------
# 8. Units
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, key, reason", [
    ('max_temperature_rise = "[^"]*"', 'max_temperature_rise = "40 degC"', "clutch.max_temperature_rise",
     "absolute temperature"),
    ('\\nstiffness = "40 kN\\*m/rad"', '\\nstiffness = "40 kN*m"', "coupling.stiffness", "per radian"),
    ('\\nmass = "48 t"', "\\nmass = 48", "vehicle.mass", 'expected kg, e.g. "48 kg"'),
    ('\\nmass = "48 t"', '\\nmass = "48"', "vehicle.mass", "has no unit"),
    ('stall_speed = "[^"]*"', 'stall_speed = "800 rpm"', "engine.stall_speed", "below engine.idle_speed"),
])
def test_unit_misreadings_are_refused(tmp_path, capsys, old, new, key, reason):
    line = _main(capsys, "validate", str(_scenario(tmp_path, old, new)))
    assert key in line and reason in line


def test_hz_is_an_angular_speed_of_2_pi_f_and_delta_degc_a_rise(tmp_path, capsys):
    import math
    import re

    f = _scenario(tmp_path, 'idle_speed = "700 rpm"', 'idle_speed = "11.6667 Hz"')
    f.write_text(re.sub('max_temperature_rise = "[^"]*"', 'max_temperature_rise = "40 delta_degC"', f.read_text()))
    assert main(["validate", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["engine"]["idle_speed"] == pytest.approx(2 * math.pi * 11.6667)
    assert d["clutch"]["max_temperature_rise"] == 40.0


# ---------------------------------------------------------------------------
# 9. Stiff and extreme values
# ---------------------------------------------------------------------------


def test_an_integrator_failure_is_a_typed_error_naming_the_cause():
    """A bare chain too stiff for 200000 steps: IntegratorError (exit 2), not a RuntimeError traceback."""
    from dmu_control import ChainBuilder, SimSettings, Simulator
    from dmu_control.core.errors import EXIT_BAD_INPUT, IntegratorError

    b = ChainBuilder()
    b.inertia("a", J=1e-6, omega0=10.0)
    b.inertia("b", J=1e-6)
    b.spring_damper("k", "a", "b", k=1e12, d=0.0)
    with pytest.raises(IntegratorError, match=r"CV_TOO_MUCH_WORK.*stiff") as ei:
        Simulator(b.build(), settings=SimSettings(t_end=0.5, output_step=0.25, rtol=1e-10), adaptive=False).run()
    assert ei.value.exit_code == EXIT_BAD_INPUT and ei.value.flag == "CV_TOO_MUCH_WORK"
    assert "\n" not in str(ei.value)


@pytest.mark.slow
@pytest.mark.parametrize("cmd", ["simulate", "optimize"])
def test_a_stiff_governor_is_one_line(tmp_path, cmd):
    f = _scenario(tmp_path, 'governor_gain = "[^"]*"', 'governor_gain = "1e12 N*m*s/rad"')
    r = _run(cmd, str(f), "--out", str(tmp_path / "o"), "--quiet", timeout=900)
    line = _one_line(r.stderr, r.returncode if r.returncode in (2, 3) else 2, r.returncode)
    assert "Traceback" not in r.stderr and line.startswith("dmu-control: error:")


@pytest.mark.parametrize("cmd", [["simulate"], ["simulate", "--clutch", "flexible"]])
def test_the_steepest_grade_does_not_crash(tmp_path, cmd):
    """At grade 0.2 the car cannot start (the verdict is the model's: held by its hill-start brake the clutch
    never locks up, without the brake it rolls back); no command may crash on it."""
    f = _scenario(tmp_path, "grade = 0.0", "grade = 0.2")
    r = _run(cmd[0], str(f), *cmd[1:], "--t-end", "2", "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode in (0, 2, 3) and "Traceback" not in r.stderr, r.stderr
    if r.returncode == 0:  # a normal exit must not be a normal verdict: the car does not start
        v = json.loads((tmp_path / "o" / "metrics.json").read_text())["verdict"]
        assert not v["feasible"], v
        assert any(w in x for x in v["reasons"] for w in ("rolls backwards", "does not lock up", "backwards")), v


def test_a_launch_that_never_locks_up_is_not_a_feasible_one(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("t_s,p_bar\n0,1\n5,1\n")  # at the kiss point: no torque, no lock-up
    r = _run("simulate", "railcar_laden", "--pressure", str(f), "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["lockup_time_s"] is None and not m["verdict"]["feasible"]
    assert any("does not lock up" in x for x in m["verdict"]["reasons"])


# ---------------------------------------------------------------------------
# 10. Smaller ones
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("cmd", ["validate", "simulate"])
def test_a_fifo_as_the_scenario_is_refused_without_blocking(tmp_path, cmd):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    extra = ["--out", str(tmp_path / "o")] if cmd == "simulate" else []
    r = _run(cmd, str(fifo), *extra, timeout=60)
    _one_line(r.stderr, 2, r.returncode, str(fifo), "not a regular file")


def test_gear_99_blames_the_command_line(capsys, tmp_path):
    line = _main(capsys, "simulate", "railcar_laden", "--gear", "99", "--out", str(tmp_path / "o"))
    assert "command line: --gear: gear 99 out of range 1..6" in line


@pytest.mark.parametrize("text, reason", [
    ("t_s,p_bar\n0,1\n1e308,2\n", "outside"),
    ("t_s,p_bar\n0,1\n1,1_0\n", "not a number"),
    ("t_s,p_bar,t_s\n0,1,0\n1,2,1\n", "appears 2 times"),
    ("t_s,p_bar,n_set_rmp\n0,1,900\n", "did you mean 'n_set_rpm'"),
    # a step far below any control unit's sample: the command's slopes would lose every digit
    ("t_s,p_bar\n0,1\n1e-20,1.5\n5,10\n", "less than the 1e-06 s"),
])
def test_bad_schedule_values_are_one_line(tmp_path, text, reason):
    f = tmp_path / "p.csv"
    f.write_text(text)
    r = _run("simulate", "railcar_laden", "--pressure", str(f), "--out", str(tmp_path / "o"), "--quiet")
    _one_line(r.stderr, 2, r.returncode, str(f), reason)  # one line: no RuntimeWarning either


def test_validate_nosuch_lists_the_shipped_names(capsys):
    line = _main(capsys, "validate", "nosuch")
    assert "file not found (shipped scenarios: paper_dmmu, railcar_dhmu, railcar_empty, railcar_laden)" in line


# ---------------------------------------------------------------------------
# Sweep files under fuzzing: only clean errors
# ---------------------------------------------------------------------------

_atom = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 60), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
    st.text(max_size=6),
    st.sampled_from(["40 t", "56 t", "5 m", "abc", "48", "1e999 kg", "0.1", "40 degC", "30 Hz", "simulation",
                     "modal", "grid", "random", "railcar_laden", "paper_dmmu", "nosuch", "ipopt", "pi", "-1 t"]),
)
_value = st.one_of(_atom, st.lists(_atom, max_size=3), st.dictionaries(st.sampled_from(["min", "max", "x"]), _atom,
                                                                        max_size=3))
_param_keys = st.sampled_from(["vehicle.mass", "vehicle.mas", "gearbox.gear", "gearbox.ratios", "engine.governor",
                               "clutch.friction_coefficient", "coupling.stiffness", "optimization.solver_options",
                               "meta.name", "simulation.t_end", "engine", "x.y", ""])
_params = st.one_of(_atom, st.dictionaries(_param_keys, st.one_of(
    _value, st.lists(_value, min_size=1, max_size=3),
    st.fixed_dictionaries({"min": _atom, "max": _atom})), max_size=3))
_table = st.fixed_dictionaries({}, optional={
    "name": _atom, "scenario": _atom, "kind": _value, "kinds": st.one_of(_value, st.lists(st.sampled_from(
        ["simulation", "modal", "optimisation", "optimization", "fly", "modal"]), max_size=3)),
    "mode": st.one_of(st.sampled_from(["grid", "random"]), _atom), "samples": st.one_of(st.integers(-2, 40), _atom),
    "seed": st.one_of(st.integers(-2, 2**65), _atom), "parameters": _params, "samplez": _atom,
})
_file = st.one_of(st.fixed_dictionaries({"sweep": _table}), st.fixed_dictionaries({"sweep": _table, "other": _atom}),
                  st.dictionaries(st.sampled_from(["sweep", "engine", "x"]), _value, max_size=2))


def _input_error(fn) -> str | None:
    """The message of the InputError ``fn()`` raises (``None`` when it returns); any other exception fails."""
    from dmu_control.core.errors import InputError

    try:
        fn()
    except InputError as exc:
        return str(exc)
    return None


def _fuzz_one(data, base_dir):
    from dmu_control.studies.study import points_of, scenario_of, sweep_from_dict

    box = []
    msg = _input_error(lambda: box.append(sweep_from_dict(data, "fuzz.toml", base_dir)))
    if msg is not None:
        assert msg.startswith("fuzz.toml: ") and "\n" not in msg, msg
        event("rejected")
        return
    event("accepted")
    pts = points_of(box[0])
    assert 1 <= len(pts) <= 10_000
    for pt in pts[:2]:  # a point may still fail a cross-check (a gear the gearbox lacks): a clean error
        msg = _input_error(lambda pt=pt: scenario_of(box[0].base, pt, "fuzz.toml (point)"))
        assert msg is None or (msg.startswith("fuzz.toml (point): ") and "\n" not in msg), msg


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_file)
def test_fuzzed_sweep_files_raise_only_input_errors(tmp_path_factory, data):
    _fuzz_one(data, tmp_path_factory.getbasetemp())


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_file)
def test_fuzzed_sweep_files_raise_only_input_errors_1000(tmp_path_factory, data):
    _fuzz_one(data, tmp_path_factory.getbasetemp())
