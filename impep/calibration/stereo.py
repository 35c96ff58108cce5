"""Stereo calibration (Ferreira et al., CogSys 2008, "Stereovision Calibration"; docs/design.md).

Views of a chessboard are collected (live: :func:`collect_live_views` takes a view when the
board is seen well in both cameras and adds coverage; the fake: a scripted set of poses),
the corners detected to sub-pixel precision, both cameras calibrated and then the pair
(OpenCV's Zhang calibration and stereo calibration), the pair rectified, and σmin — the
smallest depth error of the rig, the σ of the vision sensor model σρ = σmin/λ — measured
from the target at known geometry (:func:`measure_sigma_min`). The result is written as
OpenCV FileStorage YAML (``stereo.yaml``, read back by :meth:`impep.vision.StereoRig.load`)
and one ROS ``camera_info`` YAML per camera (``left.yaml``, ``right.yaml``).

The target. Board frame {B} follows OpenCV's calibration convention: origin at the first
inner corner, x along the columns of inner corners, y along the rows, z into the board (so a
board facing the camera has its z along the camera's optical axis). Corners are numbered row
by row, x fastest, exactly as ``cv2.findChessboardCorners`` returns them for a (cols, rows)
pattern.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

log = logging.getLogger("impep.calibration.stereo")


@dataclass(frozen=True)
class Chessboard:
    """A chessboard of ``cols`` × ``rows`` *inner* corners and squares of ``square`` m.

    The printed board has (cols + 1) × (rows + 1) squares and a white ``margin`` (m) around
    them; the square at the first corner's upper left is black.
    """

    cols: int = 9
    rows: int = 6
    square: float = 0.04
    margin: float = 0.03

    def __post_init__(self) -> None:
        if not (isinstance(self.cols, int) and isinstance(self.rows, int)
                and self.cols >= 3 and self.rows >= 3):
            raise ValueError(f"a chessboard needs >= 3 x 3 inner corners, got "
                             f"{self.cols} x {self.rows}")
        if not self.square > 0 or self.margin < 0:
            raise ValueError(f"chessboard square must be > 0 m and margin >= 0 m, got "
                             f"{self.square}, {self.margin}")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows): the ``patternSize`` OpenCV's detectors take."""
        return self.cols, self.rows

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> np.ndarray:
        """The inner corners in {B}: (cols·rows, 3) float32, metres, z = 0."""
        xs, ys = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.zeros((self.n_corners, 3), np.float32)
        pts[:, 0] = xs.ravel() * self.square
        pts[:, 1] = ys.ravel() * self.square
        return pts

    @property
    def centre(self) -> np.ndarray:
        """The centre of the corner grid in {B} (3,), m."""
        return np.array([(self.cols - 1) * self.square / 2, (self.rows - 1) * self.square / 2,
                         0.0])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1): the printed sheet in {B}, squares plus margin (m)."""
        s, m = self.square, self.margin
        return -s - m, self.cols * s + m, -s - m, self.rows * s + m

    def reflectance(self, x: np.ndarray, y: np.ndarray, blur: np.ndarray | float = 0.0,
                    black: float = 0.06, white: float = 0.9) -> np.ndarray:
        """Reflectance at board points (x, y) in {B} (m), box-filtered over ``blur`` m.

        The square wave sign(sin(πx/s)) is replaced by clip(2 s sin(πx/s) / (π w), −1, 1),
        a linear ramp of width w across each edge: the pixel-footprint average of the square
        wave, so that rendered corners have the sub-pixel edges a real lens gives.
        """
        s = self.square
        w = np.maximum(np.asarray(blur, float), 1e-6)
        # the outer squares keep their colour up to the sheet's margin: clip the coordinate
        # to their centres, and fade to the white margin over the same footprint
        xc = np.clip(x, -s / 2, (self.cols - 0.5) * s)
        yc = np.clip(y, -s / 2, (self.rows - 0.5) * s)
        gx = np.clip(2 * s * np.sin(np.pi * xc / s) / (np.pi * w), -1.0, 1.0)
        gy = np.clip(2 * s * np.sin(np.pi * yc / s) / (np.pi * w), -1.0, 1.0)
        checker = 0.5 - 0.5 * gx * gy   # the square at the first corner's upper left: black

        def ramp(a):
            return np.clip(a / w + 0.5, 0.0, 1.0)

        inside = (ramp(x + s) * ramp(self.cols * s - x) * ramp(y + s)
                  * ramp(self.rows * s - y))
        value = 1.0 - (1.0 - checker) * inside
        return black + (white - black) * value


# --------------------------------------------------------------------------------------------
# Views and detection


class CalibrationError(Exception):
    """The calibration cannot be made from what was collected; the message says what to do."""


@dataclass(frozen=True, eq=False)
class View:
    """One pair in which the board was found in both images.

    left, right: (n_corners, 2) float32 sub-pixel corners (px, raw images); index: the
    frame's number; T_C1_B: the board's true pose in the left camera when it is known (the
    fake's script), else None; size: (width, height) of the images (px), if known.
    """

    left: np.ndarray
    right: np.ndarray
    index: int = 0
    T_C1_B: Any = None
    size: tuple[int, int] | None = None


def detect_corners(image: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """The board's inner corners (n, 2) float32 in ``image`` (mono8 or BGR), or None.

    ``cv2.findChessboardCorners`` then ``cv2.cornerSubPix`` (5×5 window, 1e-3 px).
    """
    import cv2
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float32)


def detect_view(left: np.ndarray, right: np.ndarray, board: Chessboard, index: int = 0,
                T_C1_B: Any = None) -> View | None:
    """A :class:`View` if the board is found in both images, else None."""
    cl = detect_corners(left, board)
    if cl is None:
        return None
    cr = detect_corners(right, board)
    if cr is None:
        return None
    return View(cl, cr, index, T_C1_B, (int(left.shape[1]), int(left.shape[0])))


class Coverage:
    """Which parts of the image the corners have visited: a ``grid`` × ``grid`` of cells per
    camera, and the board's apparent size and tilt, for the live feedback and for choosing
    views that add something."""

    def __init__(self, width: int, height: int, grid: int = 4) -> None:
        self.width, self.height, self.grid = width, height, grid
        self.cells = np.zeros((2, grid, grid), bool)
        self._signatures: list[np.ndarray] = []

    def _cells(self, corners: np.ndarray) -> np.ndarray:
        gx = np.clip((corners[:, 0] / self.width * self.grid).astype(int), 0, self.grid - 1)
        gy = np.clip((corners[:, 1] / self.height * self.grid).astype(int), 0, self.grid - 1)
        m = np.zeros((self.grid, self.grid), bool)
        m[gy, gx] = True
        return m

    @staticmethod
    def signature(view: View, board: Chessboard) -> np.ndarray:
        """Centre (px), size (px) and the foreshortening of the board in the left image."""
        c = view.left.reshape(board.rows, board.cols, 2)
        top = np.linalg.norm(c[0, -1] - c[0, 0])
        bottom = np.linalg.norm(c[-1, -1] - c[-1, 0])
        left = np.linalg.norm(c[-1, 0] - c[0, 0])
        right = np.linalg.norm(c[-1, -1] - c[0, -1])
        return np.array([*view.left.mean(axis=0), top + bottom, (top - bottom) / (top + bottom)
                         * 400, (left - right) / (left + right) * 400])

    def is_new(self, view: View, board: Chessboard, min_change_px: float = 40.0) -> bool:
        """True when the view differs from every view taken (moved, resized or tilted by
        about ``min_change_px``)."""
        sig = self.signature(view, board)
        return all(np.linalg.norm(sig - s) >= min_change_px for s in self._signatures)

    def add(self, view: View, board: Chessboard) -> None:
        self._signatures.append(self.signature(view, board))
        self.cells[0] |= self._cells(view.left)
        self.cells[1] |= self._cells(view.right)

    @property
    def fraction(self) -> float:
        """Covered fraction of the image cells, the worse of the two cameras."""
        return float(self.cells.reshape(2, -1).mean(axis=1).min())

    def describe(self) -> str:
        """The feedback line: covered cells and where the board has not been yet."""
        missing = ~(self.cells[0] & self.cells[1])
        names = []
        g = self.grid
        for (iy, ix) in zip(*np.nonzero(missing)):
            v = "top" if iy < g / 3 else "bottom" if iy >= 2 * g / 3 else "middle"
            h = "left" if ix < g / 3 else "right" if ix >= 2 * g / 3 else "centre"
            names.append(f"{v} {h}")
        todo = ", ".join(sorted(set(names))) or "none"
        return (f"coverage {100 * self.fraction:.0f}% of the image; still uncovered: {todo}; "
                f"tilt the board too")


def collect_live_views(camera, board: Chessboard, n_views: int, *,
                       feedback: Callable[[str], None] = print, timeout: float = 300.0,
                       grab_timeout: float = 2.0, min_change_px: float = 40.0,
                       min_size: float = 0.2) -> list[View]:
    """Grab pairs from ``camera`` (a :class:`impep.drivers.StereoCamera`) while the
    user moves the board; take a view when the board is seen well (whole in both images,
    its corner grid at least ``min_size`` of the image width across) and differs from the
    views already taken. Stops after ``n_views`` views or ``timeout`` seconds of the
    camera's clock, and reports coverage through ``feedback`` after each view (and a hint
    when the board is seen but too far).
    """
    clock = camera.clock
    t_end = clock.now() + timeout
    cov: Coverage | None = None
    views: list[View] = []
    seen = 0
    frames = 0
    while len(views) < n_views and clock.now() < t_end:
        frame = camera.grab(timeout=grab_timeout)
        frames += 1
        if cov is None:
            h, w = frame.left.shape[:2]
            cov = Coverage(w, h)
        view = detect_view(frame.left, frame.right, board, frame.index)
        if view is None:
            continue
        seen += 1
        span = float(np.ptp(view.left[:, 0]))
        if span < min_size * cov.width:
            if seen % 10 == 1:
                feedback(f"board seen but small ({span:.0f} px across): bring it closer")
            continue
        if not cov.is_new(view, board, min_change_px):
            continue
        cov.add(view, board)
        views.append(view)
        feedback(f"view {len(views)}/{n_views} taken (frame {frame.index}); {cov.describe()}")
    log.info("collected %d views from %d frames (board seen in %d)", len(views), frames, seen)
    if not views:
        raise CalibrationError(
            f"the {board.cols}x{board.rows} target was never seen in both cameras in {frames} "
            f"frames: check that the board has {board.cols}x{board.rows} inner corners "
            f"(stereo_calibration.board_cols/board_rows), is lit, and is in view of both cameras")
    return views


# --------------------------------------------------------------------------------------------
# Calibration


@dataclass(eq=False)
class StereoCalibration:
    """The calibrated pair: intrinsics K (3, 3) px and distortion D (5,) of each camera, the
    extrinsic (R (3, 3), T (3,) m: x_C2 = R x_C1 + T), E, F, the rectification (R1, R2
    (3, 3), P1, P2 (3, 4), Q (4, 4)), the RMS reprojection errors (px) overall and per view,
    and σmin (see :func:`measure_sigma_min`)."""

    image_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    E: np.ndarray
    F: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    rms: float
    rms_left: float
    rms_right: float
    view_index: np.ndarray
    view_rms: np.ndarray                 # (n_views, 2) px: left, right
    sigma_disparity_px: float = float("nan")
    sigma_min_m: float = float("nan")
    sigma_min_range_m: float = 1.0
    view_depth_rms_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    view_distance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    board: Chessboard = field(default_factory=Chessboard)

    @property
    def focal_px(self) -> float:
        """Focal length of the rectified pair (px)."""
        return float(self.P1[0, 0])

    @property
    def baseline_m(self) -> float:
        """Distance between the camera centres (m)."""
        return float(np.linalg.norm(self.T))

    def report(self) -> str:
        """A Markdown report: the parameters, σmin and the RMS error per view."""
        w, h = self.image_size
        lines = [f"stereo calibration: {len(self.view_index)} views, {w}x{h} px, board "
                 f"{self.board.cols}x{self.board.rows} x {self.board.square * 1000:g} mm",
                 f"focal (rectified) {self.focal_px:.2f} px; left fx {self.K1[0, 0]:.2f} "
                 f"fy {self.K1[1, 1]:.2f}; right fx {self.K2[0, 0]:.2f} fy {self.K2[1, 1]:.2f}",
                 f"baseline {self.baseline_m * 1000:.2f} mm; RMS reprojection error: stereo "
                 f"{self.rms:.3f} px, left {self.rms_left:.3f} px, right {self.rms_right:.3f} px",
                 f"sigma_min {self.sigma_min_m * 1000:.3f} mm at {self.sigma_min_range_m:g} m "
                 f"(disparity error {self.sigma_disparity_px:.3f} px)", "",
                 "| view | frame | RMS left (px) | RMS right (px) | distance (m) | "
                 "depth RMS (mm) |", "|---:|---:|---:|---:|---:|---:|"]
        for k, idx in enumerate(self.view_index):
            dist = self.view_distance_m[k] if k < len(self.view_distance_m) else float("nan")
            dep = self.view_depth_rms_m[k] if k < len(self.view_depth_rms_m) else float("nan")
            lines.append(f"| {k} | {int(idx)} | {self.view_rms[k, 0]:.3f} | "
                         f"{self.view_rms[k, 1]:.3f} | {dist:.2f} | {dep * 1000:.2f} |")
        return "\n".join(lines)

    # -- files
    def save(self, out_dir: str | Path) -> list[Path]:
        """Write ``stereo.yaml`` (OpenCV FileStorage), ``left.yaml`` and ``right.yaml`` (ROS
        camera_info) into ``out_dir``. Each file is written beside its name and renamed, so
        a failure leaves no half-written file."""
        import cv2
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp_stereo = out / ".stereo.yaml.tmp"
        fs = cv2.FileStorage(str(tmp_stereo), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write("calibration_time", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
            fs.write("image_width", int(self.image_size[0]))
            fs.write("image_height", int(self.image_size[1]))
            fs.write("board_cols", int(self.board.cols))
            fs.write("board_rows", int(self.board.rows))
            fs.write("board_square_m", float(self.board.square))
            for name in ("K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2",
                         "Q"):
                m = np.asarray(getattr(self, name), float)
                fs.write(name, m.reshape(-1, 1) if m.ndim == 1 else m)
            fs.write("rms_stereo_px", float(self.rms))
            fs.write("rms_left_px", float(self.rms_left))
            fs.write("rms_right_px", float(self.rms_right))
            fs.write("view_index", np.asarray(self.view_index, float).reshape(-1, 1))
            fs.write("view_rms_px", np.asarray(self.view_rms, float))
            fs.write("focal_px", self.focal_px)
            fs.write("baseline_m", self.baseline_m)
            fs.write("sigma_disparity_px", float(self.sigma_disparity_px))
            fs.write("sigma_min_m", float(self.sigma_min_m))
            fs.write("sigma_min_range_m", float(self.sigma_min_range_m))
        finally:
            fs.release()
        texts = {"left.yaml": self._camera_info("left", self.K1, self.D1, self.R1, self.P1),
                 "right.yaml": self._camera_info("right", self.K2, self.D2, self.R2, self.P2)}
        written = []
        for name, text in texts.items():
            tmp = out / f".{name}.tmp"
            tmp.write_text(text)
            written.append((tmp, out / name))
        written.insert(0, (tmp_stereo, out / "stereo.yaml"))
        for tmp, final in written:
            os.replace(tmp, final)
        return [final for _, final in written]

    def _camera_info(self, name: str, K, D, R, P) -> str:
        """ROS ``camera_info`` YAML, the format camera_calibration_parsers reads."""
        def mat(label: str, m: np.ndarray) -> str:
            m = np.atleast_2d(np.asarray(m, float))
            data = ", ".join(f"{x:.10g}" for x in m.ravel())
            return f"{label}:\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  data: [{data}]\n"
        w, h = self.image_size
        return (f"image_width: {w}\nimage_height: {h}\ncamera_name: {name}\n"
                + mat("camera_matrix", K) + "distortion_model: plumb_bob\n"
                + mat("distortion_coefficients", np.asarray(D, float).reshape(1, -1))
                + mat("rectification_matrix", R) + mat("projection_matrix", P))

    def rig(self, **kw: Any):
        """The :class:`impep.vision.StereoRig` of this calibration."""
        from impep.vision import StereoRig
        P1, P2 = self.P1, self.P2
        return StereoRig(focal_px=float(P1[0, 0]), baseline_m=abs(float(P2[0, 3] / P2[0, 0])),
                         cx=float(P1[0, 2]), cy=float(P1[1, 2]), width=int(self.image_size[0]),
                         height=int(self.image_size[1]), doff=float(P2[0, 2] - P1[0, 2]),
                         sigma_min=float(self.sigma_min_m),
                         sigma_min_range_m=float(self.sigma_min_range_m), K1=self.K1,
                         D1=self.D1, R1=self.R1, P1=P1, K2=self.K2, D2=self.D2, R2=self.R2,
                         P2=P2, **kw)


def calibrate(views: Sequence[View], board: Chessboard, image_size: tuple[int, int], *,
              min_views: int = 5, sigma_min_range_m: float = 1.0,
              views_taken: int | None = None) -> StereoCalibration:
    """Calibrate both cameras, then the pair, rectify, and measure σmin.

    Zhang's method per camera (``cv2.calibrateCamera``, k1, k2, p1, p2; k3 fixed, which a
    handful of views cannot constrain), then ``cv2.stereoCalibrate`` with those intrinsics
    fixed, then ``cv2.stereoRectify`` (CALIB_ZERO_DISPARITY, alpha 0). Raises
    :class:`CalibrationError` with fewer than ``min_views`` views.
    """
    import cv2
    taken = len(views) if views_taken is None else views_taken
    if len(views) < min_views:
        if not views:
            raise CalibrationError(
                f"the {board.cols}x{board.rows} target was never seen in both cameras in "
                f"{taken} views: check the board size (stereo_calibration.board_cols/"
                f"board_rows count inner corners) and that it is in view of both cameras")
        raise CalibrationError(
            f"only {len(views)} usable views of the {taken} taken (the board seen whole in "
            f"both cameras); need at least {min_views}: take more views, moving and tilting "
            f"the board")
    sizes = {v.size for v in views if v.size is not None}
    if sizes - {tuple(image_size)}:
        w, h = sorted(sizes - {tuple(image_size)})[0]
        raise CalibrationError(
            f"the cameras deliver {w}x{h} images but the calibration is for "
            f"{image_size[0]}x{image_size[1]}: set cameras.width/height in the rig file to "
            f"the cameras' mode")
    obj = [board.object_points() for _ in views]
    pl = [v.left.reshape(-1, 1, 2) for v in views]
    pr = [v.right.reshape(-1, 1, 2) for v in views]
    flags = cv2.CALIB_FIX_K3
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9)
    rms_l, K1, D1, rv1, tv1 = cv2.calibrateCamera(obj, pl, image_size, None, None, flags=flags,
                                                  criteria=crit)
    rms_r, K2, D2, _, _ = cv2.calibrateCamera(obj, pr, image_size, None, None, flags=flags,
                                              criteria=crit)
    rms, K1, D1, K2, D2, R, T, E, F = cv2.stereoCalibrate(
        obj, pl, pr, K1, D1, K2, D2, image_size, flags=cv2.CALIB_FIX_INTRINSIC, criteria=crit)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, image_size, R, T,
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    # per-view RMS: the left camera's own pose, the right through the stereo extrinsic
    view_rms = np.zeros((len(views), 2))
    for k in range(len(views)):
        p1, _ = cv2.projectPoints(obj[k], rv1[k], tv1[k], K1, D1)
        R_b = cv2.Rodrigues(rv1[k])[0]
        rv2 = cv2.Rodrigues(R @ R_b)[0]
        tv2 = R @ tv1[k].reshape(3) + T.reshape(3)
        p2, _ = cv2.projectPoints(obj[k], rv2, tv2, K2, D2)
        view_rms[k, 0] = np.sqrt(np.mean(np.sum((p1.reshape(-1, 2) - views[k].left) ** 2, 1)))
        view_rms[k, 1] = np.sqrt(np.mean(np.sum((p2.reshape(-1, 2) - views[k].right) ** 2,
                                                1)))
    cal = StereoCalibration((int(image_size[0]), int(image_size[1])), K1, D1.reshape(-1), K2,
                            D2.reshape(-1), R, T.reshape(3), E, F, R1, R2, P1, P2, Q,
                            float(rms), float(rms_l), float(rms_r),
                            np.array([v.index for v in views]), view_rms,
                            sigma_min_range_m=float(sigma_min_range_m), board=board)
    poses = []
    for k, v in enumerate(views):
        if v.T_C1_B is not None:          # the known geometry of the fake's script
            poses.append((np.asarray(v.T_C1_B.R, float), np.asarray(v.T_C1_B.t, float)))
        else:                             # live: the board's pose from the left camera
            poses.append((cv2.Rodrigues(rv1[k])[0], tv1[k].reshape(3)))
    measure_sigma_min(cal, views, poses)
    return cal


def measure_sigma_min(cal: StereoCalibration, views: Sequence[View],
                      poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
    """σmin from the target at known geometry (Ferreira et al. 2008: "σmin, the smallest error in
    depth yielded by the stereovision system").

    Each corner's disparity in the rectified pair (δ = u_l − u_r − doff, from the detected
    corners) is compared with the disparity its known position gives (δ* = f b / z*, z* the
    depth of the corner in the rectified left frame, from the board's pose (R, T) in {C1}).
    σδ is the RMS of δ − δ*; depth error grows as σρ(ρ) = ρ² σδ / (f b), so the smallest
    depth error over the working range is that at its near end, ``cal.sigma_min_range_m``
    (the BVM's ρmin): σmin = ρmin² σδ / (f b). Fills ``sigma_disparity_px``,
    ``sigma_min_m`` and the per-view depth RMS and distance.
    """
    import cv2
    f, b = cal.focal_px, cal.baseline_m
    doff = float(cal.P2[0, 2] - cal.P1[0, 2])
    obj = cal.board.object_points().astype(float)
    errs, depth_rms, dist = [], [], []
    for v, (R_b, t_b) in zip(views, poses):
        ul = cv2.undistortPoints(v.left.reshape(-1, 1, 2), cal.K1, cal.D1, R=cal.R1,
                                 P=cal.P1).reshape(-1, 2)
        ur = cv2.undistortPoints(v.right.reshape(-1, 1, 2), cal.K2, cal.D2, R=cal.R2,
                                 P=cal.P2).reshape(-1, 2)
        delta = ul[:, 0] - ur[:, 0] - doff
        p_c1 = obj @ R_b.T + t_b
        z_true = (p_c1 @ cal.R1.T)[:, 2]
        e = delta - f * b / z_true
        errs.append(e)
        depth_rms.append(float(np.sqrt(np.mean((f * b / delta - z_true) ** 2))))
        dist.append(float(np.linalg.norm(p_c1.mean(axis=0))))
    e = np.concatenate(errs)
    cal.sigma_disparity_px = float(np.sqrt(np.mean(e ** 2)))
    cal.sigma_min_m = cal.sigma_min_range_m ** 2 * cal.sigma_disparity_px / (f * b)
    cal.view_depth_rms_m = np.array(depth_rms)
    cal.view_distance_m = np.array(dist)
