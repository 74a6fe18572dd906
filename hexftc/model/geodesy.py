"""WGS-84 geodesy: geodetic <-> ECEF <-> local NED, exact (no flat-earth approximation).

Geodetic coordinates are (lat_deg, lon_deg, alt_m) with alt the height above the WGS-84
ellipsoid. ECEF in metres. The local frame is the NED tangent frame at a home point: north and
east along the tangent plane, down along the inward ellipsoid normal (so down_m = -alt_m at home
and, to first order, down_m = -(alt_m - home_alt_m) nearby).

Everything is scalar `math` code: `LocalFrame.to_ned` / `to_lla` are called at 10 Hz (GPS) and
333 Hz (controller), where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math

# WGS-84 defining constants (NIMA TR8350.2).
A_M = 6378137.0  # semi-major axis
F = 1.0 / 298.257223563  # flattening
B_M = A_M * (1.0 - F)  # semi-minor axis, 6356752.314245 m
E2 = F * (2.0 - F)  # first eccentricity squared
EP2 = E2 / (1.0 - E2)  # second eccentricity squared

_D2R = math.pi / 180.0
_R2D = 180.0 / math.pi


class GeodesyError(ValueError):
    """A geodetic coordinate is non-finite or out of range."""


def _check_lat(lat_deg: float, name: str = "lat_deg") -> None:
    if not (-90.0 <= lat_deg <= 90.0):  # also rejects NaN
        raise GeodesyError(f"{name} = {lat_deg!r}: must be a finite latitude within +-90 deg")


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise GeodesyError(f"{name} = {value!r}: must be finite")


def lla_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """Geodetic (deg, deg, m above ellipsoid) -> ECEF (x, y, z) in m."""
    _check_lat(lat_deg)
    _check_finite("lon_deg", lon_deg)
    _check_finite("alt_m", alt_m)
    return _lla_to_ecef(lat_deg * _D2R, lon_deg * _D2R, alt_m)


def _lla_to_ecef(lat: float, lon: float, h: float) -> tuple[float, float, float]:
    sl, cl = math.sin(lat), math.cos(lat)
    n = A_M / math.sqrt(1.0 - E2 * sl * sl)  # prime-vertical radius of curvature
    r = (n + h) * cl
    return (r * math.cos(lon), r * math.sin(lon), (n * (1.0 - E2) + h) * sl)


def ecef_to_lla(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """ECEF (m) -> geodetic (lat_deg, lon_deg, alt_m above ellipsoid).

    Bowring's formula followed by one refinement step: error < 1e-9 m in height and < 1e-14 rad
    in latitude for |alt| < 1000 km (far below the mm required here). lon in (-180, 180].
    """
    _check_finite("x_m", x_m)
    _check_finite("y_m", y_m)
    _check_finite("z_m", z_m)
    lat, lon, h = _ecef_to_lla(x_m, y_m, z_m)
    return lat * _R2D, lon * _R2D, h


def _ecef_to_lla(x: float, y: float, z: float) -> tuple[float, float, float]:
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    # Bowring (1976): parametric latitude estimate, then geodetic latitude.
    beta = math.atan2(z * A_M, p * B_M)
    for _ in range(2):  # second pass refines beta from the first latitude (Bowring iteration)
        sb, cb = math.sin(beta), math.cos(beta)
        lat = math.atan2(z + EP2 * B_M * sb * sb * sb, p - E2 * A_M * cb * cb * cb)
        beta = math.atan2((1.0 - F) * math.sin(lat), math.cos(lat))
    sl, cl = math.sin(lat), math.cos(lat)
    n = A_M / math.sqrt(1.0 - E2 * sl * sl)
    # Height valid at any latitude, including the poles (no division by cos(lat)).
    h = p * cl + z * sl - A_M * A_M / n
    return lat, lon, h


class LocalFrame:
    """NED tangent frame at a home point, with its ECEF rotation precomputed.

    `to_ned(lat_deg, lon_deg, alt_m) -> (north_m, east_m, down_m)` and
    `to_lla(north_m, east_m, down_m) -> (lat_deg, lon_deg, alt_m)`; exact through ECEF. Round
    trip error < 1e-6 m within 10 km. About 2-4 us per call (scalar maths).
    """

    __slots__ = ("home_lat_deg", "home_lon_deg", "home_alt_m", "_x0", "_y0", "_z0", "_R")

    def __init__(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> None:
        _check_lat(home_lat_deg, "home_lat_deg")
        _check_finite("home_lon_deg", home_lon_deg)
        _check_finite("home_alt_m", home_alt_m)
        self.home_lat_deg = float(home_lat_deg)
        self.home_lon_deg = float(home_lon_deg)
        self.home_alt_m = float(home_alt_m)
        lat, lon = home_lat_deg * _D2R, home_lon_deg * _D2R
        self._x0, self._y0, self._z0 = _lla_to_ecef(lat, lon, home_alt_m)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # Rows: north, east, down unit vectors in ECEF (R_NE, ECEF -> NED).
        self._R = (
            -sl * co, -sl * so, cl,
            -so, co, 0.0,
            -cl * co, -cl * so, -sl,
        )  # fmt: skip

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic (deg, deg, m) -> NED about home (m)."""
        if not (-90.0 <= lat_deg <= 90.0 and math.isfinite(lon_deg + alt_m)):
            _check_lat(lat_deg)
            _check_finite("lon_deg", lon_deg)
            _check_finite("alt_m", alt_m)
        x, y, z = _lla_to_ecef(lat_deg * _D2R, lon_deg * _D2R, alt_m)
        dx, dy, dz = x - self._x0, y - self._y0, z - self._z0
        R = self._R
        return (
            R[0] * dx + R[1] * dy + R[2] * dz,
            R[3] * dx + R[4] * dy,
            R[6] * dx + R[7] * dy + R[8] * dz,
        )

    def to_lla(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """NED about home (m) -> geodetic (lat_deg, lon_deg, alt_m)."""
        if not math.isfinite(north_m + east_m + down_m):
            _check_finite("north_m", north_m)
            _check_finite("east_m", east_m)
            _check_finite("down_m", down_m)
            raise GeodesyError(f"NED ({north_m!r}, {east_m!r}, {down_m!r}) overflows")
        R = self._R  # ECEF = x0 + R^T ned
        x = self._x0 + R[0] * north_m + R[3] * east_m + R[6] * down_m
        y = self._y0 + R[1] * north_m + R[4] * east_m + R[7] * down_m
        z = self._z0 + R[2] * north_m + R[8] * down_m
        lat, lon, h = _ecef_to_lla(x, y, z)
        return lat * _R2D, lon * _R2D, h


def ned_to_lla(
    north_m: float,
    east_m: float,
    down_m: float,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> tuple[float, float, float]:
    """NED (m) about a home point -> geodetic (lat_deg, lon_deg, alt_m). Exact via ECEF."""
    return LocalFrame(home_lat_deg, home_lon_deg, home_alt_m).to_lla(north_m, east_m, down_m)


def lla_to_ned(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> tuple[float, float, float]:
    """Geodetic (deg, deg, m) -> NED (m) about a home point. Exact via ECEF."""
    return LocalFrame(home_lat_deg, home_lon_deg, home_alt_m).to_ned(lat_deg, lon_deg, alt_m)
