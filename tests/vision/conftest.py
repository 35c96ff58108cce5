"""A rendered test scene with its truth, shared by the vision tests (rendered once)."""

import math

import numpy as np
import pytest

from impep.config import CameraConfig
from impep.fakes.sim.camera_render import StereoRenderer, rig_cameras
from impep.fakes.sim.world import Scenario, SceneObject, World
from impep.geometry import spherical_to_cartesian

PLAIN = 4      # index of the textureless object


def _obj(name, shape, az, el, dist, size, texture="noise", scale=0.02, seed=1):
    p = spherical_to_cartesian(dist, math.radians(az), math.radians(el))
    return SceneObject(name, shape, p, np.array(size, float), texture=texture,
                       texture_scale=scale, seed=seed)


def depth_world() -> World:
    """Textured surfaces between 1.2 and 2.4 m, one textureless box."""
    objects = (_obj("wall", "plane", 0, 0, 2.4, [6, 3, 0.01], scale=0.03, seed=1),
               _obj("box", "box", -12, -8, 1.3, [0.35, 0.35, 0.35], seed=2),
               _obj("ball", "sphere", 12, 5, 1.7, [0.4, 0.4, 0.4], seed=3),
               _obj("post", "cylinder", 3, 0, 1.9, [0.3, 1.5, 0.3], seed=4),
               _obj("blank", "box", 18, -12, 1.5, [0.25, 0.25, 0.25], texture="plain",
                    seed=5))
    return World(Scenario("depth", "vision test scene", 10.0, 3, 0.0, 0.0, objects, ()))


@pytest.fixture(scope="session")
def rectified_scene():
    """An ideal rectified pair (no distortion, equal principal points) of depth_world, and
    the truth: range from the cyclopean point, azimuth, elevation, object index."""
    world = depth_world()
    cams = rig_cameras(CameraConfig(), (0, 0, 0, 0, 0), ((0, 0), (0, 0)))
    renderer = StereoRenderer(world, cameras=cams)
    pair = renderer.render(0.0)
    p = pair.left.points.copy()
    p[..., 0] -= world.head.geometry.baseline / 2          # to the cyclopean point
    x_e, y_e, z_e = -p[..., 0], -p[..., 1], p[..., 2]       # OpenCV axes → {E}
    truth = {"rho": np.linalg.norm(p, axis=-1), "theta": np.arctan2(x_e, z_e),
             "phi": np.arctan2(y_e, np.hypot(x_e, z_e)), "object": pair.left.object,
             "plain": PLAIN}
    return renderer, pair, truth
