"""Objects in the map: clusters of occupied cells, and their tracks over a run.
"""


import math
from dataclasses import dataclass

import numpy as np

from impep.geometry import head_rotation


@dataclass
class FoundObject:
    azimuth_deg: float          # in the neck frame {PT}, positive left
    elevation_deg: float
    distance_m: float
    p_max: float
    cells: int


@dataclass
class ObjectTrack:
    """An object found during the run, merged over the looks at it (neck frame {PT})."""

    azimuth_deg: float
    elevation_deg: float
    distance_m: float
    p_max: float
    cells: int
    first_seen_s: float
    last_seen_s: float
    looks: int = 1

    def matches(self, o: FoundObject, max_angle_deg: float = 8.0) -> bool:
        d_az = abs((o.azimuth_deg - self.azimuth_deg + 180.0) % 360.0 - 180.0)
        return (math.hypot(d_az, o.elevation_deg - self.elevation_deg) < max_angle_deg
                and abs(math.log(o.distance_m / self.distance_m)) < 0.3)

    def update(self, o: FoundObject, t: float) -> None:
        w = self.looks
        self.azimuth_deg = round((w * self.azimuth_deg + o.azimuth_deg) / (w + 1), 2)
        self.elevation_deg = round((w * self.elevation_deg + o.elevation_deg) / (w + 1), 2)
        self.distance_m = round((w * self.distance_m + o.distance_m) / (w + 1), 3)
        self.p_max = max(self.p_max, o.p_max)
        self.cells = max(self.cells, o.cells)
        self.last_seen_s = round(t, 3)
        self.looks += 1

#: clusters smaller than this are speckle, not objects (20 cells of 1° × 2° at one distance
#: cell: a patch of about 4 × 7 cm at 1 m)
MIN_OBJECT_CELLS = 20


def find_objects(occ: np.ndarray, grid, threshold: float, pan: float, tilt: float,
                 min_cells: int = MIN_OBJECT_CELLS) -> list[FoundObject]:
    """Clusters of at least ``min_cells`` cells with P(O=1) > threshold (26-connected, θ
    wrapping), reported in the neck frame {PT} with the head at (pan, tilt)."""
    from scipy import ndimage

    mask = occ > threshold
    if not mask.any():
        return []
    labels, n = ndimage.label(mask, structure=np.ones((3, 3, 3)))
    if grid.wraps_theta and n > 1:   # merge clusters that meet across θ = ±π
        a, b = labels[:, 0, :], labels[:, -1, :]
        for la, lb in set(zip(a[(a > 0) & (b > 0)].tolist(), b[(a > 0) & (b > 0)].tolist())):
            if la != lb:
                labels[labels == lb] = la
    rho, th, ph = grid.centres()
    R = head_rotation(pan, tilt)
    out = []
    for lab in np.unique(labels[labels > 0]):
        sel = labels == lab
        if sel.sum() < min_cells:
            continue
        w = occ[sel].astype(float)
        c = np.cos(ph[sel])
        d = np.stack([c * np.sin(th[sel]), np.sin(ph[sel]), c * np.cos(th[sel])], -1)
        mean_dir = (w[:, None] * d).sum(0)
        mean_dir = R @ (mean_dir / np.linalg.norm(mean_dir))
        out.append(FoundObject(
            azimuth_deg=round(math.degrees(math.atan2(mean_dir[0], mean_dir[2])), 2),
            elevation_deg=round(math.degrees(math.asin(np.clip(mean_dir[1], -1, 1))), 2),
            distance_m=round(float(np.exp((w * np.log(rho[sel])).sum() / w.sum())), 3),
            p_max=round(float(occ[sel].max()), 4), cells=int(sel.sum())))
    out.sort(key=lambda o: -o.cells)
    return out
