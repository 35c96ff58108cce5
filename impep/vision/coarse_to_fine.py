"""Coarse-to-fine matching: SGM at quarter (or half) resolution, census band searches at half
and full resolution, and a confidence that predicts each pixel's disparity error.

The semi-global matcher (Hirschmüller, "Stereo processing by semiglobal matching and mutual
information", IEEE TPAMI 2008; OpenCV's StereoSGBM) runs on the pair averaged to a quarter
(``StereoRig.sgm_scale``; a sixteenth of the pixels and a quarter of the disparities) or to
half its size, after the right image has been given the left one's grey-level histogram
(:func:`match_histogram`): SGBM's cost compares intensities, and two cameras with their own
gain, exposure and gamma would otherwise leave it without a match on much of the image. From
the quarter-size map, :func:`pyramid_level` makes the half-size one by a census band search.
That map, doubled and spread to the full grid, is a guess within a pixel or two; at full
resolution each pixel then searches a narrow band
around it with a census cost (Zabih & Woodfill, "Non-parametric local transforms for
computing visual correspondence", ECCV 1994), which only compares the order of grey levels
and so is blind to any monotonic difference of the two cameras. The winner's sub-pixel
position comes from a V fit of the costs, and the map is then averaged over a small window
where that changes it by less than a pixel (smooth surfaces, not across depth edges).

The confidence follows the measures compared by Hu & Mordohai ("A quantitative evaluation
of confidence measures for stereo vision", IEEE TPAMI 2012): the census cost of the winner,
the cost's curvature and its uniqueness within the band (the peak ratio's numerator), and
the local spread of the disparity. They are combined into a predicted disparity error σ̂δ
(px) whose scale was fitted on the fake's truth; pixels predicted beyond
:data:`MAX_SIGMA_PX` get no depth. The depth map's λ and σρ follow from σ̂δ and the range
(:func:`impep.vision.stereo.depth_from_disparity`).

The band's costs are whole bits (uint8) summed exactly (uint16), one plane per offset; the
smoothing and the predicted error are one pass; a :class:`Workspace` keeps the
full-resolution arrays from pair to pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: half-width of the full-resolution band searched around the doubled coarse disparity (px)
BAND_RADIUS = 2
#: box over which the census costs are summed (px, odd)
CENSUS_WINDOW = 5
#: the smoothing of the fine map: window (px, odd) and the largest change it may make (px)
SMOOTH_WINDOW = 5
SMOOTH_TOLERANCE_PX = 1.0
#: a pyramid level's visibility check: a match hidden from the right camera by one this
#: much nearer (px of the level's disparity) is refused
OCCLUSION_TOLERANCE_PX = 1.0
#: the side of the pixels a full-resolution match compares (px): the 5 × 5 census of every
#: pixel of the CENSUS_WINDOW box
SUPPORT_PX = CENSUS_WINDOW + 4


@dataclass(frozen=True, eq=False)
class FineMatch:
    """The full-resolution match and the features of its confidence, all (H, W) float32.

    disparity (px, NaN where none); cost: the winner's census cost (mean bits of 24 per
    window pixel); curvature: the mean rise of the cost to its two neighbours (bits);
    uniqueness: the lowest cost two or more steps away minus the winner's (bits);
    spread: |local mean − own| of the disparity (px), see :func:`smooth_disparity`.
    """

    disparity: np.ndarray
    cost: np.ndarray
    curvature: np.ndarray
    uniqueness: np.ndarray
    spread: np.ndarray


def match_histogram(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``src`` (H, W) uint8 through the grey-level map that gives it ``ref``'s histogram
    (ref any shape, uint8): each level goes to the lowest reference level whose cumulative
    frequency reaches its own. Undoes a global monotonic difference of the two cameras
    (gain, exposure, gamma) so that an intensity cost (SGBM's) sees alike images."""
    hs = np.cumsum(np.bincount(src.ravel(), minlength=256)) / src.size
    hr = np.cumsum(np.bincount(ref.ravel(), minlength=256)) / ref.size
    lut = np.minimum(np.searchsorted(hr, hs - 1e-12), 255).astype(np.uint8)
    return lut[src]


def band_match(left: np.ndarray, right: np.ndarray, guess: np.ndarray,
               radius: int = BAND_RADIUS, window: int = CENSUS_WINDOW
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Census matching of a rectified pair in a band around a disparity guess.

    Parameters
    ----------
    left, right : (H, W) uint8
        The rectified pair at full resolution.
    guess : (H, W) float32
        Disparity guess (px), NaN where there is none.
    radius : int
        The band: disparities round(guess) − radius … round(guess) + radius (px).
    window : int
        Odd side of the box (px) over which the 5 × 5 census costs are summed.

    Returns
    -------
    disparity, cost, curvature, uniqueness : (H, W) float32
        See :class:`FineMatch` (px, bits, bits, bits); NaN where the guess is NaN or the
        winner is on the band's edge.
    """
    d, cmin, curv, uniq, _ = _band(left, right, guess, 1.0, radius, window, Workspace(False))
    return d, cmin, curv, uniq


class Workspace:
    """Arrays kept from call to call by one thread's pipeline (``keep`` True), or fresh ones
    (``keep`` False, for results the caller owns): at full resolution a fresh array is
    thousands of page faults, which cost the band search more than its arithmetic."""

    def __init__(self, keep: bool = True) -> None:
        self.keep = keep
        self._arrays: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        """An uninitialised array of ``shape`` and ``dtype``: the one kept as ``name``."""
        a = self._arrays.get(name) if self.keep else None
        if a is None or a.shape != shape or a.dtype != dtype:
            a = np.empty(shape, dtype)
            if self.keep:
                self._arrays[name] = a
        return a


def _band(left: np.ndarray, right: np.ndarray, coarse: np.ndarray, scale: float,
          radius: int, window: int, work: Workspace) -> tuple[np.ndarray, ...]:
    """:func:`band_match`'s four maps from the coarse map (its grid, px at ``scale``,
    spread to the full grid by nearest neighbour), and the smoothing's input (H, W, 2)
    float32 (the disparity, 0 where none, and 1 where there is one)."""
    import cv2
    from impep.vision import stereo_kernels as K
    h, w = left.shape
    codes = census_pair(left, right, work)
    n = 2 * radius + 1
    costs = work.get("costs", (n, h, w), np.uint8)
    base = work.get("base", (1, h, w), np.int32)
    K.band_costs(codes[0], codes[1], np.ascontiguousarray(coarse, np.float32)[None],
                 np.float32(1.0 / scale), costs, base)
    base = base[0]
    # the window sums, exact in uint16 (at most 24 bits × the window's pixels)
    agg = work.get("agg", (n, h, w), np.uint16)
    for k in range(n):
        cv2.boxFilter(costs[k], cv2.CV_16U, (window, window), dst=agg[k], normalize=False)
    out, cmin, curv, uniq = (work.get(k, (h, w), np.float32)
                             for k in ("band", "cost", "curv", "uniq"))
    dz_m = work.get("dz_m", (h, w, 2), np.float32)
    K.band_select(agg, base, np.float32(1.0 / window ** 2), out, cmin, curv, uniq, dz_m)
    return out, cmin, curv, uniq, dz_m


def census_pair(left: np.ndarray, right: np.ndarray, work: Workspace, prefix: str = ""
                ) -> tuple[np.ndarray, np.ndarray]:
    """The 5 × 5 census codes (H, W) uint32 of a pair (H, W) uint8, edges replicated, in
    ``work``'s arrays named with ``prefix`` (one set per pyramid level)."""
    import cv2
    from impep.vision import stereo_kernels as K
    h, w = left.shape
    codes = []
    for name, img in (("l", left), ("r", right)):
        padded = cv2.copyMakeBorder(img, 2, 2, 2, 2, cv2.BORDER_REPLICATE,
                                    dst=work.get(prefix + "pad" + name, (h + 4, w + 4),
                                                 np.uint8))
        codes.append(work.get(prefix + "census" + name, (h, w), np.uint32))
        K.census5(padded, codes[-1])
    return codes[0], codes[1]


def pyramid_level(left: np.ndarray, right: np.ndarray, coarse: np.ndarray, scale: float,
                  work: Workspace, radius: int = BAND_RADIUS, window: int = CENSUS_WINDOW,
                  occlusion_px: float = OCCLUSION_TOLERANCE_PX) -> np.ndarray:
    """A pyramid level between the coarse match and the full-resolution band: the census
    band search on ``left``'s grid (H, W) around two guesses from the coarse map (px at
    ``scale`` of this grid, nearest neighbour), the smallest and the largest value of the
    coarse pixel's 3 × 3 neighbourhood, the cheaper winner kept. On a smooth surface the two
    bands overlap around the pixel's own value; next to a depth edge the coarse window has
    spread one surface over the other (a coarse pixel covers several of this grid's), and the
    neighbours hold both. A winner on its band's edge is refused, as is a pixel hidden from
    the right camera by a nearer match (:func:`impep.vision.stereo_kernels.refuse_occluded`,
    ``occlusion_px``).

    left, right (H, W) uint8; coarse (h, w) float32, NaN where none. Returns the level's
    disparity (H, W) float32 px (``work``'s array), NaN where none.
    """
    import cv2
    from impep.vision import stereo_kernels as K
    h, w = left.shape
    codes = census_pair(left, right, work, prefix="lv_")
    n = 2 * radius + 1
    guesses = work.get("lv_guesses", (2,) + coarse.shape, np.float32)
    K.neighbour_range(np.ascontiguousarray(coarse, np.float32), guesses)
    mg = guesses.shape[0]
    costs = work.get("lv_costs", (mg * n, h, w), np.uint8)
    base = work.get("lv_base", (mg, h, w), np.int32)
    K.band_costs(codes[0], codes[1], guesses, np.float32(1.0 / scale), costs, base)
    agg = work.get("lv_agg", (mg * n, h, w), np.uint16)
    for k in range(mg * n):
        cv2.boxFilter(costs[k], cv2.CV_16U, (window, window), dst=agg[k], normalize=False)
    out = work.get("lv_out", (h, w), np.float32)
    K.band_hypotheses(agg, base, out)
    K.refuse_occluded(out, np.float32(occlusion_px))
    return out


def smooth_disparity(disparity: np.ndarray, window: int = SMOOTH_WINDOW,
                     tolerance: float = SMOOTH_TOLERANCE_PX) -> tuple[np.ndarray, np.ndarray]:
    """The mean of the valid disparities in a window, kept where it is within ``tolerance``
    (px) of the pixel's own: a window match's error is mostly independent from pixel to
    pixel on a smooth surface (the role of SGM's path costs), while across a depth edge the
    mean departs from both sides and the pixel keeps its own value.

    Returns the smoothed map (H, W) float32 px (NaN kept) and the departure
    |mean − own| (px), a measure of the local disparity's spread.
    """
    import cv2
    from impep.vision import stereo_kernels as K
    d = np.ascontiguousarray(disparity, np.float32)
    m, dz = np.empty_like(d), np.empty_like(d)
    K.valid_and_zeroed(d, m, dz)
    box = (window, window)
    out, dev = np.empty_like(d), np.empty_like(d)
    K.smooth_select(d, cv2.blur(dz, box), cv2.blur(m, box), np.float32(tolerance), out, dev)
    return out, dev


def fine_match(left: np.ndarray, right: np.ndarray, coarse: np.ndarray, scale: float,
               sigma_ref_px: float, *, max_sigma_px: float | None = None,
               work: Workspace | None = None, halved: bool = False
               ) -> tuple[FineMatch | None, np.ndarray, np.ndarray, np.ndarray]:
    """The full-resolution match of the rectified pair and its predicted error.

    Parameters
    ----------
    left, right : (H, W) uint8
        The rectified pair.
    coarse : (h, w) float32
        The coarse map on the matcher's grid (px at its scale, NaN where none).
    scale : float
        The matcher's scale (h = scale · H).
    sigma_ref_px : float
        The rig's disparity error at its reference range (px,
        :attr:`impep.vision.StereoRig.sigma_disparity_px`): λ = 1 there.
    max_sigma_px : float
        Pixels predicted worse than this (px) get no disparity (default
        :data:`MAX_SIGMA_PX`).
    work : Workspace, optional
        Whose arrays the results then are (valid until its next use); fresh ones without.
    halved : bool
        Return the disparity, σ̂δ and λ as their means over the kept pixels of each 2 × 2
        block, (H // 2, W // 2), computed in the same pass (no full-resolution maps, and
        no ``match``: None).

    Returns
    -------
    match : FineMatch
        The band search after smoothing and its features.
    disparity, sigma, confidence : (H, W) float32
        The disparity (px) and σ̂δ (px) of :data:`SIGMA_MODEL` and
        :data:`SIGMA_FLOOR_PX`, NaN where none or
        refused; the disparity's own λ = min(1, σref / σ̂δ), 0 there (the depth's λ adds
        the range, :func:`impep.vision.stereo.depth_from_disparity`).
    """
    import cv2
    from impep.vision import stereo_kernels as K
    work = Workspace(False) if work is None else work
    h, w = left.shape
    d, cost, curv, uniq, dz_m = _band(left, right, coarse, scale, BAND_RADIUS, CENSUS_WINDOW,
                                      work)
    cv2.blur(dz_m, (SMOOTH_WINDOW, SMOOTH_WINDOW), dst=dz_m)
    t_bits, t_spread = _sigma_tables()
    model = (np.float32(SMOOTH_TOLERANCE_PX), cost, curv, uniq, t_bits,
             np.float32(1.0 / _BITS_STEP), t_spread, np.float32(1.0 / _SPREAD_STEP),
             np.float32(math.exp(SIGMA_MODEL[0])), np.float32(SIGMA_FLOOR_PX ** 2),
             np.float32(MAX_SIGMA_PX if max_sigma_px is None else max_sigma_px),
             np.float32(sigma_ref_px))
    if halved:
        d_out, sig, lam = (work.get(k, (h // 2, w // 2), np.float32)
                           for k in ("grid_d", "grid_sigma", "grid_lam"))
        K.smooth_sigma_halved(d, dz_m, *model, d_out, lam, sig)
        return None, d_out, sig, lam
    smoothed, dev, d_out, sig, lam = (work.get(k, (h, w), np.float32)
                                      for k in ("smoothed", "spread", "d", "sigma", "lam"))
    K.smooth_sigma(d, dz_m, *model, smoothed, dev, d_out, sig, lam)
    return FineMatch(smoothed, cost, curv, uniq, dev), d_out, sig, lam


#: the predicted disparity error's log-linear model, log σ̂δ = b0 + b1 log(cost + 0.5) +
#: b2 log(curvature + 0.1) + b3 log(spread + 0.02) + b4 log(uniqueness + 0.1), fitted by
#: least squares to the log disparity errors on the fake's test scene and scaled so that
#: the median error is 0.6745 σ̂δ (a Gaussian's)
SIGMA_MODEL = (-2.553, 1.419, -0.194, 0.225, -0.502)
#: the floor of σ̂δ (px), added in quadrature: the sub-pixel fit's own limit, which real
#: images reach and the model's features do not see (chosen on the fake with differing
#: cameras for the calibration curve, see the vision benchmark)
SIGMA_FLOOR_PX = 0.05
#: pixels whose predicted disparity error exceeds this (px) get no depth: a match that far
#: off is more often a wrong surface than a noisy estimate of the right one
MAX_SIGMA_PX = 2.5


#: the tables' steps: the census features are window means of whole bits (multiples of
#: 1/25 for a 5 × 5 window, the curvature of 1/50), the spread is continuous (px)
_BITS_STEP = 1.0 / (2 * CENSUS_WINDOW ** 2)
_SPREAD_STEP = 1.0 / 1024
_TABLES: list = []


def _sigma_tables() -> tuple[np.ndarray, np.ndarray]:
    """The model's factors tabulated: (3, N) float32 over 0…24 bits for the cost, the
    curvature and the uniqueness, and (M,) over 0…8 px for the spread."""
    if not _TABLES:
        b = SIGMA_MODEL
        bits = np.arange(0.0, 24.0 + _BITS_STEP / 2, _BITS_STEP)
        px = np.arange(0.0, 8.0 + _SPREAD_STEP / 2, _SPREAD_STEP)
        t_bits = np.stack([(bits + 0.5) ** b[1], (bits + 0.1) ** b[2], (bits + 0.1) ** b[4]])
        _TABLES.extend([t_bits.astype(np.float32), ((px + 0.02) ** b[3]).astype(np.float32)])
    return _TABLES[0], _TABLES[1]
