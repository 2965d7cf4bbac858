# The paper's Table 4 on simulated data: RMS PVA errors of six runs (three giant slaloms, three downhills) with
# the MTi-class IMU and L1 float GPS at 1 Hz, no outages, no magnetometer updates, solved by the factor graph
# (batch) and the EKF + RTS smoother.  Run:  python scripts/paper_campaign.py
name: paper_rms
runs:
  scenarios: [giant_slalom, downhill]
  seeds: [6, 7, 8]
  simulation:
    imu_profile: mti_class
    gnss_profile: l1_float
    static_duration_s: 150.0
outages:
  durations_s: [0.0]
magnetometer: [false]
solvers: [graph_batch, graph_isam2, graph_fixed_lag, ekf_rts]
rms_table_magnetometer: false
workers: 0
output:
  dir: ../campaign_out/paper_rms
  report: true
