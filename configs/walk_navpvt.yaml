# Real data: the walk of walk_rtklib.yaml, loosely coupled on the receiver's own NAV-PVT fixes of the u-blox log (no RTK).
# Scored against the RTK-fixed positions of the .pos (inputs.reference), which lie in the frame of an approximate
# base: ~8-9 m from the absolute frame of the receiver's own solution, almost all of it a constant offset
# (scripts/bench_tight.py walk prints the errors with and without it). Compare walk_navpvt.yaml with walk_raw.yaml.
name: walk_navpvt
inputs:
  gnss:
    file: ../../shared/data/walk_rtklib/gnss_1730.ubx
    format: ubx
  reference:
    file: ../../shared/data/walk_rtklib/gnss_1730_sf.pos
    format: rtklib_pos
    options: {geoid_separation_m: -21.387}
    min_quality: 1
  imu:
    file: ../../shared/data/walk_rtklib/imu_1730_gpst_raw.csv
    format: csv
    mapping: {preset: gpst_unix_g_dps}
mounting:
  # IMU axes -> body forward-right-down (source config: imu_misalign rpy 180, 0, -90)
  R_body_imu: [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]
  # antenna relative to the IMU: GNSS offset [0, 0, 0] minus IMU offset [0, 0.05, 0]
  lever_arm_b_m: [0.0, -0.05, 0.0]
sensors:
  imu:
    profile: consumer_mems
    # Effective white-noise densities in motion, about 8-10x the datasheet's: they stand for what the solvers do
    # not model on this consumer unit (scale factors, misalignment, vibration, time tagging). Measured on both
    # sets: with the datasheet values the covariance is over-confident (NEES 90-240 for 3 dof on the withheld
    # fixes) and the drive is less accurate; with these NEES is 3-5 and the drive's 3-D RMS improves 0.30 -> 0.20 m.
    accel_noise_mps2_rthz: 0.03
    gyro_noise_dps_rthz: 0.03
  gnss: {profile: rtk_fix}
model:
  gnss: {coupling: loose}
scenario:
  use_magnetometer: false
solve:
  solvers: [graph_batch, ekf_rts]
output:
  dir: ../out/walk_navpvt
