"""Raw GNSS measurements along the truth: pseudorange, Doppler, carrier phase and C/N0 of every tracked satellite.

The satellites are those of :mod:`.constellation` (real broadcast ephemerides moved to the run), their states
come from :class:`~skinav_graph.nav.satellites.Constellation` (``at_reception``: light time, Earth rotation), the
sky the antenna sees from :mod:`~skinav_graph.sim.sky`. One signal per satellite: GPS L1 C/A ('1C'), Galileo E1 ('1C'), BeiDou B1I
('2I'). At receiver epoch t_k (run clock k / rate, GPST ``epoch + t_k``) the receiver clock reads dt_r (its
offset from GPST), so the signal arrives at the true instant t_k − dt_r, where the antenna is taken from the
truth. With ρ = |r_sat + δr − r_rcv| (satellite at transmission in the ECEF frame at reception, δr the
satellite's orbit error) and dt_sat the broadcast clock of the signal (relativity and group delay included):

    P = ρ + c·dt_r + b_sys − c·(dt_sat + δt_sat) + I + T + m + ε_P
    L = ρ + c·dt_r + b_sys − c·(dt_sat + δt_sat) − I + T + λ·(N + h) + ε_L
    Ṗ (range rate, −λ·Doppler) = ρ̇ + c·(ḋt_r − ḋt_sat) + Ṫ − İ + ε_D

* receiver clock (:class:`ReceiverClockSettings`): bias and drift, a two-state clock driven by white frequency
  noise (h0) and random-walk frequency noise (h₋₂), exact discrete covariance; u-blox-style 1 ms steps when the
  bias leaves ±0.5 ms, and steps on request; b_sys a constant inter-system bias per constellation (GPS 0);
* I, T: the broadcast ionosphere (Klobuchar; BeiDou the same through the Constellation) and Saastamoinen
  troposphere, each times (1 + ε): ε a slow Gauss–Markov fraction, per satellite for the ionosphere and common
  for the troposphere — the residual a model that applies the broadcast corrections is left with;
* δr, δt_sat: a constant orbit (3 axes) and clock error per satellite, each of σ = URA/√2 (the broadcast URA or
  SISA, ``sat_var_m2``) times ``ephemeris_error_scale`` (0.3: the URA bounds the real errors by 3–10×);
* m: multipath, a first-order Gauss–Markov per satellite; ε_P, ε_L, ε_D: white noise. Every σ is given at the
  reference C/N0 and grows as 10^((C/N0_ref − C/N0)/20) (tracking noise ∝ 1/√(C/N0)); C/N0 = zenith value −
  span·(1 − sin E) + a constant offset per satellite, minus the attenuation of a masked section (whose
  pseudorange noise and multipath are also multiplied by its ``noise_scale``);
* carrier: a random integer ambiguity N per continuous arc (a new arc after every loss of the satellite), cycle
  slips (random, at a rate growing like 1/(C/N0), and on request) that add a random integer and set the
  loss-of-lock flag; at the start of an arc, with probability ½, an unresolved half cycle h = ½ for
  ``half_cycle_s`` seconds, flagged (RINEX LLI bit 1) and then removed by the receiver;
* ρ̇ is the exact derivative of ρ (light time and the rotating frame included):
  ρ̇ = u·(v_sat − v_rcv) / (1 + (u·v_sat − ω_e (u_x y_sat − u_y x_sat))/c); Ṫ and İ are the rates of the delays
  along the receiver's and the satellite's motion.

The rows are then turned into :class:`~skinav_graph.data.observations.GnssObservations` exactly as a reader
does (``observations_with_satellites``: the satellite side from the pseudorange), given the true receiver
position and clock, so that corrected_pseudorange − |sat_pos − r_rcv| = c·dt_r + b_sys + the residual errors.
With sensor errors off, ε, m, the atmosphere residuals, δr, δt_sat and random slips are zero; the clock, the
inter-system biases, the ambiguities, half cycles and requested slips remain (they are what a model estimates).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..core.errors import ConfigError
from ..core.settings import setting
from ..data.observations import GnssObservations, observations_with_satellites
from ..nav import satellites as nav_sat
from ..nav.earth import LocalFrame
from .gnss import antenna_pos_vel_n
from .imu import gauss_markov
from .sky import RELATIVE_TO, SkySettings, Visibility, sky_visibility
from .truth import TruthTrajectory

C_MPS = nav_sat.C_MPS
SIGNALS = {"G": "1C", "E": "1C", "C": "2I"}       # one signal per system: L1 C/A, E1, B1I
MS = 1e-3


# ---- settings ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClockJump:
    at_s: float = setting(doc="the receiver steps its clock at the first epoch at or after this time", unit="s",
                          range=(-3600.0, 3600.0))
    step_ms: float = setting(1.0, doc="size of the step of the receiver clock (u-blox: ±1 ms)", unit="ms",
                             range=(-1000.0, 1000.0))
    relative_to: str = setting("motion_start", doc="what at_s counts from", choices=RELATIVE_TO)


@dataclass(frozen=True)
class CycleSlip:
    at_s: float = setting(doc="the carrier of the satellite slips at the first epoch at or after this time",
                          unit="s", range=(-3600.0, 3600.0))
    satellite: str = setting(doc="the satellite, e.g. 'G10' (one the receiver tracks then)")
    cycles: int = setting(7, doc="size of the slip in whole cycles (not 0)", range=(-1000000, 1000000))
    relative_to: str = setting("motion_start", doc="what at_s counts from", choices=RELATIVE_TO)


@dataclass(frozen=True)
class ReceiverClockSettings:
    initial_bias_s: float | None = setting(None, doc="receiver clock minus GPST at the first epoch (null: drawn "
                                                     "uniformly in ±0.5 ms)", unit="s", range=(-1.0, 1.0))
    initial_drift_sps: float | None = setting(None, doc="clock drift at the first epoch (null: drawn, σ "
                                                        "drift_sigma_sps)", unit="s/s", range=(-1e-4, 1e-4))
    drift_sigma_sps: float = setting(2.0e-7, doc="σ of the drawn initial drift (a TCXO's frequency offset: "
                                                 "2e-7 = 60 m/s of pseudorange rate)", unit="s/s",
                                     range=(0.0, 1e-4))
    h0: float = setting(2.0e-19, doc="Allan h0: white frequency noise (the bias random walk, PSD h0/2)", unit="s",
                        range=(0.0, 1e-15))
    h_minus2: float = setting(2.0e-20, doc="Allan h₋₂: random-walk frequency noise (the drift random walk, PSD "
                                           "2π²h₋₂); TCXO defaults", unit="1/s", range=(0.0, 1e-15))
    millisecond_jumps: bool = setting(True, doc="the receiver steps its clock by 1 ms whenever the bias leaves "
                                                "±0.5 ms (u-blox), pseudorange and carrier jump with it")
    jumps: tuple[ClockJump, ...] = setting((), doc="clock steps on request")


@dataclass(frozen=True)
class RawGnssSettings:
    rate_hz: float | None = setting(None, doc="raw measurement rate; null = the GNSS fixes' rate", unit="Hz",
                                    range=(0.1, 50.0))
    cn0_zenith_dbhz: float = setting(48.0, doc="C/N0 of a satellite at the zenith", unit="dB-Hz",
                                     range=(20.0, 60.0))
    cn0_span_db: float = setting(16.0, doc="C/N0 loss from the zenith to the horizon: C/N0 = zenith − "
                                           "span·(1 − sin E)", unit="dB", range=(0.0, 40.0))
    cn0_satellite_sigma_db: float = setting(1.5, doc="σ of a constant C/N0 offset per satellite", unit="dB",
                                            range=(0.0, 10.0))
    cn0_reference_dbhz: float = setting(45.0, doc="C/N0 at which the σ below hold; each grows as "
                                                  "10^((ref − C/N0)/20)", unit="dB-Hz", range=(20.0, 60.0))
    pseudorange_sigma_m: float = setting(0.3, doc="white pseudorange noise", unit="m", range=(0.0, 100.0))
    multipath_sigma_m: float = setting(0.5, doc="pseudorange multipath, Gauss–Markov per satellite", unit="m",
                                       range=(0.0, 100.0))
    multipath_tau_s: float = setting(15.0, doc="correlation time of the multipath", unit="s", range=(0.1, 3600.0))
    doppler_sigma_mps: float = setting(0.03, doc="white noise of the range rate (Doppler × λ)", unit="m/s",
                                       range=(0.0, 10.0))
    carrier_sigma_m: float = setting(0.002, doc="white carrier-phase noise", unit="m", range=(0.0, 1.0))
    carrier_multipath_sigma_m: float = setting(0.004, doc="carrier multipath: the pseudorange's reflections "
                                                          "(the same Gauss–Markov process) at this σ", unit="m",
                                               range=(0.0, 0.05))
    cycle_slip_rate_per_s: float = setting(5e-4, doc="random cycle slips per satellite and second at the "
                                                     "reference C/N0 (× 10^((ref − C/N0)/10) below it)",
                                           unit="1/s", range=(0.0, 10.0))
    cycle_slips: tuple[CycleSlip, ...] = setting((), doc="cycle slips on request (with or without sensor errors)")
    half_cycle_s: float = setting(3.0, doc="at the start of an arc the half-cycle ambiguity stays unresolved "
                                           "(flagged) this long; half of the arcs carry a half cycle meanwhile",
                                  unit="s", range=(0.0, 600.0))
    inter_system_bias_sigma_m: float = setting(10.0, doc="σ of the constant receiver inter-system bias of "
                                                         "Galileo and BeiDou relative to GPS", unit="m",
                                               range=(0.0, 1000.0))
    iono_residual_fraction: float = setting(0.2, doc="σ of the broadcast ionosphere's error, as a fraction of "
                                                     "its delay (per satellite, Gauss–Markov)", range=(0.0, 2.0))
    iono_tau_s: float = setting(900.0, doc="correlation time of the ionosphere error", unit="s",
                                range=(1.0, 1e6))
    tropo_residual_fraction: float = setting(0.03, doc="σ of the Saastamoinen model's error, as a fraction of "
                                                       "its delay (common to all satellites, Gauss–Markov)",
                                             range=(0.0, 1.0))
    tropo_tau_s: float = setting(1800.0, doc="correlation time of the troposphere error", unit="s",
                                 range=(1.0, 1e6))
    ephemeris_error_scale: float = setting(0.3, doc="satellite orbit and clock errors, constant per satellite, "
                                                    "σ = URA/√2 each times this: the broadcast URA is a bound "
                                                    "(GPS 2.4 m, Galileo SISA 3.1 m in the walk's ephemerides) "
                                                    "while the real range errors are ~0.2–1 m", range=(0.0, 100.0))
    clock: ReceiverClockSettings = setting(default_factory=ReceiverClockSettings, doc="the receiver clock")


# ---- processes ----------------------------------------------------------------------------------------------
def receiver_clock(t_s: np.ndarray, s: ReceiverClockSettings, motion_start_s: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """(bias_s (E,), drift_sps (E,), steps) of the two-state clock at the epochs ``t_s`` (run clock).

    x = (bias, drift), x_{k+1} = F x_k + w_k with F = [[1, Δt], [0, 1]] and the exact covariance of white
    frequency noise q1 = h0/2 and random-walk frequency noise q2 = 2π²h₋₂:
    Q = [[q1Δt + q2Δt³/3, q2Δt²/2], [q2Δt²/2, q2Δt]]. Steps (requested, and the 1 ms steps when the bias leaves
    ±0.5 ms) are applied after the process, in time order."""
    t = np.asarray(t_s, float)
    n = len(t)
    bias0 = rng.uniform(-0.5 * MS, 0.5 * MS) if s.initial_bias_s is None else s.initial_bias_s
    drift0 = rng.normal(0.0, s.drift_sigma_sps) if s.initial_drift_sps is None else s.initial_drift_sps
    q1, q2 = s.h0 / 2.0, 2.0 * np.pi**2 * s.h_minus2
    z = rng.standard_normal((n, 2))
    dt = np.diff(t)
    w = np.zeros((n, 2))
    if n > 1 and (q1 or q2):
        # Cholesky factor of Q(Δt) per step, in closed form (batched): L = [[a, 0], [c, e]]
        q11, q12, q22 = q1 * dt + q2 * dt**3 / 3.0, q2 * dt**2 / 2.0, q2 * dt
        a = np.sqrt(q11)
        c = np.divide(q12, a, out=np.zeros_like(a), where=a > 0)
        e = np.sqrt(np.maximum(q22 - c**2, 0.0))
        w[1:, 0] = a * z[1:, 0]
        w[1:, 1] = c * z[1:, 0] + e * z[1:, 1]
    drift = float(drift0) + np.cumsum(w[:, 1])
    process = float(bias0) + np.concatenate([[0.0], np.cumsum(drift[:-1] * dt + w[1:, 0])])
    requested = sorted(((motion_start_s if j.relative_to == "motion_start" else 0.0) + j.at_s, j.step_ms * MS)
                       for j in s.jumps)
    steps: list[dict] = []
    bias = np.empty(n)
    offset = 0.0
    r = 0
    for k in range(n):
        while r < len(requested) and requested[r][0] <= t[k] + 1e-9:
            offset += requested[r][1]
            steps.append(dict(t_s=float(t[k]), step_s=requested[r][1], requested=True))
            r += 1
        if s.millisecond_jumps:
            while abs(process[k] + offset) > 0.5 * MS:
                step = -np.sign(process[k] + offset) * MS
                offset += step
                steps.append(dict(t_s=float(t[k]), step_s=float(step), requested=False))
        bias[k] = process[k] + offset
    return bias, drift, steps


def _gm_columns(rng: np.random.Generator, n: int, k: int, tau_s: float, dt_s: float) -> np.ndarray:
    """(n, k) unit-σ Gauss–Markov columns (scaled by their σ(t) afterwards)."""
    if k == 0:
        return np.zeros((n, 0))
    return gauss_markov(rng, n, np.ones(k), tau_s, dt_s)


def _smooth_columns(rng: np.random.Generator, t_s: np.ndarray, k: int, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """((n, k) unit-σ Gauss–Markov columns of correlation time ``tau_s`` at times ``t_s``, their rates (1/s)): the
    process on a grid of τ/5, linear between its nodes. An atmosphere's error is smooth over seconds — a
    Gauss–Markov sample at every epoch would put a random walk of ~1 cm/s into the carrier, which the real
    ionosphere (0.1–1 TECU/min: 0.3–3 mm/s at L1) and troposphere do not show; on the grid the default
    ionosphere error changes by 1–4 mm/s, held for minutes — and the carrier, its time difference and the
    Doppler stay consistent (the Doppler carries the rate)."""
    if k == 0 or not len(t_s):
        return np.zeros((len(t_s), k)), np.zeros((len(t_s), k))
    step = tau_s / 5.0
    n_nodes = int(np.ceil((t_s[-1] - t_s[0]) / step)) + 2
    nodes_t = t_s[0] + step * np.arange(n_nodes)
    nodes = gauss_markov(rng, n_nodes, np.ones(k), tau_s, step)
    q = np.clip(np.searchsorted(nodes_t, t_s, side="right") - 1, 0, n_nodes - 2)
    a = (t_s - nodes_t[q]) / step
    rate = (nodes[q + 1] - nodes[q]) / step
    return nodes[q] + a[:, None] * (nodes[q + 1] - nodes[q]), rate


def cn0_dbhz(el_rad: np.ndarray, s: RawGnssSettings) -> np.ndarray:
    """Open-sky C/N0 of a signal at elevation ``el_rad`` (without the per-satellite offset)."""
    return s.cn0_zenith_dbhz - s.cn0_span_db * (1.0 - np.sin(np.clip(el_rad, 0.0, np.pi / 2)))


def sigma_factor(cn0: np.ndarray, s: RawGnssSettings) -> np.ndarray:
    """How much the reference σ of tracking noise grows at ``cn0`` (∝ 1/√(C/N0))."""
    return 10.0 ** ((s.cn0_reference_dbhz - np.asarray(cn0, float)) / 20.0)


# ---- the sky along the run ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkyTrack:
    """Every satellite of the constellation seen from the antenna at every epoch: (E, S) arrays."""

    t_s: np.ndarray               # (E,) run clock: the receiver's epochs
    sats: tuple[str, ...]         # (S,)
    rcv_ecef_m: np.ndarray        # (E, 3) antenna at the true reception instants
    rcv_vel_ecef_mps: np.ndarray  # (E, 3)
    pos_ecef_m: np.ndarray        # (E, S, 3) satellite at transmission, frame at reception
    vel_ecef_mps: np.ndarray      # (E, S, 3)
    clock_s: np.ndarray           # (E, S) broadcast clock of the signal (relativity, group delay)
    clock_drift_sps: np.ndarray   # (E, S)
    var_m2: np.ndarray            # (E, S)
    ok: np.ndarray                # (E, S)
    el_rad: np.ndarray            # (E, S) NaN where not ok
    az_rad: np.ndarray            # (E, S)


def satellites_for(constellation, systems: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(s for s in constellation.sats if s[0] in systems)


def sky_track(constellation, truth: TruthTrajectory, frame: LocalFrame, lever_arm_b_m: np.ndarray,
              epoch_gpst_unix_s: float, t_s: np.ndarray, sats: tuple[str, ...],
              rcv_clock_s: np.ndarray | None = None) -> SkyTrack:
    """Satellites seen from the antenna at receiver epochs ``t_s`` (run clock); with ``rcv_clock_s`` the signals
    arrive at the true instants t − dt_r."""
    t = np.asarray(t_s, float)
    t_true = t - (0.0 if rcv_clock_s is None else np.asarray(rcv_clock_s, float))
    pos_n, vel_n = antenna_pos_vel_n(truth, t_true, lever_arm_b_m)
    r = frame.to_ecef(pos_n)
    v = vel_n @ frame.R_en0.T
    E, S = len(t), len(sats)
    sat_rows = np.tile(np.asarray(sats, str), E)
    sig_rows = np.array([SIGNALS[s[0]] for s in sat_rows]) if E * S else np.zeros(0, str)
    # 2 light-time passes from τ = 75 ms leave < 1e-12 s (8 m after the first, 20 µm after the second)
    st, _ = constellation.at_reception(np.repeat(epoch_gpst_unix_s + t_true, S), sat_rows, np.repeat(r, S, axis=0),
                                       sig_rows, iterations=2)
    ok = st.ok.reshape(E, S)
    p = st.pos_ecef_m.reshape(E, S, 3)
    el, az = nav_sat.elevation_azimuth(np.repeat(r, S, axis=0), np.where(st.ok[:, None], st.pos_ecef_m,
                                                                          np.repeat(r, S, axis=0) + 2.0e7))
    el = np.where(ok, el.reshape(E, S), np.nan)
    return SkyTrack(t, tuple(sats), r, v, p, st.vel_ecef_mps.reshape(E, S, 3), st.clock_s.reshape(E, S),
                    st.clock_drift_sps.reshape(E, S), st.var_m2.reshape(E, S), ok, el, az.reshape(E, S))


def visibility(track: SkyTrack, sky: SkySettings, course_heading_rad: float, motion_start_s: float) -> Visibility:
    return sky_visibility(track.t_s, track.el_rad, track.az_rad, course_heading_rad, sky.elevation_mask_deg,
                          sky.walls, sky.masked_sections, motion_start_s)


# ---- synthesis ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RawGnssTruth:
    """What the simulator put into the raw measurements (for tests and evaluation; arrays per row of ``obs``)."""

    epoch_t_s: np.ndarray           # (E,) receiver epochs, run clock
    clock_bias_s: np.ndarray        # (E,) receiver clock minus GPST at each epoch (steps included)
    clock_drift_sps: np.ndarray     # (E,)
    clock_steps: list               # [{t_s, step_s, requested}]
    inter_system_bias_m: dict       # {'G': 0, 'E': b_E, 'C': b_C}
    rcv_ecef_m: np.ndarray          # (M, 3) antenna at the true reception instant of each row
    rcv_vel_ecef_mps: np.ndarray    # (M, 3)
    geometric_range_m: np.ndarray   # (M,) ρ with the true satellite position (orbit error included)
    range_rate_mps: np.ndarray      # (M,) ρ̇ (exact derivative of the broadcast-orbit ρ)
    atmosphere_rate_mps: np.ndarray  # (M,) Ṫ − İ, in the range rate
    iono_error_m: np.ndarray        # (M,) true minus broadcast ionosphere
    tropo_error_m: np.ndarray       # (M,)
    multipath_m: np.ndarray         # (M,)
    pseudorange_noise_m: np.ndarray  # (M,) white part
    pseudorange_sigma_m: np.ndarray  # (M,) σ of that white part
    ephemeris_range_error_m: np.ndarray  # (M,) ρ_true − ρ_broadcast − c·δt_sat (what the satellite adds)
    ambiguity_cycles: np.ndarray    # (M,) N + h of each row's carrier
    arc: np.ndarray                 # (M,) arc number of each row (a new one after every loss of the satellite)
    slips: list                     # [{t_s, sat, cycles, requested}]
    tracked: np.ndarray             # (E, S) tracked satellites
    sats: tuple[str, ...]
    section: np.ndarray             # (E,) masked section index, -1 none


def _windows_start(relative_to: str, at_s: float, motion_start_s: float) -> float:
    return (motion_start_s if relative_to == "motion_start" else 0.0) + at_s


def synthesize_raw(constellation, truth: TruthTrajectory, frame: LocalFrame, lever_arm_b_m: np.ndarray,
                   epoch_gpst_unix_s: float, t_s: np.ndarray, sky: SkySettings, s: RawGnssSettings,
                   course_heading_rad: float, motion_start_s: float, errors: bool,
                   rng: Callable[[str], np.random.Generator], source: str = "simulated"
                   ) -> tuple[GnssObservations, RawGnssTruth]:
    """Raw measurements at receiver epochs ``t_s`` (run clock) of every tracked satellite (see the module doc).
    ``rng(name)`` gives the random stream of an error source (``raw_*`` of ``simulate.STREAMS``)."""
    t = np.asarray(t_s, float)
    E = len(t)
    dt = float(np.median(np.diff(t))) if E > 1 else 1.0
    sats = satellites_for(constellation, sky.systems)
    S = len(sats)
    if S == 0:
        raise ConfigError(f"no satellite of the systems {', '.join(sky.systems)} in the constellation",
                          key_path="sky.systems")
    known = set(sats)
    for i, cs in enumerate(s.cycle_slips):
        if cs.satellite not in known:
            raise ConfigError(f"satellite {cs.satellite!r} is not in the simulated constellation "
                              f"({' '.join(sats)})", key_path=f"raw_gnss.cycle_slips[{i}].satellite")
        if cs.cycles == 0:
            raise ConfigError("a cycle slip of 0 cycles is no slip", key_path=f"raw_gnss.cycle_slips[{i}].cycles")
    bias, drift, steps = receiver_clock(t, s.clock, motion_start_s, rng("raw_clock"))
    isb_rng = rng("raw_isb")
    isb = {sys: (0.0 if k == 0 else float(isb_rng.normal(0.0, s.inter_system_bias_sigma_m)))
           for k, sys in enumerate(("G", "E", "C"))}
    track = sky_track(constellation, truth, frame, lever_arm_b_m, epoch_gpst_unix_s, t, sats, rcv_clock_s=bias)
    vis = visibility(track, sky, course_heading_rad, motion_start_s)
    tracked = vis.tracked & track.ok

    # C/N0 and the noise factors, (E, S)
    cn0_off = rng("raw_cn0").normal(0.0, s.cn0_satellite_sigma_db, S) if errors else np.zeros(S)
    cn0 = cn0_dbhz(np.nan_to_num(track.el_rad), s) + cn0_off[None, :] - vis.cn0_drop_db[:, None]
    f = sigma_factor(cn0, s)
    section_scale = vis.noise_scale[:, None]

    # Atmosphere: broadcast models at every (epoch, satellite), and their rates along the motion
    sys_of = np.array([x[0] for x in sats])
    freq = np.array([nav_sat.signal_frequency_hz(x[0], SIGNALS[x[0]]) for x in sats])
    lam = C_MPS / freq
    rows = np.flatnonzero(tracked.ravel())
    e_idx, s_idx = np.divmod(rows, S)
    r_rcv = track.rcv_ecef_m[e_idx]
    v_rcv = track.rcv_vel_ecef_mps[e_idx]
    p_sat = track.pos_ecef_m[e_idx, s_idx]
    v_sat = track.vel_ecef_mps[e_idx, s_idx]
    sat_rows = np.asarray(sats, str)[s_idx]
    t_abs = epoch_gpst_unix_s + t[e_idx] - bias[e_idx]

    los = p_sat - r_rcv
    rho_b = np.linalg.norm(los, axis=1)
    u = los / rho_b[:, None]
    omega = nav_sat.OMEGA_IE_RADPS
    num = np.einsum("ij,ij->i", u, v_sat - v_rcv)
    den = 1.0 + (np.einsum("ij,ij->i", u, v_sat) - omega * (u[:, 0] * p_sat[:, 1] - u[:, 1] * p_sat[:, 0])) / C_MPS
    rho_dot = num / den

    def delays(r, p, tt):
        e2, a2 = nav_sat.elevation_azimuth(r, p)
        iono = constellation.ionosphere_m(tt, sat_rows, freq[s_idx], r, e2, a2)
        return iono, nav_sat.saastamoinen_delay_m(r, e2)

    iono_b, tropo_b = delays(r_rcv, p_sat, t_abs)
    h = 0.1        # the rates along straight-line motion over ±h: the exact derivatives to O(h²) of the models
    ip, tp = delays(r_rcv + h * v_rcv, p_sat + h * v_sat, t_abs + h)
    im, tm = delays(r_rcv - h * v_rcv, p_sat - h * v_sat, t_abs - h)
    iono_rate, tropo_rate = (ip - im) / (2 * h), (tp - tm) / (2 * h)

    M = len(rows)
    zeros = np.zeros(M)
    if errors:
        gi, gi_rate = _smooth_columns(rng("raw_iono"), t, S, s.iono_tau_s)
        gt, gt_rate = _smooth_columns(rng("raw_tropo"), t, 1, s.tropo_tau_s)
        eps_iono, eps_iono_rate = (s.iono_residual_fraction * g[e_idx, s_idx] for g in (gi, gi_rate))
        eps_tropo, eps_tropo_rate = (s.tropo_residual_fraction * g[e_idx, 0] for g in (gt, gt_rate))
        mp_unit = _gm_columns(rng("raw_multipath"), E, S, s.multipath_tau_s, dt)
        multipath = (s.multipath_sigma_m * f * section_scale * mp_unit)[e_idx, s_idx]
        multipath_l = (s.carrier_multipath_sigma_m * f * section_scale * mp_unit)[e_idx, s_idx]
        sig_pr = (s.pseudorange_sigma_m * f * section_scale)[e_idx, s_idx]
        white_pr = sig_pr * rng("raw_pseudorange_white").standard_normal((E, S))[e_idx, s_idx]
        white_rr = (s.doppler_sigma_mps * f)[e_idx, s_idx] * rng("raw_doppler_white").standard_normal((E, S))[
            e_idx, s_idx]
        white_l = (s.carrier_sigma_m * f)[e_idx, s_idx] * rng("raw_carrier_white").standard_normal((E, S))[
            e_idx, s_idx]
        eph = rng("raw_ephemeris")
        ura = np.sqrt(np.max(np.where(track.ok, track.var_m2, 0.0), axis=0))       # (S,) 0: never usable
        dr = s.ephemeris_error_scale * ura[:, None] / np.sqrt(2.0) * eph.standard_normal((S, 3))
        dclk_m = s.ephemeris_error_scale * ura / np.sqrt(2.0) * eph.standard_normal(S)
    else:
        eps_iono = eps_tropo = eps_iono_rate = eps_tropo_rate = multipath = multipath_l = white_pr = white_rr = \
            white_l = zeros
        sig_pr = zeros
        dr, dclk_m = np.zeros((S, 3)), np.zeros(S)
    rho = np.linalg.norm(p_sat + dr[s_idx] - r_rcv, axis=1)
    eph_err = rho - rho_b - dclk_m[s_idx]
    iono_true = iono_b * (1.0 + eps_iono)
    tropo_true = tropo_b * (1.0 + eps_tropo)
    isb_rows = np.array([isb[x] for x in sys_of])[s_idx]
    common = (rho + C_MPS * bias[e_idx] + isb_rows - C_MPS * track.clock_s[e_idx, s_idx] - dclk_m[s_idx]
              + tropo_true)
    pseudorange = common + iono_true + multipath + white_pr
    # the atmosphere's rate: the models' own along the motion and the rate of their error
    atmosphere_rate = (tropo_rate * (1.0 + eps_tropo) + tropo_b * eps_tropo_rate
                       - iono_rate * (1.0 + eps_iono) - iono_b * eps_iono_rate)
    range_rate = rho_dot + C_MPS * (drift[e_idx] - track.clock_drift_sps[e_idx, s_idx]) + atmosphere_rate + white_rr

    # Carrier: arcs, ambiguities, slips and half cycles, satellite by satellite in time order
    amb = np.zeros(M)
    arc_of = np.zeros(M, int)
    slip_flag = np.zeros(M, bool)
    lock = np.zeros(M)
    amb_rng, slip_rng, half_rng = rng("raw_ambiguities"), rng("raw_cycle_slips"), rng("raw_half_cycles")
    slip_prob = (s.cycle_slip_rate_per_s * dt * 10.0 ** ((s.cn0_reference_dbhz - cn0) / 10.0)) if errors else \
        np.zeros((E, S))
    slip_draw = slip_rng.random((E, S))
    slip_size = slip_rng.integers(1, 50, (E, S)) * np.where(slip_rng.random((E, S)) < 0.5, -1, 1)
    requested: dict[tuple[int, str], int] = {}
    for cs in s.cycle_slips:
        k = int(np.searchsorted(t, _windows_start(cs.relative_to, cs.at_s, motion_start_s) - 1e-9))
        requested[(k, cs.satellite)] = requested.get((k, cs.satellite), 0) + int(cs.cycles)
    slips: list[dict] = []
    row_at = -np.ones((E, S), int)
    row_at.ravel()[rows] = np.arange(M)
    arc_count = 0
    for j, sid in enumerate(sats):
        prev, n_amb, half, arc_start, lock_start = -2, 0.0, 0.0, 0.0, 0.0
        for k in np.flatnonzero(tracked[:, j]).tolist():
            i = row_at[k, j]
            if k != prev + 1:                               # a new arc: new ambiguity, maybe a half cycle
                arc_count += 1
                n_amb = float(amb_rng.integers(-1_000_000, 1_000_001))
                half = 0.5 if half_rng.random() < 0.5 else 0.0
                arc_start = lock_start = t[k]
                slip_flag[i] = True
            else:
                cycles = int(slip_size[k, j]) if slip_draw[k, j] < slip_prob[k, j] else 0
                if cycles:
                    slips.append(dict(t_s=float(t[k]), sat=sid, cycles=cycles, requested=False))
                asked = requested.pop((k, sid), 0)
                if asked:
                    slips.append(dict(t_s=float(t[k]), sat=sid, cycles=asked, requested=True))
                    cycles += asked
                if cycles:
                    n_amb += cycles
                    slip_flag[i] = True
                    lock_start = t[k]
            unresolved = t[k] - arc_start < s.half_cycle_s - 1e-9     # flagged, whether a half cycle is there
            slip_flag[i] |= unresolved
            amb[i] = n_amb + (half if unresolved else 0.0)
            arc_of[i] = arc_count
            lock[i] = t[k] - lock_start
            prev = k
    for (k, sid) in requested:
        when = t[min(k, E - 1)]
        raise ConfigError(f"satellite {sid} is not tracked at {when:.3f} s on the run clock, or its arc begins "
                          "there: no carrier to slip", key_path="raw_gnss.cycle_slips")
    carrier = common - iono_true + lam[s_idx] * amb + multipath_l + white_l

    # Rows in time order, satellites in constellation order within an epoch (rows already are), then the
    # satellite side exactly as a reader computes it.
    t_rows = epoch_gpst_unix_s + t[e_idx]
    obs, _, kept = observations_with_satellites(
        constellation, t_s=t_rows, sat=sat_rows, signal=np.array([SIGNALS[x[0]] for x in sat_rows]),
        pseudorange_m=pseudorange, range_rate_mps=range_rate, carrier_m=carrier, wavelength_m=lam[s_idx],
        cn0_dbhz=cn0[e_idx, s_idx], lock_s=lock, slip=slip_flag, rcv_ecef_m=r_rcv,
        rcv_clock_s=bias[e_idx], source=source)
    if not kept.all():
        raise ConfigError(f"{int((~kept).sum())} simulated rows lost their ephemeris (run outside the "
                          "constellation's validity?)", key_path="sky.sky_anchor_s")
    truth_out = RawGnssTruth(t, bias, drift, steps, isb, r_rcv, v_rcv, rho, rho_dot, atmosphere_rate,
                             iono_true - iono_b,
                             tropo_true - tropo_b, multipath, white_pr, sig_pr, eph_err, amb, arc_of, slips, tracked,
                             sats, vis.section)
    return obs, truth_out


__all__ = ["RawGnssSettings", "ReceiverClockSettings", "ClockJump", "CycleSlip", "RawGnssTruth",
           "SkyTrack", "SIGNALS", "receiver_clock", "cn0_dbhz", "sigma_factor", "sky_track", "visibility",
           "synthesize_raw", "satellites_for"]
