"""Splitting a day-long GNSS track into descents, lift rides, walking and standing (pure core: no I/O).

:func:`segment_track` takes the epochs of a track (time, position in a local NED frame, optionally the
receiver's Doppler speed and an IMU activity measure per epoch) and returns labelled segments that cover it.

How (every number is a :class:`SegmentSettings` field, with its physical reason in the field's doc):

1. Rates over a sliding window (``window_s``, centred): the height rate is the least-squares slope of the
   heights in the window, which averages phone-grade metre noise away (3 m of white height noise gives
   ~0.1 m/s over 20 s); the speed is the receiver's Doppler speed where given, else the path length of the
   chord between the positions half a span before and after (``smooth_s`` for each epoch, the window for its
   mean), which averages the noise and shortens only the weave of the turns; the spread of the speed over the
   window measures how steady the motion is.
2. Each epoch gets a label: *descent* (moving fast and losing height), *lift* (climbing at a steady speed in the
   range of ski lifts), *standing* (nearly no speed and, with an IMU, nearly no activity), *walking* (slow),
   or *other* (e.g. skating on a flat).
3. Hysteresis: label runs shorter than ``min_segment_s`` join a neighbour; descents and lift rides that are
   too short or change too little height are demoted; descents separated by a short pause without a lift ride
   in between (a fall, waiting for a friend) are one descent; *other* joins its longer neighbour.
4. The edges of each descent and lift ride move to where the speed crosses ``descent_edge_speed_mps``
   (push-off and stop), sharper than the window's edges; what that leaves too short joins a neighbour.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.errors import DataError
from ...core.settings import setting

DESCENT, LIFT, WALKING, STANDING, OTHER = "descent", "lift", "walking", "standing", "other"
KINDS = (DESCENT, LIFT, WALKING, STANDING)


@dataclass(frozen=True)
class SegmentSettings:
    window_s: float = setting(20.0, unit="s", range=(4.0, 300.0),
                              doc="window over which height rate, speed and its steadiness are measured (centred); "
                                  "20 s turn 3 m of phone height noise into ~0.1 m/s of height-rate noise")
    smooth_s: float = setting(5.0, unit="s", range=(0.0, 60.0),
                              doc="without the receiver's speed: the speed of each epoch is the chord over this "
                                  "span (metres of noise would add length to a path)")
    descent_min_speed_mps: float = setting(2.5, unit="m/s", range=(0.5, 30.0),
                                           doc="a descent moves at least this fast (snow-plough beginners 3-5 m/s, "
                                               "racers 15-35 m/s; walking stays below 2)")
    descent_min_sink_mps: float = setting(0.3, unit="m/s", range=(0.0, 10.0),
                                          doc="... and loses height at least this fast (a 10° slope at 3 m/s loses "
                                              "0.5 m/s; lifts climb, walks stay level)")
    descent_min_duration_s: float = setting(20.0, unit="s", range=(0.0, 3600.0),
                                            doc="shorter descents are not runs (a slide down to the lift)")
    descent_min_drop_m: float = setting(15.0, unit="m", range=(0.0, 5000.0),
                                        doc="descents that lose less height are not runs")
    descent_edge_speed_mps: float = setting(1.5, unit="m/s", range=(0.1, 10.0),
                                            doc="a descent or lift ride starts and ends where the speed crosses this (push-off, "
                                                "stop; above a slow walk), within half a window of the windowed edge")
    descent_merge_gap_s: float = setting(60.0, unit="s", range=(0.0, 3600.0),
                                         doc="pauses inside a run shorter than this (a fall, waiting) do not split it, "
                                             "unless a lift ride lies between")
    lift_min_climb_mps: float = setting(0.3, unit="m/s", range=(0.0, 10.0),
                                        doc="a lift climbs at least this fast (chairlifts 1-2.5 m/s, T-bars 0.5-1.5 m/s)")
    lift_min_speed_mps: float = setting(1.5, unit="m/s", range=(0.1, 20.0),
                                        doc="lifts move at least this fast along the cable (fixed-grip chairs "
                                            "2-2.5 m/s, T-bars 2.5-3.5 m/s) ...")
    lift_max_speed_mps: float = setting(7.0, unit="m/s", range=(0.5, 30.0),
                                        doc="... and at most this fast (detachable chairs and gondolas 5-6 m/s)")
    lift_speed_spread_mps: float = setting(1.0, unit="m/s", range=(0.0, 20.0),
                                           doc="a lift ride is steady: the speed's standard deviation over the window "
                                               "stays below this (skiing and walking vary more)")
    lift_merge_gap_s: float = setting(90.0, unit="s", range=(0.0, 3600.0),
                                      doc="a lift that stops or crawls for less than this (a stopped chair, the flat "
                                          "top and bottom) is one ride, unless a descent lies between")
    lift_min_duration_s: float = setting(30.0, unit="s", range=(0.0, 7200.0),
                                        doc="shorter climbs are not lift rides (rope tows and carpets ride 30-60 s; a "
                                            "walk never climbs 0.3 m/s for that long)")
    lift_min_climb_m: float = setting(10.0, unit="m", range=(0.0, 5000.0), doc="climbs of less height are not lift rides")
    standing_max_speed_mps: float = setting(0.5, unit="m/s", range=(0.0, 5.0),
                                            doc="below this speed the skier stands (phone Doppler noise 0.1-0.3 m/s)")
    standing_max_activity_mps2: float = setting(0.5, unit="m/s²", range=(0.0, 50.0),
                                                doc="with an IMU: standing also needs the spread of the specific force "
                                                    "below this (walking shakes it by 1-3 m/s²)")
    walking_max_speed_mps: float = setting(2.5, unit="m/s", range=(0.1, 10.0),
                                           doc="slower motion that is neither a descent nor a lift ride is walking")
    min_segment_s: float = setting(10.0, unit="s", range=(0.0, 600.0),
                                   doc="label runs shorter than this join a neighbour (hysteresis)")


@dataclass(frozen=True)
class Segment:
    """Epochs ``[i0, i1)`` of the track, from ``start_s`` to ``end_s`` (the times of epochs i0 and i1 − 1)."""

    kind: str
    i0: int
    i1: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True, eq=False)
class TrackRates:
    """Windowed rates per epoch: height rate (up positive), speed, its spread."""

    height_rate_mps: np.ndarray
    speed_mps: np.ndarray
    speed_spread_mps: np.ndarray
    speed_short_mps: np.ndarray      # speed over ~3 s, for the edges


def _window_bounds(t: np.ndarray, half_s: float) -> tuple[np.ndarray, np.ndarray]:
    return np.searchsorted(t, t - half_s, "left"), np.searchsorted(t, t + half_s, "right")


def _window_mean(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(x)])
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def track_rates(t_s: np.ndarray, pos_n: np.ndarray, settings: SegmentSettings,
                speed_mps: np.ndarray | None = None) -> TrackRates:
    t = np.asarray(t_s, float)
    p = np.asarray(pos_n, float)
    lo, hi = _window_bounds(t, settings.window_s / 2)
    # height rate: least-squares slope in each window (times centred on the first epoch for precision)
    tc, h = t - t[0], -p[:, 2]
    n = (hi - lo).astype(float)
    st, sh = _window_mean(tc, lo, hi) * n, _window_mean(h, lo, hi) * n
    stt, sth = _window_mean(tc * tc, lo, hi) * n, _window_mean(tc * h, lo, hi) * n
    den = n * stt - st * st
    rate = np.where(den > 1e-9, (n * sth - st * sh) / np.where(den > 1e-9, den, 1.0), 0.0)
    if speed_mps is not None and np.isfinite(speed_mps).all():
        v = np.asarray(speed_mps, float)
        vm = _window_mean(v, lo, hi)
        slo, shi = _window_bounds(t, 1.5)
        v_short = _window_mean(v, slo, shi)
    else:   # chords of the raw positions: over smooth_s per epoch, over the window for its mean speed
        v_short = _chord_speed(t, p[:, :2], max(settings.smooth_s, 2.0))
        vm = _chord_speed(t, p[:, :2], settings.window_s)
        v = v_short
    spread = np.sqrt(np.maximum(_window_mean(v * v, lo, hi) - _window_mean(v, lo, hi) ** 2, 0.0))
    return TrackRates(rate, vm, spread, v_short)


def _chord_speed(t: np.ndarray, p: np.ndarray, span_s: float) -> np.ndarray:
    """Horizontal distance between the epochs span_s/2 before and after, over their time apart: a chord
    averages metre noise down (~2.8 sigma / span) and shortens only the weave of turns (cos of their swing)."""
    lo, hi = _window_bounds(t, span_s / 2)
    hi = np.maximum(hi - 1, lo)
    dt = t[hi] - t[lo]
    return np.where(dt > 0, np.linalg.norm(p[hi] - p[lo], axis=1) / np.where(dt > 0, dt, 1.0), 0.0)


def _runs(labels: list[str]) -> list[list]:
    """[[label, i0, i1], ...] of consecutive equal labels."""
    out: list[list] = []
    for i, lab in enumerate(labels):
        if out and out[-1][0] == lab:
            out[-1][2] = i + 1
        else:
            out.append([lab, i, i + 1])
    return out


def _merge_equal(runs: list[list]) -> list[list]:
    out: list[list] = []
    for r in runs:
        if out and out[-1][0] == r[0]:
            out[-1][2] = r[2]
        else:
            out.append(list(r))
    return out


def _absorb(runs: list[list], k: int, t: np.ndarray) -> None:
    """Give run k to its longer neighbour (in place)."""
    dur = lambda r: t[r[2] - 1] - t[r[1]]
    left = runs[k - 1] if k > 0 else None
    right = runs[k + 1] if k + 1 < len(runs) else None
    target = left if right is None or (left is not None and dur(left) >= dur(right)) else right
    if target is not None:
        runs[k][0] = target[0]


def segment_track(t_s: np.ndarray, pos_n: np.ndarray, settings: SegmentSettings | None = None, *,
                  speed_mps: np.ndarray | None = None, activity_mps2: np.ndarray | None = None
                  ) -> list[Segment]:
    """Labelled segments covering the track. ``pos_n`` (N, 3) NED metres in any local frame; ``speed_mps``
    the receiver's speed (else derived from the positions); ``activity_mps2`` the spread of the IMU specific
    force around each epoch (optional)."""
    s = settings or SegmentSettings()
    t = np.asarray(t_s, float)
    p = np.asarray(pos_n, float)
    if t.ndim != 1 or p.shape != (len(t), 3):
        raise DataError(f"segment_track: expected t_s (N,) and pos_n (N, 3), got {t.shape} and {p.shape}")
    if len(t) < 3:
        raise DataError(f"segment_track: a track needs at least 3 epochs, got {len(t)}")
    if not (np.isfinite(t).all() and np.isfinite(p).all()):
        raise DataError("segment_track: non-finite time or position")
    if (np.diff(t) <= 0).any():
        raise DataError("segment_track: times must increase strictly")
    r = track_rates(t, p, s, speed_mps)
    v, sink, climb = r.speed_mps, -r.height_rate_mps, r.height_rate_mps
    quiet = np.ones(len(t), bool) if activity_mps2 is None else np.asarray(activity_mps2) <= s.standing_max_activity_mps2
    lab = np.full(len(t), OTHER, dtype=object)
    lab[v <= s.walking_max_speed_mps] = WALKING
    lab[(v <= s.standing_max_speed_mps) & quiet] = STANDING
    lab[(climb >= s.lift_min_climb_mps) & (v >= s.lift_min_speed_mps) & (v <= s.lift_max_speed_mps)
        & (r.speed_spread_mps <= s.lift_speed_spread_mps)] = LIFT
    lab[(sink >= s.descent_min_sink_mps) & (v >= s.descent_min_speed_mps)] = DESCENT
    runs = _runs(list(lab))

    dur = lambda x: t[x[2] - 1] - t[x[1]]
    dh = lambda x: -(p[x[2] - 1, 2] - p[x[1], 2])       # height gained over the run
    # hysteresis: short label runs join a neighbour, shortest first
    while len(runs) > 1:
        k = min(range(len(runs)), key=lambda i: dur(runs[i]))
        if dur(runs[k]) >= s.min_segment_s:
            break
        _absorb(runs, k, t)
        runs = _merge_equal(runs)
    # descents with pauses but no lift ride between them are one descent; a lift that stops or slows
    # for a while is one ride
    for kind, gap in ((DESCENT, s.descent_merge_gap_s), (LIFT, s.lift_merge_gap_s)):
        for k in range(1, len(runs) - 1):
            if (runs[k][0] not in (DESCENT, LIFT) and runs[k - 1][0] == kind and runs[k + 1][0] == kind
                    and dur(runs[k]) <= gap):
                runs[k][0] = kind
        runs = _merge_equal(runs)
    # too short or too flat: not a run / not a lift ride
    for x in runs:
        if x[0] == DESCENT and (dur(x) < s.descent_min_duration_s or -dh(x) < s.descent_min_drop_m):
            x[0] = OTHER
        elif x[0] == LIFT and (dur(x) < s.lift_min_duration_s or dh(x) < s.lift_min_climb_m):
            x[0] = OTHER
    runs = _merge_equal(runs)
    for k in range(len(runs)):
        if runs[k][0] == OTHER:
            fast = float(np.median(v[runs[k][1]:runs[k][2]])) > s.walking_max_speed_mps
            nb = [runs[j][0] for j in (k - 1, k + 1) if 0 <= j < len(runs) and runs[j][0] != OTHER]
            if nb:
                _absorb(runs, k, t)
                if runs[k][0] == OTHER:
                    runs[k][0] = nb[0]
            else:
                runs[k][0] = WALKING if not fast else DESCENT
    runs = _merge_equal(runs)
    if any(x[0] == OTHER for x in runs):       # chains of 'other': walking, or a neighbour's label
        for x in runs:
            if x[0] == OTHER:
                x[0] = WALKING
        runs = _merge_equal(runs)
    _sharpen_edges(runs, r.speed_short_mps, s.descent_edge_speed_mps, t, s.window_s / 2)
    while True:       # what the sharper edges left too short joins a neighbour (descents and lifts stay)
        short = [k for k, x in enumerate(runs) if x[0] not in (DESCENT, LIFT) and x[2] > x[1] and dur(x) < s.min_segment_s
                 and len(runs) > 1]
        runs = [x for x in runs if x[2] > x[1]]
        if not short:
            break
        k = short[0]
        if k < len(runs):
            nb = [runs[j] for j in (k - 1, k + 1) if 0 <= j < len(runs)]
            quiet_nb = [x for x in nb if x[0] not in (DESCENT, LIFT)]
            if quiet_nb:
                runs[k][0] = quiet_nb[0][0]
            elif k > 0:                       # between a lift and a descent: the earlier one keeps the epochs
                runs[k - 1][2] = runs[k][2]
                runs[k][2] = runs[k][1]
        runs = _merge_equal([x for x in runs if x[2] > x[1]])
    return [Segment(x[0], x[1], x[2], float(t[x[1]]), float(t[x[2] - 1])) for x in runs if x[2] > x[1]]


def _sharpen_edges(runs: list[list], v: np.ndarray, edge: float, t: np.ndarray, reach_s: float) -> None:
    """Move descent and lift edges to the speed crossings of ``edge`` (in place): from an epoch ``reach_s``
    inside the labelled edge, outwards to the first two epochs in a row below ``edge`` (one noisy epoch is no
    stop), at most ``reach_s`` beyond the labelled edge (the window blurs edges by half its length)."""
    slow = lambda j: v[j] < edge
    for k, x in enumerate(runs):
        if x[0] not in (DESCENT, LIFT):
            continue
        lo_lim = runs[k - 1][1] + 1 if k > 0 else 0
        hi_lim = runs[k + 1][2] - 1 if k + 1 < len(runs) else len(t)
        lo = max(lo_lim, int(np.searchsorted(t, t[x[1]] - reach_s)))
        hi = min(hi_lim, int(np.searchsorted(t, t[x[2] - 1] + reach_s, "right")))
        inner0 = min(int(np.searchsorted(t, t[x[1]] + reach_s)), x[2] - 1)
        inner1 = max(int(np.searchsorted(t, t[x[2] - 1] - reach_s, "right")) - 1, inner0)
        j = inner0
        while j > lo and not (slow(j - 1) and (j - 2 < lo or slow(j - 2))):
            j -= 1
        i0 = j
        j = inner1
        while j < hi - 1 and not (slow(j + 1) and (j + 2 >= hi or slow(j + 2))):
            j += 1
        i1 = j + 1
        if k > 0:
            runs[k - 1][2] = i0
        if k + 1 < len(runs):
            runs[k + 1][1] = i1
        x[1], x[2] = i0, i1


def descents(segments: list[Segment]) -> list[Segment]:
    return [s for s in segments if s.kind == DESCENT]


__all__ = ["SegmentSettings", "Segment", "segment_track", "track_rates", "descents", "KINDS",
           "DESCENT", "LIFT", "WALKING", "STANDING"]
