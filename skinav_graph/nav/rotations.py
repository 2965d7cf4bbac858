"""SO(3) helpers shared by the simulator, both solvers and the evaluation.

Conventions: ``R_nb`` maps body-frame vectors to the navigation frame (v_n = R_nb @ v_b). Euler angles are
roll, pitch, heading (yaw) in the aerospace ZYX sequence: R_nb = Rz(heading) @ Ry(pitch) @ Rx(roll).
Quaternions are scalar-first ``wxyz`` in our arrays; scipy and Rerun use ``xyzw`` and we convert at the edge.

Functions accept a single 3-vector / 3x3 matrix or a stack (..., 3) / (..., 3, 3). The batched conversions
(Rodrigues, logarithm, quaternions) are numpy code that follows scipy's ``Rotation`` step by step (through the
unit quaternion, the same series near zero), so results agree with it to rounding (tests/test_rotations.py
checks); importing scipy.spatial.transform would cost a run ~0.3 s before any work.
"""
from __future__ import annotations

import math

import numpy as np

_SMALL_ANGLE = 1e-8


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(a) @ b == cross(a, b). Works on (3,) or (..., 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def exp_so3(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues), batched."""
    return _matrix_from_quat_xyzw(_quat_xyzw_from_rotvec(np.asarray(rotvec, dtype=float)))


def _quat_xyzw_from_rotvec(v: np.ndarray) -> np.ndarray:
    angle = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    small = angle <= 1e-3
    a2 = angle * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 0.5 - a2 / 48 + a2 * a2 / 3840, np.sin(angle / 2) / np.where(small, 1.0, angle))
    return np.concatenate([v * scale, np.cos(angle / 2)], axis=-1)


def _matrix_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (x, y, z, w)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = x2 - y2 - z2 + w2
    R[..., 0, 1] = 2 * (xy - zw)
    R[..., 0, 2] = 2 * (xz + yw)
    R[..., 1, 0] = 2 * (xy + zw)
    R[..., 1, 1] = -x2 + y2 - z2 + w2
    R[..., 1, 2] = 2 * (yz - xw)
    R[..., 2, 0] = 2 * (xz - yw)
    R[..., 2, 1] = 2 * (yz + xw)
    R[..., 2, 2] = -x2 - y2 + z2 + w2
    return R


def _normalized(q: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    if not (n > 0).all():
        raise ValueError("found a quaternion of zero norm")
    return q / n


def _quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices (the largest of four pivots); matrices that are not
    orthogonal (RRᵀ off I by more than scipy's isclose tolerance, 1e-12 + 1e-5·|I|) are first replaced by their
    nearest rotation (SVD), as scipy does."""
    R = np.asarray(R, dtype=float)
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    det = (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
           + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))         # only its sign is used
    if (det <= 0).any():
        raise ValueError("non-positive determinant: not a rotation matrix")
    gram = R @ np.ascontiguousarray(np.swapaxes(R, -1, -2))        # a transposed view is 3x slower to multiply
    bad = ~np.all(np.abs(gram - np.eye(3)) <= 1e-12 + 1e-5 * np.eye(3), axis=(-2, -1))
    if bad.any():
        U, _, Vt = np.linalg.svd(R[bad])
        R = R.copy()
        R[bad] = U @ Vt
        r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    choice = np.argmax(np.stack([r[0][0], r[1][1], r[2][2], tr], axis=-1), axis=-1)
    cases = np.stack([                        # (4 cases, 4 components, ...): the case chosen is picked below
        1 - tr + 2 * r[0][0], r[1][0] + r[0][1], r[2][0] + r[0][2], r[2][1] - r[1][2],
        r[1][0] + r[0][1], 1 - tr + 2 * r[1][1], r[2][1] + r[1][2], r[0][2] - r[2][0],
        r[2][0] + r[0][2], r[2][1] + r[1][2], 1 - tr + 2 * r[2][2], r[1][0] - r[0][1],
        r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1], 1 + tr]).reshape((4, 4) + tr.shape)
    q = np.moveaxis(np.take_along_axis(cases, choice[None, None], axis=0)[0], 0, -1)
    return _normalized(q)


def _canonical(q: np.ndarray) -> np.ndarray:
    """q or −q, whichever has w > 0 (for w = 0 the first non-zero of x, y, z positive)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    return np.where(flip[..., None], -q, q)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors; np.cross costs ~50 µs of axis handling per call in hot loops."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def exp_so3_single(theta: np.ndarray) -> np.ndarray:
    """Rodrigues for one rotation vector, ~10x faster than :func:`exp_so3` for hot loops."""
    x, y, z = float(theta[0]), float(theta[1]), float(theta[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        c1, c2 = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = math.sqrt(a2)
        c1, c2 = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    return np.array([[1.0 - c2 * (y * y + z * z), -c1 * z + c2 * x * y, c1 * y + c2 * x * z],
                     [c1 * z + c2 * x * y, 1.0 - c2 * (x * x + z * z), -c1 * x + c2 * y * z],
                     [-c1 * y + c2 * x * z, c1 * x + c2 * y * z, 1.0 - c2 * (x * x + y * y)]])


def left_jacobian_so3_single(theta: np.ndarray) -> np.ndarray:
    """J(θ) of :func:`left_jacobian_so3` for one rotation vector, for hot loops."""
    x, y, z = float(theta[0]), float(theta[1]), float(theta[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        c1, c2 = 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
    else:
        a = math.sqrt(a2)
        c1, c2 = (1.0 - math.cos(a)) / a2, (a - math.sin(a)) / (a2 * a)
    return np.array([[1.0 - c2 * (y * y + z * z), -c1 * z + c2 * x * y, c1 * y + c2 * x * z],
                     [c1 * z + c2 * x * y, 1.0 - c2 * (x * x + z * z), -c1 * x + c2 * y * z],
                     [-c1 * y + c2 * x * z, c1 * x + c2 * y * z, 1.0 - c2 * (x * x + y * y)]])


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, batched."""
    q = _canonical(_quat_xyzw_from_matrix(R))
    angle = 2 * np.arctan2(np.sqrt(np.sum(q[..., :3] * q[..., :3], axis=-1, keepdims=True)), q[..., 3:4])
    small = angle <= 1e-3
    a2 = angle * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 2 + a2 / 12 + 7 * a2 * a2 / 2880, angle / np.where(small, 1.0, np.sin(angle / 2.0)))
    return scale * q[..., :3]


def left_jacobian_so3(rotvec: np.ndarray) -> np.ndarray:
    """J(θ) = ∫₀¹ Exp(sθ) ds, batched.

    With a constant body rate ω and a constant body specific force f over an interval dt, the velocity
    increment in the body frame at the start of the interval is J(ω dt) f dt; this is the exact
    "sculling" rotation of the specific force across the interval.
    """
    th = np.asarray(rotvec, dtype=float)
    a = np.linalg.norm(th, axis=-1)[..., None, None]
    K = skew(th)
    K2 = K @ K
    small = a < 1e-4
    a_safe = np.where(small, 1.0, a)
    c1 = np.where(small, 0.5 - a**2 / 24.0, (1.0 - np.cos(a_safe)) / a_safe**2)
    c2 = np.where(small, 1.0 / 6.0 - a**2 / 120.0, (a_safe - np.sin(a_safe)) / a_safe**3)
    return np.eye(3) + c1 * K + c2 * K2


def euler_from_R(R_nb: np.ndarray) -> np.ndarray:
    """(roll, pitch, heading) in radians from R_nb, batched; heading in (-π, π]."""
    R = np.asarray(R_nb, dtype=float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    heading = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, heading], axis=-1)


def R_from_euler(rph: np.ndarray) -> np.ndarray:
    """R_nb from (roll, pitch, heading) in radians, batched."""
    rph = np.asarray(rph, dtype=float)
    cr, sr = np.cos(rph[..., 0]), np.sin(rph[..., 0])
    cp, sp = np.cos(rph[..., 1]), np.sin(rph[..., 1])
    cy, sy = np.cos(rph[..., 2]), np.sin(rph[..., 2])
    R = np.empty(rph.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def euler_jacobian_phi_n(R_nb: np.ndarray) -> np.ndarray:
    """∂(roll, pitch, heading)/∂φ_n at R_nb for the left perturbation Exp(φ_n) R_nb, batched (..., 3, 3).

    φ_n is a rotation about n-frame axes, so this is the inverse of the map from Euler-angle rates to the
    n-frame angular rate, ω_n = ψ̇ e_z + θ̇ Rz e_y + φ̇ Rz Ry e_x. Maps a φ_n covariance to an Euler-angle
    covariance: J P Jᵀ. Singular at pitch ±90° (gimbal lock), where roll and heading are not defined.
    """
    rph = euler_from_R(R_nb)
    cp, tp = np.cos(rph[..., 1]), np.tan(rph[..., 1])
    cy, sy = np.cos(rph[..., 2]), np.sin(rph[..., 2])
    J = np.zeros(rph.shape[:-1] + (3, 3))
    J[..., 0, 0], J[..., 0, 1] = cy / cp, sy / cp
    J[..., 1, 0], J[..., 1, 1] = -sy, cy
    J[..., 2, 0], J[..., 2, 1], J[..., 2, 2] = cy * tp, sy * tp, 1.0
    return J


def quat_wxyz_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 from rotation matrices, batched."""
    xyzw = _quat_xyzw_from_matrix(R)
    wxyz = np.concatenate([xyzw[..., 3:4], xyzw[..., :3]], axis=-1)
    return np.where(wxyz[..., :1] < 0, -wxyz, wxyz)


def R_from_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices from (w, x, y, z) quaternions (normalised here), batched."""
    q = np.asarray(q_wxyz, dtype=float)
    xyzw = np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)
    return _matrix_from_quat_xyzw(_normalized(xyzw))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap radians to (-π, π]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def attitude_error_n(R_nb_est: np.ndarray, R_nb_true: np.ndarray) -> np.ndarray:
    """Small-angle attitude error φ_n with R_true = Exp(φ_n) R_est (the convention of our covariances)."""
    return log_so3(np.asarray(R_nb_true) @ np.swapaxes(np.asarray(R_nb_est), -1, -2))


def slerp_attitude(t_src: np.ndarray, quat_wxyz: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Attitude quaternions (wxyz) at times ``t`` inside [t_src[0], t_src[-1]] by SLERP: R_i Exp(α Log(R_iᵀ
    R_i+1)) on the interval [t_i, t_i+1] holding t (the steps of scipy's ``Slerp``, in numpy)."""
    t_src, t = np.asarray(t_src, float), np.asarray(t, float)
    R = R_from_quat_wxyz(quat_wxyz)
    i = np.maximum(np.searchsorted(t_src, t) - 1, 0)
    i = np.minimum(i, len(t_src) - 2)
    alpha = (t - t_src[i]) / (t_src[i + 1] - t_src[i])
    delta = log_so3(np.swapaxes(R[i], 1, 2) @ R[i + 1])
    return quat_wxyz_from_R(R[i] @ exp_so3(delta * alpha[:, None]))
