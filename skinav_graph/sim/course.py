"""Ski-course geometry and the skier's motion: the design that the truth splines interpolate.

Everything here is a function of time sampled on the truth grid; :mod:`skinav_graph.sim.truth` turns the
samples into C⁴ quintic splines, which are the truth. The design therefore only has to be smooth and
plausible; its own numerical accuracy never affects the consistency of the simulated sensors.

Geometry
    Course coordinates (u, w): u horizontal distance down the fall line (heading ``fall_line_heading_deg``),
    w horizontal distance to the right of it. The snow surface is a depth D(u, w) (positive down): a slope
    profile tan α(u) made of tanh steps (closed-form integral: a smooth, varied slope), plus Gaussian terrain
    rolls. The IMU rides ``IMU_HEIGHT_M`` above the snow; the origin of n is the IMU at the start.

Motion (τ = t − static_duration_s, the time since the end of the static phase)
    * static phase: the skier stands still, *no motion at all* (position, attitude exactly constant);
    * push-off: the horizontal speed v_h(τ) rises through C∞ steps (exp-based smooth steps that are exactly
      flat outside their ramps), so the truth leaves the static phase smoothly;
    * turns: the horizontal direction ψ = ψ_fall + χ with χ = A·env(τ)·sin Φ(τ); the turn phase advances by
      π per turn, Φ̇ = π / T_turn(τ) with a slowly varying turn period. Turn apexes (Φ = kπ, the skier
      moving along the fall line at the extreme of the weave, turning hardest) carry the gates, placed
      ``GATE_OFFSET_M`` inside the turn on the snow;
    * stop: the speed falls to zero while the skier turns across the slope, then stands still
      (``end_static_s``).

Attitude (body = backpack unit, forward-right-down)
    heading = ψ + a small smooth offset; roll = roll₀ + atan(k·a_lat/g) with a_lat = v_h ψ̇ the horizontal
    centripetal acceleration and k < 1 for the upper body's angulation (a bounded lean into the turn);
    pitch = −(slope along the direction of travel) − forward lean, the lean oscillating with the turns. In the
    static phases the skier stands upright (small constant roll and pitch); a C∞ weight blends the two.

Jump (downhill)
    The skier is in a straight, constant-speed window. A convex crest in the slope profile is placed where the
    terrain's curvature reaches what gravity can hold at that speed (D'' = g/v_h²): the take-off point. From
    there the IMU follows the ballistic parabola D = D₀ + Ḋ₀τ' + ½gτ'² (specific force ≈ 0, only Coriolis and
    the normal-gravity change remain) until it meets the steeper landing slope. Take-off and landing fade the
    depth rate relative to the snow with C∞ steps (see ``_fly``): the take-off is gentle, the landing a
    single smooth high-g pulse whose length is ``jump_landing_s``.

Scenarios (defaults)
    giant_slalom  61 s of motion on a 22° slope (5° start area, 8° finish), 3-D speed 15.4–17.8 m/s, a turn
                  every 1.53–1.67 s, gates ~26 m apart alternating sides (32 gates), roll −51…+55°, pitch
                  −58…−32°, body rates up to ~185 °/s, |f| up to ~18 m/s².
    downhill      77 s of motion, slope 6–26° with terrain rolls, speeds 30–37.6 m/s after the start, long turns
                  (4.3–5.3 s), a 41 m / 1.25 s jump (|f| < 0.01 m/s² in flight, ~31 m/s² landing peak),
                  roll −37…+43°, pitch −64…−42°.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline

from ..data.samples import Gates
from ..core.errors import ConfigError

G_MPS2 = 9.80665
IMU_HEIGHT_M = 1.0          # unit on the back, above the snow
GATE_OFFSET_M = 1.0         # pole inside the IMU's path at the apex
ANGULATION = 0.85           # upper-body lean / whole-body lean
DEG = np.pi / 180.0


def smooth_step(x) -> np.ndarray:
    """C∞ step: exactly 0 for x <= 0, exactly 1 for x >= 1 (ratio of exp(−1/x) bumps)."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        a = np.where(x > 0.0, np.exp(-1.0 / np.where(x > 0.0, x, 1.0)), 0.0)
        b = np.where(x < 1.0, np.exp(-1.0 / np.where(x < 1.0, 1.0 - x, 1.0)), 0.0)
    return a / (a + b)


def ramp(t, start, duration) -> np.ndarray:
    """0 before ``start``, 1 after ``start + duration``, C∞ in between."""
    return smooth_step((np.asarray(t, float) - start) / duration)


def _logcosh(x):
    ax = np.abs(x)
    return ax + np.log1p(np.exp(-2.0 * ax)) - np.log(2.0)


@dataclass(frozen=True)
class Terrain:
    """Snow surface depth D(u, w) (m, positive down) in course coordinates, closed form.

    tan α(u) = tan0 + Σ dtan_i · ½(1 + tanh((u − u_i)/L_i))    (slope along the fall line)
    D(u, w)  = ∫₀ᵘ tan α − Σ h_j exp(−(u−u_j)²/2Lu_j² − (w−w_j)²/2Lw_j²)   (h_j > 0: a roll / hill)
    """

    tan0: float
    steps: tuple[tuple[float, float, float], ...] = ()            # (u_i, dtan_i, L_i)
    bumps: tuple[tuple[float, float, float, float, float], ...] = ()  # (u_j, w_j, h_j, Lu_j, Lw_j)

    def depth(self, u, w) -> np.ndarray:
        u = np.asarray(u, float)
        w = np.asarray(w, float)
        d = self.tan0 * u
        for ui, dt, L in self.steps:
            d = d + 0.5 * dt * (u + L * (_logcosh((u - ui) / L) - _logcosh(-ui / L)))
        for uj, wj, h, Lu, Lw in self.bumps:
            d = d - h * np.exp(-0.5 * ((u - uj) / Lu) ** 2 - 0.5 * ((w - wj) / Lw) ** 2)
        return d

    def gradient(self, u, w) -> tuple[np.ndarray, np.ndarray]:
        """(∂D/∂u, ∂D/∂w)."""
        u = np.asarray(u, float)
        w = np.asarray(w, float)
        du = self.slope_tan(u)
        dw = np.zeros_like(u + w)
        for uj, wj, h, Lu, Lw in self.bumps:
            e = h * np.exp(-0.5 * ((u - uj) / Lu) ** 2 - 0.5 * ((w - wj) / Lw) ** 2)
            du = du + e * (u - uj) / Lu**2
            dw = dw + e * (w - wj) / Lw**2
        return du, dw

    def slope_tan(self, u) -> np.ndarray:
        """tan α(u) of the slope profile (without rolls)."""
        u = np.asarray(u, float)
        s = self.tan0 + 0.0 * u
        for ui, dt, L in self.steps:
            s = s + 0.5 * dt * (1.0 + np.tanh((u - ui) / L))
        return s


@dataclass(frozen=True)
class JumpPlan:
    takeoff_s: float            # τ of take-off (the straight, constant-speed window is built around it)
    approach_deg: float         # slope of the flat approach before the crest
    crest_deg: float            # slope right after the crest
    crest_sharpness: float      # Δtan·v²/(2 L g) of the crest (> 1: gravity cannot hold the skier on it)
    landing_deg: float          # steeper landing slope further down
    landing_at_m: float         # distance after the crest where the landing slope is reached
    design_speed_mps: float = 33.0   # horizontal distances of the jump scale with (v_takeoff / this)²
    takeoff_blend_s: float = 0.2
    window_before_s: float = 3.0
    window_after_s: float = 5.0


@dataclass(frozen=True)
class CoursePlan:
    """Shape of one scenario (times τ in s since the end of the static phase, angles in degrees)."""

    motion_s: float
    speed_steps: tuple[tuple[float, float, float], ...]   # (τ_start, Δv_h m/s, ramp s)
    speed_wave: tuple[float, float, float]                 # (amplitude m/s, period s, τ_start)
    turn_start_s: float
    turn_ramp_s: float
    turn_period_s: float
    turn_period_var_s: float
    turn_amplitude_deg: float
    stop_s: float                                          # duration of the stop (ends at motion_s)
    stop_turn_deg: float
    lean_deg: float
    lean_amp_deg: float
    slope_profile: tuple[tuple[float, float, float], ...]  # (τ_anchor, slope_deg after, L_m); first τ ignored
    bumps: tuple[tuple[float, float, float, float, float], ...]  # (τ_anchor, w_m, height_m, Lu_m, Lw_m)
    jump: JumpPlan | None = None
    static_roll_deg: float = 1.5
    static_pitch_deg: float = -4.0
    heading_offset_deg: float = 2.0
    heading_wave_deg: float = 3.0


@dataclass(frozen=True, eq=False)
class CourseDesign:
    """Design samples on the truth grid plus what the scenario knows about itself."""

    t_s: np.ndarray
    pos_n: np.ndarray            # (K, 3)
    euler_rad: np.ndarray        # (K, 3) roll, pitch, unwrapped heading
    gates: Gates
    gate_times_s: np.ndarray
    terrain: Terrain
    info: dict = field(default_factory=dict)


def _antiderivative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    s = make_interp_spline(t, y, k=5).antiderivative()
    return s(t) - s(t[0])


def _derivative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    return make_interp_spline(t, y, k=5).derivative()(t)


def _fly(j: JumpPlan, terrain: Terrain, t: np.ndarray, D: np.ndarray, k_to: int, u_to: float, w_to: float,
         v: float, d0: float, landing_s: float) -> tuple[np.ndarray, dict]:
    """Replace the terrain-following depth by the jump: take-off, ballistic flight, landing pulse.

    Inside the straight window the skier moves at constant speed v along the fall line, so the snow under the
    IMU is known in closed form, D_T(t) = depth(u_to + v (t − t_to), w_to), and the jump is a relative depth
    e = D − D_T. The parabola D_P leaves the terrain tangentially at t_to, where the terrain's vertical
    acceleration D_T'' reaches g; e_P = D_P − D_T. Both transitions fade the relative depth *rate* with a C∞
    step S over a duration δ, so the relative acceleration is ë_P·S + ė_P·S'/δ — a single smooth pulse:
      take-off  ė = ė_P S, centred on t_to (ė_P ≈ 0 there): the skier gets light and leaves the snow; the
                flight is then D_P + c (ballistic, shifted by the small constant c);
      landing   ė = ė_F (1 − S) from t_a, chosen before the parabola would meet the snow so that the IMU
                comes to rest exactly at its riding height (no penetration, no rebound).
    """
    from scipy.optimize import brentq

    t_to = float(t[k_to])
    D_T = lambda tt: terrain.depth(u_to + v * (tt - t_to), w_to) - d0
    D_T_rate = lambda tt: v * terrain.gradient(u_to + v * (tt - t_to), w_to)[0]
    D0, R0 = float(D_T(t_to)), float(D_T_rate(t_to))
    e_P = lambda tt: D0 + R0 * (tt - t_to) + 0.5 * G_MPS2 * (tt - t_to) ** 2 - D_T(tt)
    e_P_rate = lambda tt: R0 + G_MPS2 * (tt - t_to) - D_T_rate(tt)
    x, wq = np.polynomial.legendre.leggauss(8)

    def fade_integral(a, b, t_a, dur, rising):
        """∫_a^b ė_P(τ)·S or (1 − S)((τ − t_a)/dur) dτ per interval (Gauss–Legendre)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        nodes = (0.5 * (a + b))[..., None] + (0.5 * (b - a))[..., None] * x
        s = ramp(nodes, t_a, dur)
        return 0.5 * (b - a) * np.sum(wq * e_P_rate(nodes) * (s if rising else 1.0 - s), axis=-1)

    def faded(tt, t_a, dur, rising, e_a):
        """Relative depth at grid times tt ∈ [t_a, t_a + dur) from e(t_a) = e_a."""
        edges = np.concatenate([[t_a], tt])
        return e_a + np.cumsum(fade_integral(edges[:-1], edges[1:], t_a, dur, rising))

    def fade_total(t_a, dur, rising):
        edges = np.linspace(t_a, t_a + dur, 33)
        return float(fade_integral(edges[:-1], edges[1:], t_a, dur, rising).sum())

    # Take-off.
    d1 = j.takeoff_blend_s
    t_a1 = t_to - 0.5 * d1
    c = fade_total(t_a1, d1, True) - float(e_P(t_a1 + d1))
    e_F = lambda tt: e_P(tt) + c

    # Landing.
    t_max = t_to + j.window_after_s
    t_min = t_to + 0.5 * d1 + 0.5 * landing_s          # the landing fade must not start before take-off ends
    probe = np.linspace(t_min, t_max, 4000)
    inside = e_F(probe) >= 0.0
    if inside[0] or not inside.any():
        raise ConfigError("the downhill jump would be too short or too long to fly at these settings "
                          "(speed_scale, jump_landing_s)", key_path="jump")
    i = int(np.argmax(inside))
    t_touch = brentq(e_F, probe[i - 1], probe[i], xtol=1e-13)
    rest = lambda t_a: float(e_F(t_a)) + fade_total(t_a, landing_s, False)
    if not rest(t_touch - landing_s) < 0.0 < rest(t_touch):
        raise ConfigError("the downhill jump lands where the slope still steepens; change slope_deg or "
                          "speed_scale", key_path="jump")
    t_a2 = brentq(rest, t_touch - landing_s, t_touch, xtol=1e-13)
    t_b = t_a2 + landing_s
    if t_b > t_max:
        raise ConfigError("the downhill jump is too long for its straight window; lower speed_scale",
                          key_path="jump")

    D = D.copy()
    seg = (t >= t_a1) & (t < t_a1 + d1)
    D[seg] += faded(t[seg], t_a1, d1, True, 0.0)
    seg = (t >= t_a1 + d1) & (t < t_a2)
    D[seg] += e_F(t[seg])
    seg = (t >= t_a2) & (t < t_b)
    D[seg] += faded(t[seg], t_a2, landing_s, False, float(e_F(t_a2)))
    D[t >= t_b] += rest(t_a2)                      # ~1e-13 m: back at the riding height
    sink = float(e_P_rate(t_a2))
    return D, dict(takeoff_s=t_to, landing_s=float(t_a2), flight_s=float(t_a2 - t_to),
                   landing_end_s=float(t_b), takeoff_speed_mps=v, landing_sink_rate_mps=sink,
                   length_m=float(v * (t_a2 - t_to)))


def design_course(plan: CoursePlan, t: np.ndarray, static_s: float, fall_line_heading_deg: float,
                  slope_scale: float = 1.0, speed_scale: float = 1.0, bump_scale: float = 1.0,
                  landing_blend_s: float = 0.4) -> CourseDesign:
    """Sample the scenario on the grid ``t`` (run clock, s); the static phase is [0, static_s]."""
    tau = t - static_s
    psi_f = fall_line_heading_deg * DEG
    T_end = plan.motion_s

    # Straight, constant-speed window around the jump (turn envelope and speed wave vanish inside).
    gap = np.ones_like(tau)
    if plan.jump is not None:
        j = plan.jump
        a0 = j.takeoff_s - j.window_before_s
        a1 = j.takeoff_s + j.window_after_s
        gap = 1.0 - ramp(tau, a0 - 2.0, 2.0) + ramp(tau, a1, 2.0)

    # Horizontal speed.
    v = np.zeros_like(tau)
    for t0, dv, d in plan.speed_steps:
        v += dv * ramp(tau, t0, d)
    amp, period, t_wave = plan.speed_wave
    v += amp * np.sin(2.0 * np.pi * (tau - t_wave) / period) * ramp(tau, t_wave, 4.0) * gap
    stop_start = T_end - plan.stop_s
    v *= speed_scale * (1.0 - ramp(tau, stop_start, plan.stop_s))

    # Turns: phase, envelope, direction of travel.
    Tt = plan.turn_period_s + plan.turn_period_var_s * (
        0.6 * np.sin(2.0 * np.pi * tau / 17.0) + 0.4 * np.sin(2.0 * np.pi * tau / 7.3 + 1.0))
    Phi = _antiderivative(t, np.pi / Tt * ramp(tau, plan.turn_start_s - 0.5, 0.5))
    env = (ramp(tau, plan.turn_start_s, plan.turn_ramp_s)
           * (1.0 - ramp(tau, stop_start - 2.0, 2.0)) * gap)
    chi = (plan.turn_amplitude_deg * DEG * env * np.sin(Phi)
           + plan.stop_turn_deg * DEG * ramp(tau, stop_start, plan.stop_s))
    psi = psi_f + chi

    N = _antiderivative(t, v * np.cos(psi))
    E = _antiderivative(t, v * np.sin(psi))
    u = N * np.cos(psi_f) + E * np.sin(psi_f)
    w = -N * np.sin(psi_f) + E * np.cos(psi_f)

    def u_at(tau_anchor: float) -> float:
        return float(np.interp(tau_anchor, tau, u))

    # Terrain: slope profile anchored to where the skier is at given times (targets of tan α, sorted along
    # the fall line and differenced into tanh steps), rolls, and the jump crest.
    prof = plan.slope_profile
    tan0 = float(np.tan(slope_scale * prof[0][1] * DEG))
    targets = []
    for ta, a, L in prof[1:]:
        if plan.jump is not None and (plan.jump.takeoff_s - plan.jump.window_before_s - 2.0 <= ta
                                      <= plan.jump.takeoff_s + plan.jump.window_after_s):
            continue   # the jump shapes the slope there
        targets.append((u_at(ta), float(np.tan(slope_scale * a * DEG)), L))
    jump_info = None
    if plan.jump is not None:
        j = plan.jump
        k_to = int(np.searchsorted(tau, j.takeoff_s))
        v_to = float(v[k_to])
        # The jump is a built feature: its angles do not follow slope_deg, and its lengths scale with v² so
        # that flight time and landing sink rate scale with v (the same jump, flown faster or slower).
        t_app, t_crest, t_land = (float(np.tan(a * DEG)) for a in (j.approach_deg, j.crest_deg, j.landing_deg))
        k_len = (v_to / j.design_speed_mps) ** 2
        # Crest width L from its sharpness at the take-off speed, and centre placed so that the terrain
        # curvature D'' = Δtan/(2L)·sech² reaches g/v² (what gravity can hold) exactly at the take-off point.
        ratio = j.crest_sharpness
        L = (t_crest - t_app) * v_to**2 / (2.0 * ratio * G_MPS2)
        u_c = float(u[k_to]) + L * float(np.arccosh(np.sqrt(ratio)))
        targets += [(u_c - 40.0 * k_len, t_app, 8.0 * k_len), (u_c, t_crest, L),
                    (u_c + j.landing_at_m * k_len, t_land, 6.0 * k_len)]
    targets.sort(key=lambda x: x[0])
    steps, prev = [], tan0
    for ua, ta_, L in targets:
        steps.append((ua, ta_ - prev, L))
        prev = ta_
    bumps = tuple((u_at(ta), wb, bump_scale * h, Lu, Lw) for ta, wb, h, Lu, Lw in plan.bumps)
    terrain = Terrain(tan0, tuple(steps), bumps)

    d0 = float(terrain.depth(0.0, 0.0))
    D = terrain.depth(u, w) - d0                     # IMU depth riding the snow
    dDu, dDw = terrain.gradient(u, w)
    if plan.jump is not None:
        D, jump_info = _fly(plan.jump, terrain, t, D, k_to, float(u[k_to]), float(w[k_to]), v_to, d0,
                            landing_blend_s)
        jump_info["crest_u_m"] = u_c

    # Attitude.
    psi_dot = _derivative(t, psi)
    a_lat = v * psi_dot
    moving = ramp(tau, 0.0, 2.0) * (1.0 - ramp(tau, T_end - 2.0, 2.0))
    roll = plan.static_roll_deg * DEG + np.arctan(ANGULATION * a_lat / G_MPS2)
    slope_dir = dDu * np.cos(chi) + dDw * np.sin(chi)
    lean = (plan.lean_deg + plan.lean_amp_deg * env * np.cos(2.0 * Phi)) * DEG
    pitch = (1.0 - moving) * plan.static_pitch_deg * DEG + moving * (-np.arctan(slope_dir) - lean)
    heading = psi + (plan.heading_offset_deg
                     + plan.heading_wave_deg * moving * np.sin(2.0 * np.pi * tau / 13.0)) * DEG

    pos_n = np.stack([N, E, D], axis=-1)
    euler = np.stack([roll, pitch, heading], axis=-1)

    # Gates at the turn apexes Φ = kπ with the turns well developed.
    ks = np.arange(1, int(Phi[-1] / np.pi) + 1)
    t_apex = np.interp(ks * np.pi, Phi, t) if len(ks) else np.zeros(0)
    keep = np.interp(t_apex, t, env) >= 0.5
    ks, t_apex = ks[keep], t_apex[keep]
    side = np.sign(np.interp(t_apex, t, psi_dot))              # +1: right turn, pole on the right
    Ng, Eg, psig = (np.interp(t_apex, t, a) for a in (N, E, psi))
    Ng = Ng - GATE_OFFSET_M * side * np.sin(psig)
    Eg = Eg + GATE_OFFSET_M * side * np.cos(psig)
    ug = Ng * np.cos(psi_f) + Eg * np.sin(psi_f)
    wg = -Ng * np.sin(psi_f) + Eg * np.cos(psi_f)
    Dg = terrain.depth(ug, wg) - terrain.depth(0.0, 0.0) + IMU_HEIGHT_M
    gates = Gates(tuple(f"G{i + 1:02d}" for i in range(len(t_apex))), np.stack([Ng, Eg, Dg], axis=-1).reshape(-1, 3))

    info = dict(motion_start_s=float(static_s), motion_end_s=float(static_s + T_end),
                stop_start_s=float(static_s + stop_start), jump=jump_info)
    return CourseDesign(t, pos_n, euler, gates, t_apex, terrain, info)


# ---- scenarios ----------------------------------------------------------------------------------------
# Slope profile entries are (τ anchor, slope after it in degrees, tanh width in m): the slope changes where
# the skier is at time τ, so the profile follows the course whatever the speed settings.
GIANT_SLALOM = CoursePlan(
    motion_s=61.0,
    speed_steps=((0.0, 9.0, 3.0), (2.0, 6.5, 8.0)),
    speed_wave=(1.0, 19.0, 8.0),
    turn_start_s=2.5, turn_ramp_s=2.5, turn_period_s=1.6, turn_period_var_s=0.08, turn_amplitude_deg=26.0,
    stop_s=5.0, stop_turn_deg=75.0,
    lean_deg=25.0, lean_amp_deg=10.0,
    slope_profile=((0.0, 5.0, 0.0), (3.0, 22.0, 5.0), (55.0, 8.0, 20.0)),
    bumps=((12.0, 0.0, 0.4, 12.0, 60.0), (24.0, 3.0, -0.3, 10.0, 60.0), (36.0, -2.0, 0.5, 14.0, 60.0),
           (47.0, 0.0, 0.3, 10.0, 60.0)),
)
GIANT_SLALOM_NOMINAL_SLOPE_DEG = 22.0

DOWNHILL = CoursePlan(
    motion_s=77.0,
    speed_steps=((0.0, 20.0, 6.0), (5.0, 8.0, 8.0), (14.0, 5.0, 10.0)),
    speed_wave=(2.0, 23.0, 24.0),
    turn_start_s=8.0, turn_ramp_s=4.0, turn_period_s=4.8, turn_period_var_s=0.5, turn_amplitude_deg=17.0,
    stop_s=7.0, stop_turn_deg=70.0,
    lean_deg=35.0, lean_amp_deg=6.0,
    slope_profile=((0.0, 6.0, 0.0), (2.5, 26.0, 10.0), (10.0, 18.0, 40.0), (22.0, 14.0, 40.0),
                   (47.0, 19.0, 40.0), (58.0, 15.0, 40.0), (69.0, 7.0, 30.0)),
    bumps=((16.0, 0.0, 1.2, 20.0, 50.0), (28.0, 5.0, 1.0, 18.0, 50.0), (52.0, -4.0, 1.4, 22.0, 50.0),
           (62.0, 0.0, 0.8, 16.0, 50.0)),
    jump=JumpPlan(takeoff_s=38.0, approach_deg=7.0, crest_deg=15.0, crest_sharpness=1.6, landing_deg=24.0,
                  landing_at_m=14.0),
)
DOWNHILL_NOMINAL_SLOPE_DEG = 18.0

# Slalom: short, quick turns. The edge change is fast because the lean follows atan(k·a_lat/g) with a_lat ∝ cos Φ:
# the peak roll rate is k·v·A·(π/T)²/g (A the heading swing, T the turn period) while the heading rate is zero,
# which is what takes an MTi-class ±300 °/s gyro beyond its range on snow.
SLALOM = CoursePlan(
    motion_s=55.0,
    speed_steps=((0.0, 6.0, 2.0), (1.5, 5.5, 6.0)),
    speed_wave=(0.7, 11.0, 6.0),
    turn_start_s=2.0, turn_ramp_s=2.0, turn_period_s=0.9, turn_period_var_s=0.05, turn_amplitude_deg=30.0,
    stop_s=4.0, stop_turn_deg=75.0,
    lean_deg=22.0, lean_amp_deg=8.0,
    slope_profile=((0.0, 6.0, 0.0), (2.0, 23.0, 5.0), (50.0, 8.0, 12.0)),
    bumps=((12.0, 0.0, 0.2, 8.0, 40.0), (27.0, 1.5, -0.2, 8.0, 40.0), (40.0, -1.0, 0.25, 10.0, 40.0)),
)
SLALOM_NOMINAL_SLOPE_DEG = 23.0

PLANS: dict[str, tuple[CoursePlan, float]] = {
    "giant_slalom": (GIANT_SLALOM, GIANT_SLALOM_NOMINAL_SLOPE_DEG),
    "downhill": (DOWNHILL, DOWNHILL_NOMINAL_SLOPE_DEG),
    "slalom": (SLALOM, SLALOM_NOMINAL_SLOPE_DEG),
}
