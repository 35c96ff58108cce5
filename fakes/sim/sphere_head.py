"""The spherical head of the fake binaural audio: the pressure on a rigid sphere.

R. O. Duda & W. L. Martens, "Range dependence of the response of a spherical head model",
JASA 104(5), 1998 (eq. 8 and the recurrences of its appendix): the exact series for a point
source at distance r from the centre of a rigid sphere, normalised to the free-field pressure
at the centre; Woodworth's path delay for the high-frequency limit. The microphones sit on
the sphere where :class:`impep.geometry.HeadGeometry` puts them (see :mod:`.audio`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from impep.geometry import HeadGeometry

SPEED_OF_SOUND = 343.0  # m/s, air at 20 °C


def _kernels():
    from . import sphere_kernels      # numba: compiled (or loaded from cache) on first use
    return sphere_kernels


def sphere_response(f: np.ndarray, r: float, theta: float, a: float,
                    c: float = SPEED_OF_SOUND, threshold: float = 1e-8) -> np.ndarray:
    """Pressure on a rigid sphere relative to the free field at its centre.

    Duda & Martens (1998), eq. (8): H(ρ, μ, θ) = −(ρ/μ) e^{−iμρ} Σ_m (2m+1) P_m(cos θ)
    h_m(μρ) / h'_m(μ), evaluated with the recurrences of their appendix (normalised Hankel
    functions, so no overflow), terms added until they fall below ``threshold`` of the sum.

    Parameters
    ----------
    f : (F,) float
        Frequencies (Hz); f = 0 gives the limit (its value at 0.5 Hz, real to 1e-4).
    r : float
        Source distance from the sphere's centre (m), > a.
    theta : float
        Angle of incidence (rad): between the microphone's direction and the source's
        direction, both seen from the centre (0: source straight out from the microphone).
    a : float
        Sphere radius (m).

    Returns
    -------
    (F,) complex
        In numpy's sign convention (a delay d multiplies by e^{−i2πfd}); its phase holds the
        arrival time relative to the centre (ipsilateral early, contralateral late), its
        magnitude the shadowing (≈ +6 dB straight out at high frequency).
    """
    f = np.atleast_1d(np.asarray(f, dtype=float))
    if r <= a:
        raise ValueError(f"source distance {r} m must exceed the sphere radius {a} m")
    # f = 0: the limit, taken at 0.5 Hz (a near source's pressure ratio is not 1 at DC)
    dc = ~(f > 0)
    mu = 2.0 * np.pi * np.where(dc, 0.5, f) * a / c
    out = _kernels().sphere_series(mu, float(r) / a, math.cos(theta), float(threshold))
    out[dc] = np.abs(out[dc])
    return out


def woodworth_delay(r: float, theta: float, a: float, c: float = SPEED_OF_SOUND) -> float:
    """Geometric (high-frequency) arrival time at a microphone on a sphere, relative to the
    arrival at the centre without the head (s): the straight path when the source sees the
    microphone, else the tangent path plus the arc around the sphere (Woodworth's model,
    extended to a source at finite distance r)."""
    if theta <= math.acos(min(a / r, 1.0)):
        path = math.sqrt(r * r + a * a - 2.0 * a * r * math.cos(theta))
    else:
        path = math.sqrt(r * r - a * a) + a * (theta - math.acos(a / r))
    return (path - r) / c


@dataclass(frozen=True)
class SphereHead:
    """The spherical head: ``centre`` (3,) m and microphone positions (2, 3) m in {E},
    ``radius`` m. Built by :meth:`from_geometry`."""

    centre: np.ndarray
    mics: np.ndarray
    radius: float

    @staticmethod
    def from_geometry(geometry: HeadGeometry,
                      centre: np.ndarray | None = None) -> "SphereHead":
        """The sphere through both of ``geometry``'s microphones, centred at ``centre`` ({E};
        default: 4 cm in front of and 2 cm below their midpoint)."""
        mics = np.stack([np.asarray(geometry.mic_left, float),
                         np.asarray(geometry.mic_right, float)])
        if centre is None:
            centre = mics.mean(axis=0) + np.array([0.0, -0.02, -0.03])
        centre = np.asarray(centre, float)
        radii = np.linalg.norm(mics - centre, axis=1)
        if abs(radii[0] - radii[1]) > 1e-3:
            raise ValueError(f"the microphones must both lie on the sphere: their distances "
                             f"from the head centre {centre.tolist()} are {radii.tolist()} m; "
                             f"put the centre on their median plane")
        return SphereHead(centre, mics, float(radii.mean()))

    def incidence(self, p_e: np.ndarray) -> tuple[float, np.ndarray]:
        """Distance of a point (3,) in {E} from the centre (m) and its incidence angle at
        each microphone (2,) rad."""
        v = np.asarray(p_e, float) - self.centre
        r = float(np.linalg.norm(v))
        u = (self.mics - self.centre) / self.radius
        cos_t = np.clip(u @ v / max(r, 1e-12), -1.0, 1.0)
        return r, np.arccos(cos_t)
