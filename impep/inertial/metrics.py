"""Attitude error measures (the BROAD benchmark's, Laidig et al., Data 6(7):72, 2021)."""

from __future__ import annotations

import numpy as np


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), (..., 4) w x y z."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) w x y z arrays."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2],
                    axis=-1)


def inclination_error(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Inclination error (rad) of estimates q against references q_ref, both (..., 4) w x y z
    sensor → a z-up world: 2·arccos(√(w² + z²)) of q ⊗ q_ref⁻¹ (BROAD's definition; the
    heading about the vertical is not scored)."""
    e = quat_multiply(q, quat_conj(q_ref))
    e = e / np.linalg.norm(e, axis=-1, keepdims=True)
    return 2.0 * np.arccos(np.clip(np.sqrt(e[..., 0] ** 2 + e[..., 3] ** 2), 0.0, 1.0))


def heading_error(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """The part of the error about the vertical (rad, wrapped to ]−π, π])."""
    e = quat_multiply(q, quat_conj(q_ref))
    return 2.0 * np.arctan2(e[..., 3], e[..., 0])


def rms_deg(err_rad: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS in degrees over the finite entries (and ``mask``)."""
    e = np.asarray(err_rad, dtype=float)
    ok = np.isfinite(e)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    return float(np.degrees(np.sqrt(np.mean(e[ok] ** 2))))
