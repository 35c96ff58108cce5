"""The census band search and the camera response against known shifts on synthetic
textures."""

import numpy as np
import pytest

from impep.fakes.sim.camera_response import DIFFERING_RIGHT, CameraResponse, apply_response
from impep.vision import coarse_to_fine as C


def _texture(h=200, w=320, seed=0):
    import cv2
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.5)
    return (base - base.mean()) * 4 + 128


def _shifted(img, s):
    import cv2
    h, w = img.shape
    x = np.arange(w, dtype=np.float32)[None, :] + np.float32(s) + np.zeros((h, 1), np.float32)
    y = np.arange(h, dtype=np.float32)[:, None] + np.zeros((1, w), np.float32)
    return cv2.remap(img, x, y, cv2.INTER_CUBIC)


@pytest.mark.parametrize("true", [12.0, 12.3, 12.5, 12.8])
def test_band_match_finds_a_known_shift_from_a_guess_most_of_a_pixel_off(true):
    base = _texture()
    left = np.clip(base, 0, 255).astype(np.uint8)
    right = np.clip(_shifted(base, true), 0, 255).astype(np.uint8)
    guess = np.full(left.shape, true + 0.8, np.float32)
    d, cost, curv, uniq = C.band_match(left, right, guess)
    inner = np.s_[10:-10, 30:-30]
    assert np.nanmedian(np.abs(d[inner] - true)) < 0.06
    assert np.mean(np.isfinite(d[inner])) > 0.95
    assert np.nanmedian(curv[inner]) > 0 and np.nanmedian(uniq[inner]) > 0


def test_census_cost_is_blind_to_gain_and_gamma():
    base = _texture(seed=1)
    left = np.clip(base, 0, 255).astype(np.uint8)
    right = np.clip(_shifted(base, 9.4), 0, 255).astype(np.uint8)
    dark = apply_response(right, CameraResponse(gain=0.7, gamma=1.2))
    guess = np.full(left.shape, 9.0, np.float32)
    d_same, *_ = C.band_match(left, right, guess)
    d_dark, *_ = C.band_match(left, dark, guess)
    inner = np.s_[10:-10, 30:-30]
    assert abs(np.nanmedian(d_dark[inner]) - 9.4) < 0.08
    assert abs(np.nanmedian(d_dark[inner]) - np.nanmedian(d_same[inner])) < 0.05


def test_smoothing_keeps_a_depth_edge():
    d = np.full((40, 40), 10.0, np.float32)
    d[:, 20:] = 20.0
    d += np.random.default_rng(2).normal(0, 0.2, d.shape).astype(np.float32)
    out, dev = C.smooth_disparity(d)
    assert np.all(np.abs(out[:, :19] - 10) < 1) and np.all(np.abs(out[:, 21:] - 20) < 1)
    assert np.std(out[5:-5, 3:17] - 10) < 0.5 * np.std(d[5:-5, 3:17] - 10)


def test_camera_response_is_seeded_and_neutral_by_default():
    img = np.clip(_texture(seed=3), 0, 255).astype(np.uint8)
    assert apply_response(img, CameraResponse()) is img
    a = apply_response(img, DIFFERING_RIGHT, np.random.default_rng(4))
    b = apply_response(img, DIFFERING_RIGHT, np.random.default_rng(4))
    assert np.array_equal(a, b) and a.mean() < 0.8 * img.mean()
    with pytest.raises(ValueError):
        apply_response(img, CameraResponse(noise_dn=1.0))
