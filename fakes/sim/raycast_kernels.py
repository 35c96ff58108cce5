"""Numba kernels of the fake cameras' ray caster (imported lazily by :mod:`fakes.cameras`).

One compiled pass for both views: every ray (in the camera frame, unit) is turned into {W} by the
camera's pose, intersected with every scene object (box, sphere, cylinder, plane) and the
calibration target's sheet, the nearest hit kept; the object's solid texture is evaluated
there and the pixel shaded, all in the same loop. The image is cut into tiles; each
tile's rays lie in a cone (fixed in the camera frame, computed once), and an object whose
bounding sphere that cone misses is not tested on the tile (a conservative cull: it changes
no pixel). The formulas are those of the numpy
reference in :mod:`fakes.cameras` (:func:`~fakes.cameras.intersect`,
:class:`~fakes.cameras.Texture`, ``StereoRenderer._view``), term for term and in the same
order, so the two backends agree to rounding (value noise bit for bit at the same point).

Kernels are ``parallel=True`` over rays, ``cache=True`` (compiled once per machine),
``nogil=True`` (the renderer runs in the camera's reader thread beside the live loop), and
use numpy's error model (a ray parallel to a face divides by zero into ±inf or NaN, as the
reference does) without fast-math (NaN and inf are meaningful here).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

#: shape codes of the kernel's object table
PLANE, BOX, SPHERE, CYLINDER = 0, 1, 2, 3
#: texture codes (order of :data:`fakes.cameras.TEXTURES`)
NOISE, CHECKER, STRIPES, PLAIN = 0, 1, 2, 3
#: object index of the calibration target and of nothing
TARGET, NOTHING = -2, -1

_EPS = 1e-6
_OPTS = dict(cache=True, nogil=True, error_model="numpy")


@njit(inline="always", **_OPTS)
def _hit_rect(ox, oy, oz, dx, dy, dz, p0, n, ax, half, k):
    """Distance to rectangle k (p0 (M, 3), normal n (M, 3), axes ax (M, 2, 3), half
    (M, 2)); inf where missed. (Indexed, not sliced: a slice would be a reference-counted
    array view per call.)"""
    denom = dx * n[k, 0] + dy * n[k, 1] + dz * n[k, 2]
    num = (p0[k, 0] - ox) * n[k, 0] + (p0[k, 1] - oy) * n[k, 1] + (p0[k, 2] - oz) * n[k, 2]
    if not num * denom > 0:                   # s = num / denom ≤ 0 or NaN: behind, missed
        return math.inf
    s = num / denom
    qx, qy, qz = ox + s * dx - p0[k, 0], oy + s * dy - p0[k, 1], oz + s * dz - p0[k, 2]
    a = qx * ax[k, 0, 0] + qy * ax[k, 0, 1] + qz * ax[k, 0, 2]
    b = qx * ax[k, 1, 0] + qy * ax[k, 1, 1] + qz * ax[k, 1, 2]
    if s > _EPS and abs(a) <= half[k, 0] and abs(b) <= half[k, 1] and math.isfinite(s):
        return s
    return math.inf


@njit(inline="always", **_OPTS)
def _fmin(a, b):
    """np.fmin: the number when the other is NaN."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


@njit(inline="always", **_OPTS)
def _fmax(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b


@njit(inline="always", **_OPTS)
def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


@njit(inline="always", **_OPTS)
def _hit_object(k, ox, oy, oz, dx, dy, dz, shape, centre, size, pn, pax, phalf):
    """(distance, normal x, y, z) of object k; distance inf where missed."""
    c0, c1, c2 = centre[k, 0], centre[k, 1], centre[k, 2]
    sh = shape[k]
    if sh == PLANE:
        s = _hit_rect(ox, oy, oz, dx, dy, dz, centre, pn, pax, phalf, k)
        return s, pn[k, 0], pn[k, 1], pn[k, 2]
    if sh == BOX:
        o3 = (ox, oy, oz)
        d3 = (dx, dy, dz)
        tmin = -math.inf
        tmax = math.inf
        axis = 0
        best_tn = -math.inf
        for j in range(3):
            lo = centre[k, j] - size[k, j] / 2
            hi = centre[k, j] + size[k, j] / 2
            inv = 1.0 / d3[j]
            t1 = (lo - o3[j]) * inv
            t2 = (hi - o3[j]) * inv
            tn = _fmin(t1, t2)
            tf = _fmax(t1, t2)
            if j == 0 or tn > best_tn:        # np.argmax: the first maximum
                best_tn = tn
                axis = j
            tmin = tn if j == 0 else max(tmin, tn)
            tmax = tf if j == 0 else min(tmax, tf)
        if tmax >= max(tmin, _EPS):
            s = tmin if tmin > _EPS else tmax
        else:
            s = math.inf
        nrm = -_sign(d3[axis])
        return (s, nrm if axis == 0 else 0.0, nrm if axis == 1 else 0.0,
                nrm if axis == 2 else 0.0)
    if sh == SPHERE:
        r = size[k, 0] / 2
        ocx, ocy, ocz = ox - c0, oy - c1, oz - c2
        b = dx * ocx + dy * ocy + dz * ocz
        disc = b * b - ((ocx * ocx + ocy * ocy + ocz * ocz) - r * r)
        s = math.inf
        if disc >= 0:
            root = math.sqrt(disc)
            s1, s2 = -b - root, -b + root
            if s1 > _EPS:
                s = s1
            elif s2 > _EPS:
                s = s2
        sp = s if math.isfinite(s) else 0.0
        return (s, (ox + sp * dx - c0) / r, (oy + sp * dy - c1) / r,
                (oz + sp * dz - c2) / r)
    # cylinder: vertical axis, diameter size[0], height size[1]
    r, h = size[k, 0] / 2, size[k, 1] / 2
    ocx, ocy, ocz = ox - c0, oy - c1, oz - c2
    a = dx * dx + dz * dz
    b = dx * ocx + dz * ocz
    cc = ocx * ocx + ocz * ocz - r * r
    disc = b * b - a * cc
    if not disc >= 0:
        # misses the infinite cylinder, hence its caps too (a cap point is inside it)
        return math.inf, 0.0, 0.0, 0.0
    best = math.inf
    root = math.sqrt(disc)
    s1, s2 = (-b - root) / a, (-b + root) / a
    for s_side in (s2, s1):                   # s1 last so that it wins when both are valid
        y = ocy + s_side * dy
        if s_side > _EPS and abs(y) <= h and s_side < best:
            best = s_side
    side = math.isfinite(best)
    ny = 0.0
    for yc in (h, -h):
        s_cap = (yc - ocy) / dy
        px, pz = ocx + s_cap * dx, ocz + s_cap * dz
        if s_cap > _EPS and px * px + pz * pz <= r * r and s_cap < best:
            best = s_cap
            side = False
            ny = _sign(yc)
    if side:
        return best, (ocx + best * dx) / r, 0.0, (ocz + best * dz) / r
    return best, 0.0, ny, 0.0


@njit(inline="always", **_OPTS)
def _lattice(tables, t, i, j, k):
    h = (i * 73856093) ^ (j * 19349663) ^ (k * 83492791)
    h ^= h >> 13
    return tables[t, h & 4095]


@njit(inline="always", **_OPTS)
def _value_noise(tables, t, offsets, px, py, pz):
    flx, fly, flz = math.floor(px), math.floor(py), math.floor(pz)
    fx, fy, fz = px - flx, py - fly, pz - flz
    ix = np.int64(flx) + offsets[t, 0]
    iy = np.int64(fly) + offsets[t, 1]
    iz = np.int64(flz) + offsets[t, 2]
    w0, w1, w2 = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy), fz * fz * (3 - 2 * fz)
    out = 0.0
    for ddx in range(2):
        wx = w0 if ddx else 1 - w0
        for ddy in range(2):
            wy = w1 if ddy else 1 - w1
            for ddz in range(2):
                wz = w2 if ddz else 1 - w2
                out += wx * wy * wz * _lattice(tables, t, ix + ddx, iy + ddy, iz + ddz)
    return out


@njit(inline="always", **_OPTS)
def _texture(kind, scale, tables, t, offsets, lx, ly, lz):
    """Reflectance in [0, 1] of object t's texture at a point in its frame (m); see
    Texture."""
    if kind == PLAIN:
        return 0.7
    px, py, pz = lx / scale, ly / scale, lz / scale
    if kind == CHECKER:
        s = np.int64(math.floor(px)) + np.int64(math.floor(py)) + np.int64(math.floor(pz))
        return 0.85 if s % 2 == 0 else 0.2
    if kind == STRIPES:
        return 0.5 + 0.35 * _sign(math.sin(math.pi * px))
    v = (_value_noise(tables, t, offsets, px, py, pz)
         + 0.6 * _value_noise(tables, t, offsets, px * 2.7 + 17.0, py * 2.7 + 17.0,
                              pz * 2.7 + 17.0)) / 1.6
    return min(max(0.1 + 0.9 * v, 0.0), 1.0)


@njit(inline="always", **_OPTS)
def _cone_meets_sphere(ax, ay, az, cos_half, sin_half, ox, oy, oz, cx, cy, cz, r):
    """Can a ray from o within the cone (unit axis a, half-angle given by its cos and sin)
    meet the sphere (centre c, radius r)? Conservative (a hair wide)."""
    vx, vy, vz = cx - ox, cy - oy, cz - oz
    dist = math.sqrt(vx * vx + vy * vy + vz * vz)
    if dist <= r * 1.000001 + 1e-9:
        return True
    sin_b = r / dist
    cos_b = math.sqrt(max(0.0, 1.0 - sin_b * sin_b))
    # angle to the centre ≤ half-angle + angular radius ⟺ cos γ ≥ cos(α + β)
    cos_sum = cos_half * cos_b - sin_half * sin_b
    if sin_half * cos_b + cos_half * sin_b < 0:       # α + β > π: every direction
        return True
    cos_g = (ax * vx + ay * vy + az * vz) / dist
    return cos_g >= cos_sum - 1e-9


@njit(inline="always", **_OPTS)
def _cone_meets_plane(ax, ay, az, sin_half, ox, oy, oz, p0, n, k):
    """Does any ray from o within the cone (unit axis a, half-angle α) point towards the
    plane through p0 with normal n? Not when the angle γ between a and the direction m
    towards the plane exceeds π/2 + α, i.e. a · m ≤ −sin α (a hair wide)."""
    h = (ox - p0[k, 0]) * n[k, 0] + (oy - p0[k, 1]) * n[k, 1] + (oz - p0[k, 2]) * n[k, 2]
    if h == 0:
        return True
    sgn = -1.0 if h > 0 else 1.0
    return sgn * (ax * n[k, 0] + ay * n[k, 1] + az * n[k, 2]) > -sin_half - 1e-9


@njit(parallel=True, **_OPTS)
def cast_views(rays_c, width, tile_h, tile_w, cone_axis, cone_cos, cone_sin, R, o, shape,
               centre, size, bound, pn, pax, phalf, tex_kind, tex_scale, albedo, tables,
               offsets, board_on, bc, bn, bax, bhalf, board_bound, background, active,
               points, which, dn):
    """Ray-cast V views at once, tile by tile (one parallel loop over the V·T tiles).

    Parameters
    ----------
    rays_c : (V, N, 3) unit rays in each camera's frame, N = height · width, row-major.
    width : pixels per row; tile_h, tile_w : tile size (px); the tiles are the
        (⌈height / tile_h⌉, ⌈width / tile_w⌉) blocks, row-major, T of them.
    cone_axis : (V, T, 3) unit axis in the camera frame of a cone holding each tile's rays,
        cone_cos, cone_sin : (V, T) cos and sin of its half-angle. An object whose bounding
        sphere the cone misses is not tested on the tile's pixels.
    R, o : (V, 3, 3), (V, 3) the cameras' poses {W} ← {C} (rotation, centre in m).
    shape : (K,) int64 shape codes; centre (K, 3) m at the render time; size (K, 3) m;
        bound (K,) radius of a sphere about the centre that holds the object (m); pn (K, 3),
        pax (K, 2, 3), phalf (K, 2) the planes' normal, in-plane axes and half-extents (m;
        unused for other shapes).
    tex_kind, tex_scale, albedo : (K,) texture code, cell size (m), albedo.
    tables, offsets : (K, 4096) float64 value-noise lattices, (K, 3) int64 lattice offsets.
    board_on : bool, the calibration target's sheet (centre bc (1, 3), normal bn (1, 3),
        axes bax (1, 2, 3), half-extents bhalf (1, 2), in {W}; bounding radius board_bound)
        is placed.
    background : reflectance where nothing is hit.
    active : (V · T, K) int64 scratch (each tile's list of objects to test).

    Outputs (written)
    -----------------
    points : (V, N, 3) hit points in the camera frame (m), NaN where the ray escapes.
    which : (V, N) int16 object index, −1 nothing, −2 the target.
    dn : (V, N) noiseless grey level 255 · reflectance · (0.35 + 0.65 |cos i|) (DN), the
        background 255 · background; the target's pixels get |cos i| only (the caller
        shades them with the board's own reflectance).
    """
    nv, n = rays_c.shape[0], rays_c.shape[1]
    height = n // width
    ntx = (width + tile_w - 1) // tile_w
    nty = (height + tile_h - 1) // tile_h
    nt = ntx * nty
    nk = shape.shape[0]
    for q in prange(nv * nt):
        v = q // nt
        tt = q - v * nt
        ty = tt // ntx
        tx = tt - ty * ntx
        ox, oy, oz = o[v, 0], o[v, 1], o[v, 2]
        ca0, ca1, ca2 = cone_axis[v, tt, 0], cone_axis[v, tt, 1], cone_axis[v, tt, 2]
        ax = R[v, 0, 0] * ca0 + R[v, 0, 1] * ca1 + R[v, 0, 2] * ca2
        ay = R[v, 1, 0] * ca0 + R[v, 1, 1] * ca1 + R[v, 1, 2] * ca2
        az = R[v, 2, 0] * ca0 + R[v, 2, 1] * ca1 + R[v, 2, 2] * ca2
        chc, chs = cone_cos[v, tt], cone_sin[v, tt]
        na = 0
        for k in range(nk):
            if (_cone_meets_sphere(ax, ay, az, chc, chs, ox, oy, oz, centre[k, 0],
                                   centre[k, 1], centre[k, 2], bound[k])
                    and (shape[k] != PLANE
                         or _cone_meets_plane(ax, ay, az, chs, ox, oy, oz, centre, pn, k))):
                active[q, na] = k
                na += 1
        board_here = board_on and _cone_meets_sphere(ax, ay, az, chc, chs, ox, oy, oz,
                                                     bc[0, 0], bc[0, 1], bc[0, 2],
                                                     board_bound)
        for row in range(ty * tile_h, min(height, (ty + 1) * tile_h)):
            for col in range(tx * tile_w, min(width, (tx + 1) * tile_w)):
                p = row * width + col
                cx, cy, cz = rays_c[v, p, 0], rays_c[v, p, 1], rays_c[v, p, 2]
                dx = R[v, 0, 0] * cx + R[v, 0, 1] * cy + R[v, 0, 2] * cz
                dy = R[v, 1, 0] * cx + R[v, 1, 1] * cy + R[v, 1, 2] * cz
                dz = R[v, 2, 0] * cx + R[v, 2, 1] * cy + R[v, 2, 2] * cz
                best = math.inf
                hit_k = NOTHING
                nx = ny = nz = 0.0
                for j in range(na):
                    k = active[q, j]
                    if shape[k] != PLANE:
                        # bounding sphere: skip the object when the ray misses it, or
                        # enters it beyond the nearest hit so far (no division, no root)
                        rb = bound[k]
                        bx, by, bz = centre[k, 0] - ox, centre[k, 1] - oy, centre[k, 2] - oz
                        bb = dx * bx + dy * by + dz * bz
                        disc = bb * bb - (bx * bx + by * by + bz * bz - rb * rb)
                        if disc < 0 or bb - math.sqrt(disc) >= best:
                            continue
                    s, hx, hy, hz = _hit_object(k, ox, oy, oz, dx, dy, dz, shape, centre,
                                                size, pn, pax, phalf)
                    if s < best:
                        best, hit_k, nx, ny, nz = s, k, hx, hy, hz
                if board_here:
                    s = _hit_rect(ox, oy, oz, dx, dy, dz, bc, bn, bax, bhalf, 0)
                    if s < best:
                        best, hit_k, nx, ny, nz = s, TARGET, bn[0, 0], bn[0, 1], bn[0, 2]
                which[v, p] = hit_k
                if hit_k == NOTHING:
                    points[v, p, 0] = points[v, p, 1] = points[v, p, 2] = math.nan
                    dn[v, p] = 255.0 * background * 1.0
                    continue
                points[v, p, 0] = best * cx
                points[v, p, 1] = best * cy
                points[v, p, 2] = best * cz
                cos_i = abs(nx * dx + ny * dy + nz * dz)
                if hit_k == TARGET:
                    dn[v, p] = cos_i
                    continue
                refl = albedo[hit_k] * _texture(tex_kind[hit_k], tex_scale[hit_k], tables,
                                                hit_k, offsets, ox + best * dx - centre[hit_k, 0],
                                                oy + best * dy - centre[hit_k, 1],
                                                oz + best * dz - centre[hit_k, 2])
                dn[v, p] = 255.0 * refl * (0.35 + 0.65 * cos_i)


@njit(**_OPTS)
def to_mono8(dn, noise, out):
    """out (N,) uint8 = clip(rint(dn + noise), 0, 255) (noise (N,) DN, or (0,) for none).

    Serial: it is memory-bound and short, and a parallel launch on a loaded machine waits
    for a descheduled worker longer than the loop takes."""
    add = noise.shape[0] == dn.shape[0]
    for p in range(dn.shape[0]):
        v = dn[p] + noise[p] if add else dn[p]
        v = np.rint(v)
        out[p] = np.uint8(min(max(v, 0.0), 255.0))
