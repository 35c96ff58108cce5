"""Stereo calibration on the fake: recovers the renderer's cameras; refuses bad collections."""

import math

import numpy as np
import pytest

from impep.calibration.stereo import (CalibrationError, Chessboard, Coverage, calibrate,
                                      collect_live_views, detect_corners, detect_view)
from impep.config import CameraConfig
from impep.fakes.cameras import FakeStereo
from impep.fakes.sim.camera_render import (StereoRenderer, board_visible, calibration_poses, render_calibration_views)
from impep.fakes.sim.world import World, load_scenario
from impep.geometry import R_CAM_E, Transform
from impep.vision import StereoRig, cyclopean_depth

BOARD = Chessboard()
N_VIEWS = 8


@pytest.fixture(scope="module")
def fake_calibration():
    world = World(load_scenario("empty"), seed=0)
    renderer = StereoRenderer(world)
    poses = calibration_poses(renderer, BOARD, N_VIEWS, seed=0)
    views = []
    for k, pair, T_C1_B in render_calibration_views(renderer, BOARD, poses):
        view = detect_view(pair.left.image, pair.right.image, BOARD, k, T_C1_B)
        assert view is not None, f"scripted view {k} not detected"
        views.append(view)
    cal = calibrate(views, BOARD, (640, 480), sigma_min_range_m=1.0)
    return renderer, views, cal


def test_calibration_recovers_the_renderers_cameras(fake_calibration):
    renderer, views, cal = fake_calibration
    f_true = renderer.cameras[0].focal_px
    b_true = renderer.baseline
    assert abs(cal.focal_px / f_true - 1) < 0.005          # the figure: 0.5%
    assert abs(cal.baseline_m / b_true - 1) < 0.005
    for K, cam in ((cal.K1, renderer.cameras[0]), (cal.K2, renderer.cameras[1])):
        assert abs(K[0, 0] / cam.K[0, 0] - 1) < 0.005
        assert abs(K[0, 2] - cam.K[0, 2]) < 3.0 and abs(K[1, 2] - cam.K[1, 2]) < 3.0
    # the lens's barrel distortion is found, with its sign
    assert cal.D1[0] < 0 and abs(cal.D1[0] - renderer.cameras[0].dist[0]) < 0.02
    # the cameras are side by side: the right one at +b along the left one's x
    assert cal.T[0] < 0 and abs(cal.T[0] + b_true) < 0.003
    assert cal.rms < 0.3 and cal.view_rms.shape == (N_VIEWS, 2)
    assert np.all(cal.view_rms < 0.5)


def test_sigma_min_is_measured_from_the_known_geometry(fake_calibration):
    _, views, cal = fake_calibration
    assert 0 < cal.sigma_disparity_px < 0.5
    # σmin at 1 m from σδ: ρ² σδ / (f b)
    assert cal.sigma_min_m == pytest.approx(cal.sigma_disparity_px / (cal.focal_px
                                                                      * cal.baseline_m))
    assert np.all(cal.view_depth_rms_m < 0.01) and np.all(cal.view_distance_m > 0.7)


def test_saved_calibration_loads_into_the_depth_pipeline(fake_calibration, tmp_path):
    renderer, _, cal = fake_calibration
    paths = cal.save(tmp_path)
    assert sorted(p.name for p in paths) == ["left.yaml", "right.yaml", "stereo.yaml"]
    assert not list(tmp_path.glob(".*.tmp"))
    ros = (tmp_path / "left.yaml").read_text()
    assert "distortion_model: plumb_bob" in ros and "projection_matrix:" in ros
    assert "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [" in ros
    rig = StereoRig.load(tmp_path)
    assert rig.focal_px == pytest.approx(cal.focal_px)
    assert rig.baseline_m == pytest.approx(cal.baseline_m)
    assert rig.sigma_min == pytest.approx(cal.sigma_min_m)
    assert not rig.rectified
    # the whole chain: raw distorted images of the lab, rectified with the calibration
    world = World.from_scenario("lab")
    lab = StereoRenderer(world, rng=np.random.default_rng(5))
    pair = lab.render(0.0)
    d = cyclopean_depth(pair.left.image, pair.right.image, rig)
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    P = rig.P1
    rays_rect = np.stack([(u - P[0, 2]) / P[0, 0], (v - P[1, 2]) / P[1, 1],
                          np.ones_like(u)], -1).reshape(-1, 3)
    p_rect = lab.trace(rays_rect @ rig.R1, "C1", 0.0) @ rig.R1.T
    p_rect[:, 0] -= rig.baseline_m / 2
    rho_true = np.linalg.norm(p_rect, axis=1).reshape(480, 640)
    ok = d.valid & (rho_true > 1.0) & (rho_true < 2.5)
    assert ok.sum() > 20000
    rel = np.abs(d.rho[ok] - rho_true[ok]) / rho_true[ok]
    assert np.median(rel) < 0.02


def test_rectifying_at_the_matchers_scale_is_rectifying_then_averaging(fake_calibration,
                                                                       tmp_path):
    import cv2

    from impep.vision.stereo import compute_disparity
    _, _, cal = fake_calibration
    cal.save(tmp_path)
    rig = StereoRig.load(tmp_path)
    pair = StereoRenderer(World.from_scenario("lab"), rng=np.random.default_rng(5)).render(0.0)
    small = rig.rectify_for_matching(pair.left.image, pair.right.image)
    full = rig.rectify(pair.left.image, pair.right.image)
    averaged = [cv2.resize(f, rig.matcher_size, interpolation=cv2.INTER_AREA) for f in full]
    for a, b in zip(small, averaged):
        assert a.shape == b.shape == (240, 320) and a.dtype == np.uint8
        # the two interpolate in a different order: ~1 grey level apart on a texture whose
        # standard deviation is ~21 (the image borders, filled by each remap, left out)
        diff = np.abs(a.astype(int) - b.astype(int))[8:-8, 8:-8]
        assert np.median(diff) <= 1 and diff.mean() < 2.5
    d_small = compute_disparity(*small, rig, full_resolution=False, prescaled=True)
    d_full = compute_disparity(*full, rig, full_resolution=False)
    both = np.isfinite(d_small.disparity) & np.isfinite(d_full.disparity)
    assert both.mean() > 0.6
    # the same disparities to within the sub-pixel refinement's noise (full-size px)
    assert np.median(np.abs(d_small.disparity[both] - d_full.disparity[both])) < 0.2
    with pytest.raises(ValueError, match="expected 320 x 240"):
        compute_disparity(*full, rig, prescaled=True)


def test_too_few_views_is_an_error_that_says_so(fake_calibration):
    _, views, _ = fake_calibration
    with pytest.raises(CalibrationError, match="only 3 usable views of the 10 taken"):
        calibrate(views[:3], BOARD, (640, 480), min_views=5, views_taken=10)


def test_a_target_never_seen_is_an_error():
    with pytest.raises(CalibrationError, match="never seen"):
        calibrate([], BOARD, (640, 480), views_taken=12)


def test_a_board_out_of_view_is_not_detected():
    world = World(load_scenario("empty"))
    r = StereoRenderer(world, CameraConfig(width=320, height=240, focal_px=350.0))
    behind = Transform(R_CAM_E.T, np.array([0.0, 0.0, -1.0]))        # behind the head
    assert not board_visible(r, BOARD, behind)
    (_, pair, _), = render_calibration_views(r, BOARD, [behind])
    assert detect_corners(pair.left.image, BOARD) is None
    assert detect_view(pair.left.image, pair.right.image, BOARD) is None
    assert r.board_pose is None                       # the script removes the board after


def test_scripted_poses_are_seen_whole_by_both_cameras():
    world = World(load_scenario("empty"))
    r = StereoRenderer(world)
    poses = calibration_poses(r, BOARD, 12, seed=3)
    assert len(poses) == 12
    assert all(board_visible(r, BOARD, T) for T in poses)
    tilts = [math.degrees(math.acos(np.clip(T.R[2, 2], -1, 1))) for T in poses]
    assert max(tilts) > 15                            # tilted views constrain the focal length
    with pytest.raises(ValueError, match="at least one"):
        calibration_poses(r, BOARD, 0)


def test_coverage_feedback_names_what_is_missing(fake_calibration):
    _, views, _ = fake_calibration
    cov = Coverage(640, 480)
    assert cov.fraction == 0 and "top left" in cov.describe()
    cov.add(views[0], BOARD)
    assert not cov.is_new(views[0], BOARD)
    before = cov.fraction
    for v in views[1:]:
        if cov.is_new(v, BOARD):
            cov.add(v, BOARD)
    assert cov.fraction > before


def test_live_collection_from_a_camera_that_never_sees_the_board():
    world = World(load_scenario("lab"))
    cam = FakeStereo(world, CameraConfig(width=320, height=240, focal_px=350.0), fps=5.0)
    lines = []
    with pytest.raises(CalibrationError, match="never seen in both cameras in 4 frames"):
        collect_live_views(cam, BOARD, 4, timeout=0.5, feedback=lines.append)
    assert lines == []
    cam.close()


def test_live_collection_takes_distinct_views_of_a_moving_board():
    world = World(load_scenario("empty"))
    cam = FakeStereo(world, fps=1.0)
    poses = calibration_poses(cam.renderer, BOARD, 3, seed=1)

    def board_at(t):        # the user holds the board at each pose for two frames
        k = int(t // 2.0)
        return world.head.pose("E", t) @ poses[k] if k < len(poses) else None
    cam.renderer.place_target(BOARD, board_at)
    lines = []
    views = collect_live_views(cam, BOARD, 3, timeout=10.0, feedback=lines.append)
    assert len(views) == 3 and len(lines) == 3
    assert [v.index for v in views] == [0, 2, 4]      # the repeated pose is not taken twice
    assert "coverage" in lines[-1]
    cam.close()


def test_images_of_another_size_than_the_rig_says_are_refused(fake_calibration):
    _, views, _ = fake_calibration
    with pytest.raises(CalibrationError, match="deliver 640x480 images but the calibration is "
                                               "for 800x600"):
        calibrate(views, BOARD, (800, 600))


def test_the_calibrated_rig_keeps_the_range_its_sigma_min_holds_at(fake_calibration):
    _, _, cal = fake_calibration
    rig = cal.rig()
    assert rig.sigma_min_range_m == cal.sigma_min_range_m == 1.0
    assert rig.sigma_disparity_px == pytest.approx(cal.sigma_disparity_px)


def test_impep_calibrate_stereo_removes_the_fake_cameras_differences(tmp_path, capsys,
                                                                       monkeypatch):
    """Cameras that differ (the right one darker, another gamma, out of focus, noisier and
    1.5 px lower; the left one vignetted): the calibration still recovers the renderer's
    focal length and baseline within 0.5 %, and its rectification removes the vertical
    misalignment."""
    import dataclasses

    import cv2

    import impep.fakes.sim.world as world_mod
    from impep.cli.calibrate import main
    from impep.fakes.sim.camera_response import CameraResponse

    shift = 1.5
    cameras = (CameraResponse(vignetting=0.15),
               CameraResponse(gain=0.8, gamma=1.1, blur_px=0.7, noise_dn=1.0,
                              shift_y_px=shift))
    plain = world_mod.load_scenario

    def differing(name):
        return dataclasses.replace(plain(name), cameras=cameras)
    monkeypatch.setattr(world_mod, "load_scenario", differing)
    out = tmp_path / "cal"
    assert main(["stereo", "--fake", "--out", str(out), "--views", "8"]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith("renderer:"))
    errors = [float(tok.strip("(%),")) for tok in line.split() if tok.startswith("(")]
    assert len(errors) == 2 and all(abs(e) < 0.5 for e in errors)
    rig = StereoRig.load(out / "stereo.yaml")
    renderer = StereoRenderer(World(differing("empty"), seed=0))
    naive = StereoRenderer(World(plain("empty"), seed=0)).true_rig()     # blind to the shift
    poses = calibration_poses(renderer, BOARD, 3, seed=4)
    views = [detect_view(pair.left.image, pair.right.image, BOARD, k, T)
             for k, pair, T in render_calibration_views(renderer, BOARD, poses)]
    assert all(v is not None for v in views)

    def row_offsets(r):
        """Rectified left row − right row of every corner (px)."""
        out = []
        for view in views:
            ul = cv2.undistortPoints(view.left.reshape(-1, 1, 2), r.K1, r.D1, R=r.R1,
                                     P=r.P1).reshape(-1, 2)
            ur = cv2.undistortPoints(view.right.reshape(-1, 1, 2), r.K2, r.D2, R=r.R2,
                                     P=r.P2).reshape(-1, 2)
            out.append(ul[:, 1] - ur[:, 1])
        return np.concatenate(out)
    # the right image's 1.5 px drop is there for a rig that does not know of it …
    assert abs(np.median(row_offsets(naive)) + shift) < 0.2
    # … and the calibration removes it: a corner falls on the same row in both images
    rows = row_offsets(rig)
    assert abs(np.median(rows)) < 0.1 and np.percentile(np.abs(rows), 95) < 0.3
    # the renderer's own rig knows the shift too
    assert abs(np.median(row_offsets(renderer.true_rig()))) < 0.1
