"""Run against run on one course: time and speed differences along the course, per sector and per turn, each
with its 1-sigma and whether it exceeds its uncertainty. Pure core: no file I/O, no plotting.

Alignment
    The runs are in one n frame (the caller converts them). The common line is the baseline run's horizontal
    path over its motion window; every run's positions are projected onto it (nearest point on the polyline),
    which gives each sample a distance ``s`` along the common line, made non-decreasing. (A line further than
    about half the spacing of the baseline's neighbouring weaves would project ambiguously; the sector times,
    taken at the gate lines, do not depend on the projection.) Time along the course
    t(s) is then interpolated, and the time difference at s is counted from the first gate line both runs cross
    (its exact crossing times, :func:`~.course.gate_splits`), else from the start of the common line:
    Δt(s) = (t_run(s) − t_run,start) − (t_base(s) − t_base,start). The speed difference is the 3-D speed at equal
    s.

Uncertainty
    Along the course: σ_t(s) = σ_along(s) / v(s), σ_along the position 1-sigma along the line (from the
    solution's covariance), for both runs at s and at the start, added in quadrature (the runs are independent;
    ignoring the positive correlation of one run's errors between s and the start makes it conservative). Sectors
    and turns: each run's σ from :mod:`.turns` (sampling), σ_Δ = √(σ_run² + σ_base²). A difference is
    *significant* when |Δ| > ``SIGNIFICANCE`` · σ_Δ (2: about 95 % for a normal error).

Turns are paired by the distance along the common line of their apexes (same direction, nearest, within half
a turn of the baseline); sectors by their gate names.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Gates, Trajectory
from ..core.errors import DataError
from .course import gate_splits
from .metrics import json_float
from .turns import QUANTITY_KEYS, CourseAnalysis, PhaseTable

SIGNIFICANCE = 2.0


def project_onto_line(line_ne: np.ndarray, pts_ne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance along the polyline ``line_ne`` (M, 2) of the nearest point to each of ``pts_ne`` (N, 2),
    signed lateral offset, right of the line positive)."""
    from scipy.spatial import cKDTree
    L = np.asarray(line_ne, float)
    P = np.asarray(pts_ne, float)
    seg = np.diff(L, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    s_vertex = np.concatenate([[0.0], np.cumsum(seg_len)])
    _, k = cKDTree(L).query(P)
    best_s = np.full(len(P), np.nan)
    best_d = np.full(len(P), np.inf)
    best_lat = np.zeros(len(P))
    for j in (k - 1, k):                 # the two segments at the nearest vertex
        j = np.clip(j, 0, len(seg) - 1)
        d = seg[j]
        ln = np.maximum(seg_len[j], 1e-12)
        u = d / ln[:, None]
        rel = P - L[j]
        a = np.clip(np.sum(rel * u, axis=1), 0.0, ln)
        foot = L[j] + a[:, None] * u
        dist = np.linalg.norm(P - foot, axis=1)
        better = dist < best_d
        best_d[better] = dist[better]
        best_s[better] = (s_vertex[j] + a)[better]
        best_lat[better] = (rel[:, 0] * -u[:, 1] + rel[:, 1] * u[:, 0])[better]   # right of u in (N, E)
    return best_s, best_lat


@dataclass(frozen=True, eq=False)
class RunOnCourse:
    """One run to compare: its name, trajectory (in the common frame) over its motion window, and analysis."""

    name: str
    traj: Trajectory
    course: CourseAnalysis


@dataclass(frozen=True, eq=False)
class AlongCourse:
    """Differences of one run to the baseline on the distance grid ``s_m`` of the common line."""

    s_m: np.ndarray
    dt_s: np.ndarray
    sigma_dt_s: np.ndarray
    dspeed_mps: np.ndarray
    sigma_dspeed_mps: np.ndarray
    lateral_m: np.ndarray          # the run's line relative to the baseline's (right +)
    start: str                     # what the time difference counts from


@dataclass(frozen=True, eq=False)
class PhaseDifferences:
    """Per matched phase (sector or turn): labels of both runs, Δ = run − baseline per quantity of
    ``QUANTITIES`` with σ_Δ and significance."""

    kind: str
    labels: tuple[str, ...]
    base_labels: tuple[str, ...]
    delta: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray]

    def significant(self, key: str) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return np.abs(self.delta[key]) > SIGNIFICANCE * self.sigma[key]

    def to_dict(self) -> dict:
        rows = []
        for i, lab in enumerate(self.labels):
            r = {"label": lab, "baseline_label": self.base_labels[i]}
            for k in QUANTITY_KEYS:
                r[f"delta_{k}"] = json_float(self.delta[k][i])
                r[f"sigma_{k}"] = json_float(self.sigma[k][i])
                r[f"significant_{k}"] = bool(self.significant(k)[i])
            rows.append(r)
        return {"kind": self.kind, "rows": rows}


@dataclass(frozen=True, eq=False)
class RunComparison:
    """One run against the baseline."""

    name: str
    base: str
    run_time_delta_s: float
    run_time_sigma_s: float
    along: AlongCourse
    sections: PhaseDifferences | None
    turns: PhaseDifferences

    @property
    def run_time_significant(self) -> bool:
        return bool(abs(self.run_time_delta_s) > SIGNIFICANCE * self.run_time_sigma_s)

    def to_dict(self) -> dict:
        return {"run": self.name, "baseline": self.base, "run_time_delta_s": json_float(self.run_time_delta_s),
                "run_time_sigma_s": json_float(self.run_time_sigma_s),
                "run_time_significant": self.run_time_significant, "time_counted_from": self.along.start,
                "sections": None if self.sections is None else self.sections.to_dict(),
                "turns": self.turns.to_dict()}


def _sigma_along(traj: Trajectory, tangent_ne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(σ of the position along the line, σ of the 3-D speed) per sample (NaN without a covariance)."""
    if traj.cov_nav is None:
        return np.full(len(traj), np.nan), np.full(len(traj), np.nan)
    P = traj.cov_nav
    t = tangent_ne
    s_pos = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", t, P[:, :2, :2], t), 0.0))
    v = traj.vel_n
    vhat = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    s_vel = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", vhat, P[:, 3:6, 3:6], vhat), 0.0))
    return s_pos, s_vel


def _on_line(run: RunOnCourse, line: np.ndarray):
    """Distance along the line (non-decreasing), lateral offset and the line's tangent at each sample."""
    s, lat = project_onto_line(line, run.traj.pos_n[:, :2])
    s = np.maximum.accumulate(s)
    seg = np.diff(line, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    j = np.clip(np.searchsorted(cum, s) - 1, 0, len(seg) - 1)
    tangent = seg[j] / np.maximum(np.linalg.norm(seg[j], axis=1, keepdims=True), 1e-12)
    return s, lat, tangent


def _match_turns(a: PhaseTable, sa: np.ndarray, b: PhaseTable, sb: np.ndarray) -> list[tuple[int, int]]:
    """(run row, baseline row) pairs: same direction, nearest apex along the line, within half a turn."""
    if not len(a) or not len(b):
        return []
    half = 0.5 * float(np.nanmedian(b.values["path_length_m"]))
    pairs, used = [], set()
    for i in range(len(a)):
        cand = [j for j in range(len(b)) if b.direction[j] == a.direction[i] and j not in used]
        if not cand:
            continue
        j = min(cand, key=lambda j: abs(sb[j] - sa[i]))
        if abs(sb[j] - sa[i]) <= half:
            pairs.append((i, j))
            used.add(j)
    return pairs


def _differences(kind: str, a: PhaseTable, b: PhaseTable, pairs: list[tuple[int, int]]) -> PhaseDifferences:
    ia = np.array([p[0] for p in pairs], int)
    ib = np.array([p[1] for p in pairs], int)
    delta = {k: a.values[k][ia] - b.values[k][ib] for k in QUANTITY_KEYS}
    sa = a.sigma or {k: np.full(len(a), np.nan) for k in QUANTITY_KEYS}
    sb = b.sigma or {k: np.full(len(b), np.nan) for k in QUANTITY_KEYS}
    sigma = {k: np.hypot(sa[k][ia], sb[k][ib]) for k in QUANTITY_KEYS}
    return PhaseDifferences(kind, tuple(a.labels[i] for i in ia), tuple(b.labels[j] for j in ib), delta, sigma)


def compare_runs(runs: list[RunOnCourse], gates: Gates | None = None, *, step_m: float = 1.0
                 ) -> list[RunComparison]:
    """Every run after the first against the first (the baseline), on the baseline's line (module docstring).
    ``gates`` are the common gate lines (the ones the analyses used)."""
    if len(runs) < 2:
        raise DataError("compare needs at least two runs")
    base = runs[0]
    line = base.traj.pos_n[:, :2]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6])
    line = line[keep]
    if len(line) < 2:
        raise DataError(f"compare: the baseline run {base.name} does not move")
    on = {r.name: _on_line(r, line) for r in runs}
    ends = [float(on[r.name][0][-1]) for r in runs]
    s_grid = np.arange(0.0, min(ends) + 1e-9, step_m)
    splits = {}
    if gates is not None and len(gates) >= 2:
        splits = {r.name: gate_splits(r.traj, gates) for r in runs}
    out = []
    for r in runs[1:]:
        start_name, tb0, tr0 = "the start of the common line", None, None
        if splits:
            both = np.flatnonzero(np.isfinite(splits[r.name].t_s) & np.isfinite(splits[base.name].t_s))
            if both.size:
                g = int(both[0])
                start_name = f"gate {gates.names[g]}"
                tb0, tr0 = float(splits[base.name].t_s[g]), float(splits[r.name].t_s[g])
        series = {}
        for who in (base, r):
            s, lat, tan = on[who.name]
            s_u, first = np.unique(s, return_index=True)            # t(s) needs strictly increasing s
            t_s = np.interp(s_grid, s_u, who.traj.t_s[first])
            sp = np.interp(s_grid, s_u, np.linalg.norm(who.traj.vel_n, axis=1)[first])
            sig_p, sig_v = _sigma_along(who.traj, tan)
            sig_t = np.interp(s_grid, s_u, (sig_p / np.maximum(np.linalg.norm(who.traj.vel_n, axis=1), 0.5))[first])
            series[who.name] = dict(t=t_s, speed=sp, sig_t=sig_t, sig_v=np.interp(s_grid, s_u, sig_v[first]),
                                    lat=np.interp(s_grid, s_u, lat[first]))
        B, R = series[base.name], series[r.name]
        if tb0 is None:
            tb0, tr0 = float(B["t"][0]), float(R["t"][0])
            i0 = 0
        else:
            i0 = int(np.clip(np.searchsorted(B["t"], tb0), 0, len(s_grid) - 1))
        dt = (R["t"] - tr0) - (B["t"] - tb0)
        sig_dt = np.sqrt(R["sig_t"] ** 2 + B["sig_t"] ** 2 + R["sig_t"][i0] ** 2 + B["sig_t"][i0] ** 2)
        along = AlongCourse(s_grid, dt, sig_dt, R["speed"] - B["speed"], np.hypot(R["sig_v"], B["sig_v"]),
                            R["lat"], start_name)
        sections = None
        if base.course.sections is not None and r.course.sections is not None:
            pairs = [(i, base.course.sections.labels.index(lab)) for i, lab in enumerate(r.course.sections.labels)
                     if lab in base.course.sections.labels]
            sections = _differences("section", r.course.sections, base.course.sections, pairs)
        apex_s = {}
        for who in (base, r):
            s, _, _ = on[who.name]
            ap = who.course.turns.apex_t_s
            apex_s[who.name] = np.interp(ap, who.traj.t_s, s) if ap is not None and len(ap) else np.zeros(0)
        turns = _differences("turn", r.course.turns, base.course.turns,
                             _match_turns(r.course.turns, apex_s[r.name], base.course.turns, apex_s[base.name]))
        out.append(RunComparison(r.name, base.name, r.course.run_time_s - base.course.run_time_s,
                                 float(np.hypot(r.course.run_time_sigma_s, base.course.run_time_sigma_s)),
                                 along, sections, turns))
    return out


__all__ = ["SIGNIFICANCE", "project_onto_line", "RunOnCourse", "AlongCourse", "PhaseDifferences", "RunComparison",
           "compare_runs"]
