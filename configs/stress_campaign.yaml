# The stress campaign (issues 10 and 12): every fault the simulator injects, each on a giant slalom and a slalom
# (MTi-class IMU, L1 float GPS at 1 Hz, magnetometer), solved without and with magnetometer updates by every
# solver, beside the clean runs. The stress table compares every fault x solver with the clean run: goal within
# 1.5x of clean (2x for clipping and IMU gaps), mean NEES inside its 95 % bounds.
#   python -m skinav_graph campaign configs/stress_campaign.yaml
# Fault times are seconds after the motion start (the first sample when the recording starts in motion).
# Combined faults (issue 19): the same scenarios recorded as a consumer logger delivers them — a consumer-grade IMU,
# the record starting in motion (run variant 'consumer_moving', the baseline of its faults) — with each of the
# faults such a logger adds alone, every pair of them, and all of them at once ('logger_as_delivered').
name: stress_campaign
runs:
  scenarios: [giant_slalom, slalom]
  seeds: [1]
  simulation:
    imu_saturation: false           # the clean baseline has an unlimited range (the slalom exceeds ±300 °/s)
  variants:
    - name: consumer_moving
      simulation: {imu_profile: consumer_mems, start_in_motion: true, final_stop: false}
faults:
  # starts and biases
  - name: start_in_motion
    simulation: {start_in_motion: true, final_stop: false}
  - name: turn_on_bias_3dps_0.5mps2
    simulation: {turn_on_bias_gyro_dps: [3.0, -3.0, 3.0], turn_on_bias_accel_mps2: [0.5, -0.5, 0.5]}
  - name: start_in_motion_large_biases
    simulation: {start_in_motion: true, final_stop: false,
                 turn_on_bias_gyro_dps: [3.0, -3.0, 3.0], turn_on_bias_accel_mps2: [0.5, -0.5, 0.5]}
  # clocks and lost samples
  - name: imu_time_offset_20ms
    simulation: {imu_time_offset_s: 0.02}
    variants: [base, consumer_moving]
  - name: mag_time_offset_50ms
    simulation: {mag_time_offset_s: 0.05}
    magnetometer: [true]
  - name: imu_gap_0.3s
    simulation: {imu_gaps: [{start_s: 20.0, duration_s: 0.3}]}
    max_ratio: 2.0
    variants: [base, consumer_moving]
  - name: imu_gap_0.5s
    simulation: {imu_gaps: [{start_s: 20.0, duration_s: 0.5}]}
    max_ratio: 2.0                  # issue 10: a 0.5 s gap costs at most 2x the maximum error
  - name: imu_gap_2s
    simulation: {imu_gaps: [{start_s: 20.0, duration_s: 2.0}]}
    max_ratio: 2.0
  - name: imu_rate_98hz_for_100hz
    simulation: {imu_true_rate_hz: 98.0}
  # saturation
  - name: gyro_clipping_300dps      # the MTi range: clips in the slalom only
    simulation: {imu_saturation: true}
    max_ratio: 2.0
  - name: gyro_clipping_120dps      # below most turn peaks of the giant slalom (100-156 °/s), far below the slalom's
    simulation: {imu_saturation: true, imu_overrides: {gyro_range_dps: 120.0}}
    max_ratio: 2.0
  - name: accel_clipping_15mps2
    simulation: {imu_saturation: true, imu_overrides: {accel_range_mps2: 15.0}}
    max_ratio: 2.0
  # GNSS
  - name: gnss_correlated_x3        # the slow error 3x what the receiver's sigmas say
    simulation: {gnss_correlated_error_scale: 3.0}
  - name: gnss_multipath_8m_10fixes
    simulation: {gnss_multipath_bursts: [{start_s: 20.0, fixes: 10, offset_m: 8.0, azimuth_deg: 90.0}]}
  - name: gnss_step_3m_15s
    simulation: {gnss_steps: [{start_s: 25.0, duration_s: 15.0, offset_m: 3.0, azimuth_deg: 45.0}]}
  - name: gnss_gross_1km
    simulation: {gnss_gross_fixes: [{at_s: 30.0, offset_m: 1.0e3}]}
  - name: gnss_gross_100km
    simulation: {gnss_gross_fixes: [{at_s: 30.0, offset_m: 1.0e5}]}
  - name: gnss_gross_1000km
    simulation: {gnss_gross_fixes: [{at_s: 30.0, offset_m: 1.0e6}]}
  # magnetic field
  - name: mag_field_off_wmm_0.5deg_0.5uT
    simulation: {mag_field_offset: {declination_deg: 0.5, inclination_deg: 0.5, magnitude_uT: 0.5}}
    magnetometer: [true]
  - name: mag_anomalies_6x6uT
    simulation: {mag_overrides: {disturbance_count: 6, disturbance_amplitude_uT: 6.0}}
    magnetometer: [true]
    variants: [base, consumer_moving]
  # what a consumer logger delivers (issue 19): the burst north, two gross fixes
  - name: gnss_multipath_8m_8fixes_north
    simulation: {gnss_multipath_bursts: [{start_s: 20.0, fixes: 8, offset_m: 8.0, azimuth_deg: 0.0}]}
    variants: [consumer_moving]
  - name: gnss_gross_2fixes
    simulation: {gnss_gross_fixes: [{at_s: 30.0, offset_m: 1.0e3}, {at_s: 35.0, offset_m: 1.0e5}]}
    variants: [consumer_moving]
  - name: logger_as_delivered       # all of them at once, on a record that starts in motion
    combine: [imu_time_offset_20ms, imu_gap_0.3s, gnss_multipath_8m_8fixes_north, gnss_gross_2fixes,
              mag_anomalies_6x6uT]
    variants: [consumer_moving]
pairs:                              # every pair of them, on the consumer records that start in motion
  faults: [imu_time_offset_20ms, imu_gap_0.3s, gnss_multipath_8m_8fixes_north, gnss_gross_2fixes, mag_anomalies_6x6uT]
  variants: [consumer_moving]
outages:
  durations_s: [0.0]
magnetometer: [false, true]
solvers: [graph_batch, graph_isam2, graph_fixed_lag, ekf_rts]
rms_table_magnetometer: false
workers: 0                          # one local process per core
output:
  dir: ../campaign_out/stress_campaign
  report: true
