"""WGS-84 conversions: reference values, round trips, NED conventions."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from hexftc.model import geodesy as g

HOME = (47.397742, 8.545594, 488.0)


def meridian_radius_m(lat_rad):
    return g.A_M * (1 - g.E2) / (1 - g.E2 * math.sin(lat_rad) ** 2) ** 1.5


def test_ecef_reference_points():
    assert g.lla_to_ecef(0.0, 0.0, 0.0) == pytest.approx((g.A_M, 0.0, 0.0), abs=1e-9)
    assert g.lla_to_ecef(0.0, 90.0, 100.0) == pytest.approx((0.0, g.A_M + 100, 0.0), abs=1e-8)
    x, y, z = g.lla_to_ecef(90.0, 0.0, 0.0)
    assert math.hypot(x, y) < 1e-9 and z == pytest.approx(6356752.314245, abs=1e-6)
    # 45 deg: N = a / sqrt(1 - e2/2), z = N (1 - e2) sin(45), x = N cos(45).
    n = g.A_M / math.sqrt(1 - g.E2 / 2)
    s = math.sqrt(0.5)
    assert g.lla_to_ecef(45.0, 0.0, 0.0) == pytest.approx((n * s, 0.0, n * (1 - g.E2) * s))


def test_quarter_meridian():
    """Integral of the meridian radius to the pole: 10 001 965.729 m (WGS-84, published)."""
    arc, _ = quad(meridian_radius_m, 0.0, math.pi / 2, epsabs=1e-6)
    assert arc == pytest.approx(10001965.729, abs=1e-3)


@pytest.mark.parametrize("lat0", [0.0, 30.0, 47.397742, 60.0, 85.0, -45.0])
def test_one_km_north_gives_meridian_arc(lat0):
    """1 km north along the tangent plane: arc to the new latitude is M * atan(1000 / M) and the
    point is 1000^2 / (2 M) above the ellipsoid (M ~ const over 1 km; both to < 1 mm)."""
    lat, lon, alt = g.ned_to_lla(1000.0, 0.0, 0.0, lat0, 10.0, 0.0)
    arc, _ = quad(meridian_radius_m, math.radians(lat0), math.radians(lat), epsabs=1e-9)
    m = meridian_radius_m(math.radians(lat0))
    assert arc == pytest.approx(m * math.atan(1000.0 / m), abs=1e-3)
    assert arc == pytest.approx(1000.0, abs=1e-3)  # tangent-plane shortening is 8 um
    assert alt == pytest.approx(1000.0**2 / (2 * m), abs=1e-3)
    assert lon == pytest.approx(10.0, abs=1e-12)


def test_one_km_east_gives_parallel_arc():
    """East along the tangent plane: dlon = atan(1000 / (N cos lat)) (parallel circle radius)."""
    lat0 = 47.0
    lat, lon, alt = g.ned_to_lla(0.0, 1000.0, 0.0, lat0, 0.0, 0.0)
    sl = math.sin(math.radians(lat0))
    n = g.A_M / math.sqrt(1 - g.E2 * sl * sl)
    r_par = n * math.cos(math.radians(lat0))
    assert math.radians(lon) == pytest.approx(math.atan(1000.0 / r_par), rel=1e-9)
    assert lat < lat0  # the tangent plane leaves the parallel towards the equator
    assert alt == pytest.approx(1000.0**2 / (2 * n), abs=2e-3)


def test_altitude_sign_down_is_minus_alt():
    lat, lon, alt = g.ned_to_lla(0.0, 0.0, -10.0, *HOME)
    assert alt == pytest.approx(HOME[2] + 10.0, abs=1e-9)
    assert (lat, lon) == pytest.approx(HOME[:2], abs=1e-12)
    assert g.lla_to_ned(HOME[0], HOME[1], HOME[2] - 3.0, *HOME) == pytest.approx(
        (0.0, 0.0, 3.0), abs=1e-9
    )


@pytest.mark.parametrize(
    "home", [HOME, (0.0, 0.0, 0.0), (-33.9, 151.2, 50.0), (89.9, -120.0, 3000.0), (-90.0, 0, 0)]
)
def test_round_trip_10_km(home):
    rng = np.random.default_rng(1)
    frame = g.LocalFrame(*home)
    for ned in rng.uniform([-1e4, -1e4, -3e3], [1e4, 1e4, 1e3], size=(200, 3)):
        lla = frame.to_lla(*ned)
        back = frame.to_ned(*lla)
        assert np.max(np.abs(np.subtract(back, ned))) < 1e-6
        # The module functions agree with the precomputed frame.
        assert g.ned_to_lla(*ned, *home) == pytest.approx(lla, abs=1e-12)


def test_ecef_round_trip_heights():
    rng = np.random.default_rng(2)
    for lat, lon, h in zip(
        rng.uniform(-90, 90, 300),
        rng.uniform(-180, 180, 300),
        rng.uniform(-1e4, 1e6, 300),
        strict=True,
    ):
        lat2, lon2, h2 = g.ecef_to_lla(*g.lla_to_ecef(lat, lon, h))
        assert h2 == pytest.approx(h, abs=1e-6)
        # Latitude to 1e-10 deg (~1e-5 m); longitude compared on the circle.
        assert lat2 == pytest.approx(lat, abs=1e-10)
        dlon = (lon2 - lon + 180.0) % 360.0 - 180.0
        assert abs(dlon * math.cos(math.radians(lat))) < 1e-10


def test_ned_axes_point_north_east():
    frame = g.LocalFrame(*HOME)
    n_lat, n_lon, _ = frame.to_lla(100.0, 0.0, 0.0)
    e_lat, e_lon, _ = frame.to_lla(0.0, 100.0, 0.0)
    assert n_lat > HOME[0] and n_lon == pytest.approx(HOME[1], abs=1e-12)
    assert e_lon > HOME[1]


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: g.lla_to_ecef(91.0, 0.0, 0.0), "lat_deg = 91.0"),
        (lambda: g.lla_to_ecef(float("nan"), 0.0, 0.0), "lat_deg = nan"),
        (lambda: g.lla_to_ecef(0.0, float("inf"), 0.0), "lon_deg = inf"),
        (lambda: g.ecef_to_lla(0.0, float("nan"), 0.0), "y_m = nan"),
        (lambda: g.LocalFrame(-95.0, 0.0, 0.0), "home_lat_deg = -95.0"),
        (lambda: g.LocalFrame(*HOME).to_lla(0.0, float("nan"), 0.0), "east_m = nan"),
        (lambda: g.LocalFrame(*HOME).to_ned(0.0, 0.0, float("inf")), "alt_m = inf"),
    ],
)
def test_bad_input_named(call, field):
    with pytest.raises(g.GeodesyError, match=field.replace(".", r"\.")):
        call()
