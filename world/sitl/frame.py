"""A SITL aircraft's truth in the run's ENU frame, and its start from a scenario aircraft.

The run's frame is east-north-up at the scenario's ``origin``; an aircraft 18 km east of it has
its own north 0.17 deg away from the frame's (the meridians converge), so velocities and courses are
rotated between the two with pymap3d (``enu2uvw`` / ``uvw2enu``), never assumed parallel.
"""
from __future__ import annotations

import math

import pymap3d


def start_geodetic(x_m: float, y_m: float, z_m: float, sigma: float, origin) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and true course (rad, clockwise from north there) of an aircraft at
    ENU (x, y), altitude z (m above mean sea level), track sigma (rad, ENU), for ``origin``
    (lat_deg, lon_deg, alt_m)."""
    lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, z_m - origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    ue, un, _ = pymap3d.uvw2enu(*pymap3d.enu2uvw(math.cos(sigma), math.sin(sigma), 0.0,
                                                 origin.lat_deg, origin.lon_deg), float(lat), float(lon))
    return float(lat), float(lon), math.atan2(ue, un)


def enu_truth(vehicle, origin) -> tuple[float, float, float, float, float]:
    """x, y (m, ENU at ``origin``), altitude (m), course sigma (rad, ENU) and ground speed (m/s)."""
    lat, lon = vehicle.lat_deg, vehicle.lon_deg
    e, n, _ = pymap3d.geodetic2enu(lat, lon, vehicle.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    vn, ve, _ = vehicle.v_ned
    ve0, vn0, _ = pymap3d.uvw2enu(*pymap3d.enu2uvw(ve, vn, 0.0, lat, lon), origin.lat_deg, origin.lon_deg)
    return float(e), float(n), vehicle.alt_m, math.atan2(vn0, ve0), math.hypot(vn0, ve0)
