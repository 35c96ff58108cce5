"""Vision: accuracy of the cyclopean depth on the fake, its confidence curve, and its speed.

Accuracy of the cyclopean depth on :mod:`impep.fakes.sim.camera_render` (ray-cast, textured,
noisy): median depth error between 1 and 2.5 m on textured surfaces against the renderer's
truth, for (a) an ideal rectified pair and (b) the raw, distorted pair rectified with a
calibration made by :mod:`impep.calibration.stereo` from scripted board views — the whole
chain. Peer: OpenCV's StereoBM (block matching) in the same harness (same rectification,
range, padding and edge rejection; no left-right check, λ = 1).

Confidence: pixels ranked by λ, split in quartiles: mean and median relative error, and the
fraction of gross errors (> 5 %) in each.

Real and fake pairs: Middlebury 2014 Motorcycle at quarter resolution and the
fake's test scene, with the same cameras and with a right camera that differs (30 % darker,
gamma 1.2, blur σ 1 px, noise σ 2 DN): every matcher's coverage, median and > 5 % distance
error, λ-ranking and time in one run; then the calibration of σρ per λ decile.

Speed (item 6): one 640×480 pair → the cyclopean depth map, by stage, median of runs,
against 15 Hz, the IMPEP CPU stereo unit's rate (Ferreira, Lobo and Dias 2011); the matcher
at half (the default) and full resolution, side by side with StereoBM in the same harness.

Renderer (the fakes must keep real time too): one pair of the simulated
cameras (:class:`impep.fakes.sim.camera_render.StereoRenderer.render`, the default
``impep-run --fake`` scene) at 640×480 and 320×240, the numpy reference against the numba
backend, same run.

Run: ``python benchmarks/bench_vision.py`` (``--quick`` for fewer runs; ``--real-only`` for
the real and fake pairs alone, ``--renderer-only`` for the renderer table). Prints Markdown.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np

from impep.calibration.stereo import Chessboard, calibrate, detect_view
from impep.fakes.sim.camera_render import (StereoRenderer, calibration_poses,
                                           render_calibration_views, rig_cameras)
from impep.fakes.sim.world import Scenario, SceneObject, World, load_scenario
from impep.config import CameraConfig
from impep.geometry import spherical_to_cartesian
from impep.sched import passive_openmp
from impep.vision import StereoRig, cyclopean_depth
from impep.vision.stereo import Disparity, depth_from_disparity


def _obj(name, shape, az, el, dist, size, texture="noise", scale=0.02, seed=1):
    p = spherical_to_cartesian(dist, math.radians(az), math.radians(el))
    return SceneObject(name, shape, p, np.array(size, float), texture=texture,
                       texture_scale=scale, seed=seed)


#: the depth pipeline's default matcher, for the tables' labels
DEFAULT_MATCHER = StereoRig.__dataclass_fields__["matcher"].default


def _label(matcher: str) -> str:
    return "(default)" if matcher == DEFAULT_MATCHER else "(opt-in)"


def depth_world() -> World:
    objects = (_obj("wall", "plane", 0, 0, 2.4, [6, 3, 0.01], scale=0.03, seed=1),
               _obj("box", "box", -12, -8, 1.3, [0.35, 0.35, 0.35], seed=2),
               _obj("ball", "sphere", 12, 5, 1.7, [0.4, 0.4, 0.4], seed=3),
               _obj("post", "cylinder", 3, 0, 1.9, [0.3, 1.5, 0.3], seed=4),
               _obj("blank", "box", 18, -12, 1.5, [0.25, 0.25, 0.25], texture="plain",
                    seed=5))
    return World(Scenario("depth", "", 10.0, 3, 0.0, 0.0, objects, ()))


def stereobm_depth(left, right, rig: StereoRig):
    """The peer: StereoBM in the same harness (rectify, scale, pad, reject range edges)."""
    import cv2
    l, r = rig.rectify_for_matching(left, right)
    lo, num = rig.disparity_search()
    bm = rig._cache.get("bm")
    if bm is None:
        bm = cv2.StereoBM_create(numDisparities=num, blockSize=11)
        bm.setMinDisparity(lo)
        bm.setUniquenessRatio(10)
        rig._cache["bm"] = bm
    pad = lo + num
    raw = bm.compute(cv2.copyMakeBorder(l, 0, 0, pad, 0, cv2.BORDER_REPLICATE),
                     cv2.copyMakeBorder(r, 0, 0, pad, 0, cv2.BORDER_REPLICATE))[:, pad:]
    d = raw.astype(np.float32) / 16.0
    d[(d < lo + 1) | (d > lo + num - 2)] = np.nan
    if rig.scale != 1:
        d = cv2.resize(d, (rig.width, rig.height), interpolation=cv2.INTER_LINEAR) / rig.scale
    lam = np.isfinite(d).astype(np.float32)
    return depth_from_disparity(Disparity(d, lam, np.zeros_like(d)), rig)


def truth_on_rectified_grid(renderer: StereoRenderer, rig: StereoRig, t: float = 0.0):
    """(ρ from the cyclopean point, object index) for every rectified-left pixel."""
    h, w = rig.height, rig.width
    u, v = np.meshgrid(np.arange(float(w)), np.arange(float(h)))
    if rig.rectified:
        f, cx, cy, R1 = rig.focal_px, rig.cx, rig.cy, np.eye(3)
    else:
        f, cx, cy, R1 = rig.P1[0, 0], rig.P1[0, 2], rig.P1[1, 2], rig.R1
    rays_rect = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], -1).reshape(-1, 3)
    rays_c1 = rays_rect @ R1
    p = renderer.trace(rays_c1, "C1", t) @ R1.T
    p[:, 0] -= rig.baseline_m / 2
    T = renderer.world.head.pose("C1", t)
    d = rays_c1 / np.linalg.norm(rays_c1, axis=1, keepdims=True)
    _, which, _, _ = renderer._cast(T.t, T.rotate(d), t)
    return np.linalg.norm(p, axis=1).reshape(h, w), which.reshape(h, w)


def accuracy(depth, rho_true, which, plain: set[int]):
    region = (np.isfinite(rho_true) & (rho_true >= 1.0) & (rho_true <= 2.5) & (which >= 0)
              & ~np.isin(which, list(plain)))
    ok = region & depth.valid
    rel = np.abs(depth.rho[ok] - rho_true[ok]) / rho_true[ok]
    return region, ok, rel


def calibrated_rig(n_views: int = 10) -> tuple[StereoRig, object]:
    board = Chessboard()
    renderer = StereoRenderer(World(load_scenario("empty"), seed=0))
    views = []
    for k, pair, T in render_calibration_views(renderer, board,
                                               calibration_poses(renderer, board, n_views)):
        v = detect_view(pair.left.image, pair.right.image, board, k, T)
        if v is not None:
            views.append(v)
    cal = calibrate(views, board, (640, 480))
    return cal.rig(), cal


def timed(fn, runs: int) -> tuple[float, float, float, dict]:
    """(median, minimum) wall time (ms) of ``fn`` over ``runs``, its median CPU time (ms,
    all threads of the process) and its median stage times. On a shared machine the minimum
    is the least contended run and the CPU time what the work costs whatever the load."""
    fn()
    totals, cpus, stages = [], [], []
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        totals.append((time.perf_counter() - t0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
        stages.append(getattr(out, "timings", {}))
    med = {k: statistics.median(s[k] for s in stages) for k in stages[0]} if stages[0] else {}
    return statistics.median(totals), min(totals), statistics.median(cpus), med


MOTO = dict(f=994.978, cx=311.193, cy=254.877, doffs=31.086, baseline=0.193001)


def motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray, StereoRig]:
    """Middlebury 2014 Motorcycle at quarter resolution (Scharstein et al., GCPR 2014):
    (left, right) mono8 with the right shifted by the whole pixels of doffs so that the
    principal points coincide (the rig's doff keeps the rest), the true disparity of the
    shifted pair (px, NaN unknown) and the rig."""
    import cv2
    from skimage.data import stereo_motorcycle
    l, r, gt = stereo_motorcycle()
    L, R = cv2.cvtColor(l, cv2.COLOR_RGB2GRAY), cv2.cvtColor(r, cv2.COLOR_RGB2GRAY)
    s = int(MOTO["doffs"])
    R = np.ascontiguousarray(np.concatenate([R[:, s:], np.repeat(R[:, -1:], s, 1)], 1))
    h, w = L.shape
    rig = StereoRig.from_rectified(MOTO["f"], MOTO["baseline"], MOTO["cx"], MOTO["cy"], w, h,
                                   doff=MOTO["doffs"] - s, min_depth=1.8, max_depth=30.0)
    gt = np.where(np.isfinite(gt), gt + s, np.nan).astype(np.float32)
    return L, R, gt, rig


def differing(right: np.ndarray, seed: int = 5) -> np.ndarray:
    """The right image as a second, different camera gives it (30 % darker, gamma 1.2,
    blur σ 1 px, noise σ 2 DN)."""
    from impep.fakes.sim.camera_response import DIFFERING_RIGHT, apply_response
    return apply_response(right, DIFFERING_RIGHT, np.random.default_rng(seed))


def sgbm_depth(left, right, rig: StereoRig, scale: float = 1.0):
    """OpenCV SGBM 3-way, block 5, 128 disparities at full resolution (64 at half)."""
    import cv2
    num = 128 if scale == 1 else 64
    sg = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=5, P1=200,
                               P2=800, disp12MaxDiff=1, uniquenessRatio=10,
                               speckleWindowSize=0, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    if scale != 1:
        size = rig.matcher_size
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
    d = sg.compute(left, right).astype(np.float32) / 16.0
    d[d < 1] = np.nan
    if scale != 1:
        d = cv2.resize(d, (rig.width, rig.height), interpolation=cv2.INTER_NEAREST) / scale
    return depth_from_disparity(Disparity(d, np.isfinite(d).astype(np.float32),
                                          np.zeros_like(d)), rig)


def _rank(lam: np.ndarray, rel: np.ndarray) -> float:
    m = np.median(lam)
    top, bottom = rel[lam > m], rel[lam <= m]
    if len(top) == 0 or len(bottom) == 0 or lam.min() == lam.max():
        return float("nan")
    return float(np.median(top) / np.median(bottom))


def real_table(runs: int) -> None:
    """Motorcycle and the fake's test scene, same and differing cameras, every matcher."""
    from impep.vision.stereo import cyclopean_points
    L, R, gt, rig_m = motorcycle()
    h, w = L.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    X, Y, Z = cyclopean_points(u, v, gt, rig_m)
    rho_m = np.sqrt(X * X + Y * Y + Z * Z)
    scenes = [("Motorcycle", L, R, rig_m, rho_m, np.isfinite(rho_m))]
    ideal = rig_cameras(CameraConfig(), (0, 0, 0, 0, 0), ((0, 0), (0, 0)))
    ren = StereoRenderer(depth_world(), cameras=ideal)
    rig_f = StereoRig.from_rectified(700, 0.3, ideal[0].K[0, 2], ideal[0].K[1, 2], 640, 480)
    pair = ren.render(0.0)
    rho_f, which = truth_on_rectified_grid(ren, rig_f)
    region_f = (np.isfinite(rho_f) & (rho_f >= 1.0) & (rho_f <= 2.5) & (which >= 0)
                & (which != 4))
    scenes.append(("fake test scene", pair.left.image, pair.right.image, rig_f, rho_f,
                   region_f))
    matchers = ((f"impep c2f {_label('c2f')}",
                 lambda a, b, r: cyclopean_depth(a, b, r.with_settings(matcher="c2f"))),
                ("impep c2f, SGBM at half size (sgm_scale 0.5)",
                 lambda a, b, r: cyclopean_depth(a, b, r.with_settings(matcher="c2f",
                                                                       sgm_scale=0.5))),
                (f"impep coarse {_label('coarse')}",
                 lambda a, b, r: cyclopean_depth(a, b, r.with_settings(matcher="coarse"))),
                ("SGBM full-res", sgbm_depth),
                ("SGBM half-res", lambda a, b, r: sgbm_depth(a, b, r, 0.5)),
                ("StereoBM half-res", stereobm_depth))
    print("\n### Real and fake pairs: distance from the cyclopean point\n")
    print("ms per 640×480 pair: the median wall time of the pair scaled by 640·480 / its "
          f"pixels ({runs} runs, same run for all; load {os.getloadavg()[0]:.2f})\n")
    print("| scene | cameras | matcher | coverage | median error | > 5 % | λ-ranking "
          "(top/bottom median) | ms per 640×480 |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    curves = []
    for scene, a, b, rig, rho_t, region in scenes:
        for cams, bb in (("same", b), ("differing", differing(b))):
            for name, fn in matchers:
                r = rig.with_settings()
                d = fn(a, bb, r)
                ok = region & d.valid
                rel = np.abs(d.rho[ok] - rho_t[ok]) / rho_t[ok]
                med, _, _, _ = timed(lambda: fn(a, bb, r), runs)
                ms = med * 640 * 480 / (a.shape[0] * a.shape[1])
                print(f"| {scene} | {cams} | {name} | {ok.sum() / region.sum():.1%} | "
                      f"{100 * np.median(rel):.2f} % | {(rel > 0.05).mean():.1%} | "
                      f"{_rank(d.confidence[ok], rel):.2f} | {ms:.1f} |")
                if name == matchers[0][0]:          # the default c2f's calibration
                    curves.append((scene, cams, d.confidence[ok], d.sigma_rho[ok],
                                   np.abs(d.rho[ok] - rho_t[ok])))
    print("\n### Calibration of σρ (impep c2f: predicted per pixel, σρ = σmin/λ at σmin's "
          "range): per λ decile (1 = highest λ), "
          "the median predicted σρ against the observed error's robust σ "
          "(1.4826 × median |ρ̂ − ρ|)\n")
    print("| scene | cameras | decile | λ range | predicted σρ (mm) | observed σ (mm) | "
          "ratio |")
    print("|---|---|---:|---|---:|---:|---:|")
    for scene, cams, lam, sig, err in curves:
        order = np.argsort(-lam, kind="stable")
        n = len(order)
        for q in range(10):
            sel = order[q * n // 10:(q + 1) * n // 10]
            p, o = np.median(sig[sel]) * 1e3, 1.4826 * np.median(err[sel]) * 1e3
            print(f"| {scene} | {cams} | {q + 1} | {lam[sel].min():.2f}–{lam[sel].max():.2f} "
                  f"| {p:.2f} | {o:.2f} | {o / p:.2f} |")


def main() -> None:
    passive_openmp()          # as the programs run (impep.cli): before any parallel kernel
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer timing runs")
    ap.add_argument("--runs", type=int, default=None, help="timing runs (default 20)")
    ap.add_argument("--speed-only", action="store_true",
                    help="only the speed table (the simulated cameras' true rig)")
    ap.add_argument("--real-only", action="store_true",
                    help="only the Motorcycle / fake table and the calibration curves")
    ap.add_argument("--renderer-only", action="store_true",
                    help="only the simulated cameras' render time, numpy against numba")
    args = ap.parse_args()
    runs = args.runs or (5 if args.quick else 20)
    if args.renderer_only:
        renderer_speed(runs)
        return
    if args.real_only:
        real_table(runs)
        return
    if args.speed_only:
        renderer = StereoRenderer(World.from_scenario("lab"))
        speed(renderer, renderer.true_rig(), runs)
        renderer_speed(runs)
        return

    print("## Vision: cyclopean depth on the fake stereo pair\n")
    ideal_cams = rig_cameras(CameraConfig(), (0, 0, 0, 0, 0), ((0, 0), (0, 0)))
    rig_cal, cal = calibrated_rig()
    print(f"calibration (10 scripted views): focal {cal.focal_px:.2f} px (renderer 700), "
          f"baseline {cal.baseline_m * 1000:.2f} mm (renderer 300), RMS {cal.rms:.3f} px, "
          f"sigma_min {cal.sigma_min_m * 1000:.3f} mm at 1 m\n")
    cases = []
    for scene_name, make_world, plain in (("test scene", depth_world, {4}),
                                          ("lab", lambda: World.from_scenario("lab"), set())):
        w = make_world()
        r_ideal = StereoRenderer(w, cameras=ideal_cams)
        rig_ideal = StereoRig.from_rectified(700, 0.3, ideal_cams[0].K[0, 2],
                                             ideal_cams[0].K[1, 2], 640, 480)
        r_raw = StereoRenderer(make_world())
        cases.append((scene_name, "ideal rectified", r_ideal, rig_ideal, plain))
        cases.append((scene_name, "raw + calibration", r_raw, rig_cal, plain))

    print("### Accuracy: textured surfaces with true range in [1, 2.5] m\n")
    print("| scene | cameras | matcher | coverage | median error | p90 error | > 5 % |")
    print("|---|---|---|---:|---:|---:|---:|")
    curves = []
    for scene_name, cams, renderer, rig, plain in cases:
        pair = renderer.render(0.0)
        rho_true, which = truth_on_rectified_grid(renderer, rig)
        maps = rig.with_settings(lr_check="maps", matcher="coarse")
        coarse = rig.with_settings(matcher="coarse")
        c2f = rig.with_settings(matcher="c2f")
        for name, fn in ((f"c2f {_label('c2f')}", lambda a, b, _r: cyclopean_depth(a, b, c2f)),
                         (f"SGBM, internal LR check (coarse) {_label('coarse')}",
                          lambda a, b, _r: cyclopean_depth(a, b, coarse)),
                         ("SGBM + LR maps", lambda a, b, _r: cyclopean_depth(a, b, maps)),
                         ("StereoBM (peer)", stereobm_depth)):
            d = fn(pair.left.image, pair.right.image, rig)
            region, ok, rel = accuracy(d, rho_true, which, plain)
            print(f"| {scene_name} | {cams} | {name} | {ok.sum() / region.sum():.1%} | "
                  f"{100 * np.median(rel):.2f} % | {100 * np.percentile(rel, 90):.2f} % | "
                  f"{(rel > 0.05).mean():.2%} |")
            if not name.startswith("StereoBM"):
                curves.append((scene_name, cams, name.split(" (")[0], d.confidence[ok], rel))

    print("\n### Confidence λ ranks the errors (pixels in quartiles of λ)\n")
    print("| scene | cameras | matcher | λ quartile | λ range | mean error | median error "
          "| > 5 % |")
    print("|---|---|---|---|---|---:|---:|---:|")
    for scene_name, cams, matcher, lam, rel in curves:
        order = np.argsort(-lam)
        n = len(order)
        for q in range(4):
            sel = order[q * n // 4:(q + 1) * n // 4]
            print(f"| {scene_name} | {cams} | {matcher} | {q + 1} (top)"[:-6 if q else None]
                  + " | "
                  f"{lam[sel].min():.2f}–{lam[sel].max():.2f} | {100 * rel[sel].mean():.2f} % "
                  f"| {100 * np.median(rel[sel]):.2f} % | {(rel[sel] > 0.05).mean():.2%} |")

    real_table(runs)
    _, _, renderer, _, _ = cases[3]          # the lab, raw images, calibrated rig
    speed(renderer, rig_cal, runs)
    renderer_speed(runs)


def renderer_speed(runs: int, scenario: str = "two_speakers") -> None:
    """The fake pair's render time: numpy reference against numba, both sizes, one run."""
    print(f"\n### Speed: the simulated cameras, one pair of the {scenario!r} scene "
          f"(numba: {runs} runs, numpy: {max(2, runs // 5)}; target 40 ms at 640×480)\n")
    import numba
    rows = []
    for w, h, f in ((640, 480, 700.0), (320, 240, 350.0)):
        cfg = CameraConfig(width=w, height=h, focal_px=f)
        ref = None
        for backend, n in (("numpy", max(2, runs // 5)), ("numba", runs)):
            r = StereoRenderer(World.from_scenario(scenario), cfg, backend=backend)
            k = iter(range(10 ** 6))
            med, best, cpu, _ = timed(lambda: r.render(0.1 * next(k)), n)  # head turning
            ref = ref or med
            rows.append((f"{w}×{h}", backend, med, best, cpu, ref / med))
    print(f"load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"numba threads: {numba.get_num_threads()} ({numba.threading_layer()})\n")
    print("| size | backend | pair, median (ms) | pair, min (ms) | CPU, median (ms) | "
          "speed-up (median) |")
    print("|---|---|---:|---:|---:|---:|")
    for size, backend, med, best, cpu, up in rows:
        print(f"| {size} | {backend} | {med:.1f} | {best:.1f} | {cpu:.1f} | {up:.0f}× |")


def speed(renderer: StereoRenderer, rig_cal: StereoRig, runs: int) -> None:
    print(f"\n### Speed: one 640×480 pair → cyclopean depth map ({runs} runs; stages: "
          f"medians; 15 Hz = 66.7 ms; target 25 ms)\n")
    print("Pipelines run in turn within each round, so that all see the same load; "
          "\"grid\" rows return the map on the matcher's grid, as the live loop's depth "
          "thread takes it. refine: c2f's band search, smoothing and predicted error (its "
          "confidence).\n")
    pair = renderer.render(0.0)
    c2f, coarse = rig_cal.with_settings(matcher="c2f"), rig_cal.with_settings(matcher="coarse")
    half = rig_cal.with_settings(matcher="c2f", sgm_scale=0.5)
    cases = [(f"impep c2f: SGBM quarter-size, census half- and full-res {_label('c2f')}",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, c2f)),
             (f"impep c2f, grid {_label('c2f')}",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, c2f,
                                      full_resolution=False)),
             ("impep c2f, SGBM half-size (sgm_scale 0.5)",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, half)),
             ("impep c2f, SGBM half-size (sgm_scale 0.5), grid",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, half,
                                      full_resolution=False)),
             (f"SGBM internal LR check, half-res (coarse) {_label('coarse')}",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, coarse)),
             (f"coarse, grid {_label('coarse')}",
              lambda: cyclopean_depth(pair.left.image, pair.right.image, coarse,
                                      full_resolution=False))]
    for label, rig in (("SGBM + LR maps, half-res", rig_cal.with_settings(lr_check="maps",
                                                                          matcher="coarse")),
                       ("SGBM + LR maps, full-res matching", rig_cal.with_settings(
                           scale=1.0, lr_check="maps"))):
        cases.append((label, lambda r=rig: cyclopean_depth(pair.left.image, pair.right.image,
                                                           r)))
    for label, rig in (("StereoBM (peer), half-res", rig_cal.with_settings()),
                       ("StereoBM (peer), full-res", rig_cal.with_settings(scale=1.0))):
        cases.append((label, lambda r=rig: stereobm_depth(pair.left.image, pair.right.image,
                                                          r)))
    samples = interleaved([fn for _, fn in cases], runs)
    print(f"load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    print("match: SGBM, and c2f's census level on the half-size pair (pyramid (ms)) when "
          "SGBM runs at quarter size. The ratios are to coarse's row of the same kind (full "
          "or grid) in the same run, of the median wall time and of the median CPU time "
          "(all threads).\n")
    print("| pipeline | rectify (ms) | match (ms) | pyramid (ms) | refine (ms) | "
          "confidence (ms) | reproject (ms) | total, median (ms) | total, min (ms) | "
          "rate at min (Hz) | CPU, median (ms) | total / coarse's | CPU / coarse's |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    base = {}
    for (label, _), (total, best, cpu, st) in zip(cases, samples):
        key = "grid" if "grid" in label else "full"
        if "(coarse)" in label or label.startswith("coarse, grid"):
            base[key] = (total, cpu)
    for (label, _), (total, best, cpu, st) in zip(cases, samples):
        def c(k):
            return f"{st[k]:.1f}" if k in st else "–"
        ref, ref_cpu = base["grid" if "grid" in label else "full"]
        print(f"| {label} | {c('rectify_ms')} | {c('match_ms')} | {c('level_ms')} | "
              f"{c('refine_ms')} | {c('confidence_ms')} | {c('reproject_ms')} | {total:.1f} | "
              f"{best:.1f} | {1000 / best:.0f} | {cpu:.1f} | {total / ref:.2f} | "
              f"{cpu / ref_cpu:.2f} |")


def interleaved(fns, runs: int) -> list[tuple[float, float, float, dict]]:
    """:func:`timed` for several functions at once, each round running all of them in turn:
    per function (median, minimum) wall time (ms), median CPU time (ms, all threads) and
    median stage times."""
    for fn in fns:
        fn()
    totals, cpus, stages = ([[] for _ in fns] for _ in range(3))
    for _ in range(runs):
        for k, fn in enumerate(fns):
            c0, t0 = time.process_time(), time.perf_counter()
            out = fn()
            totals[k].append((time.perf_counter() - t0) * 1e3)
            cpus[k].append((time.process_time() - c0) * 1e3)
            stages[k].append(getattr(out, "timings", {}))
    out = []
    for tot, cpu, st in zip(totals, cpus, stages):
        med = {k: statistics.median(s[k] for s in st) for k in st[0]} if st[0] else {}
        out.append((statistics.median(tot), min(tot), statistics.median(cpu), med))
    return out


if __name__ == "__main__":
    main()
