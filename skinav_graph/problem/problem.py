"""What every solver is handed: the run, its models, the static phases and the alignment — prepared once.

The static detection and the alignment run here, once per run, and every solver starts from the same initial
state and the same static phases (they used to run inside each solver, with settings that could differ).
The IMU record is repaired here too (:func:`skinav_graph.models.imu.repair_imu`: gaps filled, clipped peaks
rebuilt), so ``problem.run`` carries the record every solver integrates, with the reconstructed samples'
extra noise in ``problem.imu.unknown``.
A solver is a function ``solve(problem, settings, progress) -> SolverOutput`` (:mod:`skinav_graph.solvers.registry`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .alignment import Alignment, align, detect_static, veto_moving_gnss
from ..data.samples import Run
from ..models import (GnssModel, ImuModel, MagModel, TimeOffsetModel, gnss_model, imu_model, mag_model,
                      time_offset_model)
from .settings import ModelSettings
from ..models.imu import filled_samples, repair_imu, unknown_imu
from ..models.timing import recentred, shifted_run
from ..core.errors import ConfigError
from ..data.solution import Calibration
from .clock_alignment import METADATA_KEY as ALIGNMENT_KEY

if TYPE_CHECKING:
    from ..models.raw_gnss import RawGnssModel


@dataclass(frozen=True, eq=False)
class Problem:
    """One run ready to be solved."""

    run: Run
    settings: ModelSettings
    imu: ImuModel
    gnss: GnssModel
    mag: MagModel | None            # None without magnetometer samples (see ``mag_status``)
    mag_status: str                 # "used", or why not
    static_mask: np.ndarray         # (N,) bool, the IMU samples at rest
    alignment: Alignment
    timing: TimeOffsetModel | None = None   # the time offsets (None: synchronous stamps)
    base_position_ok: np.ndarray = None   # (N,) the screening's verdict on the GNSS positions, before any
                                          # post-fit exclusion (skinav_graph.solvers.robust)
    raw: "RawGnssModel | None" = None     # the raw GNSS measurements, when tightly coupled (skinav_graph.models.raw_gnss)

    @property
    def fixes_used(self) -> bool:
        """Whether the GNSS fixes are measurements (loose coupling, or tight with ``model.raw_gnss.with_fixes``);
        else they serve the alignment, the screening and the static detection only."""
        return self.raw is None or self.settings.raw_gnss.with_fixes

    def fixes_as_measurements(self) -> np.ndarray:
        """(N,) bool: the GNSS fixes the solvers use as measurements. Tightly coupled, a fix made from fewer
        than ``model.raw_gnss.fix_min_satellites`` satellites, or fewer than ``fix_min_share`` of the run's median
        count, is left out: the raw measurements of those satellites are there, and such a fix adds mostly its
        error (measured on the simulated masked slalom: with 6 of 17 satellites kept the receiver's fixes put the
        tight solution 1.6 m off in the section, NEES 11; left out, 0.23 m)."""
        n = len(self.gnss.t_s)
        if self.raw is None:
            return np.ones(n, bool)
        if not self.settings.raw_gnss.with_fixes:
            return np.zeros(n, bool)
        ns = self.run.gnss.num_sats
        if ns is None:
            return np.ones(n, bool)
        ns = np.asarray(ns, float)
        rs = self.settings.raw_gnss
        least = max(rs.fix_min_satellites, rs.fix_min_share * float(np.median(ns)))
        return ~(ns < least)

    def __post_init__(self) -> None:
        if self.base_position_ok is None:
            object.__setattr__(self, "base_position_ok", self.gnss.position_ok.copy())

    def screened_gnss_t_s(self) -> np.ndarray:
        """Times of the GNSS fixes whose position the screening took out."""
        return self.gnss.t_s[~self.gnss.position_ok]

    def gnss_at_rest(self) -> np.ndarray:
        """(N,) bool: the GNSS fixes taken while the IMU was at rest (its sample at or after the fix)."""
        t = self.run.imu_b.t_s
        return self.static_mask[np.clip(np.searchsorted(t, self.gnss.t_s), 0, len(t) - 1)]

    def static_gnss_t_s(self) -> np.ndarray:
        """Times of the GNSS fixes taken while the IMU was at rest."""
        return self.gnss.t_s[self.gnss_at_rest()]

    def prior_covariance(self) -> np.ndarray:
        """(15, 15) prior of (pos, vel, φ, accel bias, gyro bias) at the alignment epoch that does not count the
        alignment's data twice (:meth:`.Alignment.solver_prior`)."""
        s = self.settings
        return self.alignment.solver_prior(s.alignment, self.imu.bias.total_sigma(), zupt=s.static.zupt,
                                           zero_rotation=s.static.zero_rotation, uses_mag=self.mag is not None)

    def calibration(self, gnss_offset: tuple[float, float] | None, mag_offset: tuple[float, float] | None,
                    field_error: tuple[np.ndarray, np.ndarray] | None, bound_hit: bool = False,
                    recentred: int = 0) -> Calibration:
        """The :class:`~skinav_graph.data.solution.Calibration` a solver reports from its estimates — (value, σ) of
        the residual time offsets (added to the shifts already applied to this problem's stamps) and (δh_n, its
        3×3 covariance) of the local field — so that every solver reports them alike."""
        tm = self.timing
        kw = {}
        if gnss_offset is not None:
            kw.update(time_offset_gnss_s=tm.applied_gnss_s + gnss_offset[0], time_offset_gnss_sigma_s=gnss_offset[1])
        if mag_offset is not None:
            kw.update(time_offset_mag_s=tm.applied_mag_s + mag_offset[0], time_offset_mag_sigma_s=mag_offset[1])
        if field_error is not None and self.mag is not None:
            kw["local_field"] = self.mag.field_summary(field_error[0], field_error[1])
        return Calibration(recentred=recentred, bound_hit=bound_hit, **kw)

    def coarse_start_s(self) -> float | None:
        """Where the fine IMU–GNSS offset estimate should start: the coarse alignment's offset
        (:mod:`.clock_alignment`) where it was found but not applied (within the fine estimate's reach), is well
        determined (beyond 3σ) and large enough to need recentring — on a real drive 85 ± 10 ms off its
        configured offset, three recentring solves, where starting there needs one. None otherwise."""
        tm = self.timing
        a = self.run.metadata.get(ALIGNMENT_KEY)
        if tm is None or not tm.estimate_gnss or tm.applied_gnss_s != 0.0 or not isinstance(a, dict) or \
                a.get("applied", True) or a.get("drift_estimated") or a.get("drift_ppm", 0.0) != 0.0:
            return None
        off, sig = float(a.get("offset_s", 0.0)), float(a.get("offset_sigma_s", math.inf))
        if not (math.isfinite(off) and abs(off) > max(3.0 * sig, tm.settings.recentre_s)):
            return None
        return float(tm.clip(off)[0])

    def recentred(self, gnss_offset_s: float, mag_offset_s: float) -> "Problem":
        """The same problem on IMU and magnetometer stamps shifted by these time offsets (:mod:`.models.timing`),
        its static phases kept (the samples are the same) and its alignment redone on the new stamps. The GNSS
        model is kept as it is (the fixes keep their clock): the screening's and the post-fit loop's exclusions
        and any σ scale (:mod:`skinav_graph.solvers.robust`) stay."""
        run = shifted_run(self.run, gnss_offset_s, mag_offset_s)
        p = prepare_problem(run, self.settings, static_mask=self.static_mask, gnss=self.gnss)
        return dataclasses.replace(p, timing=recentred(self.timing, gnss_offset_s, mag_offset_s),
                                   base_position_ok=self.base_position_ok)


def find_static(run: Run, settings: ModelSettings, gnss: GnssModel | None = None) -> np.ndarray:
    """The IMU samples at rest: quiet IMU windows, minus the runs during which the (screened) GNSS moves."""
    a = settings.alignment
    mask = detect_static(run.imu_b, window_s=a.static_window_s, accel_std_mps2=a.static_accel_std_mps2,
                         gyro_std_radps=math.radians(a.static_gyro_std_dps), min_duration_s=a.static_min_duration_s,
                         smooth_s=a.static_smooth_s)
    if gnss is None:
        gnss = gnss_model(run, settings.gnss)
    return veto_moving_gnss(mask, screened_run(run, gnss), a.static_max_gnss_speed_mps)


def screened_run(run: Run, gnss: GnssModel) -> Run:
    """``run`` with only the fixes whose position passed the screening (what the alignment and the static veto
    see: a gross fix would move the aligned position or make a static phase look moving)."""
    ok = gnss.position_ok
    return run if ok.all() else run.replace(gnss=run.gnss.select(ok))


def _expand_mask(mask: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """A per-sample mask of the original record on the repaired one: a filled sample is at rest when the real
    samples on both sides of its gap are."""
    out = np.zeros(len(filled), bool)
    real = np.flatnonzero(~filled)
    out[real] = mask
    idx = np.flatnonzero(filled)
    if idx.size:
        pos = np.searchsorted(real, idx)
        out[idx] = out[real[pos - 1]] & out[real[pos]]
    return out


def prepare_problem(run: Run, settings: ModelSettings = ModelSettings(), static_mask: np.ndarray | None = None,
                    gnss: GnssModel | None = None) -> Problem:
    """Models, static phases (detected unless given, on the original or the repaired record) and the alignment
    of ``run``, its IMU record repaired first; ``gnss``, when given, is the GNSS model (screened) to keep."""
    run = repair_imu(run, settings.imu)
    if run.mag_b is None or run.mag_model is None or len(run.mag_b) == 0:
        mag, status = None, "no magnetometer"
    else:
        mag, status = mag_model(run, settings.mag, settings.alignment.declination_sigma_deg), "used"
    if gnss is None:
        gnss = gnss_model(run, settings.gnss)
    mask = np.array(find_static(run, settings, gnss) if static_mask is None else static_mask, bool)
    filled = filled_samples(run)
    if len(mask) != len(run.imu) and len(mask) == int((~filled).sum()):
        mask = _expand_mask(mask, filled)
    mask.setflags(write=False)
    al = align(screened_run(run, gnss), static_mask=mask, settings=settings.alignment)
    return Problem(run=run, settings=settings, imu=imu_model(run.imu_model, settings.imu, unknown_imu(run)),
                   gnss=gnss, mag=mag, mag_status=status, static_mask=mask, alignment=al,
                   timing=time_offset_model(settings.time_offset, run, mag is not None),
                   raw=raw_model_of(run, settings))


def raw_model_of(run: Run, settings: ModelSettings) -> "RawGnssModel | None":
    """The raw GNSS model of ``run`` as ``model.gnss.coupling`` asks (None: loosely coupled)."""
    coupling = settings.gnss.coupling
    if coupling == "loose" or (coupling == "auto" and run.gnss_raw is None):
        return None
    if run.gnss_raw is None:
        raise ConfigError("tight coupling needs raw GNSS measurements (inputs.gnss_raw): this run has none",
                          key_path="model.gnss.coupling")
    # lazy import: +40 ms of import time (pyrtklib5), paid only by runs with raw GNSS
    from ..models.raw_gnss import raw_gnss_model
    epoch = run.epoch_gpst_unix_s or 0.0
    t = run.imu.t_s
    return raw_gnss_model(run.gnss_raw, run.frame, run.lever_arm_b_m, settings.raw_gnss,
                          settings.gnss.gate_probability, fixes_used=settings.raw_gnss.with_fixes,
                          t0_s=float(t[0]) + epoch, t1_s=float(t[-1]) + epoch, epoch_gpst_unix_s=epoch)


__all__ = ["Problem", "prepare_problem", "find_static", "screened_run"]
