# A tiny campaign for the tests (end to end, local processes and a local Dask cluster): one short giant slalom
# (the shortest static phase the simulator allows), GNSS throughout and one 5 s outage, magnetometer on, one solver.
name: ci_campaign
runs:
  scenarios: [giant_slalom]
  seeds: [1]
  simulation:
    static_duration_s: 60.0
    end_static_s: 3.0
outages:
  durations_s: [0.0, 5.0]
  start_after_motion_s: [10.0, 10.0]
magnetometer: [true]
solvers: [ekf_rts]
rms_table_magnetometer: true
workers: 2
output:
  dir: ../campaign_out/ci_campaign
  report: true
