"""The ``model.raw_gnss`` settings: how both solver families use raw GNSS measurements (:mod:`~skinav_graph.models.raw_gnss`). A module
of its own so that reading run.yaml does not load the satellite computations (pyrtklib5)."""
from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import ConfigError
from ..core.settings import setting

# prior σ of the receiver clock around its single-point estimate at the first raw epoch, in both solver families
# (a few metres there; wider for the propagation back to the start of the EKF)
CLOCK_BIAS_PRIOR_M = 30.0
CLOCK_DRIFT_PRIOR_MPS = 1.0
SYSTEMS = ("G", "E", "C", "J")        # the constellations the satellite side handles (skinav_graph.nav.satellites)
FRAME_OFFSETS = ("auto", "estimate", "none", "leave_out")


@dataclass(frozen=True)
class RawGnssModelSettings:
    """How both solver families use raw GNSS measurements (the ``model.raw_gnss`` section)."""

    systems: tuple[str, ...] = setting(("G", "E", "C", "J"), doc="constellations used (G GPS, E Galileo, "
                                       "C BeiDou, J QZSS)")
    elevation_mask_deg: float = setting(10.0, unit="deg", range=(0.0, 90.0), doc="satellites below are not used")
    cn0_mask_dbhz: float = setting(20.0, unit="dB-Hz", range=(0.0, 60.0), doc="signals weaker than this are not used")
    pseudorange_sigma_m: float = setting(0.8, unit="m", range=(1e-3, None),
                                         doc="a of σ² = a² (1 + 1/sin² E): the pseudorange noise at the zenith / √2")
    range_rate_sigma_mps: float = setting(0.1, unit="m/s", range=(1e-4, None),
                                          doc="range-rate (Doppler) noise at the zenith")
    cn0_weighting: bool = setting(True, doc="variances × 10^((45 − C/N0)/10) below 45 dB-Hz")
    use_range_rate: bool = setting(True, doc="use the Doppler range rates (velocity and clock drift)")
    use_carrier: bool = setting(True, doc="use the carrier phase, time-differenced between consecutive epochs of "
                                          "one unbroken arc (the change of range to mm: a precise velocity "
                                          "that needs no ambiguity)")
    carrier_sigma_m: float = setting(0.003, unit="m", range=(1e-4, None),
                                     doc="carrier-phase noise at the zenith per epoch (carrier multipath "
                                         "included); a time difference has twice its variance")
    carrier_drift_sigma_mps: float = setting(0.002, unit="m/s", range=(0.0, None),
                                             doc="change of the atmosphere's delay per second that the broadcast "
                                                 "models miss (the ionosphere's, mainly), in the carrier's time "
                                                 "difference")
    correlation_s: float = setting(2.0, unit="s", range=(0.0, None),
                                   doc="correlation time of the pseudorange errors (multipath, broadcast-model "
                                       "residuals): variances × (1 + ρ)/(1 − ρ), ρ = exp(−Δt/τ); 0: white")
    satellite_bias_sigma_m: float = setting(1.0, unit="m", range=(0.0, None),
                                            doc="slowly varying error of each satellite's pseudoranges (orbit and "
                                                "clock, the broadcast ionosphere's residual, long multipath), "
                                                "estimated as a Gauss–Markov state per satellite: averaging epochs "
                                                "does not shrink it; 0: none")
    satellite_bias_tau_s: float = setting(600.0, unit="s", range=(1.0, None),
                                          doc="correlation time of the per-satellite error")
    max_rate_hz: float = setting(2.0, unit="Hz", range=(0.0, None),
                                 doc="use raw epochs at most this often (0: every epoch); the correlation "
                                     "inflation follows the interval used")
    clock_bias_noise_m_rtsec: float = setting(0.5, unit="m/√s", range=(0.0, None),
                                              doc="receiver clock bias random walk (white frequency noise)")
    clock_drift_noise_mps_rtsec: float = setting(0.2, unit="m/s/√s", range=(1e-6, None),
                                                 doc="receiver clock drift random walk (a TCXO: c·√(2π² h₋₂) ≈ 0.2 "
                                                     "for h₋₂ = 2e-20)")
    clock_jump_m: float = setting(50.0, unit="m", range=(1.0, None),
                                  doc="a step of the single-point clock beyond its drift by more than this is a "
                                      "clock jump, taken out of the pseudoranges")
    inter_system_sigma_m: float = setting(20.0, unit="m", range=(1e-3, None),
                                          doc="prior σ of each inter-system bias around its single-point value")
    with_fixes: bool = setting(False, doc="tight coupling also uses the fixes of inputs.gnss as measurements (a "
                                         "solution of another source, e.g. RTK; not the receiver's own fixes from "
                                         "the same pseudoranges, which would count them twice)")
    fix_min_satellites: int = setting(6, range=(0, 64), doc="with_fixes: a fix made from fewer satellites is not used "
                                      "(its satellites' raw measurements are)")
    fix_min_share: float = setting(0.6, range=(0.0, 1.0), doc="with_fixes: nor a fix made from fewer than this share of "
                                   "the run's median satellite count (a masked sky: the receiver's fix degrades "
                                   "with the geometry, its reported σ often does not)")
    frame_offset: str = setting("auto", choices=FRAME_OFFSETS,
                                doc="with receiver fixes used as measurements too: estimate a constant offset of "
                                    "their frame from the pseudoranges' absolute frame (auto: when both are "
                                    "used), assume none, or leave the pseudoranges out (Doppler only)")
    frame_offset_sigma_m: float = setting(30.0, unit="m", range=(1e-3, None),
                                          doc="prior σ of the frame offset per axis")

    def __post_init__(self) -> None:
        bad = [s for s in self.systems if s not in SYSTEMS]
        if bad or not self.systems:
            raise ConfigError(f"expected systems among {', '.join(SYSTEMS)}, got {list(self.systems)}",
                              key_path="model.raw_gnss.systems")
