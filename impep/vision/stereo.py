"""Stereo depth on the cyclopean view: rectification, disparity, confidence, (θ, φ, ρ̂, σρ).

The IMPEP stereovision unit (Ferreira, Lobo and Dias, "Bayesian real-time perception
algorithms on GPU", J. Real-Time Image Processing 2011) yields a disparity map with a
confidence λ ∈ [0, 1] per pixel and refers it to the cyclopean view, the egocentric frame {E}
midway between the cameras:

    [1 0 0   0] [u_l − δ/2]   [WX]
    [0 1 0   0] [v_l      ] = [WY]        (u, v relative to the principal point)
    [0 0 0   f] [δ        ]   [WZ]
    [0 0 1/b 0] [1        ]   [W ]

so X = b (u_l − c_x − δ/2)/δ, Y = b (v_l − c_y)/δ, Z = f b/δ in the rectified camera's axes
(x right, y down, z forward) with the origin at the cyclopean point. The IMPEP papers write
θ = 2 arctan(X / 2f), φ = 2 arctan(Y / 2f) with X, Y the cyclopean image coordinates (px),
which agrees with the pinhole's arctan(X / f) to first order; here the exact angles of the
reprojected point are used, in impep's {E} convention (:mod:`impep.geometry`: X left, Y up,
Z forward), i.e.

    X_E = −X, Y_E = −Y, Z_E = Z,   θ = atan2(X_E, Z_E) (positive left),
    φ = atan2(Y_E, √(X_E² + Z_E²)) (positive up),   ρ̂ = √(X² + Y² + Z²),

and σρ = σmin / λ, σmin the rig's smallest depth error, as the vision sensor model of
Yguel, Aycard and Laugier (2006) takes it (the coarse-to-fine matcher predicts σρ per pixel
instead, :func:`depth_from_disparity`). {E} is taken to be the
rectified left camera's frame moved to the cyclopean point (the rectification rotation R1 of
a well-built head is a fraction of a degree).

Disparity, by default (``StereoRig.matcher = "c2f"``): SGBM on the pair halved twice, refined
by census band searches at half and at full resolution (:mod:`impep.vision.coarse_to_fine`, whose σρ comes
from a predicted disparity error). With ``matcher = "coarse"``: OpenCV's StereoSGBM
(Hirschmüller, "Stereo processing by semiglobal matching and mutual information", IEEE TPAMI
2008) on the left image, checked left-right (as the IMPEP GPU
matcher did, Ferreira, Lobo and Dias 2011) either by SGBM itself on its cost volume (the default)
or by matching the right image too (``cv2.ximgproc.createRightMatcher``) and comparing the
two maps (``StereoRig.lr_check = "maps"``); the disparities are refined against
SGBM's pixel locking (:func:`refine_subpixel`); the left-right residual, the matching
residual, the local texture and the local disparity smoothness are turned into λ (see
:func:`confidence`). By default the matcher runs on images halved by pixel averaging (4×
fewer pixels, half the disparities), the reprojection on its grid, and the map is
interpolated back to full resolution: ``StereoRig.scale = 1`` matches at full resolution.
The output arrays are on the rectified left image's pixel grid: each pixel holds the line
of sight (θ, φ) from the cyclopean point to the surface it sees, and its distance.

cv2 is imported inside the functions, so ``import impep.vision`` stays light.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

#: disparity error (px) assumed for a rig built with :meth:`StereoRig.from_rectified`, whose
#: σmin was not measured: about what SGBM's sub-pixel fit achieves on a textured surface.
ASSUMED_SIGMA_DISPARITY_PX = 0.25
#: the same for the coarse-to-fine matcher: the predicted error of its best pixels
#: (:data:`impep.vision.coarse_to_fine.SIGMA_MODEL`), so that λ = 1 stays the rig's best
ASSUMED_SIGMA_DISPARITY_C2F_PX = 0.05


class CalibrationFileError(ValueError):
    """A stereo calibration file that cannot be used; the message names it and says why."""


@dataclass(frozen=True, eq=False)
class StereoRig:
    """A calibrated, rectified stereo pair and the settings of its depth pipeline.

    Geometry of the rectified pair: ``focal_px`` (px), ``baseline_m`` (m), principal point
    (``cx``, ``cy``) of the rectified left image (px), ``doff`` = c_x(right) − c_x(left) (px,
    0 with OpenCV's CALIB_ZERO_DISPARITY), image ``width`` × ``height`` (px).

    Raw cameras (all None when the images come rectified): K1, D1, R1, P1 for the left and
    K2, D2, R2, P2 for the right camera, as ``cv2.stereoRectify`` gives them.

    Sensor model: ``sigma_min`` (m), the smallest depth error of the rig, measured
    by ``impep-calibrate stereo``. Pipeline: depths searched in [``min_depth``,
    ``max_depth``] (m); ``scale`` the matcher's image scale (0.5 or 1); ``block_size`` the
    SGBM window (odd px); ``min_confidence`` below which a pixel gets no depth; ``refine`` the
    sub-pixel refinement of SGBM's disparities (:func:`refine_subpixel`); ``lr_check`` the
    left-right consistency: ``"sgbm"`` (the default) uses SGBM's own check on its cost
    volume (pass or fail only), ``"maps"`` matches the right image too and compares the two
    maps (a residual in px for λ, at 1.4× the CPU time; the vision benchmark found the two
    equally accurate, with λ ranking the errors alike); ``matcher`` ``"c2f"`` (the default:
    SGBM at ``scale``, then a census band search at full resolution,
    :mod:`impep.vision.coarse_to_fine`; its λ and σρ come from a predicted disparity error
    and ``min_confidence`` does not apply) or ``"coarse"`` (SGBM at ``scale``, refined and
    interpolated). ``sgm_scale``: where c2f runs SGBM, 0.25 (the default: a pyramid, SGBM
    on the pair halved twice, a census band on the half-size pair, then at full size,
    :func:`impep.vision.coarse_to_fine.pyramid_level`) or 0.5 (SGBM at ``scale``, the band
    at full size). ``sigma_assumed``:
    σmin was not given but assumed (``ASSUMED_SIGMA_DISPARITY_PX``, or
    ``ASSUMED_SIGMA_DISPARITY_C2F_PX`` for c2f, at ``min_depth``).

    A rig caches its rectification maps and matchers (built on first use): use one rig per
    thread (``with_settings()`` makes a fresh copy).
    """

    focal_px: float
    baseline_m: float
    cx: float
    cy: float
    width: int
    height: int
    doff: float = 0.0
    sigma_min: float = 0.0
    sigma_min_range_m: float = 0.0
    min_depth: float = 0.9
    max_depth: float = 4.5
    scale: float = 0.5
    block_size: int = 5
    min_confidence: float = 0.05
    refine: bool = True
    lr_check: str = "sgbm"
    matcher: str = "c2f"
    sgm_scale: float = 0.25
    K1: np.ndarray | None = field(default=None, repr=False)
    D1: np.ndarray | None = field(default=None, repr=False)
    R1: np.ndarray | None = field(default=None, repr=False)
    P1: np.ndarray | None = field(default=None, repr=False)
    K2: np.ndarray | None = field(default=None, repr=False)
    D2: np.ndarray | None = field(default=None, repr=False)
    R2: np.ndarray | None = field(default=None, repr=False)
    P2: np.ndarray | None = field(default=None, repr=False)
    source: str = ""
    #: True when σmin was not measured but assumed (see ASSUMED_SIGMA_DISPARITY_PX)
    sigma_assumed: bool = field(default=False, repr=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        checks = [(self.focal_px > 0, f"focal_px must be > 0 px, got {self.focal_px}"),
                  (self.baseline_m > 0, f"baseline_m must be > 0 m, got {self.baseline_m}"),
                  (int(self.width) >= 16 and int(self.height) >= 16,
                   f"image size must be >= 16 x 16 px, got {self.width} x {self.height}"),
                  (0 < self.min_depth < self.max_depth,
                   f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}"),
                  (self.scale in (0.5, 1.0, 1), f"scale must be 0.5 or 1, got {self.scale}"),
                  (self.sgm_scale in (0.25, 0.5),
                   f"sgm_scale must be 0.25 or 0.5, got {self.sgm_scale}"),
                  (self.block_size % 2 == 1 and self.block_size >= 3,
                   f"block_size must be odd and >= 3, got {self.block_size}"),
                  (self.sigma_min >= 0, f"sigma_min must be >= 0 m, got {self.sigma_min}"),
                  (0 <= self.min_confidence < 1,
                   f"min_confidence must be in [0, 1[, got {self.min_confidence}"),
                  (self.lr_check in ("maps", "sgbm"),
                   f"lr_check must be 'maps' or 'sgbm', got {self.lr_check!r}"),
                  (self.matcher in ("c2f", "coarse"),
                   f"matcher must be 'c2f' or 'coarse', got {self.matcher!r}")]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        if self.sigma_min == 0:
            assumed = (ASSUMED_SIGMA_DISPARITY_C2F_PX if self.matcher == "c2f"
                       else ASSUMED_SIGMA_DISPARITY_PX)
            object.__setattr__(self, "sigma_min", self.min_depth ** 2 * assumed
                               / (self.focal_px * self.baseline_m))
            object.__setattr__(self, "sigma_assumed", True)

    # -- construction
    @classmethod
    def from_rectified(cls, focal_px: float, baseline_m: float, cx: float, cy: float,
                       width: int, height: int, **kw: Any) -> "StereoRig":
        """A rig whose images are already rectified (no remapping). Keywords: any field."""
        return cls(float(focal_px), float(baseline_m), float(cx), float(cy), int(width),
                   int(height), **kw)

    @classmethod
    def load(cls, path: str | Path, **kw: Any) -> "StereoRig":
        """Read the OpenCV FileStorage YAML that ``impep-calibrate stereo`` wrote (the file,
        or the directory holding ``stereo.yaml``). Keywords override pipeline settings."""
        from .opencv_yaml import read as read_opencv_yaml
        p = Path(path)
        if p.is_dir():
            p = p / "stereo.yaml"
        if not p.is_file():
            raise CalibrationFileError(f"{p}: no stereo calibration there (write one with "
                                       f"impep-calibrate stereo --out DIR)")
        try:
            doc = read_opencv_yaml(p)
        except OSError as exc:
            raise CalibrationFileError(f"{p}: cannot read the stereo calibration "
                                       f"({exc.strerror})") from None
        except ValueError as exc:
            raise CalibrationFileError(f"{p}: not a stereo calibration, as impep-calibrate "
                                       f"stereo writes it (an OpenCV YAML file): {exc}"
                                       ) from None
        shapes = {"K1": (3, 3), "K2": (3, 3), "R1": (3, 3), "R2": (3, 3), "P1": (3, 4),
                  "P2": (3, 4)}

        def mat(name: str) -> np.ndarray:
            m = doc.get(name)
            if not isinstance(m, np.ndarray):
                raise CalibrationFileError(f"{p}: the calibration has no matrix {name}; "
                                           f"write it again with impep-calibrate stereo")
            m = np.asarray(m, float)
            want = shapes.get(name)
            if (want is not None and m.shape != want) or not np.all(np.isfinite(m)) \
                    or (want is None and m.size not in (4, 5, 8, 12, 14)):
                raise CalibrationFileError(
                    f"{p}: {name} is a {'x'.join(map(str, m.shape))} matrix"
                    + (f"; expected {want[0]}x{want[1]} finite numbers" if want else
                       "; expected 4, 5, 8, 12 or 14 distortion coefficients"))
            return m

        def num(name: str, default: float | None = None) -> float:
            v = doc.get(name)
            if name not in doc:
                if default is None:
                    raise CalibrationFileError(f"{p}: the calibration has no {name}")
                return default
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise CalibrationFileError(f"{p}: {name} must be a number")
            return float(v)

        P1, P2 = mat("P1"), mat("P2")
        if P2[0, 0] == 0:
            raise CalibrationFileError(f"{p}: P2's focal length P2[0, 0] must be > 0")
        values = dict(focal_px=P1[0, 0], baseline_m=abs(P2[0, 3] / P2[0, 0]),
                      cx=P1[0, 2], cy=P1[1, 2], width=int(num("image_width")),
                      height=int(num("image_height")), doff=P2[0, 2] - P1[0, 2],
                      sigma_min=num("sigma_min_m", 0.0),
                      sigma_min_range_m=num("sigma_min_range_m", 0.0), K1=mat("K1"),
                      D1=mat("D1"), R1=mat("R1"), P1=P1, K2=mat("K2"), D2=mat("D2"),
                      R2=mat("R2"), P2=P2, source=str(p))
        if not (values["width"] > 0 and values["height"] > 0 and values["focal_px"] > 0
                and values["baseline_m"] > 0):
            raise CalibrationFileError(f"{p}: image_width, image_height, the focal length and "
                                       f"the baseline must be > 0")
        values.update(kw)
        try:
            return cls(**values)
        except ValueError as exc:
            raise CalibrationFileError(f"{p}: {exc}") from None

    def with_settings(self, **kw: Any) -> "StereoRig":
        """A copy with other pipeline settings (``scale``, ``min_depth`` …). A σmin that was
        assumed, not measured, is assumed again for another ``matcher``."""
        if "sigma_min" in kw:
            kw["sigma_assumed"] = False
        elif self.sigma_assumed and kw.get("matcher", self.matcher) != self.matcher:
            kw["sigma_min"] = 0.0
        return replace(self, _cache={}, **kw)

    @property
    def sigma_disparity_px(self) -> float:
        """The disparity error (px) that σmin stands for, at ``sigma_min_range_m``."""
        return self.sigma_min * self.focal_px * self.baseline_m / self.sigma_range_m ** 2

    @property
    def sigma_range_m(self) -> float:
        """The distance (m) at which σmin holds (the calibration's, else ``min_depth``)."""
        return self.sigma_min_range_m if self.sigma_min_range_m > 0 else self.min_depth

    # -- geometry
    @property
    def rectified(self) -> bool:
        """True when the input images need no remapping."""
        return self.K1 is None

    def disparity_of_depth(self, z: np.ndarray | float) -> np.ndarray | float:
        """Full-resolution disparity (px) of a point at depth z (m): f b / z − doff."""
        return self.focal_px * self.baseline_m / np.asarray(z, float) - self.doff

    def disparity_search(self, scale: float | None = None) -> tuple[int, int]:
        """(minDisparity, numDisparities) at the matcher's scale (or ``scale``) covering
        [min_depth, max_depth]; numDisparities a multiple of 16 as SGBM wants."""
        scale = self.scale if scale is None else scale
        d_lo = self.disparity_of_depth(self.max_depth) * scale
        d_hi = self.disparity_of_depth(self.min_depth) * scale
        lo = int(math.floor(d_lo)) - 1
        num = int(math.ceil((d_hi - lo + 1) / 16.0)) * 16
        return lo, max(num, 16)

    def rectify(self, left: np.ndarray, right: np.ndarray, dst: tuple | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Undistort and rectify a raw pair (mono8 or BGR, (H, W[, 3])) → rectified pair
        (into ``dst``, two arrays of the images' shape and type, when given)."""
        _check_pair(left, right, self)
        if self.rectified:
            return left, right
        import cv2
        maps = self._cache.get("maps")
        if maps is None:
            size = (self.width, self.height)
            # float maps: OpenCV's vectorised float remap is faster here than the fixed-point
            # one, and interpolates at the exact position instead of 1/32 px
            maps = [cv2.initUndistortRectifyMap(K, D, R, P, size, cv2.CV_32FC1)
                    for K, D, R, P in ((self.K1, self.D1, self.R1, self.P1),
                                       (self.K2, self.D2, self.R2, self.P2))]
            self._cache["maps"] = maps
        dl, dr = dst if dst is not None else (None, None)
        return (cv2.remap(left, *maps[0], cv2.INTER_LINEAR, dst=dl),
                cv2.remap(right, *maps[1], cv2.INTER_LINEAR, dst=dr))

    @property
    def matcher_size(self) -> tuple[int, int]:
        """(width, height) of the images the matcher sees (``scale`` × the full size)."""
        return int(round(self.width * self.scale)), int(round(self.height * self.scale))

    def rectify_for_matching(self, left: np.ndarray, right: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """A raw pair (mono8 or BGR, (H, W[, 3])) → the rectified mono8 pair the matcher
        sees, at ``scale`` × (H, W). With ``scale`` < 1 each raw image is area-averaged to
        that scale first and remapped there, through the maps of the cameras scaled alike
        (pixel centres: x' = (x + ½)·scale − ½): a quarter of :meth:`rectify`'s remapping,
        and the same images as rectifying at full size and then averaging, to within the
        interpolation (tested)."""
        _check_pair(left, right, self)
        left, right = _mono8(left), _mono8(right)
        if self.scale == 1:
            return self.rectify(left, right)
        import cv2
        size = self.matcher_size
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
        if self.rectified:
            return left, right
        maps = self._cache.get("maps_small")
        if maps is None:
            s = float(self.scale)
            scale = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0, 0, 1]])
            maps = [cv2.initUndistortRectifyMap(scale @ K, D, R, scale @ P, size, cv2.CV_16SC2)
                    for K, D, R, P in ((self.K1, self.D1, self.R1, self.P1),
                                       (self.K2, self.D2, self.R2, self.P2))]
            self._cache["maps_small"] = maps
        return (cv2.remap(left, *maps[0], cv2.INTER_LINEAR),
                cv2.remap(right, *maps[1], cv2.INTER_LINEAR))


def _check_pair(left: np.ndarray, right: np.ndarray, rig: StereoRig) -> None:
    for name, img in (("left", left), ("right", right)):
        if not isinstance(img, np.ndarray) or img.ndim not in (2, 3):
            raise ValueError(f"{name} image must be an (H, W) or (H, W, 3) array, got "
                             f"{type(img).__name__} {getattr(img, 'shape', '')}")
        if img.shape[:2] != (rig.height, rig.width):
            raise ValueError(f"{name} image is {img.shape[1]} x {img.shape[0]} px but the rig "
                             f"is calibrated for {rig.width} x {rig.height}")


def _mono8(img: np.ndarray) -> np.ndarray:
    import cv2
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"images must be uint8 (mono8 or BGR), got {img.dtype}")
    return img


# --------------------------------------------------------------------------------------------
# Disparity and confidence


@dataclass(frozen=True, eq=False)
class Disparity:
    """Disparity of the rectified left image: disparity (h, w) float32 px of the full image,
    NaN where none; confidence (h, w) float32 λ ∈ [0, 1] (0 where no disparity);
    lr_error (h, w) float32 px, the left-right residual at the matcher's scale. (h, w) is
    the full image (H, W) unless ``scale`` < 1: then the matcher's grid, whose pixel i sits
    at full-resolution coordinate (i + ½)/scale − ½. The coarse-to-fine matcher adds
    ``features`` (its :class:`impep.vision.coarse_to_fine.FineMatch`) and ``sigma_px``
    (h, w) float32, the predicted disparity error (px), from which the depth's λ and σρ
    come (:func:`depth_from_disparity`)."""

    disparity: np.ndarray
    confidence: np.ndarray
    lr_error: np.ndarray
    scale: float = 1.0
    features: Any = field(default=None, repr=False)
    sigma_px: np.ndarray | None = field(default=None, repr=False)
    #: (h, w) float32 λ of the pixels whose unique best match lies on the far edge of the
    #: searched range (a textured surface beyond ``max_depth``), 0 elsewhere; None when the
    #: matcher does not tell (see :func:`compute_disparity`)
    beyond: np.ndarray | None = field(default=None, repr=False)
    #: side (full-resolution px) of the window a match's cost is computed over: neighbours
    #: within it share their errors (0: not known, each pixel its own reading)
    window_px: float = 0.0


#: λ's scales: left-right residual (px at the matcher's scale) and the residual beyond
#: which a match is refused; image texture (DN, the grey-level std of a 5×5 window) at which
#: λ_tex = ½; local disparity spread (px) at which λ_smooth = ½; matching residual r0.
LR_SIGMA_PX = 0.5
LR_REJECT_PX = 1.5
TEXTURE_DN = 3.0
SMOOTH_PX = 0.75
RESIDUAL_SCALE = 0.1


def _matchers(rig: StereoRig, scale: float | None = None, lr_check: str | None = None):
    """(left SGBM, right matcher or None, minDisparity) for ``rig`` at ``scale`` (default
    the rig's) with ``lr_check`` (default the rig's), built once per rig."""
    import cv2
    scale = rig.scale if scale is None else scale
    lr_check = rig.lr_check if lr_check is None else lr_check
    key = ("matchers", float(scale), lr_check)
    m = rig._cache.get(key)
    if m is None:
        lo, num = rig.disparity_search(scale)
        bs = rig.block_size
        internal = lr_check == "sgbm"
        left = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=num, blockSize=bs,
                                     P1=8 * bs * bs, P2=32 * bs * bs,
                                     disp12MaxDiff=1 if internal else -1,
                                     uniquenessRatio=10, speckleWindowSize=0,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        right = None if internal else cv2.ximgproc.createRightMatcher(left)
        m = (left, right, lo)
        rig._cache[key] = m
    return m


def _kernels():
    from impep.vision import stereo_kernels      # numba: compiled (or loaded) on first use
    return stereo_kernels


def _zero_mean(img: np.ndarray, k: int) -> np.ndarray:
    """``img`` as float32 minus its local mean over a k × k window."""
    import cv2
    f = img.astype(np.float32)
    f -= cv2.blur(f, (k, k))
    return f


def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    cols = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :], (h, w))
    rows = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    return cols, rows


def match_residual(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                   window: int = 5, *, zero_mean: tuple | None = None) -> np.ndarray:
    """Normalised matching residual r ∈ [0, 2] per pixel (H, W) float32.

    With L̃, R̃ the images minus their local mean and R̃_w the right one warped by the
    disparity (bilinear), r = Σ(L̃ − R̃_w)² / (ΣL̃² + ΣR̃_w²) over a ``window``² box: 0 for a
    perfect match, 1 for uncorrelated patches (a wrong match, an occlusion, or a blank
    surface where only sensor noise is left), 2 for anti-correlated ones. ``zero_mean``:
    (L̃, R̃) already made (over (2·window + 1)² boxes).
    """
    import cv2
    K = _kernels()
    h, w = disparity.shape
    k = 2 * window + 1
    Lf, Rf = zero_mean if zero_mean is not None else (_zero_mean(left, k), _zero_mean(right, k))
    cols, rows = _pixel_grid(h, w)
    d = np.empty((h, w), np.float32)
    K.zero_nan(np.asarray(disparity, np.float32), d)
    rw = cv2.remap(Rf, cols - d, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    q, ll, rr = (np.empty((h, w), np.float32) for _ in range(3))
    K.residual_products(Lf, rw, q, ll, rr)
    box = (window, window)
    out = np.empty((h, w), np.float32)
    K.residual_ratio(cv2.blur(q, box), cv2.blur(ll, box), cv2.blur(rr, box), out)
    return out


def confidence(lr_error: np.ndarray | None, image: np.ndarray, disparity: np.ndarray,
               residual: np.ndarray | None = None) -> np.ndarray:
    """λ ∈ [0, 1] per pixel: the product of four factors, each in [0, 1].

    * left-right consistency (Hu & Mordohai, "A quantitative evaluation of confidence
      measures for stereo vision", IEEE TPAMI 2012): exp(−e² / 2σ²), e the residual between the
      left map and the right map read at the matched pixel (σ = ``LR_SIGMA_PX``); 1 when
      ``lr_error`` is None (SGBM's own check, pass or fail, already refused the rest);
    * matching residual: exp(−r / r0), r from :func:`match_residual` (r0 =
      ``RESIDUAL_SCALE``) — how well the two patches agree once matched;
    * texture: s² / (s² + s0²), s the local grey-level std — a match on a blank surface is
      a guess (s0 = ``TEXTURE_DN``);
    * smoothness: 1 / (1 + (σ_d / d0)²), σ_d the local disparity std — matches straddling a
      depth edge mix two surfaces (d0 = ``SMOOTH_PX``).

    The product was chosen on the fake's scenes for ranking pixels by their depth error
    (the curve is in the vision benchmark). All arrays (H, W) at the matcher's scale; NaN
    disparities give λ = 0. Window statistics over 5 × 5 boxes (OpenCV), the arithmetic in
    one pass (:mod:`impep.vision.stereo_kernels`).
    """
    import cv2
    K = _kernels()
    img = image.astype(np.float32)
    d = np.asarray(disparity, np.float32)
    h, w = d.shape
    img2, wv, dd, dd2 = (np.empty((h, w), np.float32) for _ in range(4))
    K.confidence_inputs(img, d, img2, wv, dd, dd2)
    box = (5, 5)
    lr = np.zeros((1, 1), np.float32) if lr_error is None else \
        np.asarray(lr_error, np.float32)
    res = np.zeros((1, 1), np.float32) if residual is None else \
        np.asarray(residual, np.float32)
    out = np.empty((h, w), np.float32)
    K.confidence_combine(d, lr, lr_error is not None, cv2.blur(img, box), cv2.blur(img2, box),
                         cv2.blur(wv, box), cv2.blur(dd, box), cv2.blur(dd2, box), res,
                         residual is not None, LR_SIGMA_PX, TEXTURE_DN, SMOOTH_PX,
                         RESIDUAL_SCALE, out)
    return out


def refine_subpixel(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                    iterations: int = 1, window: int = 9, *,
                    zero_mean: tuple | None = None) -> np.ndarray:
    """Sub-pixel refinement of a disparity map by Gauss-Newton steps (Lucas & Kanade 1981,
    in 1-D along the epipolar line).

    SGBM's sub-pixel estimate (a parabola through the aggregated costs) is pulled towards
    whole disparities ("pixel locking", Shimizu & Okutomi 2005), a bias of up to ~0.3 px
    that is the same over a whole fronto-parallel surface. Each step warps the right image
    by the current disparity (bilinear), and solves the window's least squares
    L(u) ≈ R(u − d) − Δ·∂R/∂x for the update Δ (clipped to ±0.5 px).
    left, right (H, W) uint8 rectified; disparity (H, W) float32 px, NaN kept. ``zero_mean``:
    the images minus their local mean over (window + 2)² boxes, already made.
    """
    import cv2
    K = _kernels()
    disparity = np.asarray(disparity, np.float32)
    h, w = disparity.shape
    # zero-mean images: the cameras see a surface with a slightly different brightness
    # (shading, vignetting, gain), which biases the step unless the local mean is removed
    k = window + 2
    Lf, Rf = zero_mean if zero_mean is not None else (_zero_mean(left, k), _zero_mean(right, k))
    gx = cv2.Sobel(Rf, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    cols, rows = _pixel_grid(h, w)
    d = np.empty((h, w), np.float32)
    K.zero_nan(disparity, d)
    p_gr, p_gg = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    box = (window, window)
    for _ in range(iterations):
        x = cols - d
        rw = cv2.remap(Rf, x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gw = cv2.remap(gx, x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        K.refine_products(Lf, rw, gw, disparity, p_gr, p_gg)
        K.refine_update(d, cv2.boxFilter(p_gr, -1, box, normalize=False),
                        cv2.boxFilter(p_gg, -1, box, normalize=False), d)
    out = np.empty((h, w), np.float32)
    K.masked(d, disparity, out)
    return out


def lr_residual(dl: np.ndarray, dr: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """|d_L(u) − d_R(u − d_L(u))| (px) per left pixel (H, W) float32; inf where either map
    has no disparity. dl, dr: the left and right maps (px, positive), range [lo, hi]."""
    dr = dr.copy()
    dr[(dr < lo + 1) | (dr > hi - 1)] = np.nan
    h, w = dl.shape
    cols = np.arange(w, dtype=np.float32)[None, :]
    ur = np.rint(cols - np.nan_to_num(dl, nan=-1e6)).astype(np.int64)
    inside = (ur >= 0) & (ur < w) & np.isfinite(dl)
    e = np.full((h, w), np.inf, np.float32)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    e[inside] = np.abs(dl[inside] - dr[rows[inside], ur[inside]])
    e[~np.isfinite(e)] = np.inf
    return e


def compute_disparity(left_r: np.ndarray, right_r: np.ndarray, rig: StereoRig,
                      timings: dict[str, float] | None = None, *,
                      full_resolution: bool = True, prescaled: bool = False) -> Disparity:
    """SGBM disparity of a *rectified* pair, checked left-right, with its confidence λ.

    The pair is full size (H, W), or with ``prescaled`` already at the matcher's size
    (:meth:`StereoRig.rectify_for_matching`). Returns full-resolution arrays (H, W) (or the
    matcher's grid with ``full_resolution=False``); disparities in full-resolution pixels;
    those outside the searched range or failing the left-right check (residual >
    ``LR_REJECT_PX``) are NaN.
    """
    import cv2
    tick = time.perf_counter()
    left_r, right_r = _mono8(left_r), _mono8(right_r)
    size = rig.matcher_size if prescaled else (rig.width, rig.height)
    for name, img in (("left", left_r), ("right", right_r)):
        if img.shape[:2] != (size[1], size[0]):
            raise ValueError(f"compute_disparity: the {name} image is {img.shape[1]} x "
                             f"{img.shape[0]} px; expected {size[0]} x {size[1]}"
                             + (" (the matcher's size: prescaled=True)" if prescaled else ""))
    if rig.scale != 1 and not prescaled:
        L = cv2.resize(left_r, rig.matcher_size, interpolation=cv2.INTER_AREA)
        R = cv2.resize(right_r, rig.matcher_size, interpolation=cv2.INTER_AREA)
    else:
        L, R = left_r, right_r
    m_left, m_right, lo = _matchers(rig)
    # SGBM leaves the first minDisparity + numDisparities columns without a match (it wants
    # the whole search range inside the other image); a wide baseline makes that a third of
    # the image, so pad the images there and crop the maps back. numDisparities columns are
    # enough: the first minDisparity columns see nothing of the other image anyway.
    pad = m_left.getNumDisparities()
    w_small = L.shape[1]
    raw_l = m_left.compute(cv2.copyMakeBorder(L, 0, 0, pad, 0, cv2.BORDER_REPLICATE),
                           cv2.copyMakeBorder(R, 0, 0, pad, 0, cv2.BORDER_REPLICATE))[:, pad:]
    if m_right is not None:
        raw_r = m_right.compute(cv2.copyMakeBorder(R, 0, 0, 0, pad, cv2.BORDER_REPLICATE),
                                cv2.copyMakeBorder(L, 0, 0, 0, pad, cv2.BORDER_REPLICATE)
                                )[:, :w_small]
    t_match = time.perf_counter()
    # a best match on the edge of the searched range is a surface beyond it (too near or too
    # far), where both maps agree on the edge: no disparity
    hi = lo + m_left.getNumDisparities() - 1
    K = _kernels()
    dl = np.empty(raw_l.shape, np.float32)
    K.valid_disparity(np.ascontiguousarray(raw_l), lo, hi, dl)
    far = _far_edge(raw_l, lo)
    if m_right is not None:
        e = lr_residual(dl, -raw_r.astype(np.float32) / 16.0, lo, hi)
        dl[e > LR_REJECT_PX] = np.nan
        # the right map agrees: its pixel j − lo also matched on the far edge
        r_far = _far_edge(-raw_r, lo)
        s = max(lo, 0)
        far[:, s:] &= r_far[:, :far.shape[1] - s]
        far[:, :s] = False
    else:                 # SGBM's own check has already refused the inconsistent pixels
        e = np.where(np.isfinite(dl), np.float32(0.0), np.float32(np.inf))
    # a unique, consistent match pinned on the far edge is a surface farther than max_depth:
    # its line of sight is clear up to there. Only its texture vouches for it (a blank
    # surface matches anywhere), so its λ is the texture factor alone
    beyond = confidence(None, L, np.where(far, np.float32(lo), np.float32(np.nan)))
    # the refinement's and the residual's zero-mean images (both over 11 × 11 boxes)
    zm = (_zero_mean(L, 11), _zero_mean(R, 11))
    if rig.refine:
        dl = refine_subpixel(L, R, dl, zero_mean=zm)
    lam = confidence(e if m_right is not None else None, L, dl,
                     match_residual(L, R, dl, zero_mean=zm))
    scale = 1.0
    if rig.scale != 1:
        dl = dl / np.float32(rig.scale)
        if full_resolution:
            size = (rig.width, rig.height)
            dl = cv2.resize(dl, size, interpolation=cv2.INTER_LINEAR)
            lam = cv2.resize(lam, size, interpolation=cv2.INTER_LINEAR)
            e = cv2.resize(np.minimum(e, 1e3), size, interpolation=cv2.INTER_NEAREST)
            lam = np.where(np.isfinite(dl), np.clip(lam, 0.0, 1.0), 0.0).astype(np.float32)
            beyond = cv2.resize(beyond, size, interpolation=cv2.INTER_NEAREST)
        else:
            scale = float(rig.scale)
    if timings is not None:
        timings["match_ms"] = (t_match - tick) * 1e3
        timings["confidence_ms"] = (time.perf_counter() - t_match) * 1e3
    return Disparity(dl, lam, e, scale, beyond=beyond, window_px=rig.block_size / rig.scale)


def _far_edge(raw: np.ndarray, lo: int) -> np.ndarray:
    """(h, w) bool: SGBM's fixed-point disparities ``raw`` that lie on the far edge of the
    searched range, [lo, lo + 1[ px (its "no match" marker is lo − 1)."""
    return (raw >= 16 * lo) & (raw < 16 * (lo + 1))


# --------------------------------------------------------------------------------------------
# The cyclopean depth map


@dataclass(frozen=True, eq=False)
class CyclopeanDepth:
    """Per-pixel lines of sight and depths on the cyclopean view.

    All arrays (H, W) on the rectified left image's pixel grid; NaN where there is no depth:
    theta, phi (rad) the direction in {E} (θ positive left, φ positive up); rho (m) the
    distance from the cyclopean point; sigma_rho (m) = σmin/λ; disparity (px); and
    confidence λ ∈ [0, 1], 0 (not NaN) where there is no depth, so that it can weight
    sums directly. ``timings`` holds the time (ms) of each stage. ``pixels_per_match``: how
    many of this map's pixels one match's window spans (the matcher's window area on this
    grid, at least 1): their errors are shared, so the BVM's vision model counts that many
    pixels as one reading (:mod:`impep.bvm.vision_model`).
    """

    theta: np.ndarray
    phi: np.ndarray
    rho: np.ndarray
    sigma_rho: np.ndarray
    confidence: np.ndarray
    disparity: np.ndarray
    timings: dict[str, float] = field(default_factory=dict, compare=False)
    #: the lines of sight that are clear up to the matcher's ``max_depth`` (their surface is
    #: farther: see :attr:`Disparity.beyond`), as a depth map of their own, 1-D over those
    #: pixels, ρ̂ the nearest their surface can be; None when the matcher does not tell
    beyond: "CyclopeanDepth | None" = field(default=None, repr=False, compare=False)
    pixels_per_match: float = 1.0

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a depth."""
        return np.isfinite(self.rho)

    def points(self) -> np.ndarray:
        """The points (H, W, 3) in {E} (m; X left, Y up, Z forward), NaN where no depth."""
        from impep.geometry import spherical_to_cartesian
        return spherical_to_cartesian(self.rho, self.theta, self.phi)


def cyclopean_points(u: np.ndarray, v: np.ndarray, disparity: np.ndarray, rig: StereoRig
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cyclopean reprojection: (X, Y, Z) in {E} (m) of rectified-left pixels (u, v) with
    disparity δ (px, full resolution). Any broadcastable shapes."""
    delta = np.asarray(disparity, np.float32) + np.float32(rig.doff)
    b = np.float32(rig.baseline_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = b / delta
        x_c = (u - np.float32(rig.cx) - 0.5 * delta) * k
        y_c = (v - np.float32(rig.cy)) * k
        z = np.float32(rig.focal_px) * k
    return -x_c, -y_c, z


def depth_from_disparity(disp: Disparity, rig: StereoRig,
                         timings: dict[str, float] | None = None, *,
                         full_resolution: bool = True) -> CyclopeanDepth:
    """Refer a disparity map to the cyclopean view: (θ, φ, ρ̂, σρ) per pixel.

    A map on the matcher's coarser grid (``disp.scale`` < 1) is reprojected there, at the
    full-resolution coordinates of its pixels, and the results are interpolated (bilinear)
    to the full image: the same numbers as reprojecting the interpolated disparity, to
    first order, for a quarter of the work. ``full_resolution=False`` keeps them on the
    matcher's grid.

    σρ = σmin/λ, unless the map carries a predicted disparity error ``disp.sigma_px``
    (σ̂δ, px): then the pixel's relative depth error σ̂δ/δ, floored at the rig's σmin/ρref
    (ρref = :attr:`StereoRig.sigma_range_m`), gives λ = (σmin/ρref) / (σ̂δ/δ) and
    σρ = ρ σ̂δ/δ, so that σρ = σmin/λ still holds at ρref.
    """
    tick = time.perf_counter()
    h, w = disp.disparity.shape
    k = np.float32(1.0 / disp.scale)
    u = (np.arange(w, dtype=np.float32)[None, :] + np.float32(0.5)) * k - np.float32(0.5)
    v = (np.arange(h, dtype=np.float32)[:, None] + np.float32(0.5)) * k - np.float32(0.5)
    # the same geometry as cyclopean_points, in one pass (stereo_kernels.reproject)
    theta, phi, rho, sigma, d, lam = (np.empty((h, w), np.float32) for _ in range(6))
    by_sigma = disp.sigma_px is not None
    # a predicted disparity error has screened the pixels already (coarse_to_fine.fine_match)
    min_conf = 1e-6 if by_sigma else max(rig.min_confidence, 1e-6)
    _kernels().reproject(np.asarray(disp.disparity, np.float32),
                         np.asarray(disp.confidence, np.float32), u[0], v[:, 0],
                         min_conf, rig.doff, rig.cx, rig.cy, rig.focal_px, rig.baseline_m,
                         rig.sigma_min,
                         np.asarray(disp.sigma_px if by_sigma else np.zeros((1, 1)),
                                    np.float32), by_sigma, rig.sigma_range_m, theta, phi,
                         rho, sigma, d, lam)
    bad = ~np.isfinite(rho)
    if disp.scale != 1 and full_resolution:
        # bilinear among the valid neighbours (normalised interpolation): a full-resolution
        # pixel has a depth when most of its interpolation weight falls on pixels with one
        import cv2
        size = (rig.width, rig.height)
        wgt = cv2.resize((~bad).astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
        keep = (wgt >= 0.5).astype(np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = keep / (wgt * keep)              # 1/weight where kept, NaN (0/0) elsewhere

        def up(a: np.ndarray) -> np.ndarray:
            cv2.patchNaNs(a, 0.0)                  # these half-resolution arrays are ours
            return cv2.resize(a, size, interpolation=cv2.INTER_LINEAR) * inv
        theta, phi, rho, sigma, d = (up(a) for a in (theta, phi, rho, sigma, d))
        lam = np.fmax(up(lam), np.float32(0.0))    # NaN → 0 where there is no depth
    # the map's own pixel pitch: the matcher's grid unless interpolated to the full image
    pitch = disp.scale if (disp.scale != 1 and not full_resolution) else 1.0
    out = CyclopeanDepth(theta=theta, phi=phi, rho=rho, sigma_rho=sigma, confidence=lam,
                         disparity=d, timings=timings if timings is not None else {},
                         beyond=_beyond_depth(disp, rig, u, v, min_conf),
                         pixels_per_match=max(1.0, (disp.window_px * pitch) ** 2))
    out.timings["reproject_ms"] = (time.perf_counter() - tick) * 1e3
    return out


def _beyond_depth(disp: Disparity, rig: StereoRig, u: np.ndarray, v: np.ndarray,
                  min_conf: float) -> "CyclopeanDepth | None":
    """The pixels of ``disp.beyond`` as a 1-D :class:`CyclopeanDepth`: their lines of sight
    reprojected at the far edge's disparity (ρ̂ just past ``max_depth``)."""
    if disp.beyond is None:
        return None
    lam_in = np.asarray(disp.beyond, np.float32)
    sel = lam_in >= min_conf
    if not sel.any():
        empty = np.empty(0, np.float32)
        return CyclopeanDepth(empty, empty, empty, empty, empty, empty)
    lo, _ = rig.disparity_search()            # at the matcher's scale
    edge = np.where(sel, np.float32(lo / rig.scale), np.float32(np.nan)).astype(np.float32)
    h, w = edge.shape
    theta, phi, rho, sigma, d, lam = (np.empty((h, w), np.float32) for _ in range(6))
    _kernels().reproject(edge, lam_in, u[0], v[:, 0], min_conf, rig.doff, rig.cx, rig.cy,
                         rig.focal_px, rig.baseline_m, rig.sigma_min,
                         np.zeros((1, 1), np.float32), False, rig.sigma_range_m, theta, phi,
                         rho, sigma, d, lam)
    ok = np.isfinite(rho)
    return CyclopeanDepth(theta[ok], phi[ok], rho[ok], sigma[ok], lam[ok], d[ok])


def cyclopean_depth(left: np.ndarray, right: np.ndarray, rig: StereoRig, *,
                    full_resolution: bool = True) -> CyclopeanDepth:
    """A raw stereo pair → the cyclopean depth map (θ, φ, ρ̂, σρ, λ), arrays (H, W).

    ``left``, ``right``: (H, W) uint8 mono or (H, W, 3) uint8 BGR, as the cameras give them
    (rectified here unless the rig says they come rectified). ``full_resolution=False``
    returns the arrays on the matcher's grid (``rig.scale`` × (H, W), each pixel's line of
    sight exact) instead of interpolating them to the full image: the BVM's vision model
    pools a column's pixels as a mixture (:mod:`impep.bvm.vision_model`), so the map gets the
    same evidence from a quarter of the pixels (one 1° × 2° column still holds ~70 of them).
    """
    timings: dict[str, float] = {}
    tick = time.perf_counter()
    if rig.matcher == "c2f" and rig.scale != 1:
        # the intermediate maps are the rig's own, reused from pair to pair (one rig per
        # thread); the depth map returned is fresh
        from impep.vision.coarse_to_fine import Workspace
        work = rig._cache.setdefault("c2f_work", Workspace())
        disp = coarse_to_fine_disparity(left, right, rig, timings, work=work,
                                        grid=not full_resolution)
        out = depth_from_disparity(disp, rig, timings, full_resolution=full_resolution)
        timings["total_ms"] = (time.perf_counter() - tick) * 1e3
        return out
    small_l, small_r = rig.rectify_for_matching(left, right)
    timings["rectify_ms"] = (time.perf_counter() - tick) * 1e3
    disp = compute_disparity(small_l, small_r, rig, timings, full_resolution=False,
                             prescaled=True)
    out = depth_from_disparity(disp, rig, timings, full_resolution=full_resolution)
    timings["total_ms"] = (time.perf_counter() - tick) * 1e3
    return out


def _to_matcher_grid(disp: Disparity, rig: StereoRig, work: Any = None) -> Disparity:
    """A full-resolution disparity and λ area-averaged over their valid pixels to the
    matcher's grid (a cell keeps a disparity when half its pixels have one); into the
    arrays of ``work`` (a :class:`impep.vision.coarse_to_fine.Workspace`) if given."""
    import cv2
    size = rig.matcher_size
    h, w = disp.disparity.shape
    beyond = None if disp.beyond is None else \
        cv2.resize(disp.beyond, size, interpolation=cv2.INTER_NEAREST)
    if rig.scale == 0.5 and size == (w // 2, h // 2):
        shape = (size[1], size[0])
        d, lam, sig = ((np.empty(shape, np.float32) if work is None
                        else work.get(k, shape, np.float32))
                       for k in ("grid_d", "grid_lam", "grid_sigma"))
        _kernels().halve_valid(disp.disparity, disp.confidence, disp.sigma_px, d, lam, sig)
        return Disparity(d, lam, np.zeros_like(d), float(rig.scale), sigma_px=sig,
                         beyond=beyond, window_px=disp.window_px)
    valid = np.isfinite(disp.disparity)
    m = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    dz = cv2.resize(np.where(valid, disp.disparity, np.float32(0.0)), size,
                    interpolation=cv2.INTER_AREA)
    lz = cv2.resize(np.where(valid, disp.confidence, np.float32(0.0)), size,
                    interpolation=cv2.INTER_AREA)
    sz = cv2.resize(np.where(valid, disp.sigma_px, np.float32(0.0)), size,
                    interpolation=cv2.INTER_AREA)
    keep = m >= 0.5
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(keep, dz / m, np.float32(np.nan)).astype(np.float32)
        lam = np.where(keep, lz / m, np.float32(0.0)).astype(np.float32)
        sig = np.where(keep, sz / m, np.float32(np.nan)).astype(np.float32)
    return Disparity(d, lam, np.zeros_like(d), float(rig.scale), sigma_px=sig,
                     beyond=beyond, window_px=disp.window_px)


def coarse_to_fine_disparity(left: np.ndarray, right: np.ndarray, rig: StereoRig,
                             timings: dict[str, float] | None = None, *,
                             work: Any = None, grid: bool = False) -> Disparity:
    """A raw pair (mono8 or BGR, (H, W[, 3])) → the full-resolution disparity and λ by
    :mod:`impep.vision.coarse_to_fine`: SGM on the pair averaged to ``rig.scale``, a
    census band search and smoothing at full resolution, and the predicted error's λ.
    ``work``: a :class:`impep.vision.coarse_to_fine.Workspace` whose arrays the result's
    then are (valid until its next use); fresh arrays without one. ``grid``: the map on the
    matcher's grid instead (:func:`_to_matcher_grid`'s, from the same pass where the grid
    is the half-size one)."""
    import cv2
    from impep.vision import coarse_to_fine as c2f
    work = c2f.Workspace(False) if work is None else work
    t0 = time.perf_counter()
    _check_pair(left, right, rig)
    h, w = rig.height, rig.width
    L, R = rig.rectify(_mono8(left), _mono8(right),
                       dst=(work.get("rect_l", (h, w), np.uint8),
                            work.get("rect_r", (h, w), np.uint8)))
    size = rig.matcher_size
    Ls = cv2.resize(L, size, dst=work.get("half_l", (size[1], size[0]), np.uint8),
                    interpolation=cv2.INTER_AREA)
    Rs = cv2.resize(R, size, dst=work.get("half_r", (size[1], size[0]), np.uint8),
                    interpolation=cv2.INTER_AREA)
    # a pyramid: SGBM on the pair halved again, a census band on the half-size pair
    pyramid = rig.sgm_scale < rig.scale
    if pyramid:
        q = (int(round(w * rig.sgm_scale)), int(round(h * rig.sgm_scale)))
        Lg = cv2.resize(Ls, q, dst=work.get("sgm_in_l", (q[1], q[0]), np.uint8),
                        interpolation=cv2.INTER_AREA)
        Rg = c2f.match_histogram(cv2.resize(Rs, q, interpolation=cv2.INTER_AREA), Lg)
    else:
        Lg, Rg = Ls, c2f.match_histogram(Rs, Ls)
    t1 = time.perf_counter()
    m_left, _, lo = _matchers(rig, rig.sgm_scale, "sgbm")
    pad = m_left.getNumDisparities()
    gh, gw = Lg.shape
    shape = (gh, gw + pad)
    raw = m_left.compute(
        cv2.copyMakeBorder(Lg, 0, 0, pad, 0, cv2.BORDER_REPLICATE,
                           dst=work.get("sgm_l", shape, np.uint8)),
        cv2.copyMakeBorder(Rg, 0, 0, pad, 0, cv2.BORDER_REPLICATE,
                           dst=work.get("sgm_r", shape, np.uint8)),
        work.get("sgm_raw", shape, np.int16))[:, pad:]
    coarse = work.get("coarse", raw.shape, np.float32)
    _kernels().valid_disparity(raw, lo, lo + pad - 1, coarse)
    # as compute_disparity: a unique match on the far edge is a surface beyond max_depth
    # (no band there: valid_disparity refused it), its λ the texture factor alone
    far = _far_edge(raw, lo)
    halved = grid and rig.scale == 0.5 and size == (w // 2, h // 2)
    out_size = size if halved else (w, h)
    if far.any():
        beyond = confidence(None, Lg, np.where(far, np.float32(lo), np.float32(np.nan)))
        if beyond.shape != (out_size[1], out_size[0]):
            beyond = cv2.resize(beyond, out_size, interpolation=cv2.INTER_NEAREST)
    else:                       # the matcher tells: no line of sight is clear of the range
        beyond = np.zeros((out_size[1], out_size[0]), np.float32)
    t_level = time.perf_counter()
    if pyramid:
        coarse = c2f.pyramid_level(Ls, Rs, coarse, rig.sgm_scale / rig.scale, work)
    t2 = time.perf_counter()
    fm, d, sig, lam = c2f.fine_match(L, R, coarse, rig.scale, rig.sigma_disparity_px,
                                     work=work, halved=halved)
    if timings is not None:
        timings["rectify_ms"] = (t1 - t0) * 1e3
        timings["match_ms"] = (t2 - t1) * 1e3
        if pyramid:                                      # its census level, within match
            timings["level_ms"] = (t2 - t_level) * 1e3
        # the band search, its smoothing and the predicted error (λ) in one pass
        timings["refine_ms"] = (time.perf_counter() - t2) * 1e3
    if halved:
        return Disparity(d, lam, np.zeros_like(d), float(rig.scale), sigma_px=sig,
                         beyond=beyond, window_px=c2f.SUPPORT_PX)
    disp = Disparity(d, lam, fm.spread, 1.0, features=fm, sigma_px=sig, beyond=beyond,
                     window_px=c2f.SUPPORT_PX)
    return _to_matcher_grid(disp, rig, work) if grid else disp
