"""Raw GNSS, tightly coupled: the pseudorange, range-rate (Doppler) and carrier-difference model that both solver
families share.

One row per satellite and epoch (the best-ranked signal of each satellite,
:func:`skinav_graph.nav.satellites.choose_signals`: L1 band first), corrected for the satellite clock (relativity
and group delay included), the broadcast ionosphere and the troposphere at the reader
(:class:`skinav_graph.data.observations.GnssObservations`):

    ρ_c = |r_sat − r_ant| + b + isb_s + ε_ρ          (m; r_sat in the ECEF frame at reception)
    ρ̇_c = u · (v_sat − v_ant) + d + ε_ρ̇               (m/s; u the unit line of sight, antenna to satellite)

(ε_ρ holding a slowly varying error per satellite — orbit and clock, the broadcast ionosphere's residual, long
multipath — as a Gauss–Markov state of ``satellite_bias_sigma_m`` and ``satellite_bias_tau_s``: averaging epochs
does not shrink it, so the σ of a position from few satellites stays honest), with the antenna
r_ant = r + R_nb·a (the lever arm a) and v_ant = v + R_nb (ω × a), the receiver clock as a
two-state process in metres — bias b, drift d: ḃ = d + w_b, ḋ = w_d (densities ``clock_bias_noise_m_rtsec``,
``clock_drift_noise_mps_rtsec``) — and a constant inter-system bias isb_s of every constellation against the
first one (:attr:`RawGnssModel.systems`). Where receiver fixes of another source are used as measurements too
(an RTK solution relative to a base whose coordinates were approximate, as on the shared walk), their frame may
differ from the absolute frame of the pseudoranges by metres: a constant offset o (n frame) is then estimated,
r_abs = r_fix_frame + o (``frame_offset``), or the pseudoranges are left out.

The carrier enters time-differenced between consecutive used epochs of one unbroken arc (``carrier_delta_m``,
the later row; ``carrier_prev_row`` the earlier):

    Δφ_c = |r_sat − r_ant| − |r_sat' − r_ant'| + b − b' + ε_Δφ       (m; primed: the previous epoch)

Why the time difference and not a float ambiguity per arc: the ambiguity cancels, so an arc of two epochs pays,
while a float ambiguity needs a long unbroken arc to converge — and on a slope or in a forest, where tight
coupling matters, arcs are short and slips frequent. It measures the change of range to millimetres (a velocity
~10× the Doppler's precision); ``var_cp_m2`` = (σ_φ² of both epochs, with the elevation and C/N0 factors) + (the
atmosphere's unmodelled change ``carrier_drift_sigma_mps`` × Δt)².

Noise: σ_ρ² = a² (1 + 1/sin² E) · 10^((45 − C/N0)/10) (the C/N0 factor when ``cn0_weighting``, only below 45
dB-Hz) + the broadcast orbit and clock variance + the broadcast models' residual, (0.3 iono)² + (0.1 tropo)²;
σ_ρ̇ = ``range_rate_sigma_mps`` with the same elevation and C/N0 factors, white. Multipath and the ionosphere's
residual are correlated over seconds: with ``correlation_s`` = τ > 0 the pseudorange variances are multiplied by (1 + ρ)/(1 − ρ),
ρ = exp(−Δt/τ) at the epoch interval Δt — the white-noise variance that carries the same information over many
epochs, so that the σ stays honest where a filter would otherwise average a bias down.

Receiver clock jumps (receivers that keep their clock within a millisecond of GPS time step it by 1 ms, 300 km
of pseudorange) are found before solving in the single-point clock series and taken out of the pseudoranges
(whole milliseconds where the step is one, else the step as estimated), counted in :attr:`RawGnssModel.clock_jumps`.
A carrier difference needs no loss-of-lock or half-cycle flag and no invalid carrier between its epochs; a slip the
receiver did not flag is screened on the epoch's residuals with their median (the clock increment) taken out and
then gated. The gate is the one rule of every measurement: a satellite whose 1-dof NIS exceeds the χ² quantile of
``model.gnss.gate_probability`` is rejected at that epoch (a multipath burst, a wrong ephemeris).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core.errors import DataError
from ..data.observations import GnssObservations
from ..nav.chi2 import chi2_quantile
from ..nav.earth import LocalFrame
from ..nav.satellites import C_MPS, choose_signals, single_point_solution
from .raw_gnss_settings import RawGnssModelSettings

MS_M = C_MPS * 1e-3          # one millisecond of clock, in metres
# the carrier is time-differenced only between epochs this close: both solvers treat the antenna's motion in between
# as the IMU's (the EKF its velocity error as constant over the interval)
MAX_CARRIER_GAP_S = 2.5


@dataclass(frozen=True, eq=False)
class RawGnssModel:
    """The raw measurements a run's solvers use, their noise, the receiver clock model and the gates.

    Rows (M) are one satellite at one used epoch, grouped by epoch (``epoch_start``/``epoch_stop`` into the rows
    of each of the E epochs at ``t_s``). ``system_index`` numbers each row's constellation in ``systems`` (0 is
    the clock's reference; the others carry an inter-system bias)."""

    settings: RawGnssModelSettings
    t_s: np.ndarray                  # (E,) epochs used, GPST Unix s (the run's clock)
    epoch_start: np.ndarray          # (E,)
    epoch_stop: np.ndarray           # (E,)
    sat: np.ndarray                  # (M,) satellite ids
    sat_index: np.ndarray            # (M,) index of each row's satellite in ``satellites``
    satellites: tuple[str, ...]      # every satellite used, sorted
    system_index: np.ndarray         # (M,)
    pseudorange_m: np.ndarray        # (M,) corrected, clock jumps taken out; NaN where not used
    range_rate_mps: np.ndarray       # (M,) corrected; NaN where not used
    carrier_delta_m: np.ndarray      # (M,) corrected carrier minus the same arc's at the previous epoch; NaN: none
    carrier_prev_row: np.ndarray     # (M,) the row of that previous epoch (−1: none)
    var_pr_m2: np.ndarray            # (M,)
    var_rr_m2ps2: np.ndarray         # (M,)
    var_cp_m2: np.ndarray            # (M,) of the carrier's time difference
    sat_pos_ecef_m: np.ndarray       # (M, 3)
    sat_vel_ecef_mps: np.ndarray     # (M, 3)
    elevation_rad: np.ndarray        # (M,)
    systems: tuple[str, ...]
    clock_bias0_m: float             # single-point clock (reference system) at the first epoch
    clock_drift0_mps: float
    isb0_m: np.ndarray               # (S-1,) single-point inter-system biases
    clock_jumps: tuple[tuple[float, float], ...]   # (time, step in m) taken out of the pseudoranges
    frame: LocalFrame
    lever_arm_b_m: np.ndarray
    gate_pr: float
    gate_rr: float
    gate_cp: float
    estimate_frame_offset: bool
    use_pseudorange: bool
    counts: dict

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def n_isb(self) -> int:
        return len(self.systems) - 1

    def rows(self, e: int) -> range:
        return range(int(self.epoch_start[e]), int(self.epoch_stop[e]))

    @cached_property
    def epoch_of_row(self) -> np.ndarray:
        """(M,) the epoch of each row."""
        return np.repeat(np.arange(len(self.t_s)), self.epoch_stop - self.epoch_start)

    @cached_property
    def carrier_prev_epoch(self) -> np.ndarray:
        """(M,) the epoch of each row's carrier difference began at (−1: none)."""
        prev = self.carrier_prev_row
        return np.where(prev >= 0, self.epoch_of_row[np.maximum(prev, 0)], -1)

    def satellites_per_epoch(self) -> np.ndarray:
        return (self.epoch_stop - self.epoch_start).astype(int)

    def clock_process(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Q) of (b, d) over ``dt_s``: the two-state clock, exact."""
        qb, qd = self.settings.clock_bias_noise_m_rtsec ** 2, self.settings.clock_drift_noise_mps_rtsec ** 2
        dt = abs(dt_s)
        Phi = np.array([[1.0, dt_s], [0.0, 1.0]])
        Q = np.array([[qb * dt + qd * dt ** 3 / 3.0, qd * dt ** 2 / 2.0], [qd * dt ** 2 / 2.0, qd * dt]])
        return Phi, Q

    def predict_carrier_delta(self, rows, r_ant_ecef: np.ndarray, r_ant_prev_ecef: np.ndarray):
        """(change of geometric range from the previous epoch to this one (m), lines of sight at this epoch and at
        the previous one) of ``rows``, the antenna at ``r_ant_ecef`` now and ``r_ant_prev_ecef`` then."""
        prev = self.carrier_prev_row[rows]
        rng, u, _ = self.predict(rows, r_ant_ecef)
        rng_p, u_p, _ = self.predict(prev, r_ant_prev_ecef)
        return rng - rng_p, u, u_p

    def predict(self, rows, r_ant_ecef: np.ndarray, v_ant_ecef: np.ndarray | None = None):
        """Geometric range (m), line of sight (unit, antenna to satellite, ECEF) and range rate u·(v_sat − v_ant)
        of ``rows`` at an antenna position (and velocity)."""
        d = self.sat_pos_ecef_m[rows] - r_ant_ecef
        rng = np.sqrt(np.einsum("ij,ij->i", d, d))
        u = d / rng[:, None]
        rr = None
        if v_ant_ecef is not None:
            rr = np.einsum("ij,ij->i", u, self.sat_vel_ecef_mps[rows] - v_ant_ecef)
        return rng, u, rr



def raw_gnss_model(obs: GnssObservations, frame: LocalFrame, lever_arm_b_m, settings: RawGnssModelSettings,
                   gate_probability: float, fixes_used: bool, t0_s: float = -math.inf,
                   t1_s: float = math.inf, epoch_gpst_unix_s: float = 0.0) -> RawGnssModel:
    """The model of ``obs`` (times GPST Unix s) for one run: the epochs within [t0_s, t1_s] (GPST Unix s), on the
    run's clock (time − ``epoch_gpst_unix_s``)."""
    s = settings
    sel = (np.isin(obs.system, s.systems) & np.isfinite(obs.pseudorange_m) & np.isfinite(obs.sat_var_m2)
           & (obs.t_s >= t0_s) & (obs.t_s <= t1_s))
    el = obs.elevation_rad
    sel &= np.isfinite(el) & (el >= math.radians(s.elevation_mask_deg))
    sel &= ~(obs.cn0_dbhz < s.cn0_mask_dbhz)
    rank = choose_signals(obs.system, obs.signal)
    sel &= rank < 999
    idx = np.flatnonzero(sel)
    if idx.size == 0:
        raise DataError(f"{obs.source or 'raw GNSS'}: no pseudorange left after the elevation mask "
                        f"({s.elevation_mask_deg}°), C/N0 mask ({s.cn0_mask_dbhz} dB-Hz) and systems "
                        f"{list(s.systems)}")
    # one row per satellite and epoch: the best-ranked signal
    order = np.lexsort((rank[idx], obs.sat[idx], obs.t_s[idx]))
    idx = idx[order]
    keep = np.ones(idx.size, bool)
    keep[1:] = (obs.sat[idx][1:] != obs.sat[idx][:-1]) | (obs.t_s[idx][1:] != obs.t_s[idx][:-1])
    idx = idx[keep]
    t_rows = obs.t_s[idx]
    # decimation: epochs at most max_rate_hz
    t_ep_all = np.unique(t_rows)
    if s.max_rate_hz > 0 and len(t_ep_all) > 1:
        keep_ep, last = [], -math.inf
        for t in t_ep_all:
            if t - last >= 1.0 / s.max_rate_hz - 1e-6:
                keep_ep.append(t)
                last = t
        idx = idx[np.isin(t_rows, keep_ep)]
        t_rows = obs.t_s[idx]
    sub_rows = np.sort(idx)                                    # sub's rows in obs
    sub = obs.select(sub_rows)                                 # rows in the same (time, sat) order
    systems = tuple(x for x in s.systems if (sub.system == x).any())
    spp = single_point_solution(sub, systems=systems, elevation_mask_deg=s.elevation_mask_deg)
    t_ep, start, stop = sub.epochs()
    ok = spp.ok & np.isfinite(spp.clock_m[:, 0])
    if ok.sum() < 2:
        raise DataError(f"{obs.source or 'raw GNSS'}: fewer than 2 epochs with a single-point fix "
                        f"({int(ok.sum())} of {len(t_ep)}): too few satellites to initialise the receiver clock")
    # clock jumps, from the reference system's single-point clock
    b, dft = spp.clock_m[:, 0], spp.clock_drift_mps
    jumps, shift = [], np.zeros(len(t_ep))
    good = np.flatnonzero(ok)
    for a, c in zip(good[:-1], good[1:]):
        dt = t_ep[c] - t_ep[a]
        drift = np.nanmean([dft[a], dft[c]]) if np.isfinite([dft[a], dft[c]]).any() else 0.0
        step = (b[c] - b[a]) - drift * dt
        if abs(step) > s.clock_jump_m:
            k = round(step / MS_M)
            size = k * MS_M if k != 0 and abs(step - k * MS_M) < s.clock_jump_m else step
            jumps.append((float(t_ep[c] - epoch_gpst_unix_s), float(size)))
            shift[c:] += size
    shift_rows = np.repeat(shift, stop - start)
    pr = sub.corrected_pseudorange_m - shift_rows
    rr = sub.corrected_range_rate_mps if s.use_range_rate else np.full(len(sub), np.nan)
    # noise
    sin_e = np.sin(sub.elevation_rad)
    elev_factor = 1.0 + 1.0 / np.maximum(sin_e, 0.05) ** 2
    w = np.ones(len(sub))
    if s.cn0_weighting:
        w = np.where(np.isfinite(sub.cn0_dbhz), 10.0 ** (np.maximum(45.0 - sub.cn0_dbhz, 0.0) / 10.0), 1.0)
    dt_ep = float(np.median(np.diff(t_ep))) if len(t_ep) > 1 else 1.0
    infl = 1.0
    if s.correlation_s > 0:
        rho = math.exp(-dt_ep / s.correlation_s)
        infl = (1.0 + rho) / (1.0 - rho)
    var_pr = (s.pseudorange_sigma_m ** 2 * elev_factor * w + sub.sat_var_m2 + (0.3 * sub.iono_m) ** 2
              + (0.1 * sub.tropo_m) ** 2) * infl
    var_rr = s.range_rate_sigma_mps ** 2 * elev_factor * w     # white: no multipath correlation to speak of
    cp_delta, cp_prev, var_cp = _carrier_deltas(obs, sub, sub_rows, start, stop, shift_rows,
                                                s.carrier_sigma_m ** 2 * elev_factor * w, s.use_carrier,
                                                s.carrier_drift_sigma_mps)
    first = int(good[0])
    isb0 = np.array([np.nan_to_num(spp.clock_m[first, k] - b[first]) for k in range(1, len(systems))])
    estimate_offset = fixes_used and s.frame_offset in ("auto", "estimate")
    use_pr = not (fixes_used and s.frame_offset == "leave_out")
    sys_index = np.array([systems.index(x) for x in sub.system.tolist()], int)
    satellites = tuple(sorted(set(sub.sat.tolist())))
    sat_index = np.searchsorted(np.array(satellites), sub.sat)
    counts = {"epochs": int(len(t_ep)), "rows": int(len(sub)), "clock_jumps": len(jumps),
              "carrier_deltas": int(np.isfinite(cp_delta).sum()),
              "satellites": int(len(set(sub.sat.tolist()))), "epochs_read": int(len(np.unique(obs.t_s)))}
    return RawGnssModel(
        settings=s, t_s=np.asarray(t_ep, float) - epoch_gpst_unix_s, epoch_start=start, epoch_stop=stop, sat=sub.sat,
        sat_index=sat_index, satellites=satellites,
        system_index=sys_index, pseudorange_m=pr if use_pr else np.full(len(sub), np.nan), range_rate_mps=rr,
        carrier_delta_m=cp_delta, carrier_prev_row=cp_prev, var_cp_m2=var_cp,
        var_pr_m2=var_pr, var_rr_m2ps2=var_rr, sat_pos_ecef_m=sub.sat_pos_ecef_m, sat_vel_ecef_mps=sub.sat_vel_ecef_mps,
        elevation_rad=sub.elevation_rad, systems=systems, clock_bias0_m=float(b[first] - shift[first]),
        clock_drift0_mps=float(np.nan_to_num(dft[first])), isb0_m=isb0, clock_jumps=tuple(jumps), frame=frame,
        lever_arm_b_m=np.asarray(lever_arm_b_m, float), gate_pr=chi2_quantile(gate_probability, 1),
        gate_rr=chi2_quantile(gate_probability, 1), gate_cp=chi2_quantile(gate_probability, 1),
        estimate_frame_offset=estimate_offset, use_pseudorange=use_pr,
        counts=counts)


def _carrier_deltas(obs: GnssObservations, sub: GnssObservations, sub_rows: np.ndarray, start: np.ndarray,
                    stop: np.ndarray, shift_rows: np.ndarray, var_rows: np.ndarray, use: bool,
                    drift_sigma_mps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Δφ (M,), the previous row (M,), var Δφ (M,)) of the rows of ``sub`` whose satellite was tracked on the same
    signal at the previous epoch of ``sub`` with an unbroken carrier: no loss-of-lock or half-cycle flag and no
    invalid carrier on any epoch of ``obs`` in between (epochs the decimation dropped included), and a lock time,
    where known, covering the interval. The clock jumps taken out of the pseudoranges are taken out of the
    carrier too (receivers step both). Neither row may carry a flag: a half cycle unresolved at the earlier one
    is taken out by the receiver once resolved."""
    M = len(sub)
    delta, prev, var = np.full(M, np.nan), np.full(M, -1, np.int64), np.full(M, np.nan)
    if not use or len(start) < 2:
        return delta, prev, var
    carrier = sub.corrected_carrier_m - shift_rows
    # breaks of each (satellite, signal) sequence of the full record, counted cumulatively in its time order
    order = np.lexsort((obs.t_s, obs.signal, obs.sat))
    pos = np.empty(len(obs), np.int64)
    pos[order] = np.arange(len(obs))
    broken = (obs.slip | ~np.isfinite(obs.carrier_m))[order]
    cum = np.cumsum(broken)
    t = sub.t_s
    for e in range(1, len(start)):
        a0, a1, b0, b1 = start[e - 1], stop[e - 1], start[e], stop[e]
        dt = t[b0] - t[a0]
        if dt > MAX_CARRIER_GAP_S:
            continue
        before = {(sub.sat[i], sub.signal[i]): i for i in range(a0, a1)}
        for i in range(b0, b1):
            j = before.get((sub.sat[i], sub.signal[i]))
            if j is None or not (math.isfinite(carrier[i]) and math.isfinite(carrier[j])):
                continue
            oi, oj = sub_rows[i], sub_rows[j]
            if cum[pos[oi]] - cum[pos[oj]] > 0 or obs.slip[oj]:    # a flag then: maybe a half cycle since resolved
                continue
            if math.isfinite(sub.lock_s[i]) and sub.lock_s[i] < dt - 1e-3:
                continue
            delta[i], prev[i] = carrier[i] - carrier[j], j
            var[i] = var_rows[i] + var_rows[j] + (drift_sigma_mps * dt) ** 2
    return delta, prev, var
