# Real data, tightly coupled: the walk of walk_rtklib.yaml with the u-blox log's raw measurements (RXM-RAWX +
# RXM-SFRBX: pseudorange and Doppler of every satellite) beside the RTK positions. The RTK solution lies in the
# frame of an approximate base (~8.6 m from the pseudoranges' absolute frame): the frame offset is estimated
# (model.raw_gnss.frame_offset). Inside the 15 s outages the raw measurements stay (scenario.outage_raw_satellites:
# null, all satellites; set k to keep only the k highest, a masked sky).
# Handheld consumer-MEMS IMU + u-blox RTK GNSS while walking in tight turns (134 s, no magnetometer).
# Source: rtklibexplorer/GNSS_IMU (BSD-3), data/walk_0827; see ../../shared/data/walk_rtklib/FORMAT.md.
# Evaluated as the source does: 15 s GNSS outages from 25 s after the first fix, repeating every 45 s until 45 s
# before the last fix; the RTK-fixed epochs withheld inside them are the position reference.
name: walk_tight
inputs:
  gnss_raw:
    file: ../../shared/data/walk_rtklib/gnss_1730.ubx
    format: ubx_raw
  gnss:
    file: ../../shared/data/walk_rtklib/gnss_1730_sf.pos
    format: rtklib_pos
    # the file's heights are above the geoid (they equal the receiver's hMSL), not ellipsoidal
    options: {geoid_separation_m: -21.387}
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
  gnss: {coupling: tight}
  raw_gnss: {with_fixes: true}
scenario:
  use_magnetometer: false
  outage_raw_satellites: null
  outages:
    - {start_s: 1756402264.749, duration_s: 15, relative_to: gpst}
    - {start_s: 1756402309.749, duration_s: 15, relative_to: gpst}
solve:
  solvers: [graph_batch, graph_isam2, graph_fixed_lag, ekf_rts]
output:
  dir: ../out/walk_tight
