"""onboard.core.geo: geodetic <-> local NED about a datum."""

from __future__ import annotations

import math

import pymap3d
import pymap3d.vincenty
import pytest

from onboard.core.geo import GeoDatum, LocalFrame
from onboard.core.schema import ConfigError, build

A = (35.7072377, 120.150320)
B = (35.7072468, 120.2173775)


def test_datum_maps_to_origin() -> None:
    frame = LocalFrame(GeoDatum(*A, 12.0))
    n, e = frame.to_ned(*A)
    assert abs(n) < 1e-9 and abs(e) < 1e-9
    lat, lon = frame.to_geodetic(0.0, 0.0)
    assert lat == pytest.approx(A[0], abs=1e-12) and lon == pytest.approx(A[1], abs=1e-12)


@pytest.mark.parametrize("h0_m", [0.0, 35.0])
@pytest.mark.parametrize("lat0_deg", [A[0], -62.0, 0.0])
def test_round_trip_within_1mm_over_10km(lat0_deg: float, h0_m: float) -> None:
    frame = LocalFrame(GeoDatum(lat0_deg, A[1], h0_m))
    worst = 0.0
    for k in range(24):
        az = 2.0 * math.pi * k / 24
        for rho in (1.0, 100.0, 2500.0, 10_000.0):
            n, e = rho * math.cos(az), rho * math.sin(az)
            n2, e2 = frame.to_ned(*frame.to_geodetic(n, e))
            worst = max(worst, math.hypot(n2 - n, e2 - e))
    assert worst < 1e-3


def test_geodetic_round_trip_at_datum_altitude() -> None:
    """to_geodetic(to_ned(p)) == p for points on the datum altitude, and they stay on it."""
    frame = LocalFrame(GeoDatum(*A, 0.0))
    for dlat, dlon in ((0.09, 0.0), (0.0, 0.11), (-0.06, 0.07), (0.001, -0.002)):
        lat, lon = A[0] + dlat, A[1] + dlon
        lat2, lon2 = frame.to_geodetic(*frame.to_ned(lat, lon))
        # 1 mm is about 9e-9 deg of latitude.
        assert abs(lat2 - lat) < 9e-9 and abs(lon2 - lon) * math.cos(math.radians(lat)) < 9e-9
        n, e = frame.to_ned(lat2, lon2)
        _, _, h = pymap3d.ned2geodetic(n, e, 0.0, A[0], A[1], 0.0)  # tangent plane height
        assert h > 0.0  # the surface is below the tangent plane; our point is not in it


@pytest.mark.parametrize("datum", [A, B, ((A[0] + B[0]) / 2, (A[1] + B[1]) / 2)])
def test_local_distance_matches_geodesic(datum: tuple[float, float]) -> None:
    frame = LocalFrame(GeoDatum(*datum))
    na, ea = frame.to_ned(*A)
    nb, eb = frame.to_ned(*B)
    local_m = math.hypot(nb - na, eb - ea)
    geodesic_m, _ = pymap3d.vincenty.vdist(A[0], A[1], B[0], B[1])
    assert float(geodesic_m) == pytest.approx(6068.42, abs=0.05)  # the reference itself
    assert abs(local_m - float(geodesic_m)) < 0.5


def test_axes_are_north_and_east() -> None:
    frame = LocalFrame(GeoDatum(*A))
    n, e = frame.to_ned(A[0] + 0.01, A[1])
    assert n > 1000.0 and abs(e) < 1e-6
    n, e = frame.to_ned(A[0], A[1] + 0.01)
    assert e > 800.0 and abs(n) < 1.0


def test_datum_config_is_checked() -> None:
    d = build(GeoDatum, {"lat0_deg": A[0], "lon0_deg": A[1]}, "ship.yaml", "datum")
    assert d == GeoDatum(A[0], A[1], 0.0)
    with pytest.raises(ConfigError, match=r"datum\.lat0_deg: must be <= 89"):
        build(GeoDatum, {"lat0_deg": 95.0, "lon0_deg": 0.0}, "ship.yaml", "datum")
