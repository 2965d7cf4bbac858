"""Offline Rerun recording (.rrd) of a solved run: paths, moving body, uncertainty, GNSS, gates, time series.

Edge module: it writes one file and needs no viewer. Bulk data goes in by columns (``send_columns``); the only
per-row logging is for static objects. Everything is on one timeline ``t`` (run time in seconds, a duration).

Display frame: **E, N, Up** (x = East, y = North, z = Up), declared on ``world`` with
``ViewCoordinates.RIGHT_HAND_Z_UP``. The n-frame NED arrays are converted here, once; the body axes keep
their forward-right-down meaning (the body quaternion is that of R_wb = C_enu_ned · R_nb, a proper rotation).
Positions are local n-frame coordinates (Rerun stores float32).

Entity layout (``<traj>`` is ``reference`` or a solution name such as ``ekf_rts``; ``<solver>`` a solver name)::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/<traj>/path                       LineStrips3D, the whole path (static)
    world/<traj>/body                       Transform3D (translation + quaternion) at the trajectory's own rate
    world/<traj>/body/axes                  Arrows3D x forward (red), y right (green), z down (blue) (static)
    world/<traj>/body/unit                  Boxes3D, the unit (static)
    world/<followed>/anchor                 Transform3D, translation only: origin of the "following" 3D view
    world/<solution>/uncertainty            Ellipsoids3D, 3σ position ellipsoid moving with the body (10 Hz)
    world/<solution>/uncertainty_band       Ellipsoids3D, 3σ ellipsoids every 1 s along the path (static)
    world/gnss/used                         Points3D, fixes every solver accepted (static)
    world/gnss/rejected/<solver>            Points3D, fixes that solver's gate rejected (static)
    world/gnss/withheld                     Points3D, fixes withheld inside outage windows (static)
    world/gates, world/gates/poles          Points3D with labels and LineStrips3D poles (static)
    map/<traj>, map/gnss/{used,rejected,withheld}  GeoLineStrings / GeoPoints (WGS-84) for the map view
    ts/speed/<traj>                         Scalars, speed |v| in m/s
    ts/attitude/{roll,pitch,heading}/<traj> Scalars, degrees
    ts/bias/{accel,gyro}_{x,y,z}/<traj>     Scalars, m/s² and deg/s; solutions add ±3σ
    ts/errors/<key>/<solution>              Scalars, solution − reference (e n h m, ve vn vd m/s, roll pitch
                                            heading deg) from skinav_graph.evaluate, with ±3σ from the
                                            solution's covariance where it has one
    ts/innovations/<kind>/<axis>/<solver>   Scalars, residual with ±3σ; ``<solver>_rejected`` SeriesPoints
    events/gnss_outage                      Scalars, 1 inside an outage window, 0 outside (step)

Raw GNSS, tightly coupled (nothing of it without raw GNSS innovations; ``<solver>`` a tightly coupled one)::

    world/sky/masked, map/sky/masked        LineStrips3D / GeoLineStrings: the path in the simulator's masked
                                            sections (static)
    world/sky/few_satellites, map/sky/few_satellites   the same where the first such solver used < 4 satellites
    world/satellites/<solver>               Points3D at each raw epoch on the path, coloured by the satellites
                                            used (< 4 red, 4–5 orange, ≥ 6 green), labelled with the count (static)
    map/satellites/<solver>                 GeoPoints, the same on the map
    ts/satellites/{used,rejected}/<solver>  Scalars, satellites used / rejected per raw epoch (step)
    ts/innovations/<kind>/r/<solver>/<sat>  Scalars, the raw residual of each satellite (m, m/s); the rejected
                                            ones as SeriesPoints ``ts/innovations/<kind>/r/<solver>_rejected``
    sky/grid                                LineStrips2D and labels: the sky plot's elevation rings, N E S W (static)
    sky/tracks/<sat>                        LineStrips2D, each satellite's track (static; zenith at the centre,
                                            north up, radius 90° − elevation)
    sky/satellites                          Points2D per epoch, labelled: used (constellation colour), rejected
                                            (red), not used (grey), of the first tightly coupled solver
    ts/clock/{bias,bias_detrended,drift}/<solver>  Scalars, the receiver clock (m, m/s) with ±3σ
    events/log                              TextLog: motion start/end, outage start/end, masked sky start/end,
                                            rejections (per satellite too), clock jumps, warnings
    summary/metrics                         TextDocument (Markdown): run facts and metrics tables (static)

Time series are decimated to ``series_rate_hz`` (default 20 Hz); the body poses stay at the full rate.
"""
from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from ..data.samples import Run, Trajectory
from ..core.errors import DataError
from ..evaluate import ERROR_KEYS, ERROR_UNITS, evaluate, evaluation_options  # noqa: F401 (re-exported)
from ..data.solution import INNOVATION_AXES, INNOVATION_UNITS, RAW_GNSS_KINDS, SolverOutput
from ..evaluate.sky import (FIX_MIN_SATELLITES, NOT_USED, REJECTED, counts_with_gaps, few_satellite_windows,
                            masked_sections, satellite_order, satellite_use_by_solver, sky_tracks)

TIMELINE = "t"
N_SIGMA = 3.0                 # every band is ±3σ: the truth (or a residual) should stay inside

# NED -> ENU (a proper rotation: 180° about (1, 1, 0)/√2).
C_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

_REFERENCE_COLOR = (225, 225, 225)
_NAMED_COLORS = {"ekf_forward": (255, 170, 0), "ekf_rts": (240, 80, 40), "graph_batch": (60, 140, 255),
                 "graph_isam2": (0, 200, 190), "graph_fixed_lag": (170, 100, 255)}
_PALETTE = ((120, 220, 60), (255, 110, 200), (150, 150, 255), (200, 170, 90), (90, 200, 255))
_AXIS_COLORS = ((230, 50, 50), (50, 200, 50), (60, 110, 255))
_GNSS_COLORS = {"used": (40, 210, 80), "rejected": (255, 30, 30), "withheld": (255, 210, 0)}
_SYSTEM_COLORS = {"G": (0, 114, 178), "E": (213, 94, 0), "C": (0, 158, 115), "R": (204, 121, 167),
                  "J": (86, 180, 233)}
_SKY_COLORS = {"masked": (150, 150, 150), "few": (140, 80, 200), "not_used": (170, 170, 170)}
_GATE_COLORS = ((220, 30, 30), (30, 70, 230))   # gates alternate red / blue as on a slalom course
_POLE_HEIGHT_M = 1.8
_FOLLOW_DISTANCE_M, _FOLLOW_HEIGHT_M = 18.0, 7.0   # camera of the "following" 3D view, from the unit


def write_recording(path: Path, run: Run, outputs: dict[str, SolverOutput], metrics: dict, *,
                    app_id: str = "skinav_graph", evaluation: Mapping[str, Any] | None = None,
                    series_rate_hz: float = 20.0, ellipsoid_rate_hz: float = 10.0,
                    band_interval_s: float = 1.0, evaluations: Mapping[str, Any] | None = None) -> None:
    """Write the recording of ``run`` and its solutions to ``path`` (.rrd), atomically.

    ``outputs`` maps solver name -> :class:`.SolverOutput`; every named solution of every solver is drawn.
    ``metrics`` is the metrics.json content (solution name -> metrics), shown as tables; it may be empty.
    The error series against ``run.reference`` come from :func:`skinav_graph.evaluate.scoring.evaluate` over the
    run's motion window and outages, with ``evaluation`` as its options (``estimate_boresight``,
    ``estimate_time_offset``, ``max_time_offset_s``, ``interpolation``); when None they are inferred per
    solution from its metrics entry (:func:`skinav_graph.evaluate.scoring.evaluation_options`) so that the plots show what metrics.json
    scored. ``evaluations`` (solution name -> Evaluation, as the pipeline computed them) are used as they are
    instead. The file is written under a temporary name in the same folder and renamed when complete.
    """
    import rerun as rr

    path = Path(path)
    solutions = _named_solutions(outputs)
    if not (series_rate_hz > 0 and ellipsoid_rate_hz > 0 and band_interval_s > 0):
        raise DataError("write_recording: series_rate_hz, ellipsoid_rate_hz and band_interval_s must be positive")
    path.parent.mkdir(parents=True, exist_ok=True)
    # Rerun creates the file itself (ordinary permissions); the random name keeps concurrent writers apart.
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp"
    rec = rr.RecordingStream(app_id)
    try:
        rec.save(tmp, default_blueprint=_blueprint(run, outputs, solutions))
        rec.send_recording_name(run.name)
        _Writer(rec, run, outputs, solutions, metrics, evaluation, series_rate_hz, ellipsoid_rate_hz,
                band_interval_s, evaluations).write()
        rec.flush()
        rec.disconnect()      # writes the footer and closes the file
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(Exception):
            rec.disconnect()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# ---- conversions ------------------------------------------------------------------------------------------
def enu_from_ned(pos_n: np.ndarray) -> np.ndarray:
    """(N, 3) E, N, Up from n-frame N, E, D (float32, as Rerun stores positions)."""
    p = np.asarray(pos_n, float)
    return np.column_stack([p[:, 1], p[:, 0], -p[:, 2]]).astype(np.float32)


def body_quat_xyzw_enu(quat_nb_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) x, y, z, w quaternion of R_wb = C_enu_ned · R_nb (body FRD axes drawn in the E, N, Up world)."""
    b = np.asarray(quat_nb_wxyz, float)
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    # Hamilton product q_C ⊗ q_nb with q_C = (x, y, z, w) = (s, s, 0, 0), s = 1/√2 (scipy's product is ~4x slower)
    s = np.sqrt(0.5)
    return (s * np.column_stack([bw + bz, bw - bz, by - bx, -bx - by])).astype(np.float32)


def position_ellipsoids_enu(cov_nav: np.ndarray, n_sigma: float = N_SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes (M, 3) and x, y, z, w rotations (M, 4) of the n_sigma position ellipsoids, in E, N, Up.

    The ellipsoid {x : xᵀ P⁻¹ x ≤ n²} of P = V diag(λ) Vᵀ has half axes n·√λ along the columns of V.
    """
    P = C_ENU_NED @ np.asarray(cov_nav, float)[:, :3, :3] @ C_ENU_NED.T
    lam, V = np.linalg.eigh(0.5 * (P + np.swapaxes(P, 1, 2)))
    V[np.linalg.det(V) < 0, :, 2] *= -1.0      # a rotation, not a reflection
    half = n_sigma * np.sqrt(np.maximum(lam, 0.0))
    return half.astype(np.float32), Rotation.from_matrix(V).as_quat().astype(np.float32)


def _stride(t_s: np.ndarray, rate_hz: float) -> int:
    if len(t_s) < 2:
        return 1
    return max(1, int(round(1.0 / (rate_hz * float(np.median(np.diff(t_s)))))))


def _every(t_s: np.ndarray, interval_s: float) -> np.ndarray:
    """Indices of the first sample in each ``interval_s`` bin (and the last sample)."""
    bins = np.floor((t_s - t_s[0]) / interval_s).astype(np.int64)
    idx = np.flatnonzero(np.concatenate([[True], np.diff(bins) > 0]))
    return idx if idx[-1] == len(t_s) - 1 else np.append(idx, len(t_s) - 1)


def _match_times(t_ref: np.ndarray, t_query: np.ndarray, tol_s: float = 1e-3) -> np.ndarray:
    """Index into sorted ``t_ref`` of each query time within ``tol_s``, -1 where none."""
    t_query = np.asarray(t_query, float)
    if len(t_ref) == 0:
        return np.full(len(t_query), -1)
    hi = np.clip(np.searchsorted(t_ref, t_query), 0, len(t_ref) - 1)
    lo = np.maximum(hi - 1, 0)
    j = np.where(np.abs(t_ref[lo] - t_query) <= np.abs(t_ref[hi] - t_query), lo, hi)
    return np.where(np.abs(t_ref[j] - t_query) <= tol_s, j, -1)


def _named_solutions(outputs: dict[str, SolverOutput]) -> dict[str, tuple[str, Trajectory]]:
    """solution name -> (solver, trajectory), in the order given."""
    out: dict[str, tuple[str, Trajectory]] = {}
    for solver, o in outputs.items():
        for name, traj in o.solutions.items():
            if name in out or name == "reference":
                raise DataError(f"write_recording: solution name {name!r} of solver {solver!r} is "
                                f"{'reserved' if name == 'reference' else 'also used by solver ' + repr(out[name][0])}")
            out[name] = (solver, traj)
    return out


def _followed(run: Run, outputs: dict[str, SolverOutput]) -> str | None:
    """The trajectory the "following" 3D view tracks: the last solver's final solution, else the reference."""
    if outputs:
        return list(outputs.values())[-1].final
    return "reference" if run.reference is not None else None


def _color(name: str, index: int) -> tuple[int, int, int]:
    if name == "reference":
        return _REFERENCE_COLOR
    return _NAMED_COLORS.get(name, _PALETTE[index % len(_PALETTE)])


def _faded(color, alpha: int = 120) -> tuple[int, int, int, int]:
    return (*color[:3], alpha)


def _rejected_masks(run: Run, outputs: dict[str, SolverOutput]) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """solver -> (len(run.gnss),) bool: fixes whose gnss_pos innovation that solver rejected; and solver ->
    number of rejected innovations that match no fix in time (they still appear in the innovation plots)."""
    masks, unmatched = {}, {}
    for solver, o in outputs.items():
        inn = o.innovations_of("gnss_pos")
        if inn is None or inn.accepted.all():
            continue
        j = _match_times(run.gnss.t_s, inn.t_s[~inn.accepted])
        m = np.zeros(len(run.gnss), bool)
        m[j[j >= 0]] = True
        masks[solver] = m
        if (j < 0).any():
            unmatched[solver] = int((j < 0).sum())
    return masks, unmatched


def _innovation_axes(kind: str, k: int) -> tuple[str, ...]:
    axes = INNOVATION_AXES.get(kind, ())
    return axes[:k] if len(axes) >= k else tuple(str(i) for i in range(k))


# ---- what goes into the file ------------------------------------------------------------------------------
class _Writer:
    def __init__(self, rec, run: Run, outputs, solutions, metrics, evaluation, series_rate_hz, ellipsoid_rate_hz,
                 band_interval_s, evaluations=None):
        import rerun as rr
        self.rr, self.rec, self.run, self.outputs, self.metrics = rr, rec, run, outputs, metrics or {}
        self.evaluation = None if evaluation is None else dict(evaluation)
        self.evaluations = dict(evaluations or {})
        self.notes: list[tuple[float, str, str]] = []       # (t, text, level) for the event log
        self.solutions = solutions
        self.series_rate_hz, self.ellipsoid_rate_hz, self.band_interval_s = (series_rate_hz, ellipsoid_rate_hz,
                                                                             band_interval_s)
        self.trajectories: dict[str, Trajectory] = {}
        if run.reference is not None:
            self.trajectories["reference"] = run.reference
        self.trajectories.update({name: traj for name, (_, traj) in solutions.items()})
        self.colors = {name: _color(name, i) for i, name in enumerate(self.trajectories)}
        self.rejected, unmatched = _rejected_masks(run, outputs)
        self.accepted_by_all = ~np.logical_or.reduce([np.zeros(len(run.gnss), bool), *self.rejected.values()])
        for solver, n in unmatched.items():
            self.notes.append((float(run.imu.t_s[0]), f"{solver}: {n} rejected GNSS positions match no fix in time",
                               "WARN"))

    def write(self) -> None:
        self.rec.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name, traj in self.trajectories.items():
            self._trajectory_3d(name, traj)
            self._trajectory_series(name, traj)
        self._gnss()
        self._gates()
        self._map()
        self._errors()
        self._innovations()
        self._raw_gnss()
        self._events()
        self._summary()

    # -- helpers
    def _index(self, t_s):
        # Rerun keeps integer nanoseconds; round here (it would truncate: 2.05 s -> 2.049999999 s)
        ns = np.round(np.asarray(t_s, float) * 1e9).astype(np.int64)
        return [self.rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))]

    def _series(self, path: str, t_s: np.ndarray, values: np.ndarray, names, colors, widths) -> None:
        rr = self.rr
        self.rec.log(path, rr.SeriesLines(colors=colors, names=names, widths=widths), static=True)
        self.rec.send_columns(path, indexes=self._index(t_s), columns=rr.Scalars.columns(scalars=values))

    def _with_band(self, path, t, value, sigma, name, color) -> None:
        """A value with ±3σ lines where sigma is known (finite)."""
        if sigma is not None and np.isfinite(sigma).all():
            vals = np.column_stack([value, value + N_SIGMA * sigma, value - N_SIGMA * sigma])
            self._series(path, t, vals, [name, f"{name} +3σ", f"{name} −3σ"],
                         [color, _faded(color), _faded(color)], [1.5, 0.75, 0.75])
        else:
            self._series(path, t, value[:, None], [name], [color], [1.5])

    # -- 3D
    def _trajectory_3d(self, name: str, traj: Trajectory) -> None:
        rr, rec = self.rr, self.rec
        e = rr.escape_entity_path_part(name)
        color = self.colors[name]
        enu = enu_from_ned(traj.pos_n)
        rec.log(f"world/{e}/path", rr.LineStrips3D([enu], colors=[color], radii=[rr.Radius.ui_points(1.5)]),
                static=True)
        rec.send_columns(f"world/{e}/body", indexes=self._index(traj.t_s),
                         columns=rr.Transform3D.columns(translation=enu, quaternion=body_quat_xyzw_enu(traj.quat_nb_wxyz)))
        if name == _followed(self.run, self.outputs):
            rec.send_columns(f"world/{e}/anchor", indexes=self._index(traj.t_s),
                             columns=rr.Transform3D.columns(translation=enu))
        rec.log(f"world/{e}/body/axes", rr.Arrows3D(vectors=np.eye(3) * 1.5, colors=_AXIS_COLORS,
                                                    labels=["x fwd", "y right", "z down"], show_labels=False),
                static=True)
        rec.log(f"world/{e}/body/unit", rr.Boxes3D(half_sizes=[[0.4, 0.25, 0.12]], colors=[color],
                                                   labels=[name], show_labels=False), static=True)
        if traj.cov_nav is None:
            return
        idx = np.arange(0, len(traj), _stride(traj.t_s, self.ellipsoid_rate_hz))
        half, quat = position_ellipsoids_enu(traj.cov_nav[idx])
        rec.log(f"world/{e}/uncertainty", rr.Ellipsoids3D.from_fields(
            colors=[_faded(color, 160)], fill_mode=rr.components.FillMode.MajorWireframe), static=True)
        rec.send_columns(f"world/{e}/uncertainty", indexes=self._index(traj.t_s[idx]),
                         columns=rr.Ellipsoids3D.columns(centers=enu[idx], half_sizes=half, quaternions=quat))
        band = _every(traj.t_s, self.band_interval_s)
        half, quat = position_ellipsoids_enu(traj.cov_nav[band])
        rec.log(f"world/{e}/uncertainty_band", rr.Ellipsoids3D(
            centers=enu[band], half_sizes=half, quaternions=quat, colors=[_faded(color, 90)],
            fill_mode=rr.components.FillMode.MajorWireframe), static=True)

    def _gnss(self) -> None:
        rr, rec, run = self.rr, self.rec, self.run
        pos = enu_from_ned(run.gnss_pos_n)
        radius = [rr.Radius.ui_points(3.0)]
        rec.log("world/gnss/used", rr.Points3D(pos[self.accepted_by_all], colors=[_GNSS_COLORS["used"]],
                                               radii=radius), static=True)
        for solver, m in self.rejected.items():
            rec.log(f"world/gnss/rejected/{rr.escape_entity_path_part(solver)}",
                    rr.Points3D(pos[m], colors=[_GNSS_COLORS["rejected"]], radii=[rr.Radius.ui_points(4.5)]),
                    static=True)
        if run.gnss_withheld is not None:
            rec.log("world/gnss/withheld", rr.Points3D(enu_from_ned(run.gnss_withheld.pos_n(run.frame)),
                                                       colors=[_GNSS_COLORS["withheld"]], radii=radius), static=True)

    def _gates(self) -> None:
        rr, rec, gates = self.rr, self.rec, self.run.gates
        if gates is None or len(gates) == 0:
            return
        base = enu_from_ned(gates.pos_n)
        colors = [_GATE_COLORS[i % 2] for i in range(len(gates))]
        top = base + np.float32([0.0, 0.0, _POLE_HEIGHT_M])
        rec.log("world/gates", rr.Points3D(top, labels=list(gates.names), colors=colors,
                                           radii=[rr.Radius.ui_points(5.0)]), static=True)
        rec.log("world/gates/poles", rr.LineStrips3D(np.stack([base, top], axis=1), colors=colors,
                                                     radii=[rr.Radius.ui_points(3.0)]), static=True)

    def _map(self) -> None:
        rr, rec, run = self.rr, self.rec, self.run
        for name, traj in self.trajectories.items():
            idx = np.arange(0, len(traj), _stride(traj.t_s, self.series_rate_hz))
            lat, lon, _ = run.frame.to_geodetic(traj.pos_n[idx])
            rec.log(f"map/{rr.escape_entity_path_part(name)}",
                    rr.GeoLineStrings(lat_lon=[np.column_stack([lat, lon])], colors=[self.colors[name]],
                                      radii=[rr.Radius.ui_points(2.0)]), static=True)
        lat_lon = np.column_stack([run.gnss.lat_deg, run.gnss.lon_deg])
        rec.log("map/gnss/used", rr.GeoPoints(lat_lon=lat_lon[self.accepted_by_all], colors=[_GNSS_COLORS["used"]],
                                              radii=[rr.Radius.ui_points(3.0)]), static=True)
        if not self.accepted_by_all.all():
            rec.log("map/gnss/rejected", rr.GeoPoints(lat_lon=lat_lon[~self.accepted_by_all],
                                                      colors=[_GNSS_COLORS["rejected"]],
                                                      radii=[rr.Radius.ui_points(4.5)]), static=True)
        if run.gnss_withheld is not None:
            w = run.gnss_withheld
            rec.log("map/gnss/withheld", rr.GeoPoints(lat_lon=np.column_stack([w.lat_deg, w.lon_deg]),
                                                      colors=[_GNSS_COLORS["withheld"]],
                                                      radii=[rr.Radius.ui_points(3.0)]), static=True)

    # -- time series
    def _trajectory_series(self, name: str, traj: Trajectory) -> None:
        e = self.rr.escape_entity_path_part(name)
        color = self.colors[name]
        idx = np.arange(0, len(traj), _stride(traj.t_s, self.series_rate_hz))
        t = traj.t_s[idx]
        self._series(f"ts/speed/{e}", t, np.linalg.norm(traj.vel_n[idx], axis=1), [name], [color], [1.5])
        euler = np.degrees(traj.euler_rad[idx])
        for j, angle in enumerate(("roll", "pitch", "heading")):
            self._series(f"ts/attitude/{angle}/{e}", t, euler[:, j], [name], [color], [1.5])
        sig = None if traj.sigma_bias is None else traj.sigma_bias[idx]
        for group, bias, scale, col0 in (("accel", traj.accel_bias_b, 1.0, 0), ("gyro", traj.gyro_bias_b, 180.0 / np.pi, 3)):
            if bias is None:
                continue
            for j, axis in enumerate("xyz"):
                s = None if sig is None else sig[:, col0 + j] * scale
                self._with_band(f"ts/bias/{group}_{axis}/{e}", t, bias[idx, j] * scale, s, name, color)

    def _errors(self) -> None:
        run = self.run
        if run.reference is None:
            return
        for name, (_, traj) in self.solutions.items():
            if name in self.evaluations:
                errors = self.evaluations[name].errors
            else:
                opts = self.evaluation if self.evaluation is not None else evaluation_options(self.metrics.get(name))
                try:
                    errors = evaluate(traj, run.reference, motion_window=(run.motion_start_s, run.motion_end_s),
                                      windows=run.outages, **opts).errors
                except DataError as err:      # e.g. no overlap with the reference: draw everything else
                    self.notes.append((float(traj.t_s[0]), f"{name}: no error series ({err})", "WARN"))
                    continue
            idx = np.arange(0, len(errors), _stride(errors.t_s, self.series_rate_hz))
            t, values = errors.t_s[idx], errors.values[idx]
            sigma = None if errors.sigma is None else errors.sigma[idx]
            e = self.rr.escape_entity_path_part(name)
            for j, key in enumerate(errors.keys):
                self._with_band(f"ts/errors/{key}/{e}", t, values[:, j], None if sigma is None else sigma[:, j],
                                name, self.colors[name])

    def _innovations(self) -> None:
        rr = self.rr
        for solver, out in self.outputs.items():
            color = self.colors.get(out.final, _PALETTE[0])
            s = rr.escape_entity_path_part(solver)
            for inn in out.innovations:
                if len(inn) == 0:
                    continue
                if inn.kind in RAW_GNSS_KINDS and inn.label is not None:
                    self._raw_innovations(solver, inn)
                    continue
                for j, axis in enumerate(_innovation_axes(inn.kind, inn.residual.shape[1])):
                    path = f"ts/innovations/{inn.kind}/{axis}/{s}"
                    self._with_band(path, inn.t_s, inn.residual[:, j], inn.sigma[:, j], solver, color)
                    bad = ~inn.accepted
                    if bad.any():
                        p = f"{path}_rejected"
                        self.rec.log(p, rr.SeriesPoints(colors=[_GNSS_COLORS["rejected"]], names=[f"{solver} rejected"],
                                                        markers=["cross"], marker_sizes=[4.0]), static=True)
                        self.rec.send_columns(p, indexes=self._index(inn.t_s[bad]),
                                              columns=rr.Scalars.columns(scalars=inn.residual[bad, j]))

    def _raw_innovations(self, solver: str, inn) -> None:
        """One series per satellite (their σ differ: no common band), the rejected ones as points."""
        rr = self.rr
        base = f"ts/innovations/{inn.kind}/r/{rr.escape_entity_path_part(solver)}"
        for sat in sorted(set(inn.label.tolist()), key=satellite_order):
            m = inn.label == sat
            color = _SYSTEM_COLORS.get(sat[0], _PALETTE[0])
            self._series(f"{base}/{sat}", inn.t_s[m], inn.residual[m, :1], [sat], [color], [1.0])
        bad = ~inn.accepted
        if bad.any():
            p = f"{base}_rejected"
            self.rec.log(p, rr.SeriesPoints(colors=[_GNSS_COLORS["rejected"]], names=[f"{solver} rejected"],
                                            markers=["cross"], marker_sizes=[4.0]), static=True)
            self.rec.send_columns(p, indexes=self._index(inn.t_s[bad]),
                                  columns=rr.Scalars.columns(scalars=inn.residual[bad, :1]))
            what = inn.kind.replace("_", " ")
            self.notes += [(float(t), f"{solver}: {sat} {what} rejected by the gate", "WARN")
                           for t, sat in zip(inn.t_s[bad], inn.label[bad])]

    def _raw_gnss(self) -> None:
        """Satellites used along the course and against time, the masked sky, the sky plot, the receiver clock."""
        rr, rec, run = self.rr, self.rec, self.run
        use = satellite_use_by_solver(dict(self.outputs))
        sections = masked_sections(run)
        for w in sections:
            keep = "all the mask leaves" if w.keep is None else f"{w.keep} satellites kept"
            self.notes += [(w.start_s, f"masked sky starts ({w.duration_s:g} s, {keep})", "WARN"),
                           (w.end_s, "masked sky ends", "INFO")]
        windows = {"masked": sections}
        if use:
            windows["few"] = few_satellite_windows(next(iter(use.values())))
        path_name = next(iter(self.outputs.values())).final if self.outputs else None
        path = self.trajectories[path_name] if path_name in self.trajectories else self.run.reference
        if path is not None:
            for kind, ws in windows.items():
                strips = [path.pos_n[w.contains(path.t_s)] for w in ws]
                strips = [x for x in strips if len(x) > 1]
                if not strips:
                    continue
                name = "masked" if kind == "masked" else "few_satellites"
                rec.log(f"world/sky/{name}", rr.LineStrips3D([enu_from_ned(x) for x in strips],
                                                            colors=[_faded(_SKY_COLORS[kind], 160)],
                                                            radii=[rr.Radius.ui_points(9.0)]), static=True)
                rec.log(f"map/sky/{name}", rr.GeoLineStrings(
                    lat_lon=[np.column_stack(run.frame.to_geodetic(x)[:2]) for x in strips],
                    colors=[_faded(_SKY_COLORS[kind], 160)], radii=[rr.Radius.ui_points(9.0)]), static=True)
        for solver, u in use.items():
            s = rr.escape_entity_path_part(solver)
            t, used, rej = counts_with_gaps(u)
            color = self.colors.get(self.outputs[solver].final, _PALETTE[0])
            for what, vals in (("used", used), ("rejected", rej)):
                p = f"ts/satellites/{what}/{s}"
                rec.log(p, rr.SeriesLines(colors=[color if what == "used" else _GNSS_COLORS["rejected"]],
                                          names=[f"{solver} {what}"], widths=[1.5],
                                          interpolation_mode=rr.components.InterpolationMode.StepAfter), static=True)
                rec.send_columns(p, indexes=self._index(t), columns=rr.Scalars.columns(scalars=vals.astype(float)))
            traj = self.outputs[solver].trajectory
            pos = np.column_stack([np.interp(t, traj.t_s, traj.pos_n[:, i]) for i in range(3)])
            cols = np.array([(255, 30, 30) if n < FIX_MIN_SATELLITES else (255, 150, 0) if n < 6 else (40, 210, 80)
                             for n in used], np.uint8)
            labels = [f"{int(n)} sat" for n in used]
            rec.log(f"world/satellites/{s}", rr.Points3D(enu_from_ned(pos), colors=cols, labels=labels,
                                                         show_labels=False, radii=[rr.Radius.ui_points(4.0)]),
                    static=True)
            lat, lon, _ = run.frame.to_geodetic(pos)
            rec.log(f"map/satellites/{s}", rr.GeoPoints(lat_lon=np.column_stack([lat, lon]), colors=cols,
                                                        radii=[rr.Radius.ui_points(4.0)]), static=True)
        self._sky(next(iter(use.values())) if use else None)
        for solver, out in self.outputs.items():
            ck = out.clock
            if ck is None or not len(ck.t_s):
                continue
            s = rr.escape_entity_path_part(solver)
            color = self.colors.get(out.final, _PALETTE[0])
            line = np.polyval(np.polyfit(ck.t_s, ck.bias_m, 1), ck.t_s) if len(ck.t_s) > 1 else ck.bias_m
            self._with_band(f"ts/clock/bias/{s}", ck.t_s, ck.bias_m, ck.bias_sigma_m, solver, color)
            self._with_band(f"ts/clock/bias_detrended/{s}", ck.t_s, ck.bias_m - line, ck.bias_sigma_m, solver, color)
            self._with_band(f"ts/clock/drift/{s}", ck.t_s, ck.drift_mps, ck.drift_sigma_mps, solver, color)
            self.notes += [(float(tj), f"{solver}: receiver clock jump of {step:+.0f} m taken out", "WARN")
                           for tj, step in ck.jumps]

    def _sky(self, use) -> None:
        """The sky plot as a 2D view: zenith at the origin, north up (Rerun's 2D y axis points down), radius
        90° − elevation; each satellite's track static, its position per epoch with the solver's use of it."""
        rr, rec = self.rr, self.rec
        tracks = sky_tracks(self.run, use)
        if tracks is None:
            return
        ring = np.radians(np.arange(0.0, 361.0, 5.0))
        rec.log("sky/grid", rr.LineStrips2D([np.column_stack([r * np.sin(ring), -r * np.cos(ring)]) for r in (30, 60, 90)]
                                            + [[[0, -90], [0, 90]], [[-90, 0], [90, 0]]],
                                            colors=[(90, 90, 90)], radii=[rr.Radius.ui_points(0.7)]), static=True)
        rec.log("sky/grid/labels", rr.Points2D([[0, -97], [97, 0], [0, 97], [-97, 0], [0, -30], [0, -60]],
                                               labels=["N", "E", "S", "W", "60°", "30°"], colors=[(200, 200, 200)],
                                               radii=[rr.Radius.ui_points(0.5)]), static=True)
        xy = np.column_stack([(90.0 - tracks.elevation_deg) * np.sin(np.radians(tracks.azimuth_deg)),
                              -(90.0 - tracks.elevation_deg) * np.cos(np.radians(tracks.azimuth_deg))]).astype(np.float32)
        for sat in tracks.satellites:
            m = tracks.sat == sat
            rec.log(f"sky/tracks/{sat}", rr.LineStrips2D([xy[m]], colors=[_faded(_SYSTEM_COLORS.get(sat[0], (200, 200, 200)), 110)],
                                                         radii=[rr.Radius.ui_points(1.0)]), static=True)
        colors = np.array([_SKY_COLORS["not_used"] if st == NOT_USED else _GNSS_COLORS["rejected"] if st == REJECTED
                           else _SYSTEM_COLORS.get(x[0], (200, 200, 200)) for x, st in zip(tracks.sat, tracks.status)],
                          np.uint8)
        t_ep, start = np.unique(tracks.t_s, return_index=True)
        lengths = np.diff(np.append(start, len(tracks)))
        rec.send_columns("sky/satellites", indexes=self._index(t_ep),
                         columns=rr.Points2D.columns(positions=xy, colors=colors, labels=tracks.sat.tolist(),
                                                     radii=np.full(len(tracks), 3.0, np.float32)).partition(lengths))

    def _events(self) -> None:
        rr, rec, run = self.rr, self.rec, self.run
        t0, t1 = float(run.imu.t_s[0]), float(run.imu.t_s[-1])
        times, flags = [t0], [0.0]
        events: list[tuple[float, str, str]] = []
        for w in sorted(run.outages, key=lambda w: w.start_s):
            times += [w.start_s, w.end_s]
            flags += [1.0, 0.0]
            events += [(w.start_s, f"GNSS outage starts ({w.duration_s:g} s)", "WARN"),
                       (w.end_s, "GNSS outage ends", "INFO")]
        times.append(max(t1, times[-1]))
        flags.append(0.0)
        order = np.argsort(times, kind="stable")
        rec.log("events/gnss_outage", rr.SeriesLines(colors=[_GNSS_COLORS["withheld"]], names=["GNSS outage"],
                                                     interpolation_mode=rr.components.InterpolationMode.StepAfter),
                static=True)
        rec.send_columns("events/gnss_outage", indexes=self._index(np.asarray(times)[order]),
                         columns=rr.Scalars.columns(scalars=np.asarray(flags)[order]))
        if run.motion_start_s is not None:
            events.append((run.motion_start_s, "motion starts (end of the static phase)", "INFO"))
        if run.motion_end_s is not None:
            events.append((run.motion_end_s, "motion ends", "INFO"))
        for solver, m in self.rejected.items():
            for t in run.gnss.t_s[m]:
                events.append((float(t), f"{solver}: GNSS position rejected by the gate", "WARN"))
        events += self.notes
        if not events:
            return
        events.sort(key=lambda e: e[0])
        rec.send_columns("events/log", indexes=self._index([e[0] for e in events]),
                         columns=rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events]))

    def _summary(self) -> None:
        self.rec.log("summary/metrics", self.rr.TextDocument(summary_markdown(self.run, self.outputs, self.metrics),
                                                             media_type=self.rr.MediaType.MARKDOWN), static=True)


def summary_markdown(run: Run, outputs: dict[str, SolverOutput], metrics: dict) -> str:
    """Run facts and the metrics tables (RMS, max, outage max, normalized RMS) as Markdown."""
    dur = float(run.imu.t_s[-1] - run.imu.t_s[0])
    lines = [f"# {run.name}", "",
             f"- {dur:.1f} s, {len(run.imu)} IMU samples, {len(run.gnss)} GNSS fixes used"
             f"{'' if run.gnss_withheld is None else f', {len(run.gnss_withheld)} withheld'}, "
             f"magnetometer {'no' if run.mag is None else f'{len(run.mag)} samples'}",
             f"- origin {run.frame.lat0_deg:.7f}°, {run.frame.lon0_deg:.7f}°, {run.frame.h0_m:.2f} m; display "
             "frame E, N, Up",
             f"- outages: {', '.join(f'[{w.start_s:g}, {w.end_s:g}) s' for w in run.outages) or 'none'}"]
    for solver, out in outputs.items():
        timing = ", ".join(f"{k} {v:.2f} s" for k, v in out.timings_s.items())
        rej = ", ".join(f"{inn.kind} {int((~inn.accepted).sum())}" for inn in out.innovations)
        lines.append(f"- solver **{solver}**: solutions {', '.join(out.solutions)} (final {out.final})"
                     f"{'; ' + timing if timing else ''}{'; rejected ' + rej if rej else ''}")
        use = out.satellite_use()
        if use is not None:
            lines.append(f"  - raw GNSS: {use.describe()}")
        if out.clock is not None:
            lines.append(f"  - {out.clock.describe()}")
    titles = {"rms": "RMS", "max": "maximum |error|", "outage_max": "maximum |error| inside outages",
              "imu_gap_max": "maximum |error| inside IMU gaps", "norm_rms": "RMS of error/σ"}
    for table, title in titles.items():
        rows = {name: m[table] for name, m in metrics.items() if isinstance(m, dict) and isinstance(m.get(table), dict)}
        if not rows:
            continue
        keys = list(next(iter(rows.values())))
        units = {k: u for k, u in zip(ERROR_KEYS, ERROR_UNITS)} if table != "norm_rms" else {}
        lines += ["", f"## {title}", "", "| solution | " + " | ".join(
            f"{k} [{units[k]}]" if k in units else k for k in keys) + " |", "|---" * (len(keys) + 1) + "|"]
        for name, vals in rows.items():
            lines.append(f"| {name} | " + " | ".join(_fmt(vals.get(k)) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    return "–" if v is None or not np.isfinite(float(v)) else f"{float(v):.3f}"


# ---- layout -----------------------------------------------------------------------------------------------
def _blueprint(run: Run, outputs: dict[str, SolverOutput], solutions: dict):
    import rerun as rr
    import rerun.blueprint as rrb

    has_ref = run.reference is not None

    def ts(origin, name, legend=True):
        return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=legend))

    def grid(views, name):
        # one legend per grid (the colours are those of every other tab); more would hide the plots
        return rrb.Grid(*views, grid_columns=3, name=name)

    views_3d = [rrb.Spatial3DView(origin="world", name="3D course (E, N, Up)")]
    follow = _followed(run, outputs)
    if follow is not None:
        # The view's origin is the followed unit's translation-only anchor, so the camera keeps a fixed offset
        # from the skier: behind it along the mean direction of travel (down the slope), and above.
        traj = run.reference if follow == "reference" else solutions[follow][1]
        d = enu_from_ned(traj.pos_n[-1:] - traj.pos_n[:1])[0].astype(float)
        d = d / np.linalg.norm(d) if np.linalg.norm(d[:2]) > 1.0 else np.array([0.0, 1.0, 0.0])
        eye = (-_FOLLOW_DISTANCE_M * d + [0.0, 0.0, _FOLLOW_HEIGHT_M]).tolist()
        views_3d.append(rrb.Spatial3DView(
            origin=f"world/{rr.escape_entity_path_part(follow)}/anchor", contents="/world/**",
            name=f"3D following {follow}",
            eye_controls=rrb.EyeControls3D(position=eye, look_target=[0.0, 0.0, 0.0], eye_up=[0.0, 0.0, 1.0])))
    # open on the unit close up when there is one to follow; the course overview is the first tab
    scene = rrb.Tabs(*views_3d, rrb.MapView(origin="map", name="map"), active_tab=len(views_3d) - 1)
    tabs = [rrb.Vertical(ts("ts/speed", "speed [m/s]"), ts("events/gnss_outage", "GNSS outage"),
                         row_shares=[4, 1], name="speed"),
            rrb.Vertical(*(ts(f"ts/attitude/{a}", f"{a} [deg]") for a in ("roll", "pitch", "heading")),
                         name="attitude")]
    if has_ref and solutions:
        tabs.append(grid([ts(f"ts/errors/{k}", f"error {k} [{u}]", legend=(k == "e"))
                          for k, u in zip(ERROR_KEYS, ERROR_UNITS)], "errors"))
    trajectories = ([run.reference] if has_ref else []) + [t for _, t in solutions.values()]
    cells = []
    if any(t.accel_bias_b is not None for t in trajectories):
        cells += [(f"ts/bias/accel_{a}", f"accel bias {a} [m/s²]") for a in "xyz"]
    if any(t.gyro_bias_b is not None for t in trajectories):
        cells += [(f"ts/bias/gyro_{a}", f"gyro bias {a} [deg/s]") for a in "xyz"]
    if cells:
        tabs.append(grid([ts(o, n, legend=(i == 0)) for i, (o, n) in enumerate(cells)], "biases"))
    kinds = {}
    for out in outputs.values():
        for inn in out.innovations:
            if len(inn):
                kinds.setdefault(inn.kind, _innovation_axes(inn.kind, inn.residual.shape[1]))
    if kinds:
        cells = [(k, a) for k, axes in kinds.items() for a in axes]
        tabs.append(grid([ts(f"ts/innovations/{k}/{a}", f"{k} {a} [{INNOVATION_UNITS.get(k, '')}]", legend=(i == 0))
                          for i, (k, a) in enumerate(cells)], "innovations"))
    if satellite_use_by_solver(dict(outputs)):
        tabs.append(rrb.Vertical(rrb.Spatial2DView(origin="sky", name="sky (zenith at the centre, north up)"),
                                 ts("ts/satellites", "satellites used / rejected"), row_shares=[3, 2],
                                 name="satellites"))
    if any(o.clock is not None for o in outputs.values()):
        tabs.append(rrb.Vertical(ts("ts/clock/bias", "receiver clock bias [m]"),
                                 ts("ts/clock/bias_detrended", "bias − straight line [m]", legend=False),
                                 ts("ts/clock/drift", "drift [m/s]", legend=False), name="clock"))
    tabs.append(rrb.Vertical(rrb.TextDocumentView(origin="summary/metrics", name="summary"),
                             rrb.TextLogView(origin="events/log", name="events"), name="summary"))
    return rrb.Blueprint(rrb.Horizontal(scene, rrb.Tabs(*tabs), column_shares=[3, 2]), collapse_panels=False)
