"""The fleet's local frame: ENU metres about one WGS84 origin (the ``--home`` point), via mission.grid.

:meth:`Geo.to_enu` converts one point (a setpoint, a home position) in plain float arithmetic, the
same WGS84 ECEF → ENU transformation as :func:`mission.grid.geodetic_to_enu` without numpy's
per-call overhead (a simulated fleet converts every GUIDED setpoint it receives).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mission.grid import enu_to_geodetic

__all__ = ["Geo"]

_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def _ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    s = math.sin(lat)
    n = _A / math.sqrt(1.0 - _E2 * s * s)
    c = (n + alt_m) * math.cos(lat)
    return c * math.cos(lon), c * math.sin(lon), (n * (1.0 - _E2) + alt_m) * s


@dataclass(frozen=True, slots=True)
class Geo:
    """Origin of the fleet frame: latitude, longitude (degrees) and altitude AMSL (m) of ground level.

    Examples
    --------
    >>> from mission.grid import geodetic_to_enu
    >>> g = Geo(-35.36, 149.16, 584.0)
    >>> p = (-35.3591, 149.1612, 614.0)
    >>> bool(np.allclose(g.to_enu(*p), geodetic_to_enu(np.array(p), -35.36, 149.16, 584.0), atol=1e-6))
    True
    """

    lat_deg: float
    lon_deg: float
    alt_m: float
    _frame: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        object.__setattr__(self, "_frame", (*_ecef(self.lat_deg, self.lon_deg, self.alt_m), sl, cl, so, co))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> NDArray[np.float64]:
        """(3,) ENU metres of one WGS84 point."""
        x0, y0, z0, sl, cl, so, co = self._frame
        x, y, z = _ecef(lat_deg, lon_deg, alt_amsl_m)
        dx, dy, dz = x - x0, y - y0, z - z0
        return np.array([-so * dx + co * dy, -sl * co * dx - sl * so * dy + cl * dz,
                         cl * co * dx + cl * so * dy + sl * dz])

    def to_lla(self, enu_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """(..., 3) latitude deg, longitude deg, altitude AMSL m for (..., 3) ENU metres."""
        return enu_to_geodetic(enu_m, self.lat_deg, self.lon_deg, self.alt_m)

    def target_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, frame: int, *, home_up_m: float,
                      here_enu: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """ENU position of a global target in a MAV_FRAME (relative altitudes above ``home_up_m``, the
        home's ENU height: terrain is flat at home altitude in the simulator; lat = lon = 0 keeps the
        horizontal position ``here_enu``); None if the frame or values are invalid."""
        if abs(lat_e7) > 900_000_000 or abs(lon_e7) > 1_800_000_000 or not math.isfinite(alt_m):
            return None
        if frame in (0, 5, 2):
            alt_amsl = alt_m
        elif frame in (3, 6, 10, 11):
            alt_amsl = float(self.alt_m + home_up_m + alt_m)
        else:
            return None
        if lat_e7 == 0 and lon_e7 == 0:
            enu = here_enu.copy()
            enu[2] = alt_amsl - self.alt_m
            return enu
        return self.to_enu(lat_e7 / 1e7, lon_e7 / 1e7, alt_amsl)
