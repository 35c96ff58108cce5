"""Map pictures: the final map with its objects marked, and the strip of several instants."""

import math

import numpy as np
import pytest

from impep.bvm import Grid
from impep.bvm.snapshot import load_snapshot, save_picture, save_snapshot, save_strip

DEG = math.pi / 180


def test_the_strip_shows_several_instants_and_the_picture_marks_the_objects(tmp_path):
    g = Grid(4, 1.0, 2.5, 2 * DEG, 4 * DEG)
    paths = []
    for n, t in enumerate((0.0, 5.0, 10.0, 15.0)):
        occ = np.full(g.shape, 0.1, np.float32)
        occ[2, 80 + 3 * n:85 + 3 * n, 20:25] = 0.95          # something that moves
        paths.append(save_snapshot(tmp_path / f"map_{t:08.2f}s.npz", occ, g, t, 0.2, 0.0))
    out = save_strip(tmp_path / "map_strip.png", paths, g, 0.75)
    assert out.stat().st_size > 10_000
    import matplotlib.image as mpimg
    h, w = mpimg.imread(out).shape[:2]
    assert w > 3 * h / 2                               # four instants side by side, two rows
    head, occ = load_snapshot(paths[-1])
    pic = save_picture(tmp_path / "map_final.png", occ, g, 0.75, head["pan"], head["tilt"],
                       objects=[{"id": 1, "azimuth_deg": 10.0, "elevation_deg": 0.0,
                                 "distance_m": 1.5}])
    assert pic.stat().st_size > 10_000
    with pytest.raises(ValueError, match="no snapshots"):
        save_strip(tmp_path / "none.png", [], g, 0.75)
