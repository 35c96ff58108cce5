"""A shoebox room around the simulated head: its walls, its reverberation, its background noise.

The room is an axis-aligned box in the world frame {W} (the pan-tilt base frame: X left, Y up,
Z forward), given by its inner dimensions and the position of the {W} origin in it (measured
from the corner at the room's −X, −Y, −Z walls). Each of the six walls absorbs a fraction α of
the incident energy (a pressure reflection coefficient β = √(1 − α)); or one reverberation
time is asked for and the same α is put on every wall.

What a source's sound does in the room is split at the mixing time:

- **Early reflections**: the image sources of the shoebox (J. B. Allen & D. A. Berkley,
  "Image method for efficiently simulating small-room acoustics", JASA 65(4), 1979), every one
  whose path is at most ``mixing_time`` longer than the direct path, each with the product of
  the β of the walls it met and 1/r spreading. The renderer turns each one into the head's
  response for the direction it arrives from (:mod:`.binaural_render`).
- **Late tail**: from the mixing time on, the reflections are so dense that only their
  statistics matter: Gaussian noise with the room's exponential energy decay, at the energy
  density the image-source lattice predicts (images in a shell of radius ct and thickness
  c dt number 4π c³t² dt / V, each of energy 1/(ct)², so E[h²] = 4π c / V · e^{−13.8 t / T60}
  per second for a source whose direct path is 1/r; this is the diffuse-field energy of W. C.
  Sabine's theory, the critical distance r_c² = 13.8 V / (4π c T60)), and at the two ears with
  the interaural coherence of a diffuse field on the rigid sphere (the renderer computes it
  from the sphere's own response, averaged over all directions).

The mixing time is Lindau, Kosanke & Weinzierl's predictor from the room's geometry, 20 V/S +
12 ms ("Perceptual evaluation of model- and signal-based predictors of the mixing time in
binaural room impulse responses", J. Audio Eng. Soc. 60(11), 2012).

Reverberation time: Sabine's, T60 = 24 ln(10) V / (c Σ S_i α_i) (the formula pyroomacoustics'
``inverse_sabine`` inverts); asking for a T60 below 24 ln(10) V / (c S) would need α > 1 on
the walls, and the scenario is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .sphere_head import SPEED_OF_SOUND

#: Sabine's constant 24 ln(10) / c (s/m)
SABINE = 24.0 * math.log(10.0) / SPEED_OF_SOUND
#: the longest reverberation time the renderer's tail is made for (s): its filter is T60 long
MAX_RT60 = 3.0
WALLS = ("x0", "x1", "y0", "y1", "z0", "z1")


class RoomError(ValueError):
    """A room that cannot be simulated; the message names the key, the value and what is
    allowed (the scenario loader prefixes the file)."""


@dataclass(frozen=True)
class Room:
    """A shoebox room (see the module docstring).

    Attributes
    ----------
    size : (3,) m
        Inner dimensions along X, Y, Z of {W}.
    origin : (3,) m
        Where the {W} origin (the pan-tilt axes) is, from the room's (−X, −Y, −Z) corner.
    absorption : (6,)
        Energy absorption of the walls x0, x1, y0, y1, z0, z1 (x0: the wall at the room's −X
        side), each in [0, 1].
    noise_spl : float or None
        Diffuse background noise at the head (dB SPL, a computer's fans), None for none.
    """

    size: np.ndarray
    origin: np.ndarray
    absorption: np.ndarray
    noise_spl: float | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, size, origin, *, rt60: float | None = None, absorption=None,
              noise_spl: float | None = None) -> "Room":
        """Check and build a room; :class:`RoomError` names the first bad key."""
        size = np.asarray(size, float)
        origin = np.asarray(origin, float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise RoomError(f"size = {np.asarray(size).tolist()}: give three room "
                            f"dimensions > 0 m (X, Y, Z)")
        if origin.shape != (3,) or not np.all((origin > 0) & (origin < size)):
            raise RoomError(f"head = {np.asarray(origin).tolist()}: the head (pan-tilt axes) "
                            f"must lie inside the room, 0 < head < size = {size.tolist()} m "
                            f"on every axis")
        if (rt60 is None) == (absorption is None):
            raise RoomError("give either rt60 (s) or absorption (one value or six, x0 x1 y0 "
                            "y1 z0 z1, each in [0, 1]), not both or neither")
        V = float(np.prod(size))
        areas = cls._areas(size)
        if rt60 is not None:
            t = float(rt60)
            t_min = SABINE * V / float(areas.sum())
            if not math.isfinite(t) or t <= 0:
                raise RoomError(f"rt60 = {rt60!r}: a reverberation time must be > 0 s")
            if t < t_min:
                raise RoomError(f"rt60 = {t:g} s: this room cannot decay that fast with "
                                f"physical walls (absorption <= 1 gives at least {t_min:.3f} s "
                                f"by Sabine's formula); ask for {t_min:.3f} .. {MAX_RT60:g} s")
            if t > MAX_RT60:
                raise RoomError(f"rt60 = {t:g} s: at most {MAX_RT60:g} s is simulated")
            alpha = np.full(6, SABINE * V / (float(areas.sum()) * t))
        else:
            a = np.atleast_1d(np.asarray(absorption, float))
            if a.shape not in ((1,), (6,)) or not np.all(np.isfinite(a)):
                raise RoomError(f"absorption = {absorption!r}: give one value or six "
                                f"(x0 x1 y0 y1 z0 z1), each in [0, 1]")
            if np.any((a < 0) | (a > 1)):
                raise RoomError(f"absorption = {a.tolist()}: each wall's absorption must lie "
                                f"in [0, 1]")
            alpha = np.broadcast_to(a, (6,)).copy()
            total = float(areas @ alpha)
            if total <= 0 or SABINE * V / total > MAX_RT60:
                raise RoomError(f"absorption = {a.tolist()}: gives a reverberation time of "
                                f"{SABINE * V / max(total, 1e-12):.3g} s; at most "
                                f"{MAX_RT60:g} s is simulated (absorb more)")
        if noise_spl is not None and not (math.isfinite(float(noise_spl))
                                          and -20.0 <= float(noise_spl) <= 100.0):
            raise RoomError(f"noise_db = {noise_spl!r}: give the background's level in dB SPL, "
                            f"-20 .. 100")
        return cls(size, origin, alpha, None if noise_spl is None else float(noise_spl))

    @staticmethod
    def _areas(size: np.ndarray) -> np.ndarray:
        lx, ly, lz = size
        return np.array([ly * lz, ly * lz, lx * lz, lx * lz, lx * ly, lx * ly])

    # ------------------------------------------------------------------ figures
    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    @property
    def surface(self) -> float:
        return float(self._areas(self.size).sum())

    @property
    def rt60(self) -> float:
        """Sabine's reverberation time (s)."""
        return SABINE * self.volume / float(self._areas(self.size) @ self.absorption)

    @property
    def mixing_time(self) -> float:
        """Where the early reflections end and the statistical tail begins (s after the
        direct sound): 20 V/S + 12 ms (Lindau et al. 2012)."""
        return 20.0 * self.volume / self.surface * 1e-3 + 12e-3

    @property
    def beta(self) -> np.ndarray:
        """(6,) pressure reflection coefficients √(1 − α)."""
        return np.sqrt(1.0 - self.absorption)

    @property
    def critical_distance(self) -> float:
        """Where the direct and the reverberant energies are equal (m)."""
        return math.sqrt(13.8 * self.volume / (4 * math.pi * SPEED_OF_SOUND * self.rt60))

    def tail_variance(self, t: np.ndarray, samplerate: float) -> np.ndarray:
        """E[h²] per sample of the late impulse response at emission-referenced times ``t``
        (s), for a source whose direct path is 1/r (see the module docstring)."""
        return (4.0 * math.pi * SPEED_OF_SOUND / (self.volume * samplerate)
                * np.exp(-6.0 * math.log(10.0) * np.asarray(t) / self.rt60))

    def contains(self, p_w: np.ndarray, margin: float = 0.0) -> bool:
        """True when the point (3,) m in {W} lies inside the room, ``margin`` m from walls."""
        q = np.asarray(p_w, float) + self.origin
        return bool(np.all(q > margin) and np.all(q < self.size - margin))

    # ------------------------------------------------------------------ image sources
    def first_reflection(self, p_w: np.ndarray) -> float:
        """How much farther (m) the earliest reflection of a source at ``p_w`` ({W}, inside
        the room) travels to the {W} origin than the direct sound: the shortest path over
        one wall (a first-order image, Allen & Berkley 1979)."""
        p = np.asarray(p_w, float)
        d = float(np.linalg.norm(p))
        q = p + self.origin
        extra = []
        for a in range(3):
            for wall in (0.0, float(self.size[a])):
                img = q.copy()
                img[a] = 2.0 * wall - q[a]
                extra.append(float(np.linalg.norm(img - self.origin)) - d)
        return min(extra)

    def images(self, p_w: np.ndarray, max_path: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The image sources of a source at ``p_w`` ({W}, inside the room) whose distance
        from the {W} origin is at most ``max_path`` m, the source itself excluded.

        Returns
        -------
        positions : (K, 3) m in {W}
        gains : (K,) product of the reflection coefficients of the walls met
        order : (K,) number of reflections
        """
        s = np.asarray(p_w, float) + self.origin
        L = self.size
        beta = self.beta
        axes = []
        for a in range(3):
            m_max = int(math.ceil(max_path / (2.0 * L[a]))) + 1
            m = np.arange(-m_max, m_max + 1)
            # x = 2mL + s meets each wall |m| times; x = 2mL − s meets the low wall |m − 1|
            # times and the high wall |m| times (Allen & Berkley 1979)
            x = np.concatenate([2 * m * L[a] + s[a], 2 * m * L[a] - s[a]])
            n_lo = np.concatenate([np.abs(m), np.abs(m - 1)])
            n_hi = np.concatenate([np.abs(m), np.abs(m)])
            g = beta[2 * a] ** n_lo * beta[2 * a + 1] ** n_hi
            axes.append((x - self.origin[a], g, n_lo + n_hi))
        (x, gx, ox), (y, gy, oy), (z, gz, oz) = axes
        pos = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).reshape(-1, 3)
        gain = (gx[:, None, None] * gy[None, :, None] * gz[None, None, :]).ravel()
        order = (ox[:, None, None] + oy[None, :, None] + oz[None, None, :]).ravel()
        keep = (order > 0) & (np.linalg.norm(pos, axis=1) <= max_path)
        return pos[keep], gain[keep], order[keep]


def schroeder_rt60(h: np.ndarray, samplerate: float, lo_db: float = -5.0,
                   hi_db: float = -25.0) -> float:
    """Reverberation time of an impulse response (n,) by Schroeder's backward integration
    (M. R. Schroeder, "New method of measuring reverberation time", JASA 37, 1965): the
    energy decay curve's straight-line fit between ``lo_db`` and ``hi_db``, extrapolated to
    −60 dB (T20 by default)."""
    e = np.cumsum(np.asarray(h, float)[::-1] ** 2)[::-1]
    edc = 10.0 * np.log10(np.maximum(e / e[0], 1e-300))
    i0 = int(np.argmax(edc <= lo_db))
    i1 = int(np.argmax(edc <= hi_db))
    if i1 <= i0:
        raise ValueError("the impulse response does not decay by the fit's range")
    t = np.arange(i0, i1) / samplerate
    slope = np.polyfit(t, edc[i0:i1], 1)[0]
    return float(-60.0 / slope)
