"""The simulated cameras' images: left and right views of the world, rendered by ray casting.

Each camera is a pinhole with the rig's intrinsics (:class:`impep.config.CameraConfig`:
width, height, focal_px) and a little radial lens distortion (OpenCV's model: a world point
projects to ``K · distort(X/Z, Y/Z)``), placed where the head puts it
(``world.head.pose("C1" | "C2", t)``, OpenCV camera axes, baseline from
:class:`impep.geometry.HeadGeometry`). Every pixel centre casts one ray, undistorted once
when the renderer is built, against the scene's objects (box, sphere, cylinder, plane; see
:class:`fakes.sim.world.SceneObject`) and the calibration target if one is placed. Surfaces carry
a seeded procedural texture (3-D value noise, checker, stripes or plain) so that a stereo
matcher has something to match; shading is Lambertian under a light at the camera; sensor
noise is Gaussian (DN) from ``world.rng("cameras")``; images are mono8, like the Guppy's.

Two backends give the same images: ``numba`` (default) casts both views in one compiled,
parallel, GIL-free pass (:mod:`fakes.sim.raycast_kernels`: per-tile culling, nearest hit, texture
and shading per pixel), ``numpy`` is the vectorised reference it is tested against. The
pixel rays are undistorted once; only the pose turns them per frame. The compiled pass is
many times faster than the reference (``benchmarks/bench_vision.py --renderer-only``).

The renderer also returns the truth of every pixel (the hit point in the camera frame, hence
depth and range; NaN where the ray escapes), which the depth tests compare against.

Textures live in :mod:`fakes.sim.textures`; the device that delivers these pairs is
:class:`fakes.cameras.FakeStereo`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from impep.calibration.stereo import Chessboard
from impep.config import CameraConfig
from impep.geometry import Transform

from .camera_response import CameraResponse
from .textures import TEXTURES, Texture
from .world import SceneObject, World

SHAPES = ("plane", "box", "sphere", "cylinder")
BACKENDS = ("numba", "numpy")

#: lens distortion of the fake (k1, k2, p1, p2, k3): a little barrel, as a 6 mm C-mount lens
DEFAULT_DISTORTION = (-0.06, 0.02, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Camera model


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of one fake camera: K (3, 3) in pixels, OpenCV distortion (5,)."""

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV's Brown-Conrady model on normalised coordinates (any shape)."""
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def project(self, p_c: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of points (..., 3) in the camera frame (z > 0)."""
        p = np.asarray(p_c, float)
        xd, yd = self.distort(p[..., 0] / p[..., 2], p[..., 1] / p[..., 2])
        return np.stack([self.K[0, 0] * xd + self.K[0, 2], self.K[1, 1] * yd + self.K[1, 2]],
                        axis=-1)

    def pixel_rays(self, iterations: int = 30) -> np.ndarray:
        """Unit rays (H, W, 3) in the camera frame through every pixel centre.

        The distortion is inverted by fixed-point iteration (x ← (x_d − tangential) / radial);
        for the fake's lens the residual is below 1e-9 px.
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height,
                                                                          dtype=float))
        xd = (u - self.K[0, 2]) / self.K[0, 0]
        yd = (v - self.K[1, 2]) / self.K[1, 1]
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2, k3 = self.dist
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
            y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def rig_cameras(config: CameraConfig, distortion: Sequence[float] = DEFAULT_DISTORTION,
                principal_offsets: Sequence[tuple[float, float]] = ((2.5, -1.5), (-2.0, 1.0)),
                ) -> tuple[PinholeCamera, PinholeCamera]:
    """The left and right fake cameras: the rig's focal length, principal points a couple of
    pixels off the image centre (as assembled cameras are) and the given distortion."""
    cams = []
    for dx, dy in principal_offsets:
        K = np.array([[config.focal_px, 0.0, (config.width - 1) / 2 + dx],
                      [0.0, config.focal_px, (config.height - 1) / 2 + dy],
                      [0.0, 0.0, 1.0]])
        cams.append(PinholeCamera(config.width, config.height, K,
                                  np.asarray(distortion, float)))
    return cams[0], cams[1]


# --------------------------------------------------------------------------------------------
# Ray casting (vectorised over rays: o (3,), d (N, 3) unit)


def _hit_plane(o, d, p0, n, axes, half) -> tuple[np.ndarray, np.ndarray]:
    """Distance (N,) to a rectangle through p0 with normal n, in-plane axes (2, 3) and
    half-extents (2,); inf where missed. Also the normal (3,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = d @ n
        s = ((p0 - o) @ n) / denom
    q = o + s[:, None] * d - p0
    a, b = q @ axes[0], q @ axes[1]
    ok = (s > 1e-6) & (np.abs(a) <= half[0]) & (np.abs(b) <= half[1]) & np.isfinite(s)
    return np.where(ok, s, np.inf), n


def _plane_axes(n: np.ndarray) -> np.ndarray:
    """In-plane axes (2, 3) of a wall with normal n: horizontal first, then up."""
    up = np.array([0.0, 1.0, 0.0])
    u = np.cross(up, n)
    if np.linalg.norm(u) < 1e-9:            # a floor or a ceiling
        u = np.array([1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def intersect(obj: SceneObject, o: np.ndarray, d: np.ndarray, t: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Ray distances (N,) to ``obj`` at time t (inf where missed) and normals (N, 3).

    Shapes (sizes in metres): box — axis-aligned, ``size`` its edges; sphere — diameter
    ``size[0]``; cylinder — vertical axis, diameter ``size[0]``, height ``size[1]``; plane —
    a rectangle through ``position`` with ``normal``, extent along its horizontal and its
    in-plane up axis taken from ``size`` (|axis| · size, so a wall facing −Z of size
    [8, 3, 0.01] is 8 m wide and 3 m high).
    """
    c = obj.position_at(t)
    size = np.asarray(obj.size, float)
    n_rays = len(d)
    normals = np.zeros((n_rays, 3))
    if obj.shape == "plane":
        n = np.asarray(obj.normal, float)
        n = n / np.linalg.norm(n)
        axes = _plane_axes(n)
        half = np.abs(axes) @ size / 2
        s, nn = _hit_plane(o, d, c, n, axes, half)
        normals[:] = nn
        return s, normals
    if obj.shape == "box":
        lo, hi = c - size / 2, c + size / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1, t2 = (lo - o) * inv, (hi - o) * inv
        tn, tf = np.fmin(t1, t2), np.fmax(t1, t2)
        tmin, tmax = tn.max(axis=1), tf.min(axis=1)
        hit = (tmax >= np.maximum(tmin, 1e-6))
        s = np.where(hit, np.where(tmin > 1e-6, tmin, tmax), np.inf)
        axis = np.argmax(tn, axis=1)
        normals[np.arange(n_rays), axis] = -np.sign(d[np.arange(n_rays), axis])
        return s, normals
    if obj.shape == "sphere":
        r = size[0] / 2
        oc = o - c
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        with np.errstate(invalid="ignore"):
            root = np.sqrt(disc)
        s1, s2 = -b - root, -b + root
        s = np.where(disc >= 0, np.where(s1 > 1e-6, s1, np.where(s2 > 1e-6, s2, np.inf)),
                     np.inf)
        p = o + np.where(np.isfinite(s), s, 0.0)[:, None] * d
        normals = (p - c) / r
        return s, normals
    if obj.shape == "cylinder":
        r, h = size[0] / 2, size[1] / 2
        oc = o - c
        a = d[:, 0] ** 2 + d[:, 2] ** 2
        b = d[:, 0] * oc[0] + d[:, 2] * oc[2]
        cc = oc[0] ** 2 + oc[2] ** 2 - r * r
        disc = b * b - a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            root = np.sqrt(disc)
            s1, s2 = (-b - root) / a, (-b + root) / a
        best = np.full(n_rays, np.inf)
        for s_side in (s2, s1):             # s1 last so that it wins when both are valid
            y = oc[1] + s_side * d[:, 1]
            ok = (disc >= 0) & (s_side > 1e-6) & (np.abs(y) <= h)
            best = np.where(ok & (s_side < best), s_side, best)
        side = np.isfinite(best)
        for yc in (h, -h):
            with np.errstate(divide="ignore", invalid="ignore"):
                s_cap = (yc - oc[1]) / d[:, 1]
                px, pz = oc[0] + s_cap * d[:, 0], oc[2] + s_cap * d[:, 2]
            ok = (s_cap > 1e-6) & (px * px + pz * pz <= r * r) & (s_cap < best)
            best = np.where(ok, s_cap, best)
            side &= ~ok
            normals[ok] = (0.0, np.sign(yc), 0.0)
        p = oc + np.where(np.isfinite(best), best, 0.0)[:, None] * d
        rad = np.stack([p[:, 0], np.zeros(n_rays), p[:, 2]], axis=1) / r
        normals[side] = rad[side]
        return best, normals
    raise ValueError(f"object {obj.name!r}: unknown shape {obj.shape!r}")


#: tile of the compiled renderer's culling (px)
TILE = 16


def tile_cones(rays: np.ndarray, tile_h: int, tile_w: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cones holding each tile's rays: rays (H, W, 3) unit → axis (T, 3) unit, cos and sin
    (T,) of the half-angle (a hair wide), T = ⌈H/tile_h⌉·⌈W/tile_w⌉ tiles, row-major."""
    h, w, _ = rays.shape
    nty, ntx = -(-h // tile_h), -(-w // tile_w)
    pad = np.pad(rays, ((0, nty * tile_h - h), (0, ntx * tile_w - w), (0, 0)), mode="edge")
    blocks = pad.reshape(nty, tile_h, ntx, tile_w, 3).transpose(0, 2, 1, 3, 4).reshape(
        nty * ntx, tile_h * tile_w, 3)
    axis = blocks.sum(axis=1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    cos_min = np.clip(np.einsum("tij,tj->ti", blocks, axis).min(axis=1), -1.0, 1.0)
    half = np.minimum(np.arccos(cos_min) + 1e-6, np.pi)
    return axis, np.cos(half), np.sin(half)


class _ObjectTable:
    """The scene's objects as the flat arrays :func:`fakes.sim.raycast_kernels.cast_view` reads
    (K objects): static geometry and textures once, the centres per frame (:meth:`centres`)."""

    def __init__(self, objects: Sequence[SceneObject], textures: Sequence[Texture]) -> None:
        k = len(objects)
        self.objects = list(objects)
        self.shape = np.empty(k, np.int64)
        self.size = np.zeros((k, 3))
        self.normal = np.zeros((k, 3))
        self.axes = np.zeros((k, 2, 3))
        self.half = np.zeros((k, 2))
        #: bounding-sphere radius about the centre (m, a hair wider than the shape)
        self.bound = np.zeros(k)
        self.tex_kind = np.empty(k, np.int64)
        self.tex_scale = np.empty(k)
        self.albedo = np.empty(k)
        self.tables = np.zeros((k, 4096))
        self.offsets = np.zeros((k, 3), np.int64)
        for i, (obj, tex) in enumerate(zip(objects, textures)):
            if obj.shape not in SHAPES:
                raise ValueError(f"object {obj.name!r}: unknown shape {obj.shape!r}; shapes "
                                 f"are {', '.join(SHAPES)}")
            self.shape[i] = SHAPES.index(obj.shape)
            self.size[i] = np.asarray(obj.size, float)
            if obj.shape == "plane":
                n = np.asarray(obj.normal, float)
                n = n / np.linalg.norm(n)
                self.normal[i], self.axes[i] = n, _plane_axes(n)
                self.half[i] = np.abs(self.axes[i]) @ self.size[i] / 2
                self.bound[i] = math.hypot(*self.half[i])
            elif obj.shape == "box":
                self.bound[i] = np.linalg.norm(self.size[i]) / 2
            elif obj.shape == "cylinder":
                self.bound[i] = math.hypot(self.size[i, 0], self.size[i, 1]) / 2
            else:                           # a sphere
                self.bound[i] = self.size[i, 0] / 2
            self.bound[i] = self.bound[i] * (1 + 1e-6) + 1e-9
            self.tex_kind[i] = TEXTURES.index(tex.kind)
            self.tex_scale[i] = tex.scale
            self.albedo[i] = obj.albedo
            self.tables[i] = tex._table
            self.offsets[i] = tex._offset

    def centres(self, t: float) -> np.ndarray:
        """(K, 3) object positions in {W} at time t (m)."""
        out = np.zeros((len(self.objects), 3))
        for i, obj in enumerate(self.objects):
            out[i] = obj.position_at(t)
        return out


# --------------------------------------------------------------------------------------------
# The renderer


@dataclass(frozen=True)
class RenderedView:
    """One camera's image and truth: image (H, W) uint8; points (H, W, 3) hit points in the
    camera frame (m, OpenCV axes; NaN where the ray escapes); object (H, W) int16 index of
    the object hit (−1 nothing, −2 the calibration target)."""

    image: np.ndarray
    points: np.ndarray
    object: np.ndarray

    @property
    def depth(self) -> np.ndarray:
        """z along the optical axis (H, W), m, NaN where nothing was hit."""
        return self.points[..., 2]

    @property
    def range(self) -> np.ndarray:
        """Distance from the camera centre (H, W), m."""
        return np.linalg.norm(self.points, axis=-1)


@dataclass(frozen=True)
class RenderedPair:
    """Left and right views exposed together at time t (s)."""

    t: float
    left: RenderedView
    right: RenderedView
    T_W_C1: Transform = field(repr=False)
    T_W_C2: Transform = field(repr=False)


@dataclass(frozen=True)
class Exposure:
    """The state a frame at time t sees: the cameras' poses {W} ← {C1}, {W} ← {C2} and the
    calibration target's ``board`` = (pose or None,)."""

    t: float
    T_W_C1: Transform
    T_W_C2: Transform
    board: tuple


class StereoRenderer:
    """Renders the world through the rig's two cameras.

    Parameters
    ----------
    world : World
        Scene, head and clock (the head pose at the render time places the cameras).
    config : CameraConfig
        Image size and focal length (px) of both cameras.
    distortion : (5,) OpenCV coefficients (k1, k2, p1, p2, k3) of both lenses.
    noise_sigma : float
        Sensor noise, DN, Gaussian and white. A bank of ``NOISE_BANK`` standard normal draws
        is made once (from ``world.rng("cameras")`` unless ``rng`` is given) and each view
        takes a window of it at a random offset: independent from pixel to pixel within a
        frame and for one pixel from frame to frame, without 600,000 draws per frame (which
        would be a large part of a render).
    background : float
        Reflectance of whatever no object covers (a distant, uniform grey).
    backend : "numba" (default) or "numpy"
        ``numba``: one compiled, parallel, GIL-free pass per view
        (:mod:`fakes.sim.raycast_kernels`), ~30× faster; ``numpy``: the vectorised reference
        (:func:`intersect`, :class:`Texture`). Both give the same images (up to a rounding
        flip of one DN in rare pixels) with the same noise draws, and the same truth.
    responses : (left, right) of :class:`fakes.sim.camera_response.CameraResponse` or None
        How each camera's image differs from the ideal one (gain, gamma, vignetting,
        defocus, noise, vertical misalignment), applied after the ray casting with a
        generator seeded from the world's seed; default: the scenario's ``[cameras.left]``
        and ``[cameras.right]``.
    """

    def __init__(self, world: World, config: CameraConfig | None = None, *,
                 distortion: Sequence[float] = DEFAULT_DISTORTION, noise_sigma: float = 1.5,
                 background: float = 0.25, rng: np.random.Generator | None = None,
                 cameras: tuple[PinholeCamera, PinholeCamera] | None = None,
                 backend: str = "numba",
                 responses: tuple[CameraResponse | None, CameraResponse | None] | None = None
                 ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self.world = world
        self.config = config or CameraConfig()
        if len(distortion) != 5:
            raise ValueError(f"distortion must be 5 OpenCV coefficients (k1, k2, p1, p2, k3), "
                             f"got {list(distortion)}")
        if not noise_sigma >= 0:
            raise ValueError(f"noise_sigma must be >= 0 DN, got {noise_sigma}")
        self.cameras = cameras or rig_cameras(self.config, distortion)
        self.noise_sigma = float(noise_sigma)
        self.background = float(background)
        self.rng = rng if rng is not None else world.rng("cameras")
        #: per-camera imaging differences (fakes.sim.camera_response), each with its
        #: generator: the scenario's ``[cameras.left]``/``[cameras.right]`` unless given
        self.responses = (tuple(responses) if responses is not None
                          else tuple(getattr(world.scenario, "cameras", (None, None))))
        self._response_rngs = tuple(np.random.default_rng([int(world.seed) & 0xFFFFFFFF, 0xCA,
                                                           k]) for k in range(2))
        self._bank: np.ndarray | None = None
        #: per-pixel unit rays (H·W, 3) in each camera's frame: they depend only on the
        #: intrinsics and the distortion, so they are undistorted once, here
        self._rays = [np.ascontiguousarray(cam.pixel_rays().reshape(-1, 3))
                      for cam in self.cameras]
        #: both cameras' rays (2, H·W, 3) for the one-pass render (None: sizes differ)
        self._rays_both = (np.stack(self._rays) if self._rays[0].shape == self._rays[1].shape
                           else None)
        self._textures = [Texture(o.texture, o.texture_scale, o.seed)
                          for o in world.scene.objects]
        self.board: Chessboard | None = None
        self.board_pose: Callable[[float], Transform | None] | None = None
        self._kernels = None
        if backend == "numba":
            from . import raycast_kernels
            self._kernels = raycast_kernels
            self._table = _ObjectTable(world.scene.objects, self._textures)
            self._tile = (TILE, TILE)
            self._cones = [tile_cones(r.reshape(c.height, c.width, 3), *self._tile)
                           for r, c in zip(self._rays, self.cameras)]
            self._cones_both = (tuple(np.stack([c[j] for c in self._cones]) for j in range(3))
                                if self._rays_both is not None else None)

    @property
    def baseline(self) -> float:
        return float(self.world.head.geometry.baseline)

    def true_rig(self, **kw):
        """The :class:`impep.vision.StereoRig` of the renderer's own cameras (the truth a
        perfect calibration would find), rectified by ``cv2.stereoRectify`` as
        ``impep-calibrate stereo`` does. Keywords: pipeline settings."""
        import cv2

        from impep.vision import StereoRig
        g = self.world.head.geometry
        T_C2_C1 = g.e_from_c2().inverse() @ g.e_from_c1()
        (c1, c2), size = self.cameras, (self.config.width, self.config.height)
        # an image moved down by s px is the same camera with its principal point s px lower
        K1, K2 = c1.K.copy(), c2.K.copy()
        for K, r in zip((K1, K2), self.responses):
            if r is not None:
                K[1, 2] += r.shift_y_px
        R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
            K1, c1.dist, K2, c2.dist, size, T_C2_C1.R.copy(), T_C2_C1.t.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        return StereoRig(focal_px=float(P1[0, 0]), baseline_m=abs(float(P2[0, 3] / P2[0, 0])),
                         cx=float(P1[0, 2]), cy=float(P1[1, 2]), width=size[0], height=size[1],
                         doff=float(P2[0, 2] - P1[0, 2]), K1=K1, D1=c1.dist, R1=R1, P1=P1,
                         K2=K2, D2=c2.dist, R2=R2, P2=P2, source="fake cameras", **kw)

    # -- the calibration target
    def place_target(self, board: Chessboard,
                     pose: Transform | Callable[[float], Transform | None] | None) -> None:
        """Put ``board`` in the world: ``pose`` is {W} ← {B}, fixed or a function of t
        (returning None when the board is away); None removes it."""
        self.board = board
        self.board_pose = pose if (pose is None or callable(pose)) else (lambda t, p=pose: p)

    # -- rendering
    def trace(self, rays_c: np.ndarray, camera: str = "C1", t: float | None = None
              ) -> np.ndarray:
        """Hit points (N, 3) in the camera frame of arbitrary rays (N, 3) from ``camera``'s
        centre (C1 or C2) at time t; NaN where a ray escapes. The truth of any pixel of any
        derived image (rectified, cyclopean)."""
        t = self.world.clock.now() if t is None else float(t)
        T_W_C = self.world.head.pose(camera, t)
        d = np.asarray(rays_c, float).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        if self._kernels is not None and len(d):
            return self._cast_kernel(d[None], [T_W_C], t)[0][0]
        best, _, _, _ = self._cast(T_W_C.t, T_W_C.rotate(d), t)
        return d * np.where(np.isfinite(best), best, np.nan)[:, None]

    NOISE_BANK = 1 << 21

    def _noise(self, n: int) -> np.ndarray:
        """n sensor-noise values (DN): a window of the bank at a random offset."""
        if self._bank is None or len(self._bank) < n:
            self._bank = self.rng.standard_normal(max(self.NOISE_BANK, 2 * n))
        k = int(self.rng.integers(0, len(self._bank) - n + 1))
        return self._bank[k:k + n] * self.noise_sigma

    def _board_at(self, t: float, board=None):
        """The target's pose {W} ← {B} at t, or the one captured with an exposure."""
        if board is not None:
            return board[0]
        return self.board_pose(t) if self.board_pose is not None else None

    def _cast_kernel(self, rays_c: np.ndarray, poses: Sequence[Transform], t: float,
                     width: int | None = None, cones=None, board=None):
        """The compiled pass over unit rays (V, N, 3) in the frames of V cameras at ``poses``
        ({W} ← {C}), rows of ``width`` (default: one row) cut in tiles whose ``cones``
        ((V, T, 3), (V, T), (V, T), from :func:`tile_cones`) are computed here if not
        given: hit points (V, N, 3) in each camera's frame, object index (V, N), noiseless
        DN (V, N) (|cos i| on the target) and the target's pose {W} ← {B} (or None)."""
        tb = self._table
        nv, n = rays_c.shape[:2]
        if width is None:
            width = n
        tile_h, tile_w = self._tile if width < n else (1, 256)
        if cones is None:
            cs = [tile_cones(r.reshape(n // width, width, 3), tile_h, tile_w) for r in rays_c]
            cones = tuple(np.ascontiguousarray(np.stack([c[i] for c in cs]))
                          for i in range(3))
        n_tiles = -(-(n // width) // tile_h) * -(-width // tile_w)
        if n % width or any(c.shape[:2] != (nv, n_tiles) for c in cones):
            raise ValueError(f"cones for {cones[0].shape[:2]} (views, tiles) do not tile "
                             f"{nv} views of {n} rays in rows of {width} by {tile_h}×{tile_w}")
        T_W_B = self._board_at(t, board)
        board_on = T_W_B is not None and self.board is not None
        if board_on:
            x0, x1, y0, y1 = self.board.extent
            bc = T_W_B.apply(np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]))
            bn = np.ascontiguousarray(T_W_B.R[:, 2])
            bax = np.ascontiguousarray(np.stack([T_W_B.R[:, 0], T_W_B.R[:, 1]]))
            bhalf = np.array([(x1 - x0) / 2, (y1 - y0) / 2])
        else:
            bc, bn, bax, bhalf = np.zeros(3), np.zeros(3), np.zeros((2, 3)), np.zeros(2)
        points = np.empty((nv, n, 3))
        which = np.empty((nv, n), np.int16)
        dn = np.empty((nv, n))
        active = np.empty((nv * cones[1].shape[1], max(1, len(tb.shape))), np.int64)
        R = np.stack([np.asarray(T.R, float) for T in poses])
        o = np.stack([np.asarray(T.t, float) for T in poses])
        self._kernels.cast_views(
            np.ascontiguousarray(rays_c, dtype=float), width, tile_h, tile_w, *cones, R, o,
            tb.shape, tb.centres(t), tb.size, tb.bound, tb.normal, tb.axes, tb.half,
            tb.tex_kind, tb.tex_scale, tb.albedo, tb.tables, tb.offsets, board_on, bc[None],
            bn[None], bax[None], bhalf[None], math.hypot(*bhalf) * (1 + 1e-6) + 1e-9,
            self.background, active, points, which, dn)
        return points, which, dn, (T_W_B if board_on else None)

    def _cast(self, o: np.ndarray, d_w: np.ndarray, t: float, board=None):
        """Nearest hit of each ray: distance (N,), object index (N,) (−1 none, −2 the
        target), normal (N, 3), and the target's pose {W} ← {B} (or None)."""
        n = len(d_w)
        best = np.full(n, np.inf)
        which = np.full(n, -1, np.int16)
        normal = np.zeros((n, 3))
        for k, obj in enumerate(self.world.scene.objects):
            s, nn = intersect(obj, o, d_w, t)
            closer = s < best
            best = np.where(closer, s, best)
            which[closer] = k
            normal[closer] = nn[closer]
        T_W_B = self._board_at(t, board)
        if T_W_B is not None and self.board is not None:
            x0, x1, y0, y1 = self.board.extent
            centre_b = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
            s, _ = _hit_plane(o, d_w, T_W_B.apply(centre_b), T_W_B.R[:, 2],
                              np.stack([T_W_B.R[:, 0], T_W_B.R[:, 1]]),
                              np.array([(x1 - x0) / 2, (y1 - y0) / 2]))
            closer = s < best
            best = np.where(closer, s, best)
            which[closer] = -2
            normal[closer] = T_W_B.R[:, 2]
        return best, which, normal, T_W_B

    def _view(self, cam_index: int, T_W_C: Transform, t: float, noise: bool, board=None
              ) -> RenderedView:
        if self._kernels is not None:
            return self._views_kernel((cam_index,), (T_W_C,), t, noise, board)[0]
        return self._view_numpy(cam_index, T_W_C, t, noise, board)

    def _views_kernel(self, cams: Sequence[int], poses: Sequence[Transform], t: float,
                      noise: bool, board=None) -> list[RenderedView]:
        """The views of cameras ``cams`` (same image size) at ``poses``, in one compiled
        pass; the noise drawn camera after camera, as the reference does."""
        both = tuple(cams) == (0, 1) and self._rays_both is not None
        rays = self._rays_both if both else np.stack([self._rays[i] for i in cams])
        cones = (self._cones_both if both else
                 tuple(np.stack([self._cones[i][j] for i in cams]) for j in range(3)))
        points, which, dn, T_W_B = self._cast_kernel(rays, poses, t,
                                                     self.cameras[cams[0]].width, cones, board)
        views = []
        for v, (i, T_W_C) in enumerate(zip(cams, poses)):
            cam = self.cameras[i]
            d = dn[v]
            if T_W_B is not None:
                on = np.flatnonzero(which[v] == -2)
                if len(on):
                    # the sheet's own reflectance, as in the reference (cos i came in dn)
                    cos_i = d[on]
                    p_c = points[v, on]
                    p_b = (T_W_B.inverse() @ T_W_C).apply(p_c)
                    foot = np.linalg.norm(p_c, axis=1) / (cam.focal_px
                                                          * np.maximum(cos_i, 0.2))
                    refl = self.board.reflectance(p_b[:, 0], p_b[:, 1], foot)
                    d[on] = 255.0 * refl * (0.35 + 0.65 * cos_i)
            n = len(d)
            draws = self._noise(n) if noise and self.noise_sigma > 0 else np.empty(0)
            img = np.empty(n, np.uint8)
            self._kernels.to_mono8(d, draws, img)
            views.append(RenderedView(img.reshape(cam.height, cam.width),
                                      points[v].reshape(cam.height, cam.width, 3),
                                      which[v].reshape(cam.height, cam.width)))
        return views

    def _view_numpy(self, cam_index: int, T_W_C: Transform, t: float, noise: bool,
                    board=None) -> RenderedView:
        cam = self.cameras[cam_index]
        d_w = T_W_C.rotate(self._rays[cam_index])
        o = T_W_C.t
        n = len(d_w)
        best, which, normal, T_W_B = self._cast(o, d_w, t, board)
        board_xy = (which == -2) if T_W_B is not None and self.board is not None else None
        hit = np.isfinite(best)
        p_w = o + np.where(hit, best, np.nan)[:, None] * d_w
        refl = np.full(n, self.background)
        for k, obj in enumerate(self.world.scene.objects):
            m = which == k
            if m.any():
                refl[m] = obj.albedo * self._textures[k](p_w[m] - obj.position_at(t))
        cos_i = np.abs(np.einsum("ij,ij->i", normal, d_w))
        if board_xy is not None and board_xy.any():
            p_b = T_W_B.inverse().apply(p_w[board_xy])
            # pixel footprint on the board: range / (f · cos incidence)
            foot = best[board_xy] / (cam.focal_px * np.maximum(cos_i[board_xy], 0.2))
            refl[board_xy] = self.board.reflectance(p_b[:, 0], p_b[:, 1], foot)
        shade = np.where(hit, 0.35 + 0.65 * cos_i, 1.0)
        dn = 255.0 * refl * shade
        if noise and self.noise_sigma > 0:
            dn = dn + self._noise(n)
        img = np.clip(np.rint(dn), 0, 255).astype(np.uint8).reshape(cam.height, cam.width)
        p_c = T_W_C.inverse().apply(p_w).reshape(cam.height, cam.width, 3)
        return RenderedView(img, p_c, which.reshape(cam.height, cam.width))

    def expose(self, t: float | None = None) -> "Exposure":
        """What a frame at time ``t`` sees, fixed now: the cameras' poses and the target's.
        The scene's objects move on scripted paths (a function of t), so
        ``render(exposure=...)`` gives the same pixels later as it would now."""
        t = self.world.clock.now() if t is None else float(t)
        return Exposure(t, self.world.head.pose("C1", t), self.world.head.pose("C2", t),
                        (self._board_at(t),))

    def render(self, t: float | None = None, *, noise: bool = True,
               exposure: "Exposure | None" = None) -> RenderedPair:
        """Both views at time ``t`` (default: the clock's now), with their truth; or of an
        ``exposure`` taken earlier (:meth:`expose`)."""
        if exposure is None:
            exposure = self.expose(t)
        t, T1, T2, board = exposure.t, exposure.T_W_C1, exposure.T_W_C2, exposure.board
        if self._kernels is not None and self._rays_both is not None:
            left, right = self._views_kernel((0, 1), (T1, T2), t, noise, board)
        else:
            left, right = (self._view(0, T1, t, noise, board),
                           self._view(1, T2, t, noise, board))
        if any(r is not None for r in self.responses):
            from .camera_response import apply_response
            left, right = (RenderedView(apply_response(v.image, r, g), v.points, v.object)
                           if r is not None else v for v, r, g in
                           zip((left, right), self.responses, self._response_rngs))
        return RenderedPair(t, left, right, T1, T2)


def board_visible(renderer: StereoRenderer, board: Chessboard, T_E_B: Transform,
                  margin_px: float = 12.0) -> bool:
    """True when the whole checker area of ``board`` at {E} ← {B} is inside both images
    (``margin_px`` from the edges) and faces the cameras."""
    s = board.square
    quad = np.array([[-s, -s, 0.0], [board.cols * s, -s, 0.0], [board.cols * s,
                     board.rows * s, 0.0], [-s, board.rows * s, 0.0]])
    g = renderer.world.head.geometry
    for cam, T_E_C in zip(renderer.cameras, (g.e_from_c1(), g.e_from_c2())):
        T_C_B = T_E_C.inverse() @ T_E_B
        p = T_C_B.apply(quad)
        if np.any(p[:, 2] <= 0.1) or T_C_B.R[2, 2] <= 0.2:
            return False
        uv = cam.project(p)
        if (np.any(uv < margin_px) or np.any(uv[:, 0] > cam.width - 1 - margin_px)
                or np.any(uv[:, 1] > cam.height - 1 - margin_px)):
            return False
    return True


def calibration_poses(renderer: StereoRenderer, board: Chessboard, n: int, *, seed: int = 0,
                      distance: tuple[float, float] = (0.8, 1.6),
                      max_tilt: float = math.radians(35.0)) -> list[Transform]:
    """A scripted set of ``n`` board poses {E} ← {B}, each seen whole by both cameras:
    distances in ``distance`` (m), tilts up to ``max_tilt`` (rad) about both board axes,
    rolls of ±10°, the board's centre spread over the common field of view (seeded)."""
    from impep.geometry import R_CAM_E, rot_x, rot_y, rot_z
    if n < 1:
        raise ValueError(f"need at least one calibration pose, got n = {n}")
    rng = np.random.default_rng([seed, 0xCA1])
    f = renderer.cameras[0].focal_px
    w, h = renderer.config.width, renderer.config.height
    poses: list[Transform] = []
    for _ in range(200 * n):
        if len(poses) == n:
            break
        z = rng.uniform(*distance)
        x = rng.uniform(-1, 1) * (w / 2) / f * z
        y = rng.uniform(-1, 1) * (h / 2) / f * z
        R = (R_CAM_E.T @ rot_x(rng.uniform(-max_tilt, max_tilt))
             @ rot_y(rng.uniform(-max_tilt, max_tilt)) @ rot_z(math.radians(rng.uniform(-10,
                                                                                        10))))
        T = Transform(R, np.array([x, y, z]) - R @ board.centre)
        if board_visible(renderer, board, T):
            poses.append(T)
    if len(poses) < n:
        raise ValueError(f"could place only {len(poses)} of {n} board poses in view of both "
                         f"cameras; widen the distance range or use a smaller board")
    return poses


def render_calibration_views(renderer: StereoRenderer, board: Chessboard,
                             poses_E: Sequence[Transform], *, t0: float | None = None,
                             dt: float = 1.0):
    """Render the board at each pose {E} ← {B} (one every ``dt`` s of the world's time from
    ``t0``): yields (index, RenderedPair, T_C1_B), the last being the board's true pose in
    the left camera, the "known geometry" of the σmin measurement. The target is removed
    afterwards."""
    t0 = renderer.world.clock.now() if t0 is None else t0
    try:
        for k, T_E_B in enumerate(poses_E):
            t = t0 + k * dt
            T_W_B = renderer.world.head.pose("E", t) @ T_E_B
            renderer.place_target(board, T_W_B)
            pair = renderer.render(t)
            yield k, pair, pair.T_W_C1.inverse() @ T_W_B
    finally:
        renderer.place_target(board, None)
