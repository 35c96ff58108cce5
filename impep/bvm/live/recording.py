"""``impep-run --record run.rrd``: a Rerun recording of the run (optional extra ``viz``).

Logged per step: the left camera image, the map's cells above the threshold as 3-D points in
the neck frame {PT} (coloured by P(O = 1)), the gaze as an arrow, and the head angles as
scalars. Open the file with ``rerun run.rrd``.
"""

from __future__ import annotations

import math

import numpy as np

from impep.geometry import head_rotation


class RecordingUnavailable(RuntimeError):
    """rerun-sdk is not installed."""


class RerunRecording:
    def __init__(self, path: str, threshold: float = 0.75, every: int = 2) -> None:
        try:
            import rerun as rr
        except ImportError:
            raise RecordingUnavailable("--record needs rerun-sdk: pip install 'impep[viz]'"
                                       ) from None
        self.rr = rr
        self.path = path
        self.threshold = threshold
        self.every = max(1, int(every))
        self._k = 0
        rr.init("impep", spawn=False)
        rr.save(path)

    def log_step(self, t: float, frame, filt, target, pan: float, tilt: float) -> None:
        rr = self.rr
        self._k += 1
        rr.set_time("sim_time", duration=float(t))
        rr.log("head/pan_deg", rr.Scalars(math.degrees(pan)))
        rr.log("head/tilt_deg", rr.Scalars(math.degrees(tilt)))
        if self._k % self.every:
            return
        rr.log("camera/left", rr.Image(frame.left))
        occ = filt.occupancy()
        mask = occ > self.threshold
        pts = filt.grid.to_cartesian()[mask] @ head_rotation(pan, tilt).T
        p = occ[mask]
        colours = np.stack([p, 1 - p, np.full_like(p, 0.3)], -1)
        rr.log("map/occupied", rr.Points3D(pts, colors=(colours * 255).astype(np.uint8),
                                           radii=0.01))
        gaze = head_rotation(pan, tilt) @ np.array([0.0, 0.0, filt.grid.rho_max])
        rr.log("map/gaze", rr.Arrows3D(vectors=[gaze], origins=[[0, 0, 0]]))

    def close(self) -> None:
        try:
            self.rr.disconnect()
        except Exception:
            pass
