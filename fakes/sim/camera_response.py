"""How one real camera's image differs from another's: the imaging model applied after the
ray caster's ideal radiance.

Two cameras of a stereo head never see alike: each has its own exposure and gain, gamma,
lens fall-off (vignetting), focus, sensor noise, and a mount that is never exactly level with
its partner's. :class:`CameraResponse` holds these for one camera and :func:`apply_response`
applies them to a rendered mono8 image, with the caller's seeded generator for the noise.
The vertical misalignment is an image shift (px), the same as a principal point moved along
y, which a stereo calibration estimates and its rectification removes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraResponse:
    """One camera's imaging differences (all neutral by default).

    Attributes
    ----------
    gain : float
        Multiplier of the radiance (exposure × gain), > 0; 0.7 is 30 % darker.
    gamma : float
        Output = 255 (input / 255) ** gamma, > 0.
    offset_dn : float
        Black level added (DN).
    vignetting : float
        Relative fall-off at the image corner, in [0, 1[ (cos⁴-like, quadratic in radius).
    blur_px : float
        Defocus: the σ (px) of a Gaussian point spread, ≥ 0.
    noise_dn : float
        Extra white Gaussian sensor noise (DN), ≥ 0.
    shift_y_px : float
        Vertical misalignment (px, positive down): the image content moves down.
    """

    gain: float = 1.0
    gamma: float = 1.0
    offset_dn: float = 0.0
    vignetting: float = 0.0
    blur_px: float = 0.0
    noise_dn: float = 0.0
    shift_y_px: float = 0.0

    def __post_init__(self) -> None:
        if not (self.gain > 0 and self.gamma > 0 and 0 <= self.vignetting < 1
                and self.blur_px >= 0 and self.noise_dn >= 0):
            raise ValueError(f"invalid camera response {self}")

    @property
    def neutral(self) -> bool:
        """True when the response changes nothing."""
        return self == CameraResponse()


def apply_response(image: np.ndarray, response: CameraResponse,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """A rendered image as this camera would give it.

    Parameters
    ----------
    image : (H, W) uint8
        The ideal image (DN).
    response : CameraResponse
    rng : numpy Generator, optional
        Draws the noise (needed when ``response.noise_dn`` > 0).

    Returns
    -------
    (H, W) uint8
        Blurred, shifted, vignetted, gained, gamma-mapped and noisy, in that order (the
        optics first, then the sensor).
    """
    if response.neutral:
        return image
    import cv2
    h, w = image.shape
    f = image.astype(np.float32)
    if response.blur_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), response.blur_px)
    if response.shift_y_px != 0:
        m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, response.shift_y_px]], np.float32)
        f = cv2.warpAffine(f, m, (w, h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
    if response.vignetting > 0:
        y, x = np.ogrid[:h, :w]
        r2 = (((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2)
              / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2))
        f *= (1.0 - response.vignetting * r2).astype(np.float32)
    f *= np.float32(response.gain)
    if response.gamma != 1.0:
        f = 255.0 * (np.clip(f, 0, 255) / 255.0) ** np.float32(response.gamma)
    f += np.float32(response.offset_dn)
    if response.noise_dn > 0:
        if rng is None:
            raise ValueError("apply_response: noise_dn > 0 needs a seeded generator")
        f += rng.standard_normal((h, w), dtype=np.float32) * np.float32(response.noise_dn)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


#: two real cameras as the vision benchmark compares them: the right one 30 % darker,
#: gamma 1.2, slightly out of focus and noisier
DIFFERING_RIGHT = CameraResponse(gain=0.7, gamma=1.2, blur_px=1.0, noise_dn=2.0)
