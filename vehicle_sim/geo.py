"""The fleet's local frame: ENU metres about one WGS84 origin (the ``--home`` point), via mission.grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mission.grid import enu_to_geodetic, geodetic_to_enu

__all__ = ["Geo"]


@dataclass(frozen=True, slots=True)
class Geo:
    """Origin of the fleet frame: latitude, longitude (degrees) and altitude AMSL (m) of ground level."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_enu(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> NDArray[np.float64]:
        """(3,) ENU metres of one WGS84 point."""
        return geodetic_to_enu(np.array([lat_deg, lon_deg, alt_amsl_m]), self.lat_deg, self.lon_deg, self.alt_m)

    def to_lla(self, enu_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """(..., 3) latitude deg, longitude deg, altitude AMSL m for (..., 3) ENU metres."""
        return enu_to_geodetic(enu_m, self.lat_deg, self.lon_deg, self.alt_m)
