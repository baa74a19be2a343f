"""The space-time grid Ω = T × X of the paper (Section III-B-1) and its geodesy.

Conventions (used everywhere in the project):

- Arrays over the airspace have shape ``(n_steps, nx, ny)`` and are indexed ``[k, i, j]``.
- Cell ``(i, j)`` spans east ``[i, i+1) * cell_m`` and north ``[j, j+1) * cell_m`` from the
  origin, which is the south-west corner of cell ``(0, 0)``; its centre is at
  ``((i + 0.5) * cell_m, (j + 0.5) * cell_m)`` in local ENU metres.
- Step ``k`` is at ``epoch_s + k * dt_s`` seconds; steps run from 0 to ``n_steps - 1``.
- WGS84 conversions are exact (geodetic <-> ECEF <-> ENU about the origin), vectorised.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.errors import GridError

__all__ = ["Grid", "enu_to_geodetic", "geodetic_to_enu"]

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


@dataclass(frozen=True)
class Grid:
    """Space-time grid: ``n_steps`` time steps of ``dt_s`` seconds over ``nx`` × ``ny`` cells.

    Parameters
    ----------
    nx, ny : int
        Number of cells east and north.
    n_steps : int
        Number of time steps |T|.
    cell_m : float
        Cell edge in metres.
    dt_s : float
        Time step in seconds.
    epoch_s : float
        Plan-clock time of step 0, seconds.
    origin_lat_deg, origin_lon_deg, origin_alt_m : float
        WGS84 position of the south-west corner of cell (0, 0); altitude above the ellipsoid,
        or whatever datum the caller uses consistently (it is only carried through).
    """

    nx: int
    ny: int
    n_steps: int
    cell_m: float = 10.0
    dt_s: float = 1.0
    epoch_s: float = 0.0
    origin_lat_deg: float = 37.5072
    origin_lon_deg: float = -122.2605
    origin_alt_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("nx", "ny", "n_steps"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise GridError(f"{name} must be a positive integer, got {value!r}")
        for name in ("cell_m", "dt_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise GridError(f"{name} must be a positive finite number, got {value!r}")
        if not -90.0 <= self.origin_lat_deg <= 90.0:
            raise GridError(f"origin_lat_deg must be within [-90, 90], got {self.origin_lat_deg!r}")
        if not -180.0 <= self.origin_lon_deg <= 180.0:
            raise GridError(f"origin_lon_deg must be within [-180, 180], got {self.origin_lon_deg!r}")

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(n_steps, nx, ny)``: the shape of every airspace array."""
        return (self.n_steps, self.nx, self.ny)

    @property
    def size(self) -> int:
        """|Ω|, the number of (t, x) elements."""
        return self.n_steps * self.nx * self.ny

    # -- membership -------------------------------------------------------------------------
    def contains_cell(self, i: ArrayLike, j: ArrayLike) -> NDArray[np.bool_]:
        """True where ``(i, j)`` is a cell of X (vectorised)."""
        ia, ja = np.asarray(i), np.asarray(j)
        return (ia >= 0) & (ia < self.nx) & (ja >= 0) & (ja < self.ny)

    def contains_step(self, k: ArrayLike) -> NDArray[np.bool_]:
        """True where ``k`` is a step of T (vectorised)."""
        ka = np.asarray(k)
        return (ka >= 0) & (ka < self.n_steps)

    # -- time ---------------------------------------------------------------------------------
    def step_time_s(self, k: ArrayLike) -> NDArray[np.float64]:
        """Plan-clock seconds of step ``k``: ``epoch_s + k * dt_s``."""
        return self.epoch_s + np.asarray(k, dtype=np.float64) * self.dt_s

    def time_to_step(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Fractional step index of plan-clock time ``t_s`` (inverse of :meth:`step_time_s`)."""
        return (np.asarray(t_s, dtype=np.float64) - self.epoch_s) / self.dt_s

    # -- space --------------------------------------------------------------------------------
    def cell_center_enu(self, cells: ArrayLike) -> NDArray[np.float64]:
        """Local ENU metres of cell centres.

        Parameters
        ----------
        cells : (..., 2) int array-like
            ``(i, j)`` cell indices.

        Returns
        -------
        (..., 2) float ndarray
            East, north in metres from the grid origin.

        Examples
        --------
        >>> Grid(nx=4, ny=3, n_steps=2, cell_m=10.0).cell_center_enu([[0, 0], [3, 2]]).tolist()
        [[5.0, 5.0], [35.0, 25.0]]
        """
        c = np.asarray(cells, dtype=np.float64)
        if c.shape[-1:] != (2,):
            raise GridError(f"cells must have shape (..., 2), got {c.shape}")
        return (c + 0.5) * self.cell_m

    def enu_to_cell(self, enu_m: ArrayLike) -> NDArray[np.int64]:
        """Cell indices ``(i, j)`` that contain local ENU points (``(..., 2)`` or ``(..., 3)``).

        Points outside the grid get indices outside ``[0, nx) × [0, ny)``; check with
        :meth:`contains_cell`.
        """
        p = np.asarray(enu_m, dtype=np.float64)
        if p.shape[-1] not in (2, 3):
            raise GridError(f"enu_m must have shape (..., 2) or (..., 3), got {p.shape}")
        return np.floor(p[..., :2] / self.cell_m).astype(np.int64)

    def enu_to_geodetic(self, enu_m: ArrayLike) -> NDArray[np.float64]:
        """WGS84 ``(lat_deg, lon_deg, alt_m)`` of local ENU points ``(..., 2|3)`` about the origin."""
        return enu_to_geodetic(enu_m, self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)

    def geodetic_to_enu(self, lla: ArrayLike) -> NDArray[np.float64]:
        """Local ENU metres ``(..., 3)`` of WGS84 ``(lat_deg, lon_deg[, alt_m])`` points."""
        return geodetic_to_enu(lla, self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)

    def cell_center_geodetic(self, cells: ArrayLike, alt_m: float = 0.0) -> NDArray[np.float64]:
        """WGS84 ``(lat_deg, lon_deg, alt_m)`` of cell centres at height ``alt_m`` above the origin."""
        en = self.cell_center_enu(cells)
        enu = np.concatenate([en, np.full(en.shape[:-1] + (1,), float(alt_m))], axis=-1)
        return self.enu_to_geodetic(enu)

    def bounds_geodetic(self) -> NDArray[np.float64]:
        """``(4, 2)`` lat/lon of the grid corners SW, SE, NE, NW."""
        w, h = self.nx * self.cell_m, self.ny * self.cell_m
        corners = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=np.float64)
        return self.enu_to_geodetic(corners)[:, :2]


def _geodetic_to_ecef(lat_rad: NDArray[np.float64], lon_rad: NDArray[np.float64], alt_m: NDArray[np.float64]):
    sin_lat = np.sin(lat_rad)
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * sin_lat**2)
    x = (n + alt_m) * np.cos(lat_rad) * np.cos(lon_rad)
    y = (n + alt_m) * np.cos(lat_rad) * np.sin(lon_rad)
    z = (n * (1.0 - _WGS84_E2) + alt_m) * sin_lat
    return np.stack([x, y, z], axis=-1)


def _enu_basis(lat0_rad: float, lon0_rad: float) -> NDArray[np.float64]:
    sl, cl = np.sin(lat0_rad), np.cos(lat0_rad)
    so, co = np.sin(lon0_rad), np.cos(lon0_rad)
    # rows: east, north, up expressed in ECEF
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


@lru_cache(maxsize=64)
def _origin_frame(lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ENU basis and the ECEF position of an origin (read-only): computed once per origin, as a
    ground station or a simulator converts every position about the same one, and these scalar numpy
    operations were half the cost of converting one point."""
    basis = _enu_basis(np.radians(lat0_deg), np.radians(lon0_deg))
    ecef0 = _geodetic_to_ecef(np.radians(np.float64(lat0_deg)), np.radians(np.float64(lon0_deg)), np.float64(alt0_m))
    basis.setflags(write=False)
    ecef0.setflags(write=False)
    return basis, ecef0


def geodetic_to_enu(lla: ArrayLike, lat0_deg: float, lon0_deg: float, alt0_m: float = 0.0) -> NDArray[np.float64]:
    """Local ENU metres of WGS84 points.

    Parameters
    ----------
    lla : (..., 2) or (..., 3) float array-like
        Latitude and longitude in degrees, optional altitude in metres (0 if absent).
    lat0_deg, lon0_deg, alt0_m : float
        The ENU origin.

    Returns
    -------
    (..., 3) float ndarray
        East, north, up in metres.
    """
    p = np.asarray(lla, dtype=np.float64)
    if p.shape[-1] not in (2, 3):
        raise GridError(f"lla must have shape (..., 2) or (..., 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise GridError("lla contains non-finite values")
    if np.any(np.abs(p[..., 0]) > 90.0):
        raise GridError("latitude beyond ±90°")
    alt = p[..., 2] if p.shape[-1] == 3 else np.zeros(p.shape[:-1])
    ecef = _geodetic_to_ecef(np.radians(p[..., 0]), np.radians(p[..., 1]), alt)
    basis, ecef0 = _origin_frame(float(lat0_deg), float(lon0_deg), float(alt0_m))
    return (ecef - ecef0) @ basis.T


def enu_to_geodetic(enu_m: ArrayLike, lat0_deg: float, lon0_deg: float, alt0_m: float = 0.0) -> NDArray[np.float64]:
    """WGS84 ``(lat_deg, lon_deg, alt_m)`` of local ENU points ``(..., 2|3)`` (inverse of :func:`geodetic_to_enu`).

    Uses Bowring's closed form followed by two Newton refinements (sub-millimetre everywhere
    on Earth's surface).
    """
    p = np.asarray(enu_m, dtype=np.float64)
    if p.shape[-1] not in (2, 3):
        raise GridError(f"enu_m must have shape (..., 2) or (..., 3), got {p.shape}")
    if p.shape[-1] == 2:
        p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
    basis, ecef0 = _origin_frame(float(lat0_deg), float(lon0_deg), float(alt0_m))
    ecef = p @ basis + ecef0
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    lat = np.arctan2(z, r * (1.0 - _WGS84_E2))
    for _ in range(4):
        sin_lat = np.sin(lat)
        n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * sin_lat**2)
        alt = r / np.cos(lat) - n
        lat = np.arctan2(z, r * (1.0 - _WGS84_E2 * n / (n + alt)))
    sin_lat = np.sin(lat)
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * sin_lat**2)
    alt = r / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=-1)
