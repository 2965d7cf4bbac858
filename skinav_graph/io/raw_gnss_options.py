"""Options of the raw GNSS readers (``format: ubx_raw`` and ``rinex``), without the readers: checking a run.yaml
must not import pyrtklib5 (+60 ms) for files it does not read yet."""
from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import ConfigError
from ..core.settings import setting

SYSTEMS = ("G", "E", "C", "J")       # those nav.satellites handles (GLONASS not yet)


@dataclass(frozen=True)
class RawGnssOptions:
    """How raw GNSS measurements are read (``inputs.gnss.options`` of ``format: ubx_raw`` and ``rinex``)."""

    systems: tuple[str, ...] = setting(("G", "E", "C"), doc="constellations whose rows are kept: G GPS, E "
                                                             "Galileo, C BeiDou, J QZSS")
    signals: dict | None = setting(None, doc="per system, the RINEX signal codes to keep in order of preference "
                                             "(e.g. {G: [1C, 2L], E: [1C, 5Q]}); a one-digit entry is a band "
                                             "('1'); default: every signal, L1 band first")
    elevation_mask_deg: float = setting(10.0, doc="elevation mask of the models (the single-point solution "
                                                  "here, the tightly coupled factors): rows below it are kept "
                                                  "and masked there", unit="deg", range=(0.0, 90.0))
    elevation_floor_deg: float = setting(0.0, doc="rows below this elevation are dropped when read", unit="deg",
                                         range=(-90.0, 90.0))
    min_cn0_dbhz: float = setting(0.0, doc="rows with a lower C/N0 are dropped when read", unit="dB-Hz",
                                  range=(0.0, 60.0))
    beidou_ionosphere: str = setting("auto", doc="ionosphere model of BeiDou rows: beidou (its D1/D2 "
                                                 "coefficients, fitted for its regional service area), gps (GPS's "
                                                 "Klobuchar), auto (beidou at longitudes 55°E-180°E, gps elsewhere)",
                                     choices=("auto", "beidou", "gps"))
    spp_systems: tuple[str, ...] | None = setting(None, doc="constellations of the single-point solution that "
                                                            "locates the receiver for the corrections (default: "
                                                            "systems)")

    def check(self, where: str = "inputs.gnss.options") -> dict[str, tuple[str, ...]]:
        """Validate the systems and the signal preference; returns the preference per system (ConfigError
        naming the option otherwise)."""
        for s in self.systems:
            if s not in SYSTEMS:
                extra = " (GLONASS is not supported yet)" if s == "R" else ""
                raise ConfigError(f"unknown or unsupported system {s!r}: expected some of {', '.join(SYSTEMS)}"
                                  f"{extra}", key_path=f"{where}.systems")
        if not self.systems:
            raise ConfigError("at least one system is needed", key_path=f"{where}.systems")
        for s in self.spp_systems or ():
            if s not in self.systems:
                raise ConfigError(f"{s!r} is not among systems {list(self.systems)}", key_path=f"{where}.spp_systems")
        prefs = {}
        for s, codes in (self.signals or {}).items():
            if s not in self.systems:
                raise ConfigError(f"system {s!r} is not among systems {list(self.systems)}",
                                  key_path=f"{where}.signals.{s}")
            codes = [codes] if isinstance(codes, str) else codes
            if not isinstance(codes, (list, tuple)) or not codes:
                raise ConfigError("expected a list of RINEX signal codes such as [1C, 5Q]",
                                  key_path=f"{where}.signals.{s}")
            for c in map(str, codes):
                if not ((len(c) == 1 and c.isdigit()) or (len(c) == 2 and c[0].isdigit() and c[1].isupper())):
                    raise ConfigError(f"{c!r} is not a signal code of system {s} (e.g. 1C, 2L, 5Q, or a band 1, 5)",
                                      key_path=f"{where}.signals.{s}")
            prefs[s] = tuple(str(c) for c in codes)
        return prefs
