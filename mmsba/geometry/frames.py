"""Geodetic and mapping frames.

The mapping frame ("world") is local ENU Cartesian, metres, tangent to the WGS84 ellipsoid at a
geodetic origin (lat0, lon0, h0). Geodetic latitude/longitude are degrees (an I/O quantity), heights
ellipsoidal metres. A body attitude at I/O is roll, pitch, heading of the FRD body relative to the
local-level NED frame *at the body's own position*; inside, a body attitude is the rotation matrix
``world_from_body``. Conversions go through pymap3d (geodetic/ECEF/ENU) and pyproj (projected CRSs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from mmsba.geometry.rotations import ENU_FROM_NED, matrix_to_rpy, rpy_to_matrix


def ecef_from_enu_rotation(lat_deg, lon_deg) -> np.ndarray:
    """R_ecef_from_enu (..., 3, 3) of the local ENU frame at geodetic lat, lon (degrees)."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    sl, cl, sp, cp = np.sin(lon), np.cos(lon), np.sin(lat), np.cos(lat)
    R = np.empty(lat.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = -sl, -sp * cl, cp * cl
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = cl, -sp * sl, cp * sl
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = 0.0, cp, sp
    return R


@dataclass(frozen=True)
class MappingFrame:
    """Local ENU mapping frame tangent at (lat0_deg, lon0_deg, h0_m) on WGS84."""

    lat0_deg: float
    lon0_deg: float
    h0_m: float = 0.0

    # --- positions -------------------------------------------------------------------------
    def enu_from_geodetic(self, lat_deg, lon_deg, h_m) -> np.ndarray:
        """Geodetic (deg, deg, m) to mapping-frame ENU (..., 3) in metres."""
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, h_m, self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    def geodetic_from_enu(self, enu) -> np.ndarray:
        """Mapping-frame ENU (..., 3) metres to geodetic (..., 3) = lat deg, lon deg, h m."""
        enu = np.asarray(enu, dtype=float)
        lat, lon, h = pymap3d.enu2geodetic(enu[..., 0], enu[..., 1], enu[..., 2],
                                           self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.stack(np.broadcast_arrays(lat, lon, h), axis=-1).astype(float)

    def ecef_from_enu(self, enu) -> np.ndarray:
        """Mapping-frame ENU (..., 3) to ECEF (..., 3), metres."""
        enu = np.asarray(enu, dtype=float)
        x, y, z = pymap3d.enu2ecef(enu[..., 0], enu[..., 1], enu[..., 2],
                                   self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)

    def enu_from_ecef(self, ecef) -> np.ndarray:
        """ECEF (..., 3) to mapping-frame ENU (..., 3), metres."""
        ecef = np.asarray(ecef, dtype=float)
        e, n, u = pymap3d.ecef2enu(ecef[..., 0], ecef[..., 1], ecef[..., 2],
                                   self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    # --- rotations -------------------------------------------------------------------------
    @property
    def ecef_from_world(self) -> np.ndarray:
        """R_ecef_from_world (3, 3)."""
        return ecef_from_enu_rotation(self.lat0_deg, self.lon0_deg)

    def world_from_local_enu(self, lat_deg, lon_deg) -> np.ndarray:
        """R_world_from_enu(lat, lon) (..., 3, 3): local ENU at a point to the mapping frame."""
        return self.ecef_from_world.T @ ecef_from_enu_rotation(lat_deg, lon_deg)

    def world_from_body_rotation(self, lat_deg, lon_deg, rpy) -> np.ndarray:
        """Attitude (roll, pitch, heading rad, (..., 3), FRD body vs local NED at lat, lon) to
        R_world_from_body (..., 3, 3)."""
        rpy = np.asarray(rpy, dtype=float)
        ned_from_body = rpy_to_matrix(rpy[..., 0], rpy[..., 1], rpy[..., 2])
        return self.world_from_local_enu(lat_deg, lon_deg) @ ENU_FROM_NED @ ned_from_body

    def rpy_from_world_rotation(self, lat_deg, lon_deg, world_from_body) -> np.ndarray:
        """Inverse of :meth:`world_from_body_rotation`: (..., 3) roll, pitch, heading in rad."""
        local = np.swapaxes(self.world_from_local_enu(lat_deg, lon_deg), -1, -2)
        return matrix_to_rpy(ENU_FROM_NED @ local @ np.asarray(world_from_body, dtype=float))


class ProjectedCRS:
    """A projected CRS given by EPSG code (e.g. 3826 TWD97 / TM2 zone 121, 32651 UTM 51N), via pyproj.

    Heights pass through unchanged; mmsba treats them as ellipsoidal (WGS84/GRS80) heights.
    """

    def __init__(self, epsg: int):
        from pyproj import CRS, Transformer

        self.epsg = int(epsg)
        crs = CRS.from_epsg(self.epsg)
        if not crs.is_projected:
            raise ValueError(f"EPSG:{epsg} is not a projected CRS ({crs.name})")
        self.name = crs.name
        self._to_geo = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
        self._from_geo = Transformer.from_crs("EPSG:4326", crs, always_xy=True)

    def geodetic_from_projected(self, easting, northing) -> tuple[np.ndarray, np.ndarray]:
        """Projected easting, northing (m) to (lat deg, lon deg)."""
        lon, lat = self._to_geo.transform(np.asarray(easting, float), np.asarray(northing, float))
        return np.asarray(lat), np.asarray(lon)

    def projected_from_geodetic(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """(lat deg, lon deg) to projected easting, northing (m)."""
        e, n = self._from_geo.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(e), np.asarray(n)

    def enu_from_projected(self, frame: MappingFrame, xyh) -> np.ndarray:
        """Projected (..., 3) = easting, northing, height to mapping-frame ENU (..., 3)."""
        xyh = np.asarray(xyh, dtype=float)
        lat, lon = self.geodetic_from_projected(xyh[..., 0], xyh[..., 1])
        return frame.enu_from_geodetic(lat, lon, xyh[..., 2])

    def projected_from_enu(self, frame: MappingFrame, enu) -> np.ndarray:
        """Mapping-frame ENU (..., 3) to projected (..., 3) = easting, northing, height."""
        geo = frame.geodetic_from_enu(enu)
        e, n = self.projected_from_geodetic(geo[..., 0], geo[..., 1])
        return np.stack([e, n, geo[..., 2]], axis=-1)
