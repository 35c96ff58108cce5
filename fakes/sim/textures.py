"""Procedural surface textures of the simulated scene, seeded: what a stereo matcher matches."""

from __future__ import annotations

import numpy as np

TEXTURES = ("noise", "checker", "stripes", "plain")


class Texture:
    """A seeded procedural reflectance in [0, 1] over 3-D points (solid texture, m).

    ``noise`` — two octaves of value noise (cells of ``scale`` and scale/2.7 m), the
    workhorse that gives stereo matching something everywhere; ``checker`` — a 3-D checker of
    ``scale`` m; ``stripes`` — vertical stripes (matchable along x only); ``plain`` — uniform,
    textureless, where a matcher must say it does not know.
    """

    def __init__(self, kind: str, scale: float, seed: int) -> None:
        if kind not in TEXTURES:
            raise ValueError(f"unknown texture {kind!r}; textures are {', '.join(TEXTURES)}")
        if not scale > 0:
            raise ValueError(f"texture_scale must be > 0 m, got {scale}")
        self.kind, self.scale = kind, float(scale)
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x7E47])
        self._table = rng.random(4096)
        self._offset = rng.integers(0, 1 << 20, size=3)

    def _lattice(self, i: np.ndarray, j: np.ndarray, k: np.ndarray) -> np.ndarray:
        h = (i * 73856093) ^ (j * 19349663) ^ (k * 83492791)
        h ^= h >> 13
        return self._table[h & 4095]

    def _value_noise(self, p: np.ndarray) -> np.ndarray:
        fl = np.floor(p)
        f = p - fl
        i = fl.astype(np.int64) + self._offset
        w = f * f * (3 - 2 * f)
        out = np.zeros(len(p))
        for dx in (0, 1):
            wx = w[:, 0] if dx else 1 - w[:, 0]
            for dy in (0, 1):
                wy = w[:, 1] if dy else 1 - w[:, 1]
                for dz in (0, 1):
                    wz = w[:, 2] if dz else 1 - w[:, 2]
                    out += wx * wy * wz * self._lattice(i[:, 0] + dx, i[:, 1] + dy,
                                                        i[:, 2] + dz)
        return out

    def __call__(self, p_local: np.ndarray) -> np.ndarray:
        """Reflectance (N,) at points (N, 3) in the object's own frame (m)."""
        p = np.asarray(p_local, float) / self.scale
        if self.kind == "plain":
            return np.full(len(p), 0.7)
        if self.kind == "checker":
            return np.where(np.floor(p).astype(np.int64).sum(axis=1) % 2 == 0, 0.85, 0.2)
        if self.kind == "stripes":
            return 0.5 + 0.35 * np.sign(np.sin(np.pi * p[:, 0]))
        v = (self._value_noise(p) + 0.6 * self._value_noise(p * 2.7 + 17.0)) / 1.6
        return np.clip(0.1 + 0.9 * v, 0.0, 1.0)
