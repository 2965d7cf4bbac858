"""Writing a simulated day as a native recording folder, piece by piece (edge: files).

The folder holds ``imu.csv``, ``mag.csv``, ``gnss.csv`` (and ``reference.csv``) for the whole day in the native
formats of :mod:`skinav_graph.io.native`, ``gates.csv`` (the first scenario's course), ``recording.yaml`` (a
run.yaml of the whole day), ``truth_runs.csv`` (the true push-off and stop of every run, day clock) and
``day.yaml`` (a day configuration for ``python -m skinav_graph day``). Written whole or not at all.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import dump_yaml
from ...data.samples import GnssFixes, ImuSamples, MagSamples, Run
from ...io import native
from ...io.outdir import staged_directory
from ..loader import run_config_mapping
from ...io.stream import TableWriter
from ...core.settings import to_mapping
from ...sim.day import SimulatedDay
from ...io.tables import format_table

TRUTH_COLUMNS = ("run", "start_s", "end_s", "piece_start_s", "piece_end_s")


def write_simulated_day(folder: str | Path, day: SimulatedDay, *, header: str = "", progress=None) -> Path:
    """Write ``day``; returns the path of its day.yaml."""
    folder = Path(folder)
    with_ref = day.settings.with_reference
    with staged_directory(folder, command="simulate-day") as stage:
        imu_w = TableWriter(stage / "imu.csv", native.IMU_COLUMNS, ["skinav_graph imu v1",
                            "sample j: constant specific force and angular rate over (t[j-1], t[j]]; sensor axes"])
        gnss_w = TableWriter(stage / "gnss.csv", native.GNSS_COLUMNS, ["skinav_graph gnss v1",
                             "antenna positions (ellipsoidal height), NED velocities, 1-sigma; quality = RTKLIB flag"],
                             int_columns=("quality", "num_sats"))
        mag_w = (TableWriter(stage / "mag.csv", native.MAG_COLUMNS, ["skinav_graph magnetometer v1",
                             "raw field in the sensor axes, instantaneous samples"]) if day.mag_model else None)
        ref_cols = native.TRAJ_COLUMNS + native.TRAJ_BIAS_COLUMNS
        ref_w = TableWriter(stage / "reference.csv", ref_cols, ["skinav_graph reference trajectory v1"]) if with_ref else None
        sp, sv = day.gnss_model.reported_sigma_pos_n(), day.gnss_model.reported_sigma_vel_n()
        first = None
        done = 0.0
        try:
            for c in day.chunks():
                imu_w.append(c.imu_t_s, c.specific_force_s, c.angular_rate_s)
                if len(c.gnss_t_s):
                    lat, lon, h = day.frame.to_geodetic(c.gnss_pos_n)
                    n = len(c.gnss_t_s)
                    gnss_w.append(c.gnss_t_s, lat, lon, h, np.tile(sp, (n, 1)), c.gnss_vel_n, np.tile(sv, (n, 1)),
                                  np.full(n, day.gnss_quality), np.full(n, -1))
                    if first is None:
                        first = (c, lat, lon, h)
                if mag_w is not None and len(c.mag_t_s):
                    mag_w.append(c.mag_t_s, c.mag_field_s_uT)
                if ref_w is not None:
                    ref_w.append(c.t_s, c.ref_pos_n, c.ref_vel_n, c.ref_quat_nb_wxyz, c.ref_accel_bias_b,
                                 c.ref_gyro_bias_b)
                done = float(c.t_s[-1])
                if progress:
                    progress("simulating the day", done, day.duration_s)
        finally:
            for w in (imu_w, gnss_w, mag_w, ref_w):
                if w is not None:
                    w.close()
        if day.gates is not None:
            (stage / "gates.csv").write_text(native.format_gates(day.gates), encoding="utf-8")
        truth = np.array([[r.index + 1, r.start_s, r.end_s, r.piece_start_s, r.piece_end_s] for r in day.runs], float)
        (stage / "truth_runs.csv").write_text(format_table(
            TRUTH_COLUMNS, truth, ["skinav_graph simulated day: true push-off and stop of every run (day clock)",
                                   "scenarios: " + ", ".join(r.scenario for r in day.runs)], int_columns=("run",)),
            encoding="utf-8")
        mapping = _recording_mapping(day, first, with_ref)
        (stage / "recording.yaml").write_text(header + dump_yaml(mapping), encoding="utf-8")
        day_cfg = {"name": f"simulated day, seed {day.seed}", "recording": "recording.yaml",
                   "solvers": ["graph_batch"], "output": {"dir": "day_out"}}
        (stage / "day.yaml").write_text(header + dump_yaml(day_cfg), encoding="utf-8")
    return folder / "day.yaml"


def _recording_mapping(day: SimulatedDay, first, with_ref: bool) -> dict:
    """run.yaml of the whole day, through the loader's own mapping of a Run (a small stand-in carries the models)."""
    c, lat, lon, h = first
    n = len(c.gnss_t_s)
    gnss = GnssFixes(c.gnss_t_s, lat, lon, h, np.tile(day.gnss_model.reported_sigma_pos_n(), (n, 1)),
                     np.full(n, day.gnss_quality))
    imu = ImuSamples(c.imu_t_s[:2], c.specific_force_s[:2], c.angular_rate_s[:2])
    mag = MagSamples(c.mag_t_s[:1], c.mag_field_s_uT[:1]) if day.mag_model is not None else None
    stand_in = Run(name=f"simulated_day_seed{day.seed}", frame=day.frame, imu=imu, gnss=gnss, imu_model=day.imu_model,
                   gnss_model=day.gnss_model, mag=mag, mag_model=day.mag_model, mag_calibration=day.mag_calibration,
                   lever_arm_b_m=day.lever_arm_b_m, R_body_imu=day.R_body_imu, gates=day.gates, date=day.date,
                   epoch_gpst_unix_s=day.epoch_gpst_unix_s,
                   metadata={"simulated": True, "simulator": "skinav_graph.sim.day", "seed": day.seed,
                             # exact stamps unless the IMU logger's clock was given an offset or a drift
                             "synchronous_clocks": day.synchronous_clocks,
                             "imu_profile": day.settings.simulation.imu_profile,
                             "gnss_profile": day.settings.simulation.gnss_profile,
                             "mag_profile": day.settings.simulation.mag_profile,
                             "day_settings": to_mapping(day.settings)})
    m = run_config_mapping(stand_in, evaluation={"boresight": False})
    if with_ref:
        m["inputs"]["reference"] = {"file": "reference.csv"}
    m.pop("motion", None)
    return m


__all__ = ["write_simulated_day"]
