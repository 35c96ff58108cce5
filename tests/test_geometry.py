"""Frames and rotations: property tests (hypothesis) and the conventions spelled out."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from impep import geometry as g

angle = st.floats(-math.pi, math.pi, allow_nan=False)
small = st.floats(-1.4, 1.4, allow_nan=False)   # away from the pitch singularity
dist = st.floats(0.01, 100.0, allow_nan=False)
vec = st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3)


def is_rotation(R):
    return np.allclose(R.T @ R, np.eye(3), atol=1e-12) and math.isclose(
        np.linalg.det(R), 1.0, abs_tol=1e-12)


@given(angle, angle, angle)
def test_ypr_is_a_rotation_and_inverts(y, p, r):
    R = g.rotation_ypr(y, p, r)
    assert is_rotation(R)
    y2, p2, r2 = g.ypr_from_matrix(R)
    assert np.allclose(g.rotation_ypr(y2, p2, r2), R, atol=1e-9)


@given(small, small, small)
def test_ypr_small_angles_match_the_rotation_vector(y, p, r):
    # R(δy, δp, δr) ≈ exp([ω×]) with ω = (δr, δp, δy): first order in the angles
    eps = 1e-4
    R = g.rotation_ypr(eps * y, eps * p, eps * r)
    W = g.axis_angle(np.array([eps * r, eps * p, eps * y]))
    assert np.allclose(R, W, atol=5e-8)


@given(angle, st.floats(-1.2, 1.2))
def test_head_rotation_points_the_gaze(pan, tilt):
    R = g.head_rotation(pan, tilt)
    assert is_rotation(R)
    rho, theta, phi = g.cartesian_to_spherical(R @ np.array([0.0, 0.0, 1.0]))
    assert math.isclose(rho, 1.0, abs_tol=1e-12)
    assert math.isclose(phi, tilt, abs_tol=1e-9)
    if abs(math.cos(tilt)) > 1e-6:
        assert math.isclose(g.wrap_angle(theta - pan), 0.0, abs_tol=1e-9)


@given(dist, angle, st.floats(-1.5, 1.5))
def test_spherical_round_trip(rho, theta, phi):
    p = g.spherical_to_cartesian(rho, theta, phi)
    r2, t2, f2 = g.cartesian_to_spherical(p)
    assert math.isclose(r2, rho, rel_tol=1e-12)
    assert math.isclose(f2, phi, abs_tol=1e-9)
    assert math.isclose(g.wrap_angle(t2 - theta), 0.0, abs_tol=1e-9)


def test_axes_conventions():
    # azimuth positive to the left (+X), elevation positive up (+Y), gaze along +Z
    assert np.allclose(g.cartesian_to_spherical([1, 0, 0])[1], math.pi / 2)
    assert np.allclose(g.cartesian_to_spherical([0, 1, 0])[2], math.pi / 2)
    # a positive pan turns the gaze to the left
    assert g.head_rotation(0.3, 0.0)[0, 2] > 0


@given(angle, angle, angle)
def test_quaternion_round_trip(y, p, r):
    R = g.rotation_ypr(y, p, r)
    q = g.quat_from_matrix(R)
    assert math.isclose(np.linalg.norm(q), 1.0, abs_tol=1e-12) and q[0] >= 0
    assert np.allclose(g.matrix_from_quat(q), R, atol=1e-9)


def transforms():
    return st.tuples(angle, angle, angle, vec).map(
        lambda a: g.Transform(g.rotation_ypr(a[0], a[1], a[2]), np.array(a[3])))


@given(transforms(), transforms(), vec)
def test_transform_inverse_and_composition(A, B, p):
    p = np.array(p)
    assert np.allclose((A @ A.inverse()).matrix(), np.eye(4), atol=1e-9)
    assert np.allclose((A @ B).apply(p), A.apply(B.apply(p)), atol=1e-9)
    assert np.allclose((A @ B).matrix(), A.matrix() @ B.matrix(), atol=1e-9)
    assert np.allclose(A.inverse().apply(A.apply(p)), p, atol=1e-9)


@settings(max_examples=50)
@given(angle, st.floats(-0.8, 0.5), st.sampled_from(["E", "C1", "C2", "M1", "M2", "I"]),
       st.sampled_from(["E", "C1", "C2", "M1", "M2", "I", "PT"]))
def test_head_frames_chain(pan, tilt, a, b):
    h = g.HeadGeometry()
    T_ab = h.transform(a, b, pan, tilt)
    T_ba = h.transform(b, a, pan, tilt)
    assert is_rotation(T_ab.R)
    assert np.allclose((T_ab @ T_ba).matrix(), np.eye(4), atol=1e-9)
    # via {E}: a ← E ← b
    assert np.allclose(T_ab.matrix(), (h.transform(a, "E", pan, tilt)
                                       @ h.transform("E", b, pan, tilt)).matrix(), atol=1e-9)


def test_stereo_extrinsic_is_the_baseline():
    h = g.HeadGeometry(baseline=0.3)
    T = h.c1_from_c2()
    assert np.allclose(T.R, np.eye(3))
    assert np.allclose(T.t, [0.3, 0.0, 0.0])     # right camera at +x (right) in the left's frame
    # the cameras look where {E} looks
    assert np.allclose(h.e_from_c1().rotate([0, 0, 1]), [0, 0, 1])


def test_frames_rotate_with_the_head_but_keep_their_offsets():
    h = g.HeadGeometry()
    for pan, tilt in ((0.0, 0.0), (0.7, -0.3)):
        d = h.frame("C1", pan, tilt).t - h.frame("C2", pan, tilt).t
        assert math.isclose(np.linalg.norm(d), h.baseline, rel_tol=1e-12)


def test_unknown_frame_is_named():
    with pytest.raises(ValueError, match="unknown frame 'Q'"):
        g.HeadGeometry().frame("Q")


def test_wrap_angle():
    assert g.wrap_angle(math.pi) == math.pi
    assert g.wrap_angle(-math.pi) == math.pi
    assert math.isclose(g.wrap_angle(3 * math.pi / 2), -math.pi / 2)
