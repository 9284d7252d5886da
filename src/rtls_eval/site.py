"""The paper's laboratory layout, derived from its Table 2.

Table 2 gives, for each of the three cameras and each GT point, the distance, elevation
and azimuth. It is self-consistent: distance x sin(elevation) gives each camera's height
(5.0, 4.5 and 6.0 m, to 2 mm), and distance x cos(elevation) with the azimuths (counted
counter-clockwise from the site's x axis) places GT1-GT2 on a cross aisle and GT3-GT11 on
one straight aisle about 2 m apart. :func:`derive_layout` does that derivation; the
camera positions are fitted by least squares from all points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

#: Paper Table 2: per GT point, (distance [m], elevation [deg], azimuth [deg]) for
#: camera 1, 2, 3.
TABLE2: dict[str, tuple[tuple[float, float, float], ...]] = {
    "GT1": ((7.60, 41.12, 135.71), (7.18, 38.83, 10.30), (18.05, 19.41, 255.72)),
    "GT2": ((6.74, 47.90, 117.70), (8.80, 30.74, 7.59), (17.69, 19.82, 262.41)),
    "GT3": ((5.88, 58.19, 91.85), (10.51, 25.34, 0.60), (18.41, 19.02, 269.34)),
    "GT4": ((7.07, 44.99, 91.15), (10.70, 24.87, 11.89), (16.62, 21.16, 269.26)),
    "GT5": ((8.68, 35.15, 90.81), (11.28, 23.50, 23.34), (14.68, 24.12, 269.14)),
    "GT6": ((10.30, 29.05, 90.64), (12.10, 21.83, 32.28), (12.97, 27.55, 269.00)),
    "GT7": ((12.08, 24.44, 90.52), (13.21, 19.92, 40.10), (11.24, 32.27, 268.79)),
    "GT8": ((14.02, 20.89, 90.44), (14.58, 17.98, 46.75), (9.53, 39.03, 268.45)),
    "GT9": ((15.81, 18.43, 90.38), (15.95, 16.38, 51.63), (8.14, 47.47, 267.92)),
    "GT10": ((17.72, 16.39, 90.34), (17.51, 14.89, 55.84), (6.95, 59.70, 266.73)),
    "GT11": ((19.84, 14.60, 90.30), (19.31, 13.47, 59.61), (6.14, 77.64, 261.25)),
}

#: Where camera 1 is placed in the site frame [m] (the paper does not give it; this puts
#: the key production area inside a 14 m x 40 m hall with positive coordinates).
CAMERA1_XY_M: tuple[float, float] = (10.0, 1.0)


@dataclass(frozen=True)
class Layout:
    """Site layout derived from Table 2.

    Attributes
    ----------
    points
        ``point, x_m, y_m`` of GT1..GT11 [m] in the site frame.
    cameras
        ``camera, x_m, y_m, z_m`` [m] (z is the height derived from Table 2).
    per_camera
        (3, 11, 2) GT coordinates as seen from each camera [m], before averaging.
    camera_heights_sd_m
        Spread (std) of each camera's height over the 11 points [m].
    """

    points: pd.DataFrame
    cameras: pd.DataFrame
    per_camera: np.ndarray
    camera_heights_sd_m: np.ndarray

    def inter_point_distance_spread_m(self) -> float:
        """Largest difference of an inter-point distance between two cameras' views [m]."""
        d = np.stack([np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
                      for p in self.per_camera])
        return float((d.max(axis=0) - d.min(axis=0)).max())


def derive_layout(offset_xy_m: tuple[float, float] = CAMERA1_XY_M) -> Layout:
    """Derive GT and camera coordinates from :data:`TABLE2`.

    Parameters
    ----------
    offset_xy_m
        Site position of camera 1 [m].
    """
    names = list(TABLE2)
    a = np.array([TABLE2[n] for n in names], dtype="float64")  # (11, 3, 3)
    d, el, az = a[..., 0], np.radians(a[..., 1]), np.radians(a[..., 2])
    h = d * np.sin(el)
    r = d * np.cos(el)
    rel = np.stack([np.cos(az), np.sin(az)], axis=-1) * r[..., None]  # camera -> point
    # Camera 1 at the origin; cameras 2 and 3 by least squares over all points.
    cam = np.zeros((3, 2))
    for c in (1, 2):
        cam[c] = (rel[:, 0] - rel[:, c]).mean(axis=0)
    off = np.asarray(offset_xy_m)
    per_camera = np.stack([cam[c] + rel[:, c] for c in range(3)]) + off
    xy = per_camera.mean(axis=0)
    points = pd.DataFrame({"point": names, "x_m": xy[:, 0], "y_m": xy[:, 1]})
    cameras = pd.DataFrame({"camera": ["cam1", "cam2", "cam3"], "x_m": cam[:, 0] + off[0],
                            "y_m": cam[:, 1] + off[1], "z_m": h.mean(axis=0)})
    return Layout(points=points, cameras=cameras, per_camera=per_camera,
                  camera_heights_sd_m=h.std(axis=0))
