"""Layer 3, the data model every other layer speaks: time-stamped IMU, magnetometer and GNSS samples, trajectories
with covariance and the run that holds them (:mod:`.samples`), what a solver returns (:mod:`.solution`), and raw
GNSS observations with their satellite side (:mod:`.observations`).
Arrays with validation; no file I/O.
"""
