"""The one-command engineering report (``dmu-control report``).

Sections: scenario and resolved parameters; equations of motion; eigen-
frequencies and mode shapes per gear; Bode plots; Campbell diagram with
critical speeds; start-up waveforms (paper Fig. 4 / Fig. 5); optimal pressure
schedule with replay check and Pareto front; comfort comparison with
feasibility and verdicts on the passengers (:mod:`dmu_control.report.sections_comfort`); the launch
devices of the same car on one demand, when the scenario names its converter counterpart
(:mod:`dmu_control.report.sections_devices`);
the clutch's heating over repeated launches; solver statistics; provenance.  Every figure has its data next to
it (CSV/JSON); the whole folder is published atomically.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmu_control.config.counterpart import load_counterpart
from dmu_control.config.provenance import provenance
from dmu_control.config.scenario import Scenario, units_of_fields
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.output import Staging, staged_output
from dmu_control.design.limits import launches_from_running_engine
from dmu_control.io.timeseries import timeseries_columns
from dmu_control.model.powertrain import build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.report import figures
from dmu_control.report.document import Para, Pre, Section, Table, to_html, to_markdown
from dmu_control.report.sections_comfort import comparison_section, duty_section, startup_section
from dmu_control.report.sections_devices import devices_section
from dmu_control.studies.compare import BEST_RAMP_LABEL, compare

Log = Callable[[str], None]


@dataclass(frozen=True)
class ReportSettings:
    """How much work the report does.

    ``quick`` (used by the test suite) reduces the OCP grid and the number of
    Pareto points; the figures and tables are the same kinds.
    """

    quick: bool = False
    ocp_N: int | None = None  # None: the scenario's optimization.intervals
    # the report's front: jerk, slip energy and engagement time on a 3 x 3 grid of bounds (epsilon-constraint,
    # each point warm-started from its neighbour and replay-validated)
    pareto_points: int = 9
    robustness_samples: int = 24
    workers: int = 2
    decimate: int = 5  # keep every n-th sample in the report's CSVs (events always kept)

    @classmethod
    def reduced(cls) -> ReportSettings:
        return cls(quick=True, ocp_N=40, pareto_points=4, robustness_samples=4, workers=1, decimate=10)


def _nolog(msg: str) -> None:
    pass


def comparison_schedules(sc: Scenario, gear: int, *, optimal: bool = True, N: int | None = None,
                         log: Log = _nolog) -> tuple[PressureSchedule | None, PressureSchedule | None, Any]:
    """Baseline ramp, optimal schedule and the OCP result for a scenario and gear.

    The ramp is the best linear ramp of :mod:`dmu_control.baselines` (None when no ramp of its grid
    meets the limits); the optimal schedule comes from :func:`dmu_control.design.ocp.optimize_schedule`.
    All three are None for a start-up from rest (:func:`launches_from_running_engine`): the comparison
    then runs the scenario's own ``[pressure]`` schedule.
    """
    from dmu_control.design import baselines, ocp

    if not launches_from_running_engine(sc):  # the paper's start-up from rest: its own [pressure] schedule
        return None, None, None
    log("searching the best linear ramp")
    try:
        ramp: PressureSchedule | None = baselines.best_ramp(sc, gear).schedule
    except InfeasibleDesign as exc:  # the baseline case is then the scenario's own [pressure] schedule
        ramp = None
        log(f"no linear ramp baseline ({exc}); the scenario's [pressure] schedule stands in for it")
    if not optimal:
        return ramp, None, None
    log("solving the optimal-control problem")
    kw = {} if N is None else {"N": N}
    res = ocp.optimize_schedule(sc, gear=gear, compiled=True, **kw)  # the report solves this design many times
    return ramp, res.schedule, res


def converter_schedule(conv: Scenario | None, *, optimal: bool = True,
                       log: Log = _nolog) -> PressureSchedule | None:
    """The optimal bridge-clutch schedule of a converter scenario (the ``converter_optimal`` case), or None:
    without a converter scenario, with ``optimal=False``, or when the optimiser finds none (said in the log:
    the comparison then shows the converter on its own schedule only)."""
    if conv is None or conv.converter is None or not optimal:
        return None
    from dmu_control.core.errors import DmuError
    from dmu_control.design import ocp

    log("solving the bridge clutch's optimal-control problem")
    try:
        return ocp.optimize_schedule(conv, device="converter").schedule
    except DmuError as exc:  # infeasible or not confirmed by the replay: no such case, said why
        log(f"no optimal bridge schedule for {conv.name}: {exc}")
        return None


def _decimated_columns(res: Any, every: int) -> dict[str, Any]:
    cols = timeseries_columns(res)
    t = res.t
    keep = np.zeros(len(t), bool)
    keep[::every] = True
    keep[-1] = True
    dup = np.nonzero(np.diff(t) == 0)[0]
    keep[dup] = True
    keep[dup + 1] = True
    return {k: (np.asarray(v)[keep] if not isinstance(v, list) else [x for x, kk in zip(v, keep) if kk])
            for k, v in cols.items()}


def _fig(st: Staging, fig: Any, name: str) -> str:
    figures.save_png(fig, st.path(f"figures/{name}"))
    return f"figures/{name}.png"


_PAPER_UNITS = {"I1": "kg m²", "I2": "kg m²", "I3": "kg m²", "m_t": "kg", "R": "m", "i_g": "1", "i_dg": "1",
                "k": "N m/rad", "c": "N m s/rad", "b1": "N m s/rad", "b2": "N m s/rad", "S": "m²", "f": "1",
                "n": "1", "R_c": "m", "p_max": "Pa"}


def _pretty_unit(u: str) -> str:
    """``kg*m**2`` -> ``kg m²`` for the tables."""
    return u.replace("**2", "²").replace("**3", "³").replace("*", " ")


def _params_section(sc: Scenario) -> Section:
    units = units_of_fields()
    d = sc.to_dict()
    rows = []
    for sec in [k for k in d if isinstance(d[k], dict) and k not in ("paper", "units", "meta")]:
        obj = d.get(sec)
        if not obj:
            continue
        for k, v in obj.items():
            if isinstance(v, list):
                val = ", ".join(f"{x:.6g}" for x in v) if v else "—"
            elif isinstance(v, float):
                val = f"{v:.6g}"
            else:
                val = str(v)
            rows.append([f"{sec}.{k}", val, _pretty_unit(units.get(f"{sec}.{k}", ""))])
    paper = [[k, (", ".join(f"{x:.6g}" for x in v) if isinstance(v, list) else
                  ("—" if v is None else f"{v:.6g}")), _PAPER_UNITS.get(k, "")] for k, v in sc.paper().items()]
    return Section("Scenario and resolved parameters", anchor="parameters").add(
        Para(f"Scenario `{sc.name}` ({sc.meta.description}). Case: {sc.meta.clutch_case}. "
             f"Start-up gear {sc.gearbox.gear}, i_t = {sc.i_t():.4g}. All values resolved to SI units."),
        Table(["paper symbol", "value", "unit"], paper, "The paper's symbols (eq. 2–10)."),
        Table(["key", "value", "unit"], rows, "Every resolved parameter."),
    )


def _equations_section(sc: Scenario) -> Section:
    d = build_drive(sc, "flexible" if sc.coupling else "lamellar", engine_model=False, resistance_model=False)
    p = sc.paper()
    text = (
        "Flexible clutch (paper eq. 6/7), generalised coordinates φ1 (clutch input) and φ2 (clutch output):\n"
        "  I1 φ1'' + b1 φ1' + c (φ1' − φ2') + k (φ1 − φ2) = Mk\n"
        "  J2 φ2'' + b2 φ2' − c (φ1' − φ2') − k (φ1 − φ2) = −Mr\n"
        "  J2 = I2 + I3 / i_t² + m_t R² / i_t²   (eq. 2),  i_t = i_g · i_dg\n"
        "Lamellar clutch as printed (eq. 9/10): right-hand sides Mk − Mc and Mc − Mr, Mc = S p f n R_c.\n"
        "Physical lamellar clutch (this package): engine → coupling (k, c) → drum → friction interface →\n"
        "  gearbox; sliding Mc = sign(Δω) μ(|Δω|) n R_c S max(p − p_kiss, 0); stuck while the needed\n"
        "  torque ≤ peak · μ(0) · n R_c S (p − p_kiss); hydraulics: dead time, fill pulse to the kiss point,\n"
        "  τ ṗ = p_cmd − p once filled.\n"
        "Engine: combustion torque Mk ∈ [0, (M_fl(n) + M_drag(n)) · stall factor] from the governor (falling to 0\n"
        "  below the stall speed), optionally lagged (turbocharger); drag map M_drag(n) or b1 ω1.\n"
        "Carbody (with vehicle.bogie_mass): m_b ẍ_b = F_wheel − F_res − F_link, m_c ẍ_c = F_link,\n"
        "  F_link = k_x (x_b − x_c) + d_x (ẋ_b − ẋ_c); the passengers ride on the carbody.\n"
        "Outputs: Mr = F R / i_t (Davis A + B v + C v² + m g sin θ at the wheel), Mpr = M_drag (or b1 ω1) + b2 ω2,\n"
        "  Mt = Mr + Mpr (our definition), v = R φ2' / i_t; n1 engine, n2 gearbox input speed.\n"
    )
    rows = []
    for g in range(1, len(sc.gearbox.ratios) + 1):
        dg = build_drive(sc, d.variant, g, engine_model=False, resistance_model=False)
        rows.append([str(g), f"{sc.i_t(g):.4g}", f"{dg.J2:.5g}"])
    k = p["k"]
    return Section("Equations of motion", anchor="equations").add(
        Pre(text),
        Para(f"Matrices of eq. 7 for this scenario: M = diag(I1, J2) with I1 = {p['I1']:.5g} kg m², "
             f"B = diag(b1, b2) = diag({p['b1']:.4g}, {p['b2']:.4g}) N m s/rad"
             + (f", K = k [[1, −1], [−1, 1]] with k = {k:.5g} N m/rad, c = {p['c']:.4g} N m s/rad." if k else ".")),
        Table(["gear", "i_t", "J2 [kg m²]"], rows, "Reduced clutch-output inertia per gear (eq. 2)."),
        Para("The paper's misprints are corrected: R is the wheel radius; eq. 6 and eq. 9 first lines read "
             "I1 φ1''; M_τ in eq. 9 is m_t; eq. 3 reads φ3' = φ2' / i_t and v = R φ2' / i_t."),
    )


def _no_ocp_section(sc: Scenario) -> Section:
    return Section("Optimal pressure schedule", anchor="schedule").add(Para(
        f"Not applicable to `{sc.name}`: the schedule design (and its Pareto front, solver statistics and "
        "robustness study) optimises the slip phase of a clutch closing on a running engine, while this "
        "scenario starts engine and car together from rest (the paper's eq. 11, engine initial speed 0). "
        "The comparison below uses the scenario's own `[pressure]` schedule."))


def _provenance_section(sc: Scenario, timings: dict[str, float]) -> Section:
    prov = provenance(sc)
    rows = [[k, str(v)] for k, v in prov["versions"].items()]
    return Section("Provenance", anchor="provenance").add(
        Para(f"Scenario `{prov['scenario']}`, SHA-256 of the resolved parameters `{prov['scenario_hash']}`."),
        Para(f"Command line: `{prov['command_line']}`."),
        Table(["package", "version"], rows),
        Table(["stage", "wall time [s]"], [[k, f"{v:.2f}"] for k, v in timings.items()]),
    )


def build_report(sc: Scenario, out_dir: str, settings: ReportSettings | None = None, log: Log = _nolog,
                 progress_bar: bool = False) -> None:
    """Write the full report of a scenario into ``out_dir`` (atomically).

    Writes ``index.html``, ``report.md``, ``comparison.json``, ``comparison.md``, ``devices.json`` (with
    a ``[comparison]`` counterpart) and ``figures/`` with the data behind every figure.
    """
    from dmu_control.report import sections_linear, sections_ocp

    settings = settings or ReportSettings()
    timings: dict[str, float] = {}

    def stage(name: str) -> Callable[[], None]:
        log(name)
        t0 = time.perf_counter()

        def done() -> None:
            timings[name] = time.perf_counter() - t0

        return done

    gear = sc.gearbox.gear
    with staged_output(out_dir, "report", scenario=sc.name) as st:
        sections = [_params_section(sc), _equations_section(sc)]
        done = stage("linear analysis (modes, Bode, Campbell)")
        sections += sections_linear.sections(st, sc, _fig)
        done()
        if sc.converter is not None:  # a converter scenario: the bridge clutch's optimum, not a launch clutch's
            from dmu_control.report.sections_bridge import bridge_section

            done = stage("optimal bridge-clutch schedule")
            ocp_secs, ramp, optimal = [bridge_section(st, sc, _fig, log)], None, None
            done()
        elif launches_from_running_engine(sc):
            done = stage("optimal pressure schedule, baselines and Pareto front")
            ocp_secs, ramp, optimal = sections_ocp.sections(st, sc, gear, settings, _fig, log,
                                                            show_bar=progress_bar)
            done()
        else:
            ocp_secs, ramp, optimal = [_no_ocp_section(sc)], None, None
        done = stage("start-up simulations and comfort comparison")
        # the launch devices of the same car: a friction-launch scenario's converter counterpart (a converter
        # scenario's own schedules are not the friction launch's, so its report leaves the section out)
        other = load_counterpart(sc) if sc.converter is None else None
        all_cases = compare(sc, gear, ramp=ramp, optimal=optimal, counterpart=other,
                            converter_schedule=converter_schedule(other, optimal=optimal is not None, log=log),
                            ramp_label=BEST_RAMP_LABEL)
        cases = [c for c in all_cases if c.result.drive.scenario is sc]
        sections.append(startup_section(st, sc, cases, _fig, lambda r: _decimated_columns(r, settings.decimate)))
        sections += ocp_secs
        if other is not None:  # before the comfort comparison: its table shares the quantities' labels
            sections.append(devices_section(st, sc, all_cases, _fig, other))
        sections.append(comparison_section(st, sc, cases, _fig))
        duty = duty_section(st, sc, cases, _fig)
        if duty is not None:
            sections.append(duty)
        done()
        if launches_from_running_engine(sc) and sc.converter is None:  # the study samples friction launches
            from dmu_control.report.robustness_figures import robustness_section

            done = stage(f"robustness study ({settings.robustness_samples} sampled vehicles)")
            sections.append(robustness_section(st, sc, _fig, schedule=optimal, n_samples=settings.robustness_samples,
                                               workers=settings.workers))
            done()
        sections.append(_provenance_section(sc, timings))
        title = f"dmu-control report: {sc.name}"
        st.write_text("report.md", to_markdown(title, sections))
        st.write_text("index.html", to_html(title, sections))


__all__ = ["ReportSettings", "build_report", "comparison_schedules"]
