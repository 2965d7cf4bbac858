"""skinav_graph — GPS/MEMS-IMU/magnetometer trajectory smoothing for ski racing.

A factor-graph smoother (GTSAM: batch Levenberg–Marquardt, iSAM2, fixed-lag) and a classic error-state EKF
with a Rauch–Tung–Striebel smoother solve the same :class:`~skinav_graph.data.samples.Run` into the same
:class:`~skinav_graph.data.samples.Trajectory`, which one evaluation scores against a reference.

Glossary of frames and names::

    n        navigation frame: north-east-down tangent plane at the run origin (Earth-fixed)
    l        local-level NED frame at the current position (used inside the strapdown only)
    b        body frame: IMU axes after the mounting rotation, forward-right-down
    R_nb     rotation matrix mapping b-frame vectors to n (v_n = R_nb @ v_b)
    quat_nb_wxyz  the same rotation as a scalar-first quaternion
    pos_n, vel_n  position (m) and velocity (m/s) in n; reports show E, N, h and vE, vN, vD
    φ_n      attitude error with R_true = Exp(φ_n) R_est (the convention of every attitude covariance)
    *_deg, *_uT, *_s   units in the name; everything else is SI and radians
"""
__version__ = "0.1.0"
