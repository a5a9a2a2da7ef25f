"""WGS-84 geodetic <-> local NED about a datum (docs/design.md §2: `geo`; docs/method.md §1: NED, x
north, y east).

The control laws, the estimator and the fence work in a flat local frame in metres; GNSS gives
latitude and longitude. `LocalFrame` maps between the two about a fixed datum (lat0, lon0, h0)
with pymap3d's exact ellipsoidal transforms, so the only approximation is the choice of frame.

The frame is the tangent plane at the datum, and a surface vessel lives on the ellipsoid at the
datum's altitude, not in the plane: a point 10 km away at datum altitude lies about 7.8 m below
the plane. So:

- `to_ned` drops the down component (the point's horizontal NED coordinates).
- `to_geodetic` is its exact inverse: it puts the point back at the datum altitude by pushing it
  down by the curvature drop d = rho^2 / (2 R_az) (Euler's radius of curvature in the direction
  of travel) before converting. Without that the round trip is off by 12 mm at 10 km (the local
  vertical tilts by rho/R); with it, by 1e-7 m (measured).

Local NED distances match ellipsoidal (Vincenty) distances to 1 mm over 6 km (measured), so the
frame is good for tens of kilometres; keep the datum within a few km of the operating area
anyway.

Not for the control tick: a conversion costs about 12 us (to_ned) and 170 us (to_geodetic) in
pymap3d on the development machine. Convert each GNSS fix once, at the adapter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from onboard.core.schema import num

__all__ = ["GeoDatum", "LocalFrame"]

# WGS-84 (the ellipsoid pymap3d uses by default).
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoDatum:
    """Origin of the local NED frame: latitude, longitude (degrees, as typed) and height."""

    lat0_deg: float = num(min=-89.0, max=89.0, unit="deg")  # NED degenerates at the poles
    lon0_deg: float = num(min=-180.0, max=180.0, unit="deg")
    h0_m: float = num(default=0.0, min=-500.0, max=9000.0, unit="m")  # ellipsoidal height


class LocalFrame:
    """Geodetic <-> horizontal local NED (north_m, east_m) about a datum, at its altitude."""

    def __init__(self, datum: GeoDatum) -> None:
        self.datum = datum
        phi = math.radians(datum.lat0_deg)
        w = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
        # Principal radii of curvature at the datum: meridian M and prime vertical N.
        self._inv_m = w**1.5 / (_WGS84_A_M * (1.0 - _WGS84_E2))
        self._inv_n = math.sqrt(w) / _WGS84_A_M

    def to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Geodetic position (on the datum altitude) -> (north_m, east_m)."""
        d = self.datum
        n, e, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, d.h0_m, d.lat0_deg, d.lon0_deg, d.h0_m)
        return float(n), float(e)

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(north_m, east_m) -> geodetic (lat_deg, lon_deg) of the point at the datum altitude."""
        d = self.datum
        rho2 = north_m * north_m + east_m * east_m
        if rho2 > 0.0:
            # Euler: 1/R_az = cos^2(az)/M + sin^2(az)/N; the surface drops rho^2/(2 R_az) below the
            # tangent plane (error O(rho^4/R^3): micrometres at 10 km).
            inv_r = (north_m * north_m * self._inv_m + east_m * east_m * self._inv_n) / rho2
            down_m = 0.5 * rho2 * inv_r
        else:
            down_m = 0.0
        lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, down_m, d.lat0_deg, d.lon0_deg, d.h0_m)
        return float(lat), float(lon)
