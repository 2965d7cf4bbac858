"""The simulator's truth: smooth functions of time, and the exact IMU increments they imply.

The truth is a pair of quintic B-splines (C⁴) through samples on a fine grid: the position ``pos_n(t)`` of
the IMU in the run's n frame (Earth-fixed NED tangent plane at the origin) and the Euler angles
(roll, pitch, heading)(t) of the body frame (heading unwrapped). The splines *are* the truth; the samples
are only the design of :mod:`skinav_graph.sim.course`. Velocity and acceleration are the splines' analytic
derivatives; the body rate follows from the Euler-angle rates. Both ends of a run are static, so the splines
carry zero first and second derivatives at the ends, and times outside [t_first, t_last] are clamped (the
skier stands still before and after the recording).

Physics in the Earth-fixed n frame (exact)::

    f_n = p̈ + 2 ω_ie^n × ṗ − g_n(p)          (g_n = normal gravity incl. centrifugal, LocalFrame.gravity_n)
    ω_ib^b = R_nbᵀ ω_ie^n + ω_nb^b

IMU increments (:func:`imu_increments`) follow the sample convention of :mod:`skinav_graph.data.samples`: over the
interval (t_{j-1}, t_j] the attitude increment relative to inertial space::

    Δθ_j = Log(R_ib(t_{j-1})ᵀ R_ib(t_j)) = Log(R_nb(t_{j-1})ᵀ Exp(ω_ie^n Δt) R_nb(t_j))

and the specific-force velocity increment in the (inertially fixed) body frame at the interval start::

    Δv_j = ∫ R_{b(t_{j-1}) b(τ)} f_b(τ) dτ = R_nb(t_{j-1})ᵀ ∫ Exp(ω_ie^n (τ − t_{j-1})) f_n(τ) dτ,

the latter by composite Gauss–Legendre quadrature over the spline pieces inside the interval (the knots fall
on piece boundaries, so each piece is integrated as the polynomial it is). The constant rates that reproduce
both increments are ω = Δθ/Δt and f = J(Δθ)⁻¹ Δv/Δt (J = SO(3) left Jacobian).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from ..nav.earth import LocalFrame
from ..nav.rotations import R_from_euler, left_jacobian_so3, log_so3

_GL_NODES = 3   # per spline piece: exact for the cubic p̈ and quartic Coriolis terms of a quintic piece


def _quintic(t: np.ndarray, y: np.ndarray) -> BSpline:
    """Interpolating quintic with zero 1st and 2nd derivatives at both (static) ends; knots at the samples."""
    z = np.zeros(y.shape[1:])
    return make_interp_spline(t, y, k=5, bc_type=([(1, z), (2, z)], [(1, z), (2, z)]))


def rotate_small(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exp(θ) v for small rotation vectors θ (|θ| < 1e-3 rad, series exact to double precision), batched."""
    a2 = np.sum(theta * theta, axis=-1, keepdims=True)
    c1 = 1.0 - a2 / 6.0
    c2 = 0.5 - a2 / 24.0
    tv = np.cross(theta, v)
    return v + c1 * tv + c2 * np.cross(theta, tv)


def euler_rates_to_body_rate(euler: np.ndarray, euler_dot: np.ndarray) -> np.ndarray:
    """ω_nb^b from ZYX Euler angles (roll φ, pitch θ, heading ψ) and their rates, batched."""
    phi, th = euler[..., 0], euler[..., 1]
    dphi, dth, dpsi = euler_dot[..., 0], euler_dot[..., 1], euler_dot[..., 2]
    sp, cp = np.sin(phi), np.cos(phi)
    st, ct = np.sin(th), np.cos(th)
    return np.stack([dphi - dpsi * st,
                     dth * cp + dpsi * sp * ct,
                     -dth * sp + dpsi * cp * ct], axis=-1)


@dataclass(frozen=True, eq=False)
class TruthTrajectory:
    """Smooth truth of one run. ``t_grid`` are the spline knots; pos_n and euler_rad the samples there."""

    frame: LocalFrame
    t_grid: np.ndarray
    pos_grid_n: np.ndarray      # (K, 3)
    euler_grid_rad: np.ndarray  # (K, 3) roll, pitch, unwrapped heading

    @cached_property
    def _pos(self) -> tuple[BSpline, BSpline, BSpline]:
        s = _quintic(self.t_grid, self.pos_grid_n)
        return s, s.derivative(1), s.derivative(2)

    @cached_property
    def _euler(self) -> tuple[BSpline, BSpline]:
        s = _quintic(self.t_grid, self.euler_grid_rad)
        return s, s.derivative(1)

    @property
    def t_first(self) -> float:
        return float(self.t_grid[0])

    @property
    def t_last(self) -> float:
        return float(self.t_grid[-1])

    def sample_times(self, rate_hz: float) -> np.ndarray:
        """A sensor's stamps k / rate from the first truth time to the last (a sensor's default clock)."""
        n = int(np.floor((self.t_last - self.t_first) * rate_hz + 1e-9)) + 1
        return self.t_first + np.arange(n) / rate_hz

    def _clamp(self, t) -> np.ndarray:
        return np.clip(np.asarray(t, float), self.t_grid[0], self.t_grid[-1])

    def pos_n(self, t) -> np.ndarray:
        return self._pos[0](self._clamp(t))

    def vel_n(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        out = self._pos[1](self._clamp(t))
        return np.where(((t < self.t_grid[0]) | (t > self.t_grid[-1]))[..., None], 0.0, out)

    def acc_n(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        out = self._pos[2](self._clamp(t))
        return np.where(((t < self.t_grid[0]) | (t > self.t_grid[-1]))[..., None], 0.0, out)

    def euler_rad(self, t) -> np.ndarray:
        """(…, 3) roll, pitch, heading (heading unwrapped)."""
        return self._euler[0](self._clamp(t))

    def R_nb(self, t) -> np.ndarray:
        return R_from_euler(self.euler_rad(t))

    def omega_nb_b(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        tc = self._clamp(t)
        rates = self._euler[1](tc)
        rates = np.where(((t < self.t_grid[0]) | (t > self.t_grid[-1]))[..., None], 0.0, rates)
        return euler_rates_to_body_rate(self._euler[0](tc), rates)

    def specific_force_n(self, t) -> np.ndarray:
        """f_n = p̈ + 2 ω_ie × ṗ − g_n(p): what an accelerometer senses, expressed in n."""
        w_ie = self.frame.earth_rate_n
        return self.acc_n(t) + 2.0 * np.cross(w_ie, self.vel_n(t)) - self.frame.gravity_n(self.pos_n(t))

    def specific_force_b(self, t) -> np.ndarray:
        """Instantaneous f_b (not the interval value an IMU sample holds)."""
        return np.einsum("...ji,...j->...i", self.R_nb(t), self.specific_force_n(t))

    def omega_ib_b(self, t) -> np.ndarray:
        """Instantaneous ω_ib^b = R_nbᵀ ω_ie^n + ω_nb^b."""
        return self.R_nb(t).swapaxes(-1, -2) @ self.frame.earth_rate_n + self.omega_nb_b(t)


def imu_increments(truth: TruthTrajectory, t_s: np.ndarray, pieces_per_interval: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Δθ, Δv) of every IMU interval (t_{j-1}, t_j], body frame at t_{j-1}; (N, 3) each.

    Sample 0 covers (t_0 − (t_1 − t_0), t_0] (data-model convention). ``pieces_per_interval`` spline pieces
    lie in each interval (the truth grid subdivides the IMU intervals evenly), each integrated with
    Gauss–Legendre nodes.
    """
    t = np.asarray(t_s, float)
    t_prev = np.concatenate([[t[0] - (t[1] - t[0])], t[:-1]])
    dt = t - t_prev
    m = int(pieces_per_interval)
    w_ie = truth.frame.earth_rate_n

    # Attitude increment relative to inertial space.
    R0 = truth.R_nb(t_prev)
    R1 = truth.R_nb(t)
    # Exp(ω_ie dt) R1, column by column (rotate_small acts on vectors).
    ER1 = np.stack([rotate_small(w_ie[None, :] * dt[:, None], R1[:, :, c]) for c in range(3)], axis=-1)
    dtheta = log_so3(np.einsum("nji,njk->nik", R0, ER1))

    # Velocity increment: composite Gauss–Legendre over the m pieces of each interval.
    x, wq = np.polynomial.legendre.leggauss(_GL_NODES)
    edges = t_prev[:, None] + dt[:, None] * (np.arange(m + 1) / m)[None, :]          # (N, m+1)
    a, b = edges[:, :-1], edges[:, 1:]
    half = 0.5 * (b - a)
    nodes = (0.5 * (a + b))[..., None] + half[..., None] * x                        # (N, m, q)
    weights = half[..., None] * wq                                                   # (N, m, q)
    nodes_flat = nodes.reshape(-1)
    f_n = truth.specific_force_n(nodes_flat).reshape(nodes.shape + (3,))
    s = (nodes - t_prev[:, None, None])[..., None] * w_ie                            # Earth turn since t_{j-1}
    f_i = rotate_small(s, f_n)
    integral_n = np.einsum("nmq,nmqk->nk", weights, f_i)
    dv = np.einsum("nji,nj->ni", R0, integral_n)
    return dtheta, dv


def rates_from_increments(dtheta: np.ndarray, dv: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Constant (specific_force, angular_rate) over each interval that reproduce (Δθ, Δv) exactly."""
    J = left_jacobian_so3(dtheta)
    f = np.linalg.solve(J, dv[..., None])[..., 0] / dt[:, None]
    return f, dtheta / dt[:, None]
