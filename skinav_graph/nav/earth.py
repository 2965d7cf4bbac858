"""The Earth as the navigation equations see it: WGS-84, normal gravity, Earth rate, the local frame, the
reference magnetic field.

The navigation frame ``n`` of a run is the Earth-fixed north-east-down tangent frame at the run origin
(:class:`LocalFrame`). Over a ski course (a few km) it differs from the local-level frame at the skier by at
most a few 1e-4 rad, which the exact gravity of :meth:`LocalFrame.gravity_n` takes into account.
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pymap3d

from ..core.errors import ConfigError

# WGS-84
A_M = 6378137.0                      # semi-major axis
F = 1.0 / 298.257223563              # flattening
E2 = F * (2.0 - F)                   # first eccentricity squared
B_M = A_M * (1.0 - F)
OMEGA_IE_RADPS = 7.2921151467e-5     # Earth rotation rate
GM_M3PS2 = 3.986004418e14
GAMMA_E_MPS2 = 9.7803253359          # normal gravity at the equator
GAMMA_P_MPS2 = 9.8321849378          # normal gravity at the pole
_K_SOMIGLIANA = (B_M * GAMMA_P_MPS2) / (A_M * GAMMA_E_MPS2) - 1.0
_M = OMEGA_IE_RADPS**2 * A_M**2 * B_M / GM_M3PS2


def normal_gravity_mps2(lat_rad: np.ndarray, h_m: np.ndarray) -> np.ndarray:
    """Magnitude of WGS-84 normal gravity (gravitation + centrifugal) at geodetic latitude and height.

    Somigliana's closed form on the ellipsoid with the second-order free-air correction in height
    (NIMA TR8350.2, Eq. 4-1 and 4-3).
    """
    s2 = np.sin(lat_rad) ** 2
    g0 = GAMMA_E_MPS2 * (1.0 + _K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A_M * (1.0 + F + _M - 2.0 * F * s2) * h_m + 3.0 / A_M**2 * h_m**2)


def radii_of_curvature_m(lat_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(meridian radius R_M, transverse radius R_N) at geodetic latitude."""
    s2 = np.sin(lat_rad) ** 2
    w = np.sqrt(1.0 - E2 * s2)
    return A_M * (1.0 - E2) / w**3, A_M / w


def radii_of_curvature_scalar(lat_rad: float) -> tuple[float, float]:
    """:func:`radii_of_curvature_m` for one Python float (hot loops: ~10x faster than numpy on a scalar)."""
    return radii_of_curvature_sin2(math.sin(lat_rad) ** 2)


def radii_of_curvature_sin2(sin2_lat: float) -> tuple[float, float]:
    """(R_M, R_N) from sin²(latitude), Python floats (the strapdown step has sin² at hand)."""
    w = math.sqrt(1.0 - E2 * sin2_lat)
    RN = A_M / w
    return RN * (1.0 - E2) / (w * w), RN


def normal_gravity_scalar(lat_rad: float, h_m: float) -> float:
    """:func:`normal_gravity_mps2` for Python floats (hot loops)."""
    return normal_gravity_sin2(math.sin(lat_rad) ** 2, h_m)


def normal_gravity_sin2(sin2_lat: float, h_m: float) -> float:
    """Normal gravity from sin²(latitude) and height, Python floats: the strapdown step has sin² at hand."""
    g0 = GAMMA_E_MPS2 * (1.0 + _K_SOMIGLIANA * sin2_lat) / math.sqrt(1.0 - E2 * sin2_lat)
    return g0 * (1.0 - 2.0 / A_M * (1.0 + F + _M - 2.0 * F * sin2_lat) * h_m + 3.0 / A_M**2 * h_m * h_m)


def earth_rate_n(lat_rad: float) -> np.ndarray:
    """ω_ie expressed in the NED frame at geodetic latitude."""
    return OMEGA_IE_RADPS * np.array([np.cos(lat_rad), 0.0, -np.sin(lat_rad)])


def R_en(lat_rad: np.ndarray, lon_rad: np.ndarray) -> np.ndarray:
    """Rotation from the NED frame at (lat, lon) to ECEF, batched: v_e = R_en @ v_n."""
    lat = np.asarray(lat_rad, dtype=float)
    lon = np.asarray(lon_rad, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    R = np.empty(lat.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = -sl * co, -so, -cl * co
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = -sl * so, co, -cl * so
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = cl, 0.0, -sl
    return R


@dataclass(frozen=True)
class LocalFrame:
    """The run's navigation frame: NED tangent plane at a geodetic origin (degrees, ellipsoidal metres)."""

    lat0_deg: float
    lon0_deg: float
    h0_m: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat0_deg) and -89.0 < self.lat0_deg < 89.0):
            raise ConfigError(f"origin latitude must be within (-89, 89) degrees, got {self.lat0_deg}",
                              key_path="origin.lat_deg")
        if not (np.isfinite(self.lon0_deg) and -180.0 <= self.lon0_deg <= 360.0):
            raise ConfigError(f"origin longitude must be within [-180, 360] degrees, got {self.lon0_deg}",
                              key_path="origin.lon_deg")
        if not (np.isfinite(self.h0_m) and -500.0 < self.h0_m < 9000.0):
            raise ConfigError(f"origin height must be within (-500, 9000) m, got {self.h0_m}",
                              key_path="origin.height_m")

    @property
    def lat0_rad(self) -> float:
        return float(np.radians(self.lat0_deg))

    @property
    def lon0_rad(self) -> float:
        return float(np.radians(self.lon0_deg))

    @property
    def R_en0(self) -> np.ndarray:
        return R_en(self.lat0_rad, self.lon0_rad)

    @property
    def ecef0_m(self) -> np.ndarray:
        return np.array(pymap3d.geodetic2ecef(self.lat0_deg, self.lon0_deg, self.h0_m))

    def to_n(self, lat_deg, lon_deg, h_m) -> np.ndarray:
        """Geodetic (deg, deg, m) to n-frame NED metres, batched -> (..., 3)."""
        n, e, d = pymap3d.geodetic2ned(np.asarray(lat_deg, float), np.asarray(lon_deg, float),
                                       np.asarray(h_m, float), self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.stack([n, e, d], axis=-1)

    def to_geodetic(self, pos_n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n-frame NED metres to geodetic (lat_deg, lon_deg, h_m)."""
        p = np.asarray(pos_n, dtype=float)
        return pymap3d.ned2geodetic(p[..., 0], p[..., 1], p[..., 2], self.lat0_deg, self.lon0_deg, self.h0_m)

    def to_ecef(self, pos_n: np.ndarray) -> np.ndarray:
        return self.ecef0_m + np.asarray(pos_n, float) @ self.R_en0.T

    def R_n_local(self, pos_n: np.ndarray) -> np.ndarray:
        """Rotation from the local-level NED frame at ``pos_n`` to the n frame (identity at the origin)."""
        lat, lon, _ = self.to_geodetic(pos_n)
        return self.R_en0.T @ R_en(np.radians(lat), np.radians(lon))

    def gravity_n(self, pos_n: np.ndarray) -> np.ndarray:
        """Normal gravity vector (gravitation + centrifugal) at ``pos_n``, expressed in n, batched.

        Along the ellipsoid normal at the point, so its direction in n changes by ~1.6e-7 rad per metre.
        """
        p = np.asarray(pos_n, dtype=float)
        lat, lon, h = self.to_geodetic(p)
        g = normal_gravity_mps2(np.radians(lat), h)
        down_e = R_en(np.radians(lat), np.radians(lon))[..., :, 2]
        return (down_e @ self.R_en0) * np.asarray(g)[..., None]

    @property
    def earth_rate_n(self) -> np.ndarray:
        """ω_ie in n (constant: n is Earth-fixed)."""
        return earth_rate_n(self.lat0_rad)

    @property
    def gravity0_n(self) -> np.ndarray:
        return np.array([0.0, 0.0, float(normal_gravity_mps2(self.lat0_rad, self.h0_m))])


def decimal_year(date: _dt.date | _dt.datetime) -> float:
    """Decimal year of a date, as geomagnetic models take it."""
    if isinstance(date, _dt.datetime):
        d = date
    else:
        d = _dt.datetime(date.year, date.month, date.day)
    start = _dt.datetime(d.year, 1, 1, tzinfo=d.tzinfo)
    end = _dt.datetime(d.year + 1, 1, 1, tzinfo=d.tzinfo)
    return d.year + (d - start).total_seconds() / (end - start).total_seconds()


@lru_cache(maxsize=4)
def _geomag(high_resolution: bool):
    from pygeomag import GeoMag
    if high_resolution:
        return GeoMag(coefficients_file="wmm/WMMHR_2025.COF", high_resolution=True)
    return GeoMag()


def reference_field_n_uT(lat_deg: float, lon_deg: float, h_m: float, date: _dt.date) -> np.ndarray:
    """Earth magnetic field (north, east, down) in µT from the World Magnetic Model (WMM2025).

    Dates outside the model's 2025–2030 life span are extrapolated with the secular variation and allowed,
    as a simulator of past or future runs needs; the error grows by ~0.1 µT per year outside.
    """
    res = _geomag(False).calculate(glat=float(lat_deg), glon=float(lon_deg), alt=float(h_m) / 1000.0,
                                   time=decimal_year(date), allow_date_outside_lifespan=True)
    return np.array([res.x, res.y, res.z]) / 1000.0
