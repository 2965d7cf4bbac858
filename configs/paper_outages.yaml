# The paper's outage experiment (Waegli & Skaloud, Tables 1-3) on simulated data: four runs (giant slalom and
# downhill, two seeds each) with the MTi-class IMU and L1 float GPS at 1 Hz, GNSS outages of 5/10/15 s starting
# 10-15 s after the motion starts (spread over the runs), each solved without and with magnetometer updates by
# every solver: the factor graph (batch, iSAM2, fixed-lag) and the EKF + RTS smoother.  Run:  python scripts/paper_campaign.py
#                                                        or:  python -m skinav_graph campaign configs/paper_outages.yaml
name: paper_outages
runs:
  scenarios: [giant_slalom, downhill]
  seeds: [1, 2]
  simulation:
    imu_profile: mti_class
    gnss_profile: l1_float
    mag_profile: mti_mag
    static_duration_s: 150.0      # the paper's runs had 2-3 min of static initialization
outages:
  durations_s: [0.0, 5.0, 10.0, 15.0]
  start_after_motion_s: [10.0, 15.0]
magnetometer: [false, true]
solvers: [graph_batch, graph_isam2, graph_fixed_lag, ekf_rts]
rms_table_magnetometer: false
workers: 0                          # one local process per core
output:
  dir: ../campaign_out/paper_outages
  report: true
