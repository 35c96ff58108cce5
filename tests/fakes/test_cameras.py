"""The fake stereo pair: geometry, truth, textures, noise, timing."""

import math

import numpy as np
import pytest

from impep.calibration.stereo import Chessboard
from impep.config import CameraConfig
from impep.drivers.errors import DeviceClosed, DeviceTimeout
from impep.drivers.registry import open_stereo
from impep.fakes.cameras import FakeStereo
from impep.fakes.sim.camera_render import StereoRenderer, rig_cameras
from impep.fakes.sim.textures import Texture
from impep.fakes.sim.world import Scenario, SceneObject, SimClock, World

SMALL = CameraConfig(width=160, height=120, focal_px=175.0)


def _world(objects, pan=0.0, seed=2, clock=None):
    return World(Scenario("t", "", 10.0, seed, pan, 0.0, tuple(objects), ()), clock=clock)


def _wall(z=3.0, texture="noise", seed=1):
    return SceneObject("wall", "plane", np.array([0.0, 0.0, z]), np.array([20.0, 20.0, 0.01]),
                       texture=texture, texture_scale=0.05, seed=seed)


def test_a_wall_facing_the_head_has_the_depth_of_its_plane():
    w = _world([_wall(3.0)])
    pair = StereoRenderer(w, SMALL).render(0.0)
    eyes_z = w.head.geometry.tilt_axis_to_eyes[2]
    np.testing.assert_allclose(pair.left.depth, 3.0 - eyes_z, atol=1e-9)
    np.testing.assert_allclose(pair.right.depth, 3.0 - eyes_z, atol=1e-9)
    assert (pair.left.object == 0).all()


def test_right_camera_sees_the_left_cameras_points_where_the_rig_puts_them():
    sphere = SceneObject("ball", "sphere", np.array([0.1, 0.1, 1.5]), np.array([0.6] * 3),
                         seed=3)
    w = _world([sphere, _wall(3.0)])
    r = StereoRenderer(w, SMALL)
    pair = r.render(0.0)
    T_C2_C1 = pair.T_W_C2.inverse() @ pair.T_W_C1
    p1 = pair.left.points.reshape(-1, 3)
    p2 = T_C2_C1.apply(p1)
    uv = r.cameras[1].project(p2)
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (u >= 0) & (u < SMALL.width) & (v >= 0) & (v < SMALL.height)
    seen = pair.right.points[v[inside], u[inside]]
    close = np.linalg.norm(seen - p2[inside], axis=1) < 0.02     # not occluded from the right
    assert close.mean() > 0.8
    # the right camera sits b to the right of the left one, axes parallel
    b = w.head.geometry.baseline
    np.testing.assert_allclose(T_C2_C1.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T_C2_C1.t, [-b, 0.0, 0.0], atol=1e-12)


def test_rays_and_projection_invert_each_other_through_the_distortion():
    cam = rig_cameras(SMALL, (-0.08, 0.03, 0.001, -0.0005, 0.0))[0]
    rays = cam.pixel_rays()
    uv = cam.project(rays)
    u, v = np.meshgrid(np.arange(SMALL.width), np.arange(SMALL.height))
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-6)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-6)
    # barrel distortion: a corner pixel looks further out than the pinhole says
    x_pinhole = (0 - cam.K[0, 2]) / cam.K[0, 0]
    assert rays[0, 0, 0] / rays[0, 0, 2] < x_pinhole


def test_renders_are_seeded_and_noise_is_the_sensors():
    a = StereoRenderer(_world([_wall()], seed=4), SMALL).render(0.0)
    b = StereoRenderer(_world([_wall()], seed=4), SMALL).render(0.0)
    c = StereoRenderer(_world([_wall()], seed=5), SMALL).render(0.0)
    np.testing.assert_array_equal(a.left.image, b.left.image)
    assert not np.array_equal(a.left.image, c.left.image)         # other sensor noise
    clean = StereoRenderer(_world([_wall()], seed=5), SMALL).render(0.0, noise=False)
    diff = c.left.image.astype(float) - clean.left.image
    assert 1.0 < diff.std() < 2.2                                 # σ = 1.5 DN, quantised


def test_textures_give_a_matcher_something_to_match_except_plain():
    pts = np.random.default_rng(0).uniform(0, 1, (5000, 3))
    noise = Texture("noise", 0.02, seed=1)(pts)
    assert noise.std() > 0.08 and 0 <= noise.min() and noise.max() <= 1
    np.testing.assert_array_equal(noise, Texture("noise", 0.02, seed=1)(pts))
    assert not np.allclose(noise, Texture("noise", 0.02, seed=2)(pts))
    assert Texture("plain", 0.02, seed=1)(pts).std() < 1e-12
    with pytest.raises(ValueError, match="textures are noise, checker, stripes, plain"):
        Texture("marble", 0.02, seed=1)


def test_panning_the_head_turns_the_scene_in_the_images():
    post = SceneObject("post", "cylinder", np.array([0.0, 0.0, 2.0]), np.array([0.2, 2.0, 0.2]),
                       seed=1)
    cols = []
    for pan in (0.0, math.radians(5.0)):
        pair = StereoRenderer(_world([post], pan=pan), SMALL).render(0.0)
        cols.append(np.nonzero((pair.left.object == 0).any(axis=0))[0].mean())
    # panning left (positive) moves what is ahead to the right of the image, by ≈ f tan(5°)
    assert cols[1] - cols[0] == pytest.approx(SMALL.focal_px * math.tan(math.radians(5)),
                                              rel=0.25)


def test_chessboard_corners_and_reflectance():
    board = Chessboard(9, 6, 0.04)
    pts = board.object_points()
    assert pts.shape == (54, 3) and pts[1, 0] == pytest.approx(0.04) and pts[9, 1] == \
        pytest.approx(0.04)
    r = board.reflectance(np.array([-0.02, 0.02, 0.06, -0.06]),
                          np.array([-0.02, -0.02, 0.02, -0.02]), blur=1e-4)
    # first-corner squares: upper left black, upper right white, the margin white
    assert r[0] < 0.1 and r[1] > 0.8 and r[2] > 0.8 and r[3] > 0.8
    with pytest.raises(ValueError, match="3 x 3 inner corners"):
        Chessboard(2, 6)


def test_fake_stereo_paces_frames_on_a_fast_clock():
    w = _world([_wall()])
    cam = FakeStereo(w, SMALL, fps=10.0, buffers=1)
    ts = [cam.grab().t for _ in range(3)]
    assert ts == pytest.approx([0.0, 0.1, 0.2]) and w.clock.now() == pytest.approx(0.2)
    w.clock.advance_to(1.0)            # a controller moved time on: frames 3..9 were missed
    f = cam.grab()
    assert f.t == pytest.approx(1.0) and f.index == 10 and cam.stats.dropped == 7
    assert f.left.shape == (120, 160) and f.left.dtype == np.uint8
    assert cam.last is not None and cam.last.t == f.t
    cam.close()


def test_a_late_reader_gets_the_frames_still_in_the_ring():
    w = _world([_wall()])
    cam = FakeStereo(w, SMALL, fps=10.0)            # a ring of 4, as the real driver's
    assert cam.grab().index == 0
    w.clock.advance_to(1.05)           # frames 1..10 exposed meanwhile: 7..10 still kept
    got = [cam.grab() for _ in range(5)]
    assert [f.index for f in got] == [7, 8, 9, 10, 11] and cam.stats.dropped == 6
    assert w.clock.now() == pytest.approx(1.1)     # only the last one was waited for
    assert got[0].t == pytest.approx(0.7)          # each keeps its exposure time
    with pytest.raises(ValueError, match="buffers"):
        FakeStereo(w, SMALL, buffers=0)
    cam.close()
    with pytest.raises(DeviceClosed):
        cam.grab()


def test_fake_stereo_as_a_follower_times_out_when_time_stands_still():
    w = _world([_wall()])
    cam = FakeStereo(w, SMALL, fps=10.0, advance_clock=False)
    cam.grab()                          # frame 0 is due now
    with pytest.raises(DeviceTimeout, match="not advancing"):
        cam.grab(timeout=0.05)


def test_fake_stereo_on_a_real_time_clock_waits_for_the_frame():
    w = _world([_wall()], clock=SimClock(rate=1.0))
    cam = FakeStereo(w, SMALL, fps=4.0)
    a, b = cam.grab(), cam.grab()
    assert b.index == a.index + 1 and b.t - a.t == pytest.approx(0.25)
    assert w.clock.now() >= b.t


def test_open_stereo_fake_url():
    cam = open_stereo("fake://", config=SMALL)
    try:
        info = cam.info()
        assert info["size"] == [160, 120] and info["baseline_m"] == pytest.approx(0.30)
        assert cam.grab().left.shape == (120, 160)
    finally:
        cam.close()
    with pytest.raises(ValueError, match="fps"):
        FakeStereo(_world([]), SMALL, fps=0.0)


def test_true_rig_depth_of_the_raw_fake_images():
    from impep.vision import cyclopean_depth
    w = _world([_wall(2.0)])
    cam = FakeStereo(w)                          # distorted lenses, off-centre principal points
    rig = cam.true_rig()
    assert not rig.rectified and rig.baseline_m == pytest.approx(0.30)
    f = cam.grab()
    d = cyclopean_depth(f.left, f.right, rig)
    eyes_z = w.head.geometry.tilt_axis_to_eyes[2]
    z = d.rho * np.cos(d.theta) * np.cos(d.phi)   # the wall is a plane of constant Z in {E}
    assert d.valid.mean() > 0.6
    assert np.nanmedian(np.abs(z - (2.0 - eyes_z))) < 0.01


def test_fake_stereo_loses_frames_at_its_drop_rate():
    w = _world([_wall()])
    cam = FakeStereo(w, CameraConfig(width=32, height=24, focal_px=35.0), fps=10.0,
                     drop_rate=0.3)
    idx = [cam.grab().index for _ in range(40)]
    lost = idx[-1] + 1 - len(idx)
    assert cam.stats.dropped == lost and 5 <= lost <= 35
    assert all(b > a for a, b in zip(idx, idx[1:]))
    with pytest.raises(ValueError, match="drop_rate"):
        FakeStereo(w, SMALL, drop_rate=1.0)


def _all_shapes_world(seed=3):
    objects = (
        SceneObject("wall", "plane", np.array([0.3, 0.0, 4.0]), np.array([3.0, 1.2, 0.01]),
                    texture="noise", texture_scale=0.05, seed=1),
        SceneObject("side", "plane", np.array([-0.9, 0.0, 3.0]), np.array([4.0, 1.0, 0.01]),
                    normal=np.array([1.0, 0.0, 0.2]), texture="stripes", texture_scale=0.1,
                    seed=2),
        SceneObject("box", "box", np.array([-0.4, -0.2, 1.6]), np.array([0.4, 0.3, 0.5]),
                    texture="checker", texture_scale=0.05, seed=3),
        SceneObject("ball", "sphere", np.array([0.35, 0.15, 1.8]), np.array([0.5] * 3),
                    velocity=np.array([0.2, 0.0, 0.0]), texture="noise", seed=4),
        SceneObject("post", "cylinder", np.array([0.05, -0.3, 2.4]),
                    np.array([0.3, 0.8, 0.3]), texture="plain", albedo=0.4, seed=5),
    )
    return _world(objects, seed=seed)


@pytest.mark.parametrize("t", [0.0, 0.7])
def test_numba_renders_the_numpy_reference_images_and_truth(t):
    fast = StereoRenderer(_all_shapes_world(), SMALL)
    ref = StereoRenderer(_all_shapes_world(), SMALL, backend="numpy")
    assert fast.backend == "numba" and ref.backend == "numpy"
    a, b = fast.render(t), ref.render(t)
    for va, vb in ((a.left, b.left), (a.right, b.right)):
        assert set(np.unique(vb.object)) >= {-1, 0, 1, 2, 3, 4}    # every shape in view
        np.testing.assert_array_equal(va.object, vb.object)
        np.testing.assert_array_equal(np.isnan(va.depth), np.isnan(vb.depth))
        np.testing.assert_allclose(va.points, vb.points, atol=1e-9, rtol=0)
        # the same noise draws: only a rounding flip of one DN may differ
        diff = va.image.astype(int) - vb.image
        assert np.abs(diff).max() <= 1 and (diff != 0).mean() < 1e-3
    # the generators were consumed alike: the next frames agree too
    np.testing.assert_array_equal(fast.render(t + 0.1).right.image,
                                  ref.render(t + 0.1).right.image)


def test_numba_renders_the_calibration_target_like_the_reference():
    from impep.fakes.sim.camera_render import board_visible, calibration_poses
    board = Chessboard(9, 6, 0.04)
    imgs = []
    for backend in ("numba", "numpy"):
        r = StereoRenderer(_world([_wall(4.0)]), backend=backend)
        T_E_B = calibration_poses(r, board, 1, seed=3)[0]
        assert board_visible(r, board, T_E_B)
        r.place_target(board, r.world.head.pose("E", 0.0) @ T_E_B)
        pair = r.render(0.0, noise=False)
        assert (pair.left.object == -2).mean() > 0.05
        imgs.append(pair)
    a, b = imgs
    np.testing.assert_array_equal(a.left.object, b.left.object)
    np.testing.assert_allclose(a.left.depth, b.left.depth, atol=1e-9)
    assert np.abs(a.left.image.astype(int) - b.left.image).max() <= 1


def test_trace_agrees_between_backends():
    rays = np.random.default_rng(1).normal([0, 0, 1], 0.3, (500, 3))
    p = StereoRenderer(_all_shapes_world(), SMALL).trace(rays, "C2", 0.3)
    q = StereoRenderer(_all_shapes_world(), SMALL, backend="numpy").trace(rays, "C2", 0.3)
    np.testing.assert_array_equal(np.isnan(p), np.isnan(q))
    np.testing.assert_allclose(p, q, atol=1e-9)
    assert 0.2 < np.isfinite(p).all(axis=1).mean() < 0.9       # hits and escapes
    assert StereoRenderer(_all_shapes_world(), SMALL).trace(np.zeros((0, 3))).shape == (0, 3)


def test_renders_in_threads_give_the_serial_images():
    from concurrent.futures import ThreadPoolExecutor
    serial = [StereoRenderer(_all_shapes_world(seed=s), SMALL).render(0.2).left.image
              for s in (1, 2, 3, 4)]
    with ThreadPoolExecutor(4) as ex:
        threaded = list(ex.map(lambda s: StereoRenderer(_all_shapes_world(seed=s), SMALL)
                               .render(0.2).left.image, (1, 2, 3, 4)))
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a, b)


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend must be one of numba, numpy"):
        StereoRenderer(_world([_wall()]), SMALL, backend="cuda")


def test_numba_matches_the_reference_from_inside_a_room_box():
    # the camera inside a box (hit from inside, its bounding sphere around the camera), a
    # sphere behind the head, a cylinder cut by the image's edge
    objects = (SceneObject("room", "box", np.array([0.5, 0.0, 1.0]), np.array([6.0, 3.0, 7.0]),
                           texture="checker", texture_scale=0.3, seed=1),
               SceneObject("behind", "sphere", np.array([0.0, 0.0, -1.5]), np.array([0.8] * 3),
                           seed=2),
               SceneObject("post", "cylinder", np.array([0.75, 0.0, 2.0]),
                           np.array([0.3, 2.5, 0.3]), seed=3))
    a = StereoRenderer(_world(objects), SMALL).render(0.0)
    b = StereoRenderer(_world(objects), SMALL, backend="numpy").render(0.0)
    assert set(np.unique(b.left.object)) == {0, 2}
    np.testing.assert_array_equal(a.left.object, b.left.object)
    np.testing.assert_allclose(a.left.points, b.left.points, atol=1e-9)
    assert np.abs(a.left.image.astype(int) - b.left.image).max() <= 1


def _scenario_file(tmp_path, cameras: str):
    p = tmp_path / "cams.toml"
    p.write_text('[scenario]\nname = "cams"\nseed = 3\n\n[[object]]\nname = "wall"\n'
                 'shape = "plane"\nposition = [0.0, 0.0, 3.0]\nsize = [20.0, 20.0, 0.01]\n\n'
                 + cameras)
    return p


def test_scenario_cameras_differ_as_the_file_says_and_reproducibly(tmp_path):
    from impep.fakes.sim.camera_response import CameraResponse
    from impep.fakes.sim.world import load_scenario
    path = _scenario_file(tmp_path, "[cameras.right]\ngain = 0.7\ngamma = 1.2\nblur_px = 1.0\n"
                                    "noise_dn = 2.0\nshift_y_px = 0.5\n\n[cameras.left]\n"
                                    "vignetting = 0.2\n")
    sc = load_scenario(str(path))
    assert sc.cameras == (CameraResponse(vignetting=0.2),
                          CameraResponse(gain=0.7, gamma=1.2, blur_px=1.0, noise_dn=2.0,
                                         shift_y_px=0.5))
    assert load_scenario("empty").cameras == (None, None)        # the calibration's
    left, right = load_scenario("lab").cameras                     # mildly different
    assert left.vignetting > 0 and 0.8 < right.gain < 1 and right.shift_y_px == 0
    pairs = [StereoRenderer(World(sc), SMALL).render(0.0) for _ in range(2)]
    plain = StereoRenderer(World(load_scenario(str(_scenario_file(tmp_path, "")))),
                           SMALL).render(0.0)
    assert np.array_equal(pairs[0].right.image, pairs[1].right.image)     # seeded
    assert pairs[0].right.image.mean() < 0.75 * plain.right.image.mean()
    # the left camera's vignetting darkens its corners, not its centre
    l, p = pairs[0].left.image.astype(float), plain.left.image.astype(float)
    assert abs(l[50:70, 70:90].mean() - p[50:70, 70:90].mean()) < 1.5
    assert l[:15, :20].mean() < 0.9 * p[:15, :20].mean()


@pytest.mark.parametrize("table, words", [
    ("[cameras.right]\ngian = 0.7\n", ["cameras.right.gian", "unknown key", "gain"]),
    ("[cameras.middle]\ngain = 1.0\n", ["cameras.middle", "left and right"]),
    ("[cameras.left]\ngain = -1.0\n", ["cameras.left", "gain > 0"]),
    ("[cameras.left]\nblur_px = \"soft\"\n", ["cameras.left.blur_px", "finite number"]),
    ("cameras = 3\n", ["cameras must be a table"]),
])
def test_a_bad_camera_table_is_one_error_naming_the_file_and_key(tmp_path, table, words):
    from impep.fakes.sim.world import ScenarioError, load_scenario
    path = _scenario_file(tmp_path, "") if table.startswith("cameras =") else \
        _scenario_file(tmp_path, table)
    if table.startswith("cameras ="):
        path.write_text(table + path.read_text())
    with pytest.raises(ScenarioError) as exc:
        load_scenario(str(path))
    msg = str(exc.value)
    assert str(path) in msg and all(w in msg for w in words), msg
