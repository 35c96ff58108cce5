"""Frames of the IMPEP head, rotations and spherical coordinates.

Frames (Ferreira et al., CogSys 2008, "Platform description"; all right-handed, metres):

=======  ====================================================================================
{PT}     the pan-tilt base, fixed to the robot: X left, Y up, Z forward (the neck's heading).
{E}      egocentric: origin at the cyclopean point midway between the cameras, rotating with
         the head; X left, Y up, Z along the gaze. The BVM lives in {E}.
{C1}     left camera, OpenCV convention: x right, y down, z along the optical axis.
{C2}     right camera, same convention; {C1} → {C2} is the stereo extrinsic.
{M1}     left microphone, {M2} right microphone (axes parallel to {E}).
{I}      the inertial unit (Xsens convention: x forward, y left, z up, when mounted upright).
=======  ====================================================================================

Spherical coordinates in {E} (and in {PT}): azimuth θ = atan2(x, z), positive to the left;
elevation φ = atan2(y, √(x² + z²)), positive up; distance ρ = ‖p‖. So the gaze axis is
θ = φ = 0, and a positive pan turns the head towards positive θ.

Rotation matrices act on column vectors: ``p_A = R_AB @ p_B`` maps coordinates in B to A.
A :class:`Transform` holds (R_AB, t_AB) so that ``p_A = R_AB p_B + t_AB``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_ypr(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R(y, p, r) of Ferreira et al. 2011, sec. 4.1.2 (eq. 2, Θ ← Θ·R(δy, δp, δr)), in {I}.

    Yaw about z (up), pitch about y (left), roll about x (forward), composed intrinsically:
    R = R_z(y) · R_y(p) · R_x(r). The paper's text gives the matrix only as a figure that did not
    survive; this is the Z-Y-X (aerospace) convention that its yaw/pitch/roll naming implies.
    For small angles R ≈ I + [ω×]·δt with ω = (δr, δp, δy)/δt in (x, y, z).
    """
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def ypr_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_ypr` (pitch in [-π/2, π/2])."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    return yaw, pitch, roll


def head_rotation(pan: float, tilt: float) -> np.ndarray:
    """R_PT,E: the head's orientation for the given joint angles (rad).

    Pan turns about {PT}'s Y (up); tilt then turns about the panned X (left) axis, positive
    raising the gaze, hence R_x(−tilt).
    """
    return rot_y(pan) @ rot_x(-tilt)


def skew(w: np.ndarray) -> np.ndarray:
    """[w×], the cross-product matrix."""
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def axis_angle(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (rad), Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3) + skew(w)
    K = skew(w / a)
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z) (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------
# Spherical coordinates (vectorised: any leading shape, last axis xyz)


def cartesian_to_spherical(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ρ, θ, φ) of points ``p`` (..., 3) in a frame with X left, Y up, Z forward."""
    p = np.asarray(p, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho = np.sqrt(x * x + y * y + z * z)
    theta = np.arctan2(x, z)
    phi = np.arctan2(y, np.hypot(x, z))
    return rho, theta, phi


def spherical_to_cartesian(rho, theta, phi) -> np.ndarray:
    """Points (..., 3) from distance ρ (m), azimuth θ and elevation φ (rad)."""
    rho, theta, phi = np.broadcast_arrays(np.asarray(rho, float), np.asarray(theta, float),
                                          np.asarray(phi, float))
    c = np.cos(phi)
    return np.stack([rho * c * np.sin(theta), rho * np.sin(phi), rho * c * np.cos(theta)],
                    axis=-1)


def direction(theta, phi) -> np.ndarray:
    """Unit vectors (..., 3) of the directions (θ, φ)."""
    return spherical_to_cartesian(1.0, theta, phi)


def wrap_angle(a):
    """Angle(s) wrapped to ]−π, π]."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


# --------------------------------------------------------------------------------------------
# Rigid transforms and the head's frames


@dataclass(frozen=True)
class Transform:
    """A rigid transform: ``p_A = R @ p_B + t`` (R (3, 3) rotation, t (3,) metres)."""

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> "Transform":
        return Transform(np.eye(3), np.zeros(3))

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Map points (..., 3) from B to A."""
        return np.asarray(p, dtype=float) @ self.R.T + self.t

    def rotate(self, v: np.ndarray) -> np.ndarray:
        """Map free vectors (..., 3) from B to A (no translation)."""
        return np.asarray(v, dtype=float) @ self.R.T

    def inverse(self) -> "Transform":
        return Transform(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: "Transform") -> "Transform":
        """(A←B) @ (B←C) = A←C."""
        return Transform(self.R @ other.R, self.R @ other.t + self.t)

    def matrix(self) -> np.ndarray:
        """The 4×4 homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R, self.t
        return M


#: {E} (X left, Y up, Z forward) → OpenCV camera axes (x right, y down, z forward).
R_CAM_E = np.diag([-1.0, -1.0, 1.0])

#: {E} → Xsens axes when the IMU is mounted upright facing forward (x fwd, y left, z up).
R_IMU_E = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class HeadGeometry:
    """Where the sensors sit on the head (metres, in {E} unless said otherwise).

    tilt_axis_to_eyes: the cyclopean point relative to the intersection of the pan and tilt
    axes, in the tilted head frame; baseline: distance between the camera centres;
    mic_left/right: microphone positions in {E}; imu_position in {E} and R_E_I, the IMU's
    mounting rotation ({I} → {E}).
    """

    tilt_axis_to_eyes: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.10, 0.05]))
    baseline: float = 0.30
    mic_left: np.ndarray = field(default_factory=lambda: np.array([0.075, 0.02, -0.03]))
    mic_right: np.ndarray = field(default_factory=lambda: np.array([-0.075, 0.02, -0.03]))
    imu_position: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.05, -0.05]))
    R_E_I: np.ndarray = field(default_factory=lambda: R_IMU_E.T.copy())

    def pt_from_e(self, pan: float, tilt: float) -> Transform:
        """{PT} ← {E} for joint angles (rad)."""
        R = head_rotation(pan, tilt)
        return Transform(R, R @ np.asarray(self.tilt_axis_to_eyes, float))

    def e_from_c1(self) -> Transform:
        """{E} ← {C1}: left camera at +baseline/2 along X (left)."""
        return Transform(R_CAM_E.T, np.array([self.baseline / 2, 0.0, 0.0]))

    def e_from_c2(self) -> Transform:
        """{E} ← {C2}: right camera at −baseline/2 along X."""
        return Transform(R_CAM_E.T, np.array([-self.baseline / 2, 0.0, 0.0]))

    def c1_from_c2(self) -> Transform:
        """The stereo extrinsic {C1} ← {C2} (OpenCV's R, T map C1 points to C2: its inverse)."""
        return self.e_from_c1().inverse() @ self.e_from_c2()

    def e_from_m1(self) -> Transform:
        return Transform(np.eye(3), np.asarray(self.mic_left, float))

    def e_from_m2(self) -> Transform:
        return Transform(np.eye(3), np.asarray(self.mic_right, float))

    def e_from_i(self) -> Transform:
        return Transform(np.asarray(self.R_E_I, float), np.asarray(self.imu_position, float))

    #: the frames :meth:`frame` knows, and {E} ← that frame (None: {E} itself; PT: the base)
    _FROM_E = {"PT": None, "E": None, "C1": "e_from_c1", "C2": "e_from_c2", "M1": "e_from_m1",
               "M2": "e_from_m2", "I": "e_from_i"}

    def frame(self, name: str, pan: float = 0.0, tilt: float = 0.0) -> Transform:
        """{PT} ← {name} for name in E, PT, C1, C2, M1, M2, I."""
        key = name.upper()
        if key not in self._FROM_E:
            raise ValueError(f"unknown frame {name!r}; frames are {', '.join(self._FROM_E)}")
        if key == "PT":
            return Transform.identity()
        pt_e = self.pt_from_e(pan, tilt)
        e_from = self._FROM_E[key]
        return pt_e if e_from is None else pt_e @ getattr(self, e_from)()

    def transform(self, to: str, frm: str, pan: float = 0.0, tilt: float = 0.0) -> Transform:
        """{to} ← {frm} at the given joint angles."""
        return self.frame(to, pan, tilt).inverse() @ self.frame(frm, pan, tilt)
