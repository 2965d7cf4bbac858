"""The single-run report: ``report.html`` (self-contained) and ``report.md`` (+ ``report_figures/*.png``).

Two parts. For the coach first: the run time, top speed and where it happened, the course map (rotated to the
fall line, speed-coloured, gates, start and finish, zooms on the GNSS outages), the sector table (gate to
gate), the turn table (:mod:`skinav_graph.evaluate.turns`, each number with its 1-sigma), the speed along the
course and the gate splits. Then for the engineer: the run and its sensors, the solvers, the errors against
the reference (or, for a real run, on the GNSS fixes withheld in outages) with ±3σ, innovations with ±3σ of
each family's own definition, attitude (heading unwrapped), the static gyro signal, the biases; and, folded
away, each solver's statistics. Every band of the report is ±3σ.

:func:`build_report` is pure (returns a :class:`~.document.Document`); :func:`write_report` writes it.
Pass the pipeline's evaluations (``evaluations=``) and course analysis (``course=``) so that nothing is
computed twice and the run's evaluation settings apply.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from .. import __version__
from ..data.samples import Run
from ..core.errors import DataError
from ..evaluate import (ERROR_KEYS, ERROR_UNITS, CourseAnalysis, Evaluation, GateSplits, PhaseTable, TurnSettings,
                        analyse_run, evaluate_points, evaluate_solutions, evaluation_options, gate_splits,
                        point_reference)
from ..data.solution import RAW_GNSS_KINDS, SolverOutput
from . import figures as F
from .document import Document, flatten, fmt, fmt_value
from ..evaluate.turns import QUANTITIES, phase_errors
from ..evaluate.sky import FIX_MIN_SATELLITES, masked_sections, satellite_order, satellite_use_by_solver
from ..data.solution import C_LIGHT_MPS, innovation_definition

FIGURE_DIR = "report_figures"
_HEAD = {"e": "E", "n": "N", "h": "h", "ve": "vE", "vn": "vN", "vd": "vD", "roll": "roll", "pitch": "pitch",
         "heading": "heading"}
_KEY_HEADERS = [f"{_HEAD[k]} [{u}]" for k, u in zip(ERROR_KEYS, ERROR_UNITS)]


def compute_splits(run: Run, outputs: Mapping[str, SolverOutput]) -> dict[str, GateSplits]:
    """Gate splits of the reference (first, when present) and of every solution, on the same gate lines."""
    if run.gates is None or len(run.gates) == 0:
        return {}
    trajs = ({"reference": run.reference} if run.reference is not None else {}) | F.all_solutions(outputs)
    out = {}
    for name, traj in trajs.items():
        try:
            out[name] = gate_splits(traj, run.gates)
        except DataError:
            continue          # a single gate passed at rest: no course direction, no split
    return out


# ---- tables ---------------------------------------------------------------------------------------------------
def _profile(run: Run, kind: str) -> str | None:
    p = run.metadata.get("profiles")
    if isinstance(p, dict) and p.get(kind):
        return str(p[kind])
    v = run.metadata.get(f"{kind}_profile")
    return None if v is None else str(v)


def _rate(t: np.ndarray) -> float:
    return float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else float("nan")


def run_summary_rows(run: Run, outputs: Mapping[str, SolverOutput]) -> list[list[str]]:
    t = run.imu.t_s
    rows = [["run", run.name], ["duration", f"{t[-1] - t[0]:.1f} s (IMU time {t[0]:.2f}–{t[-1]:.2f} s)"]]
    im = run.imu_model
    prof = _profile(run, "imu")
    rows.append(["IMU", f"{len(run.imu)} samples at {_rate(t):.1f} Hz" + (f", profile {prof}" if prof else "")
                 + f"; gyro noise {np.degrees(im.gyro_noise_density[0]):.3g} °/s/√Hz, turn-on bias "
                   f"{np.degrees(im.gyro_turn_on_bias_sigma[0]):.3g} °/s; accel noise "
                   f"{im.accel_noise_density[0]:.3g} m/s²/√Hz"])
    g = run.gnss
    rejected = F.rejected_fix_mask(run, outputs)
    prof = _profile(run, "gnss")
    quality = ", ".join(f"{_QUALITY.get(int(q), q)} {int((g.quality == q).sum())}" for q in np.unique(g.quality))
    rows.append(["GNSS", f"{len(g)} fixes used ({_rate(g.t_s):.2f} Hz)"
                 + (f", {len(run.gnss_withheld)} withheld in outages" if run.gnss_withheld is not None else "")
                 + f", {int(rejected.sum())} rejected by a solver's gate"
                 + f"; velocities {'yes' if g.has_velocity.any() else 'no'}; quality {quality}"
                 + (f"; profile {prof}" if prof else "")])
    if run.mag is not None:
        prof = _profile(run, "mag")
        rows.append(["magnetometer", f"{len(run.mag)} samples at {_rate(run.mag.t_s):.1f} Hz"
                     + (f", profile {prof}" if prof else "")
                     + ("; hard/soft-iron calibration applied" if run.mag_calibration is not None else "")])
    else:
        rows.append(["magnetometer", "not used"])
    if run.reference is not None:
        ref = run.reference
        rows.append(["reference", f"{len(ref)} samples, {ref.t_s[0]:.2f}–{ref.t_s[-1]:.2f} s"
                     + ("; with sensor biases" if ref.gyro_bias_b is not None else "")])
    else:
        withheld = 0 if run.gnss_withheld is None else len(run.gnss_withheld)
        rows.append(["reference", f"no trajectory; positions scored on {withheld} GNSS fixes withheld in outages"
                     if withheld else "none: no errors can be computed"])
    rows.append(["gates", "none" if run.gates is None else f"{len(run.gates)} ({run.gates.names[0]} … {run.gates.names[-1]})"])
    if run.motion_start_s is not None or run.motion_end_s is not None:
        ms = t[0] if run.motion_start_s is None else run.motion_start_s
        me = t[-1] if run.motion_end_s is None else run.motion_end_s
        rows.append(["motion window", f"{ms:.2f}–{me:.2f} s ({me - ms:.1f} s; static phase before: {ms - t[0]:.1f} s)"])
    traj = run.reference if run.reference is not None else (next(iter(outputs.values())).trajectory if outputs else None)
    if traj is not None:
        m = F.motion_mask(run, traj.t_s)
        if m.sum() > 1:
            dist = float(np.sum(np.linalg.norm(np.diff(traj.pos_n[m], axis=0), axis=1)))
            vmax = float(np.max(np.linalg.norm(traj.vel_n[m], axis=1)))
            rows.append(["course", f"{dist:.0f} m, drop {traj.pos_n[m][-1, 2] - traj.pos_n[m][0, 2]:.0f} m, top speed "
                                   f"{vmax * 3.6:.1f} km/h ({'reference' if traj is run.reference else 'solution'})"])
    if run.gnss_raw is not None and len(run.gnss_raw):
        rows.append(["raw GNSS", raw_observations_text(run)])
    sections = masked_sections(run)
    if sections:
        rows.append(["masked sky (simulated)", "; ".join(
            f"{w.start_s:.1f}–{w.end_s:.1f} s ({w.duration_s:g} s, "
            + ("all satellites the mask leaves" if w.keep is None else f"{w.keep} satellites kept") + ")"
            for w in sections)])
    rows.append(["GNSS outages", "; ".join(f"{w.start_s:.1f}–{w.end_s:.1f} s ({w.duration_s:g} s)" for w in run.outages)
                 if run.outages else "none"])
    rows.append(["origin", f"{run.frame.lat0_deg:.7f}°, {run.frame.lon0_deg:.7f}°, {run.frame.h0_m:.2f} m"
                 + (f"; date {run.date.isoformat()}" if run.date is not None else "")])
    rows.append(["lever arm (b)", fmt_value([float(x) for x in run.lever_arm_b_m]) + " m"])
    for key in ("simulator", "scenario", "seed"):
        if key in run.metadata:
            rows.append([key, fmt_value(run.metadata[key])])
    return rows


def raw_observations_text(run: Run) -> str:
    """The run's raw GNSS observations in one line: rows, epochs and rate, satellites and signals per
    constellation, rows flagged as slips."""
    obs = run.gnss_raw
    t_ep = obs.epochs()[0]
    sats = sorted(set(obs.sat.tolist()), key=satellite_order)
    per = ", ".join(f"{F._SYSTEM_NAMES.get(x, x)} {sum(1 for v in sats if v[0] == x)} ({'/'.join(codes)})"
                    for x, codes in obs.signal_counts().items())
    return (f"{len(obs)} signal rows in {len(t_ep)} epochs ({_rate(t_ep):.2f} Hz); {len(sats)} satellites: {per}; "
            f"{int(obs.slip.sum())} rows flagged as slips")


_QUALITY = {1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp"}


def solver_rows(outputs: Mapping[str, SolverOutput]) -> list[list[str]]:
    rows = []
    for name, out in outputs.items():
        tim = dict(out.timings_s)
        total = tim.pop("total", None)
        rej = ", ".join(f"{inn.kind} {int((~inn.accepted).sum())}/{len(inn)}" for inn in out.innovations)
        rows.append([name, ", ".join(out.solutions), out.final, fmt(total, 2),
                     ", ".join(f"{k} {fmt(v, 2)}" for k, v in tim.items()) or "–", rej or "–"])
    return rows


def calibration_rows(outputs: Mapping[str, SolverOutput]) -> list[list[str]]:
    """The calibration each solver estimated (:class:`skinav_graph.data.solution.Calibration`), value ± 1-sigma;
    no rows when none estimated anything."""
    def pm(v, s, scale=1.0, digits=2):
        return "–" if v is None else f"{fmt(scale * v, digits)} ± {fmt(scale * s, digits)}"

    rows = []
    for name, out in outputs.items():
        c = out.stats.calibration
        lf = c.local_field or {}
        if c.time_offset_gnss_s is None and c.time_offset_mag_s is None and not lf:
            continue
        rows.append([name, pm(c.time_offset_gnss_s, c.time_offset_gnss_sigma_s, 1e3, 1),
                     pm(c.time_offset_mag_s, c.time_offset_mag_sigma_s, 1e3, 1),
                     pm(lf.get("declination_deg"), lf.get("declination_sigma_deg")),
                     pm(lf.get("inclination_deg"), lf.get("inclination_sigma_deg")),
                     pm(lf.get("magnitude_uT"), lf.get("magnitude_sigma_uT"))])
    return rows


def _metric_rows(metrics: dict, field: str) -> list[list[str]]:
    rows = []
    for sol, m in metrics.items():
        if field in m:
            rows.append([sol] + [fmt(m[field].get(k)) for k in ERROR_KEYS])
    return rows


def consistency_rows(metrics: dict) -> list[list[str]]:
    rows = []
    for sol, m in metrics.items():
        nr, nees = m.get("norm_rms", {}), m.get("nees", {})
        rows.append([sol] + [fmt(nr.get(k), 2) for k in ERROR_KEYS]
                    + [fmt(nees.get("mean"), 2), str(nees.get("dof", "–")), fmt(nees.get("fraction_in_95"), 2)])
    return rows


def alignment_rows(metrics: dict) -> list[list[str]]:
    rows = []
    for sol, m in metrics.items():
        b = m.get("boresight_deg") or [float("nan")] * 3
        w = m.get("window_s") or [float("nan")] * 2
        rows.append([sol] + [fmt(x, 3) for x in b] + [fmt(m.get("time_offset_s"), 4), str(m.get("samples", "–")),
                                                      f"{fmt(w[0], 2)}–{fmt(w[1], 2)}"])
    return rows


def split_rows(splits: Mapping[str, GateSplits]) -> tuple[list[str], list[list[str]]]:
    """Per gate: the split (s) and 3-D speed (km/h) of the reference, or of the first solution without one;
    then per other trajectory its Δsplit to that (ms)."""
    names = list(splits)
    base = "reference" if "reference" in splits else names[0]
    b = splits[base]
    headers = ["gate", f"{base} split [s]", f"{base} 3-D speed [km/h]"] + [f"{n} Δsplit [ms]" for n in names
                                                                          if n != base]
    rows = []
    for i, gname in enumerate(b.names):
        rows.append([gname, fmt(b.split_s[i], 3), fmt(b.speed_mps[i] * 3.6, 1)]
                    + [fmt((splits[n].split_s[i] - b.split_s[i]) * 1000.0, 0) for n in names if n != base])
    return headers, rows


def _pm(value: float, sigma: float | None, digits: int, scale: float = 1.0) -> str:
    """'12.34 ±0.05' (σ omitted when unknown)."""
    v = fmt(value * scale, digits)
    if sigma is None or not np.isfinite(sigma) or v == "–":
        return v
    sg = sigma * scale
    # a σ below the value's last digit keeps one significant digit instead of reading ±0.00
    return f"{v} ±{fmt(sg, digits) if sg >= 0.5 * 10.0 ** -digits or sg == 0 else f'{sg:.1g}'}"


# (quantity, header, decimals, scale) of the coach tables; km/h for speeds
_SECTION_COLUMNS = (("time_s", "time [s]", 3, 1.0), ("entry_speed_mps", "speed at the gate, 3-D [km/h]", 1, 3.6),
                    ("max_speed_mps", "max 3-D speed [km/h]", 1, 3.6), ("min_radius_m", "min radius [m]", 1, 1.0),
                    ("peak_g_load", "peak g-load [g]", 2, 1.0), ("peak_lean_deg", "peak lean [°]", 1, 1.0),
                    ("turning_s", "turning [s]", 2, 1.0), ("energy_change_jpkg", "Δ mech. energy [J/kg]", 0, 1.0))
_TURN_COLUMNS = (("time_s", "time [s]", 3, 1.0), ("entry_speed_mps", "entry 3-D speed [km/h]", 1, 3.6),
                 ("min_speed_mps", "min 3-D speed [km/h]", 1, 3.6), ("min_radius_m", "min radius [m]", 1, 1.0),
                 ("peak_g_load", "peak g-load [g]", 2, 1.0), ("peak_lean_deg", "peak lean [°]", 1, 1.0),
                 ("turning_s", "turning [s]", 2, 1.0), ("energy_change_jpkg", "Δ mech. energy [J/kg]", 0, 1.0),
                 ("energy_rate_wpkg", "energy rate [W/kg]", 0, 1.0))


def phase_rows(table: PhaseTable, columns=_TURN_COLUMNS, with_start: bool = True) -> tuple[list[str], list[list[str]]]:
    """A turn or section table as report rows: each value with its ±1σ."""
    headers = [{"section": "sector"}.get(table.kind, table.kind)] + (["start [s]"] if with_start else []) \
        + [c[1] for c in columns]
    rows = []
    for i, lab in enumerate(table.labels):
        r = [lab] + ([fmt(table.t_start_s[i], 2)] if with_start else [])
        for key, _, digits, scale in columns:
            r.append(_pm(table.values[key][i], None if table.sigma is None else table.sigma[key][i], digits, scale))
        rows.append(r)
    return headers, rows


def coach_summary_rows(run: Run, course: CourseAnalysis, solution: str) -> list[list[str]]:
    """Run time, top speed and where, distance, drop, turns: the first facts a coach reads."""
    s = course.series
    rows = [["run time", f"{_pm(course.run_time_s, course.run_time_sigma_s, 3)} s ({course.run_time_from})"]]
    rows.append(["top speed (3-D)", f"{_pm(course.top_speed_mps, course.top_speed_sigma_mps, 1, 3.6)} km/h at "
                                    f"{course.top_speed_distance_m:.0f} m ({course.top_speed_t_s:.2f} s)"])
    dist = float(s["distance_m"][-1])
    dur = float(s["t_s"][-1] - s["t_s"][0])
    rows.append(["distance, mean 3-D speed", f"{dist:.0f} m in {dur:.1f} s, {dist / dur * 3.6:.1f} km/h"])
    rows.append(["vertical drop", f"{float(-s['height_m'][-1]):.0f} m"])
    T = course.turns
    n_r = int((T.direction > 0).sum()) if T.direction is not None else 0
    rows.append(["turns", f"{len(T)} ({n_r} right, {len(T) - n_r} left)" if len(T) else "none found"])
    if course.sections is not None:
        rows.append(["sectors", f"{len(course.sections)} between gates {course.run_time_from}"])
    rows.append(["from", f"solution {solution}; σ by sampling its covariance ({course.settings.sigma_draws} draws)"])
    return rows


def course_error_rows(course: CourseAnalysis, truth: CourseAnalysis) -> list[list[str]]:
    """Per quantity: RMS of (solution − reference) over the paired turns and sectors, and RMS(error/σ)."""
    parts = [phase_errors(course.turns, truth.turns)]
    if course.sections is not None and truth.sections is not None:
        parts.append(phase_errors(course.sections, truth.sections))
    rows = []
    for key, unit, label in QUANTITIES:
        r = [f"{label} [{unit}]"]
        for p in parts:
            e, sg = p[key]
            ok = np.isfinite(e)
            with np.errstate(divide="ignore", invalid="ignore"):     # σ 0 or NaN: left out below
                z = e[ok] / sg[ok] if ok.any() else np.zeros(0)
            z = z[np.isfinite(z)]
            r += [fmt(float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else None, 4),
                  fmt(float(np.sqrt(np.mean(z ** 2))) if len(z) else None, 2)]
        rows.append(r)
    return rows


def solver_statistics(out: SolverOutput) -> list[tuple[str, str]]:
    """A solver's statistics as (key, text) rows: the one place that reads ``SolverOutput.stats``."""
    return flatten(out.stats.to_dict())


# ---- the report -----------------------------------------------------------------------------------------------
def build_report(run: Run, outputs: Mapping[str, SolverOutput], metrics: dict, *,
                 evaluations: Mapping[str, Evaluation] | None = None, course: CourseAnalysis | None = None,
                 turn_settings: TurnSettings | None = None, points_max_quality: int = 1,
                 failures: Mapping[str, str] | None = None) -> Document:
    """The report document (figures rendered to PNG bytes). ``course`` is the turn analysis of the first
    solver's final solution (computed with ``turn_settings`` when not given); ``failures`` ({solver: reason})
    the solvers that stopped without a solution."""
    if evaluations is None:       # reproduce what metrics.json scored, solution by solution
        evaluations = {}
        for name, traj in F.all_solutions(outputs).items():
            evaluations.update(evaluate_solutions(run, {name: traj}, **evaluation_options((metrics or {}).get(name))))
    if not metrics and evaluations:
        metrics = {n: ev.metrics for n, ev in evaluations.items()}
    splits = compute_splits(run, outputs)
    first = next(iter(outputs.values())) if outputs else None
    if course is None and first is not None:
        try:
            course = analyse_run(run, first.trajectory, turn_settings)
        except DataError:
            course = None

    doc = Document(f"skinav_graph report: {run.name}")
    doc.meta(f"skinav_graph {__version__}. Speeds are 3-D (along the path, |v|) unless called ground speed; "
             "± values are 1-sigma from the solution's covariance, bands in the figures ±3σ.")
    quality_section(doc, outputs, failures)
    # ---- for the coach
    if course is not None:
        doc.heading("The run")
        doc.table(["", "value"], coach_summary_rows(run, course, first.final))
    _coach_figures_and_tables(doc, run, outputs, course, splits)
    # ---- for the engineer
    doc.heading("For the engineer: data and solvers")
    doc.table(["item", "value"], run_summary_rows(run, outputs))
    imu_timing_section(doc, run)
    imu_saturation_section(doc, run)
    doc.table(["solver", "solutions", "final", "total [s]", "timings [s]", "rejected / total"], solver_rows(outputs))
    cal = calibration_rows(outputs)
    if cal:
        doc.table(["solver", "IMU late vs GNSS [ms]", "magnetometer vs IMU [ms]", "declination [°]",
                   "inclination [°]", "field magnitude [µT]"], cal,
                  caption="Calibration the solvers estimated, ± 1-sigma: the time offsets (the solution is stamped on "
                          "GPS time with the first; correct the IMU file by inputs.imu.time_offset_s = −it) and the "
                          "local magnetic field against WMM.")
    doc.heading("Errors against the reference")
    point_ref = next(iter(metrics.values())).get("reference") if metrics else None
    if metrics:
        ms, me = run.motion_start_s, run.motion_end_s
        if point_ref:     # no reference trajectory: positions only, on the withheld fixes (the real-data protocol)
            doc.paragraph(f"Positions scored against the {point_ref} (antenna positions, through the lever arm); "
                          "there is no velocity or attitude reference. The figure below shows every scored fix.")
        else:
            doc.paragraph("Scored over the motion window"
                          + (f" {fmt(ms, 2)}–{fmt(me, 2)} s" if ms is not None or me is not None else " (the whole overlap)")
                          + ". Maxima inside outages are taken over the outage windows only; the spans of IMU gaps"
                          " (no motion measured) are scored apart, and the NEES includes them.")
        doc.table(["RMS"] + _KEY_HEADERS, _metric_rows(metrics, "rms"))
        doc.table(["max |error|"] + _KEY_HEADERS, _metric_rows(metrics, "max"))
        if any("outage_max" in m for m in metrics.values()):
            doc.table(["max inside outages"] + _KEY_HEADERS, _metric_rows(metrics, "outage_max"))
        if any("imu_gap_max" in m for m in metrics.values()):
            doc.table(["max inside IMU gaps"] + _KEY_HEADERS, _metric_rows(metrics, "imu_gap_max"))
        doc.table(["RMS(error/σ), NEES"] + [_HEAD[k] for k in ERROR_KEYS] + ["NEES mean", "dof", "in 95 %"],
                  consistency_rows(metrics),
                  caption="Consistency: RMS of error/σ per component (1 when the covariance is honest) and the "
                          "NEES (mean ≈ dof; fraction inside the two-sided 95 % χ² bounds ≈ 0.95).")
        doc.table(["alignment", "boresight roll [deg]", "pitch [deg]", "yaw [deg]", "time offset [s]", "samples",
                   "window [s]"], alignment_rows(metrics))
        if course is not None and run.reference is not None:
            try:
                truth = analyse_run(run, run.reference, dataclasses.replace(course.settings, sigma_draws=0))
            except DataError:
                truth = None
            if truth is not None:
                doc.table(["turn / sector quantity", "turns: RMS error", "RMS(error/σ)"]
                          + (["sectors: RMS error", "RMS(error/σ)"] if course.sections is not None else []),
                          course_error_rows(course, truth),
                          caption=f"The coach's numbers of {first.final} against the same analysis of the reference "
                                  "(turns paired by time, sectors by gates): RMS error and RMS(error/σ) (1: honest "
                                  "σ, below 1: conservative).")
    else:
        doc.note("No reference trajectory and no withheld GNSS fixes: no errors, NEES or error curves. The report "
                 "shows what the run has: paths, innovations, attitude, biases and course views.")
    _engineer_figures(doc, run, outputs, evaluations, point_ref, points_max_quality)
    raw_gnss_section(doc, run, outputs)
    stats = [(name, solver_statistics(out)) for name, out in outputs.items()]
    if any(rows for _, rows in stats):
        doc.details("Solver internals (statistics each solver reports)")
        for name, rows in stats:
            if rows:
                doc.heading(name, 3)
                doc.table(["item", "value"], [list(r) for r in rows])
        doc.end_details()
    return doc


def quality_section(doc: Document, outputs: Mapping[str, SolverOutput], failures: Mapping[str, str] | None = None
                    ) -> None:
    """The quality verdict of every solution (:mod:`skinav_graph.solvers.quality`), first of all: a failed one as an
    alert no reader can miss; a solver that stopped (``failures``) as failed with its reason."""
    rows = []
    for name, reason in (failures or {}).items():
        doc.alert(f"{name}: FAILED — no solution ({reason}). The other solvers' solutions are shown.")
        rows.append([name, "failed", f"no solution: {reason}"])
    for name, out in outputs.items():
        q = out.quality
        if q is None:
            continue
        if q.failed:
            doc.alert(f"{name}: QUALITY CHECK FAILED — {q.line()}. This solution is not to be trusted; the report "
                      "shows it for inspection.")
        rows.append([name, q.verdict] + ["; ".join(c.text for c in q.problems()) or "every check passed"])
    if rows:
        doc.table(["solution of", "quality", "checks that did not pass"], rows,
                  caption="Quality verdict of each solver: convergence, residuals against their χ² expectation "
                          "(mean NIS per component ≤ 1.69, the residuals within 1.3× their σ), fraction of "
                          "measurements rejected (≤ 10 %); failed above 3.0 and 50 % (GNSS: of the fixes in motion; the magnetometer's rejections warn only).")


def imu_timing_section(doc: Document, run: Run) -> None:
    """IMU timing faults (gaps, rate mismatch) of :attr:`.Run.imu_timing` and what the solvers did about each
    gap: a self-contained block."""
    tm = run.imu_timing
    if tm is None or tm.ok:
        return
    doc.heading("IMU timing faults", 3)
    if tm.bridges:
        what = (" Each gap is filled with its missing samples (the best of a few local fits to the samples on "
                "both sides, chosen on virtual gaps of the same length around it) and modelled as unknown: both "
                "solvers give its samples the measured 1-sigma σ̄ of the fit's mean over the gap as extra noise, "
                "so the reported σ grows across it.")
    elif tm.held:
        what = " The first sample after a gap is held over it (model.imu.gaps.bridge: false)."
    else:
        what = ""
    doc.paragraph(f"{tm.samples} IMU samples, measured rate {tm.measured_rate_hz:.3f} Hz"
                  + (f", configured {tm.nominal_rate_hz:g} Hz" if tm.nominal_rate_hz else "")
                  + (" (mismatch)" if tm.rate_mismatch else "")
                  + f"; {len(tm.gaps)} gap(s) longer than {tm.gap_factor:g} nominal intervals, "
                    f"{tm.missing_samples} samples missing.{what}")
    if tm.gaps:
        bridged = {b.gap: b for b in tm.bridges}

        def treated(g) -> list[str]:
            b = bridged.get(g)
            if b is None:
                return ["held" if tm.held else "—", "", ""]
            return [f"filled ({b.count})", "/".join(fmt(v, 3) for v in b.accel_sigma),
                    "/".join(fmt(math.degrees(v), 2) for v in b.gyro_sigma)]
        doc.table(["start [s]", "end [s]", "length [s]", "missing samples", "done", "σ̄ accel x/y/z [m/s²]",
                   "σ̄ gyro x/y/z [°/s]"],
                  [[fmt(g.start_s, 3), fmt(g.end_s, 3), fmt(g.length_s, 3), str(g.missing_samples), *treated(g)]
                   for g in tm.gaps])


def imu_saturation_section(doc: Document, run: Run) -> None:
    """Saturated IMU samples of :attr:`.Run.imu_saturation` and their treatment: a self-contained block."""
    sat = run.imu_saturation
    if sat is None or (sat.ok and not sat.notes):
        return
    doc.heading("IMU saturation", 3)
    for note in sat.notes:
        doc.paragraph(note + ".")
    if sat.ok:
        return
    doc.paragraph("Samples at the sensor's range (or flat tops at an axis's extreme where the range is not "
                  "known)" + (": each clipped stretch is rebuilt as one peak between the unclipped samples on "
                              "both sides and its excess above the range is modelled as unknown (1-sigma of the "
                              "mean excess below) in both solvers." if sat.treated
                              else ", taken as measured (model.imu.saturation.treat: false)."))
    rows = []
    for sensor, d in sat.summary().items():
        rows.append([sensor, str(d["samples"]), str(d["stretches"]), f"{fmt(d['start_s'], 3)}–{fmt(d['end_s'], 3)}",
                     ", ".join(f"{a} {n}" for a, n in d["axes"].items()),
                     "/".join(f"{v:+.4g}" for v in d["levels"]) + f" {d['unit']}",
                     fmt(d["max_excess_mean"], 3) if sat.treated else "",
                     fmt(d["max_excess_sigma"], 3) if sat.treated else ""])
    doc.table(["sensor", "samples", "stretches", "span [s]", "samples per axis", "level", "largest mean excess",
               "its largest 1-sigma"], rows)


def _coach_figures_and_tables(doc: Document, run: Run, outputs, course: CourseAnalysis | None, splits) -> None:
    if outputs or run.reference is not None:
        doc.figure("course_map", F.course_map(run, outputs),
                   "The course from above, rotated so that the fall line runs left to right; the across axis is "
                   "stretched (free aspect). Colour: 3-D speed of the final solution; gates as triangles, start "
                   "(circle) and finish (square); GNSS fixes used (grey dots), rejected by a solver's gate "
                   "(black ×) and withheld in outages (circles)"
                   + ("; below, each outage at true scale with every solution." if run.outages else ".")
                   + _masked_sky_caption(run, outputs))
        if satellite_use_by_solver(dict(outputs)):
            doc.figure("satellites", F.satellites_figure(run, outputs),
                       "How many satellites the tightly coupled solution used, along the course (above) and against "
                       f"time (below): a receiver makes no position of its own from fewer than {FIX_MIN_SATELLITES}, "
                       "the tightly coupled solution still uses each one. A satellite counts as used at an epoch when "
                       "one of its measurements (pseudorange, range rate) was accepted; rejected (black ×) when "
                       "every one was rejected." + (" Grey: the masked sky." if masked_sections(run) else ""))
    if course is not None and course.sections is not None:
        doc.heading("Sectors (gate to gate)")
        doc.table(*phase_rows(course.sections, _SECTION_COLUMNS, with_start=False),
                  caption="Between consecutive gate lines (the line through each gate across the course). Speed "
                          "is the 3-D speed crossing the first gate of the sector; Δ mech. energy is the change of "
                          "g·h + v²/2 per kg (negative: energy dissipated beyond the drop).")
    if course is not None:
        s = course.settings
        doc.heading("Turns")
        if len(course.turns):
            doc.table(*phase_rows(course.turns),
                      caption="One turn cycle from one edge change to the next: the cut is the middle of the "
                              "change of sign of the path's horizontal curvature (with hysteresis: a new direction "
                              f"counts once its radius is below {s.switch_radius_m:g} m). Turning: time with a "
                              f"radius below {s.straight_radius_m:g} m, the rest of the cycle is straight. L/R: "
                              "turning left / right.")
        else:
            doc.note("No turn cycle was found (no change of turning direction with a radius below "
                     f"{s.switch_radius_m:g} m).")
    try:
        fig = F.speed_figure(run, outputs, splits=splits)
    except DataError as err:
        doc.note(f"Speed figure not drawn: {err}.")
    else:
        doc.figure("speed", fig, "3-D speed along the course (distance along the path)"
                   + (" and the speed difference to the reference at equal times" if run.reference is not None
                      else "") + "; dotted lines: gate crossings.")
    if splits:
        doc.heading("Gate splits")
        headers, rows = split_rows(splits)
        doc.table(headers, rows, caption="Crossing of the line through each gate across the course; split time "
                                         "since the first gate crossed"
                                         + ("; solutions as difference to the reference." if "reference" in splits
                                            else "; other solutions as difference to the first."))


def _masked_sky_caption(run: Run, outputs) -> str:
    """What the course map shows of the masked sky ("" when nothing: the loosely coupled report is unchanged)."""
    windows = F.masked_sky_windows(run, outputs)
    if not windows:
        return ""
    kinds = {w.kind for w in windows}
    parts = []
    if "section" in kinds:
        parts.append("the simulator's masked sky (a forest or gully section where the receiver keeps only a few "
                     "satellites) as a wide grey band")
    if "few" in kinds:
        parts.append(f"the stretches where the tightly coupled solution used fewer than {FIX_MIN_SATELLITES} "
                     "satellites dashed purple")
    zoomed = "section" if "section" in kinds else "few"
    return (" Masked sky: " + " and ".join(parts) + f"; the end of each {F._SKY_LABELS[zoomed]} is zoomed below "
            "(after the outages) with the fixes the receiver still made there.")


def satellite_rows(outputs: Mapping[str, SolverOutput]) -> tuple[list[str], list[list[str]]]:
    """Per satellite (rows, by constellation) and tightly coupled solver: epochs used, pseudoranges and range rates
    rejected of those it had, and the RMS of residual/σ of the accepted ones (1 for honest filter innovations)."""
    use = satellite_use_by_solver(dict(outputs))
    sats = sorted({x for u in use.values() for x in u.satellites}, key=satellite_order)
    headers = ["satellite"]
    for solver in use:
        pre = f"{solver}: " if len(use) > 1 else ""
        headers += [f"{pre}epochs used", f"{pre}PR rejected", f"{pre}RR rejected", f"{pre}CP rejected",
                    f"{pre}RMS PR/σ", f"{pre}RMS RR/σ", f"{pre}RMS CP/σ"]
    rows = []
    stats = {}
    for solver in use:
        for inn in outputs[solver].innovations:
            if inn.label is None or inn.kind not in RAW_GNSS_KINDS:
                continue
            z = inn.residual[:, 0] / np.where(inn.sigma[:, 0] > 0, inn.sigma[:, 0], np.nan)
            for x in np.unique(inn.label):
                m = (inn.label == x) & inn.accepted & np.isfinite(z)
                stats[(solver, inn.kind, str(x))] = float(np.sqrt(np.mean(z[m] ** 2))) if m.any() else None
    for x in sats:
        r = [x]
        for solver, u in use.items():
            c = u.counts.get(x, {})
            cell = lambda k: (f"{c[k]['rejected']} of {c[k]['used'] + c[k]['rejected']}" if k in c else "–")
            r += [str(u.epochs_used.get(x, 0))] + [cell(k) for k in RAW_GNSS_KINDS] + [
                fmt(stats.get((solver, k, x)), 2) for k in RAW_GNSS_KINDS]
        rows.append(r)
    return headers, rows


def clock_rows(outputs: Mapping[str, SolverOutput]) -> list[list[str]]:
    """The receiver clock of each tightly coupled solver (:meth:`.ReceiverClock.summary`), values ± 1-sigma."""
    rows = []
    for name, out in outputs.items():
        ck = out.clock
        if ck is None or not len(ck.t_s):
            continue
        sm = ck.summary()
        d = sm["drift_mean_mps"]
        isb = ", ".join(f"{F._SYSTEM_NAMES.get(x, x)} {fmt(v, 2)} ± {fmt(e, 2)}"
                        for x, (v, e) in sm["inter_system_bias_m"].items()) or "–"
        jumps = ", ".join(f"{fmt(t, 1)} s: {fmt(v / C_LIGHT_MPS * 1e6, 0)} µs" for t, v in sm["clock_jumps"]) or "none"
        fo = ("/".join(fmt(v, 2) for v in sm["frame_offset_n_m"]) + " ± "
              + "/".join(fmt(v, 2) for v in sm["frame_offset_sigma_m"])) if "frame_offset_n_m" in sm else "–"
        rows.append([name, str(sm["epochs"]), f"{fmt(sm['bias_first_m'], 1)} → {fmt(sm['bias_last_m'], 1)}",
                     f"{fmt(d, 3)} ({fmt(d / C_LIGHT_MPS * 1e9, 1)} ns/s)", isb, jumps, fo])
    return rows


def raw_gnss_section(doc: Document, run: Run, outputs: Mapping[str, SolverOutput]) -> None:
    """The tightly coupled solvers' raw GNSS: the sky, the residuals per satellite, the satellite table, the
    receiver clock (nothing for a loosely coupled solve)."""
    use = satellite_use_by_solver(dict(outputs))
    if not use:
        return
    doc.heading("Raw GNSS (tightly coupled)")
    lines = []
    for name, u in use.items():
        out = outputs[name]
        kinds = {inn.kind for inn in out.innovations if inn.label is not None and len(inn)}
        what = (" The receiver's fixes are used beside the raw measurements, with the offset of their frame from "
                "the pseudoranges' estimated (clock table)."
                if out.clock is not None and out.clock.frame_offset_n_m is not None else
                " The pseudoranges were left out (the fixes are of another frame); the range rates are used."
                if "pseudorange" not in kinds and out.innovations_of("gnss_pos") is not None else "")
        lines.append(f"{name}: {u.describe()}.{what}")
    doc.paragraph(" ".join(lines))
    try:
        fig = F.sky_figure(run, outputs)
    except DataError as err:
        doc.note(f"Sky plot not drawn: {err}.")
    else:
        doc.figure("sky", fig, "The satellites across the sky (azimuth clockwise from north, elevation from the "
                               "horizon at the rim to the zenith at the centre) over the run, in their "
                               "constellation's colour where the solver used them, grey where it did not (below "
                               "the elevation or C/N0 mask, or an epoch left out), black × where it rejected every "
                               "measurement of the satellite, + where it rejected one; beside it the same per "
                               "satellite, with the measurements rejected (PR pseudorange, RR range rate).")
    for name in use:
        what, sig = innovation_definition(name)
        doc.figure(f"satellite_residuals_{name}", F.satellite_residuals_figure(run, outputs, name),
                   f"{name}'s raw GNSS residuals per satellite against time ({what}s, σ = {sig}): colour "
                   f"residual/σ (white 0, beyond ±{F.SIGMA_SCALE:g} the darkest), rejected as black ×; a gap in a "
                   "satellite's row is an epoch it was not used; a vertical stripe of one colour across the "
                   "satellites is an error they share (the receiver clock, the velocity).")
    headers, rows = satellite_rows(outputs)
    doc.table(headers, rows, caption="Per satellite: epochs used; pseudoranges (PR) and range rates (RR) rejected "
                                     "of those the solver had; RMS of residual/σ of the accepted ones (innovations of "
                                     "a filter: 1 when honest; post-fit residuals of a smoother: below 1).")
    try:
        fig = F.clock_figure(run, outputs)
    except DataError as err:
        doc.note(f"Receiver clock figure not drawn: {err}.")
    else:
        doc.figure("receiver_clock", fig, "The receiver clock estimated with the positions: bias (metres of "
                                          "range, c·Δt), the bias less its straight line (what a constant drift "
                                          "does not explain) and the drift, with ±3σ; dotted: clock jumps taken out "
                                          "of the pseudoranges before solving.")
        doc.table(["solver", "epochs", "bias first → last [m]", "mean drift [m/s]",
                   "inter-system bias [m] (against the first system)", "clock jumps", "frame offset N/E/D [m]"],
                  clock_rows(outputs))


def _engineer_figures(doc: Document, run: Run, outputs, evaluations, point_ref, points_max_quality: int) -> None:
    if evaluations:
        doc.figure("errors", F.error_curves(run, evaluations),
                   "Errors against the reference over the motion window with the ±3σ band of each solution "
                   "(legend); forward filter dashed; GNSS outages shaded.")
        if run.outages:
            w = run.outages[0]
            doc.figure("outage_errors", F.outage_errors(run, evaluations),
                       f"Position and attitude errors through the first GNSS outage ({w.duration_s:g} s at "
                       f"{w.start_s:.1f} s), forward and smoothed with ±3σ (attitude: the paper's Figs. 7–8).")
    elif point_ref and (ref := point_reference(run, points_max_quality)) is not None:
        pes = {n: evaluate_points(tr, ref.t_s, ref.pos_n, lever_arm_b_m=run.lever_arm_b_m, windows=run.outages)
               for n, tr in F.all_solutions(outputs).items()}
        if ref.withheld:
            doc.figure("withheld_fix_errors", F.points_errors_figure(run, pes),
                       f"Position errors on the {len(ref.t_s)} GNSS fixes withheld in the outages (the only accuracy "
                       "evidence of a run without a reference trajectory), with ±3σ of each solution.")
        else:
            doc.figure("reference_point_errors", F.points_errors_figure(run, pes, points="the reference positions"),
                       f"Position errors on the {len(ref.t_s)} reference positions of the motion part (antenna "
                       "positions; the reference has no attitude), with ±3σ of each solution.")
    kinds = [k for k in ("gnss_pos", "gnss_vel", "mag")          # zero-velocity residuals: in the CSV files
             if any(o.innovations_of(k) is not None and len(o.innovations_of(k)) for o in outputs.values())]
    defs = "; ".join(f"{s}: {a} with σ = {b}" for s, (a, b) in ((s, innovation_definition(s)) for s in outputs))
    titles = {"gnss_pos": "GNSS position", "gnss_vel": "GNSS velocity", "mag": "Magnetometer"}
    for k in kinds:
        doc.figure(f"innovations_{k}", F.innovations_figure(run, outputs, k),
                   f"{titles[k]} residuals with ±3σ ({defs}); rejected measurements as black × (cf. the paper's "
                   "Figs. 4–5).")
    doc.figure("attitude", F.attitude_figure(run, outputs),
               "Roll, pitch and heading (unwrapped: no jumps at ±180°) during the motion (the paper's Fig. 6); the "
               "GNSS course azimuth is the direction of travel, an indication only, not the heading of the IMU.")
    try:
        fig = F.static_gyro_figure(run, outputs)
    except DataError as err:
        doc.note(f"Static-phase gyro figure not drawn: {err}.")
    else:
        doc.figure("static_gyro", fig, "Gyro signals over the static phase, raw and low-pass filtered, with the bias "
                                       "estimates and the true bias when known (the paper's Fig. 9).")
    ref = run.reference
    if (any(tr.gyro_bias_b is not None or tr.accel_bias_b is not None for tr in F.all_solutions(outputs).values())
            or (ref is not None and (ref.gyro_bias_b is not None or ref.accel_bias_b is not None))):
        doc.figure("biases", F.bias_figure(run, outputs),
                   "Bias estimates with ±σ; true biases dashed when the reference carries them (the paper's Fig. 10).")


def write_report(folder: Path, run: Run, outputs: dict[str, SolverOutput], metrics: dict, *,
                 evaluations: Mapping[str, Evaluation] | None = None, course: CourseAnalysis | None = None,
                 turn_settings: TurnSettings | None = None, points_max_quality: int = 1,
                 failures: Mapping[str, str] | None = None) -> None:
    """Write ``report.html`` (self-contained), ``report.md`` and ``report_figures/*.png`` into ``folder``."""
    build_report(run, outputs, metrics, evaluations=evaluations, course=course, turn_settings=turn_settings,
                 points_max_quality=points_max_quality, failures=failures).write(Path(folder), "report", FIGURE_DIR)


__all__ = ["write_report", "build_report", "compute_splits", "phase_rows", "coach_summary_rows", "course_error_rows",
           "solver_statistics", "FIGURE_DIR"]
