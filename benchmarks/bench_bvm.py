"""BVM speed: filter step, sensor models, memory-bandwidth floor, OctoMap, scale.

Prints ONE Markdown table. Every time is the best of several runs in this process; beside
each, the floor set by memory bandwidth (the bytes the operation must move ÷ the copy
bandwidth measured in this same run) and the ratio to it. OctoMap (pyoctomap, if it imports)
inserts the same depth frame as a point cloud with its origin, at 5 cm and 2 cm. The numpy
rows are the straightforward vectorised implementation the numba kernels replaced ("before").
The floor counts the bytes an operation must move at the copy bandwidth of a state-sized
array; the in-place filter step touches one state-sized buffer only (the copy touches two), so
on a machine whose last-level cache holds much of it the step can come in under the floor.

    python benchmarks/bench_bvm.py [--quick]
    python benchmarks/bench_bvm.py --memory [--quick] [--no-scenes]   the working memory

``--memory`` prints a table of its own: a static object seen 3 s then unobserved 1, 10 and
30 s, a cell seen free after occupied, an object moving one azimuth cell per step unobserved
for a step (the vision model's own ray likelihoods as evidence, the default grid), the step's
speed and memory paired against today's uniform-motion kernel in the same run, and the Fig. 16
(two_speakers, 30 s) and crossing scenes through ``impep-run --fake --speed max``.
"""

from __future__ import annotations

import argparse
import gc
import math
import time
import tracemalloc
from types import SimpleNamespace

import numpy as np

from impep.bvm import AuditoryModel, Grid, OccupancyFilter, VisionModel
from impep.calibration.binaural_table import BinauralTable

DEG = math.pi / 180
MB = 1e6


CPU: dict = {}


def best_of(fn, reps: int) -> float:
    """Best wall time of ``reps`` calls (after a warm-up); the best CPU time of the process
    over the same calls (all threads) is kept in ``CPU[fn]``."""
    fn()
    ts, cs = [], []
    for _ in range(reps):
        c = time.process_time()
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    CPU["last"] = min(cs)
    return min(ts)


# ------------------------------------------------------------------------------------------
# memory bandwidth

def copy_bandwidth(nbytes: int, reps: int) -> tuple[float, str]:
    """Best copy bandwidth (bytes read + written per second) of numpy's memcpy and a 2-thread
    numba copy on arrays of ``nbytes``."""
    from numba import njit, prange

    @njit(parallel=True, cache=False)
    def par_copy(src, dst):
        n = src.size
        for c in prange(8):
            for i in range(c * n // 8, (c + 1) * n // 8):
                dst[i] = src[i]

    a = np.ones(nbytes // 4, np.float32)
    b = np.empty_like(a)
    t_np = best_of(lambda: np.copyto(b, a), reps)
    t_nb = best_of(lambda: par_copy(a, b), reps)
    bw = {"numpy memcpy (1 thread)": 2 * a.nbytes / t_np,
          "numba copy (2 threads)": 2 * a.nbytes / t_nb}
    name = max(bw, key=bw.get)
    return bw[name], name, bw


# ------------------------------------------------------------------------------------------
# "before": numpy implementations

def numpy_filter_step(src, ll0, ll1, mot, eps, mix, prior, wrap):
    """The filter step vectorised with numpy on the same layout (nT, V, 2, N, nP)."""
    nt, nv, _, n, npf = src.shape
    pri = np.array([1 - prior, prior], np.float32) / nv
    out = np.empty_like(src)
    for v, (dk, di, dj) in enumerate(mot):
        s = src[:, v]
        if wrap:
            s = np.roll(s, di, axis=0)
        sh = np.empty_like(s)
        sh[:] = pri[None, :, None, None]
        ks = slice(max(0, dk), min(n, n + dk))
        ka = slice(max(0, -dk), min(n, n - dk))
        js = slice(max(0, dj), min(npf, npf + dj))
        ja = slice(max(0, -dj), min(npf, npf - dj))
        sh[:, :, ks, js] = s[:, :, ka, ja]
        out[:, v, 0] = sh[:, 0] + eps * (sh[:, 1] - sh[:, 0])
        out[:, v, 1] = sh[:, 1] - eps * (sh[:, 1] - sh[:, 0])
    a = np.stack([ll0, ll1]).transpose(2, 0, 1, 3)               # (nT, 2, N, nP)
    lik = np.exp(a - a.max(axis=1, keepdims=True))
    tot = out.sum(axis=1)                                         # (nT, 2, N, nP)
    x = tot * lik
    z = x.sum(axis=1, keepdims=True)
    out *= ((1 - mix) * lik / z)[:, None]
    out += (mix / nv * x / z)[:, None]
    return out


def numpy_vision(model: VisionModel, depth) -> tuple[np.ndarray, np.ndarray]:
    """The vision model vectorised over pixels with numpy/scipy (same equations)."""
    from scipy.special import ndtr
    g = model.grid
    th, ph, rho, sg, lam = (np.asarray(getattr(depth, a), float).ravel()
                            for a in ("theta", "phi", "rho", "sigma_rho", "confidence"))
    i, j = g.theta_index(th), g.phi_index(ph)
    z = g.log_index(rho)
    ok = (i >= 0) & (j >= 0) & np.isfinite(z) & (z > 0) & (lam > 0) & (sg > 0)
    i, j, z, rho, sg, lam = i[ok], j[ok], z[ok], rho[ok], sg[ok], np.minimum(lam[ok], 1)
    s = np.maximum(sg / (rho * g.log_base), model.sigma_min)[:, None]
    n, u, eta = g.n, model.prior, model.outlier
    jj = np.arange(1, n + 2)[None, :]
    nd = (z > n)[:, None]
    from impep.bvm.vision_model import _psi
    gnd = s * (_psi((jj - n) / s) - _psi((jj - 1 - n) / s))
    gz = ndtr((jj - z[:, None]) / s) - ndtr((jj - 1 - z[:, None]) / s)
    p = (1 - eta) * np.where(nd, gnd, gz) + eta / (n + 1)
    q = (1 - u) ** np.arange(n)[None, :]
    a = np.concatenate([np.zeros((len(z), 1)), np.cumsum(u * q * p[:, :n], axis=1)[:, :-1]], 1)
    b = np.empty((len(z), n))
    b[:, n - 1] = p[:, n]
    for c in range(n - 1, 0, -1):
        b[:, c - 1] = u * p[:, c] + (1 - u) * b[:, c]
    l1 = a + q * p[:, :n]
    l0 = a + q * b
    col = i * g.n_phi + j
    ncol = g.n_theta * g.n_phi
    w = np.bincount(col, lam, ncol)
    out = []
    for lik in (l1, l0):
        acc = np.stack([np.bincount(col, lam * lik[:, k], ncol) for k in range(n)])
        with np.errstate(divide="ignore", invalid="ignore"):
            kappa = np.minimum(w / model.pixels_per_reading, model.readings_per_frame)
            ll = np.where(w > 0, kappa * np.log(acc / np.where(w > 0, w, 1)), 0.0)
        out.append(ll.reshape(g.shape).astype(np.float32))
    return out[0], out[1]


# ------------------------------------------------------------------------------------------
# inputs

def depth_frame(width=640, height=480, focal=700.0, seed=0):
    """A cyclopean depth map: a wall at 2.2 m, a box at 1.4 m, 10 % holes."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(width) - width / 2 + 0.5, np.arange(height) - height / 2 + 0.5)
    x, y = u / focal, -v / focal
    depth = np.where((np.abs(x) < 0.15) & (np.abs(y) < 0.1), 1.4, 2.2)
    norm = np.sqrt(x * x + y * y + 1)
    rho = depth * norm * (1 + rng.normal(0, 0.003, u.shape))
    rho[rng.random(u.shape) < 0.1] = np.nan
    lam = rng.uniform(0.5, 1.0, u.shape)
    return SimpleNamespace(theta=np.arctan2(x, 1.0).astype(np.float32),
                           phi=np.arctan2(y, np.hypot(x, 1.0)).astype(np.float32),
                           rho=rho.astype(np.float32),
                           sigma_rho=(0.002 * rho ** 2 / lam).astype(np.float32),
                           confidence=lam.astype(np.float32))


def cue_table(m=16):
    rng = np.random.default_rng(1)
    d, az, el = np.array([0.32, 3.2]), np.arange(0, 90, 2) * DEG, np.arange(-25, 26, 10) * DEG
    cf = np.geomspace(100, 8000, m)
    th, ph = np.meshgrid(az, el, indexing="ij")
    tau = 0.3 / 343 * np.sin(th) * np.cos(ph)
    tau = np.broadcast_to(tau[None, :, :, None], (2, len(az), len(el), 20)) + rng.normal(
        0, 1e-5, (2, len(az), len(el), 20))
    ild = (10 * np.sin(th) * np.cos(ph))[None, :, :, None, None] * np.sqrt(cf / 8000)
    ild = ild + rng.normal(0, 0.5, (2, len(az), len(el), 20, m))
    return BinauralTable.from_measurements(d, az, el, cf, tau, ild)


def peak_memory(fn) -> int:
    gc.collect()
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


# ------------------------------------------------------------------------------------------
# --memory: the working memory's goals (the memory model against today's uniform model)

REPORT = 0.75          # the rig's bvm.threshold


class RayScene:
    """Vision evidence on a grid from the vision model's own ray likelihoods
    (:meth:`VisionModel.ray_likelihoods`, σ = 0.3 cells): columns of an object see its
    surface at distance cell ``k`` (z = k + 0.5), the other columns in view see nothing within
    the grid (free along the whole ray), columns out of view give no evidence (0)."""

    def __init__(self, grid: Grid, view_half_deg=(25.0, 19.0)) -> None:
        self.g = grid
        vm = VisionModel(grid)
        self.free = [np.log(x).astype(np.float32) for x in vm.ray_likelihoods(None, 0.3)]
        self.surface = {k: [np.log(x).astype(np.float32) for x in
                            vm.ray_likelihoods(k + 0.5, 0.3)] for k in range(grid.n)}
        self.view = (np.abs(grid.theta_centres())[:, None] <= view_half_deg[0] * DEG) & \
            (np.abs(grid.phi_centres())[None, :] <= view_half_deg[1] * DEG)

    def evidence(self, objects=(), in_view=True):
        """(ll1, ll0): ``objects`` are (k, i0, i1, j0, j1) boxes of columns with a surface at
        distance cell k; with ``in_view`` False no evidence at all."""
        g = self.g
        l1 = np.zeros(g.shape, np.float32)
        l0 = np.zeros(g.shape, np.float32)
        if not in_view:
            return l1, l0
        l1[:, self.view] = self.free[0][:, None]
        l0[:, self.view] = self.free[1][:, None]
        for k, i0, i1, j0, j1 in objects:
            l1[:, i0:i1, j0:j1] = self.surface[k][0][:, None, None]
            l0[:, i0:i1, j0:j1] = self.surface[k][1][:, None, None]
        return l1, l0


def memory_goals(grid: Grid, rate_hz: float = 10.0, **kw) -> dict:
    """The working-memory measurements on ``grid`` for one filter set-up (``kw`` to
    :class:`OccupancyFilter`): static object seen 3 s then unobserved, a cell seen free
    after occupied, an object moving one azimuth cell per step unobserved for one step."""
    dt = 1.0 / rate_hz
    scene = RayScene(grid)
    i0 = grid.n_theta // 2 - 5
    j0 = grid.n_phi // 2 - 5
    box = (5, i0, i0 + 10, j0, j0 + 10)
    out = {}
    f = OccupancyFilter(grid, step_s=dt, **kw)
    seen = scene.evidence([box])
    for _ in range(int(round(3.0 / dt))):
        f.step(*seen)
    cells = (slice(5, 6), slice(i0, i0 + 10), slice(j0, j0 + 10))
    out["p_seen"] = float(f.occupancy()[cells].mean())
    trace = {}
    for s in range(1, int(round(30.0 / dt)) + 1):
        f.step()
        if s in (int(round(1 / dt)), int(round(10 / dt)), int(round(30 / dt))):
            trace[round(s * dt)] = float(f.occupancy()[cells].mean())
    out["p_unseen"] = trace
    # an effective time constant from P − 1/2 after 10 s
    a0, a10 = out["p_seen"] - 0.5, trace[10] - 0.5
    # (0 when it fell through ½: it did not relax towards ½, it forgot)
    out["tau_s"] = 10.0 / math.log(a0 / a10) if 0 < a10 < a0 else (math.inf if a10 > 0 else 0.0)
    # clearing: the same object, then its columns seen free
    f.reset()
    for _ in range(int(round(3.0 / dt))):
        f.step(*seen)
    free = scene.evidence([])
    p = []
    for _ in range(8):
        f.step(*free)
        p.append(float(f.occupancy()[cells].max()))
    out["clear_steps"] = next((s + 1 for s, x in enumerate(p) if x < 0.25), None)
    out["clear_trace"] = p
    # moving: a 3-cell-wide object, one azimuth cell per step, then one step unobserved
    f.reset()
    k, w, j = 5, 3, (j0, j0 + 5)
    i = i0
    for _ in range(15):
        f.step(*scene.evidence([(k, i, i + w, j[0], j[1])]))
        i += 1
    prof_seen = f.occupancy()[k, :, j[0]:j[1]].mean(axis=1)
    f.step()
    prof = f.occupancy()[k, :, j[0]:j[1]].mean(axis=1)
    th = np.arange(grid.n_theta)

    def centre(pr):
        sel = pr > 0.5 * pr.max()
        return float((pr[sel] * th[sel]).sum() / pr[sel].sum())
    out["move_shift_cells"] = centre(prof) - centre(prof_seen)
    out["move_peak"] = int(np.argmax(prof)) - int(np.argmax(prof_seen))
    out["move_p_ahead"] = float(prof[i - 1 + 1])      # the cell the object's front enters
    return out


def memory_main(args) -> None:
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    rows = []
    seed_grid = Grid(10, 1.0, 2.5, 1 * DEG, 2 * DEG)
    mem = memory_goals(seed_grid)
    uni = memory_goals(seed_grid, model="uniform")
    tau = OccupancyFilter(seed_grid).memory_s

    def yes(ok):
        return "meets" if ok else "misses"

    p10m, p30m = mem["p_unseen"][10], mem["p_unseen"][30]
    rows.append(("static object seen 3 s (P(O=1) of its cells)", "> 0.75",
                 f"{mem['p_seen']:.3f}", f"{uni['p_seen']:.3f}", "", ""))
    rows.append(("  then unobserved 1 s", "", f"{mem['p_unseen'][1]:.3f}",
                 f"{uni['p_unseen'][1]:.3f}", "", ""))
    rows.append(("  then unobserved 10 s", "> 0.75", f"{p10m:.3f}",
                 f"{uni['p_unseen'][10]:.3f}", yes(p10m > 0.75), ""))
    rows.append(("  then unobserved 30 s", "> 0.5", f"{p30m:.3f}",
                 f"{uni['p_unseen'][30]:.3f}", yes(p30m > 0.5), ""))
    rows.append(("  decay time constant of P − 1/2 over 10 s", f"≥ {tau:g} s (memory_s)",
                 f"{mem['tau_s']:.1f} s", f"{uni['tau_s']:.2f} s", yes(mem["tau_s"] >= tau),
                 "P − 1/2 = a·e^(−t/τ) fitted from 0 and 10 s"))
    rows.append(("cell seen free after occupied: steps to P(O=1) < 0.25", "≤ 5",
                 str(mem["clear_steps"]), str(uni["clear_steps"]),
                 yes(mem["clear_steps"] is not None and mem["clear_steps"] <= 5),
                 "max over the object's cells after each step: "
                 + ", ".join(f"{x:.3f}" for x in mem["clear_trace"][:5])))
    rows.append(("moving 1 azimuth cell/step, unobserved 1 step: peak moves (cells)", "1",
                 f"{mem['move_peak']:+d} (centre {mem['move_shift_cells']:+.2f})",
                 f"{uni['move_peak']:+d} (centre {uni['move_shift_cells']:+.2f})",
                 yes(mem["move_peak"] == 1), f"P(O=1) at the cell the front enters "
                 f"{mem['move_p_ahead']:.2f} (uniform {uni['move_p_ahead']:.2f})"))

    # speed, paired: the new step against today's kernel, alternating in this run
    reps = 5 if args.quick else 15
    rng = np.random.default_rng(0)
    l1 = rng.normal(0, 1, seed_grid.shape).astype(np.float32)
    l0 = np.zeros(seed_grid.shape, np.float32)
    fm = OccupancyFilter(seed_grid)
    fu = OccupancyFilter(seed_grid, model="uniform")
    fm.step(l1, l0)
    fu.step(l1, l0)
    tm, tu = [], []
    for _ in range(reps):
        for f, ts in ((fm, tm), (fu, tu)):
            t = time.perf_counter()
            f.step(l1, l0)
            ts.append(time.perf_counter() - t)
    sb = seed_grid.memory_bytes(27)["state"]
    peak_m = peak_memory(lambda: (fm.step(l1, l0), fm.occupancy()))
    peak_u = peak_memory(lambda: (fu.step(l1, l0), fu.occupancy()))
    ratio = min(tm) / min(tu)
    rows.append((f"filter step {seed_grid.size:,} cells × 27 (best of {reps}, paired)",
                 "≤ 1.25× today's", f"{min(tm) * 1e3:.2f} ms", f"{min(tu) * 1e3:.2f} ms",
                 yes(ratio <= 1.25), f"{ratio:.2f}× (medians {np.median(tm) * 1e3:.2f} vs "
                 f"{np.median(tu) * 1e3:.2f} ms)"))
    mm = (fm.nbytes + peak_m) / sb
    rows.append(("  memory (state, edge rows, peak during a step)", "≤ 2.5× state",
                 f"{(fm.nbytes + peak_m) / MB:.0f} MB = {mm:.2f}×",
                 f"{(fu.nbytes + peak_u) / MB:.0f} MB = {(fu.nbytes + peak_u) / sb:.2f}×",
                 yes(mm <= 2.5), ""))
    fm = fu = None
    gc.collect()

    # the simulated scenes through impep-run (as fast as it can; the same loop as real time)
    if not args.no_scenes:
        from impep.fakes.sim.world import load_scenario
        for name, dur in (("two_speakers", 30.0), ("crossing", 12.0)):
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [sys.executable, "-m", "impep.cli.run", "--fake", "--scenario", name,
                       "--duration", str(dur), "--out", tmp, "--speed", "max",
                       "--snapshot-every", "5"]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode != 0:
                    rows.append((f"{name}: impep-run failed", "", r.stderr.strip()[-200:],
                                 "", "misses", ""))
                    continue
                import json
                s = json.loads((Path(tmp) / "summary.json").read_text())
                pictures = (Path(tmp) / "map_final.png").exists(), \
                    (Path(tmp) / "map_strip.png").exists()
            sc = load_scenario(name)
            rows.extend(scene_rows(name, dur, sc, s, pictures, yes))
    head = ("goal", "target", "memory model", "uniform model (today)", "", "note")
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r_ in rows:
        print("| " + " | ".join(str(x) for x in r_) + " |")


def scene_truth(sc, obj):
    """(azimuth deg, near-surface distance m) of a scenario object seen from the map's
    origin (the eyes' midpoint, 0.1 m above the tilt axis, head at rest)."""
    from impep.config import RigConfig
    eye = np.array(RigConfig().head.tilt_axis_to_eyes, float)
    p = obj.position - eye
    return math.degrees(math.atan2(p[0], p[2])), float(np.linalg.norm(p)) - 0.5 * obj.size[0]


def scene_rows(name, dur, sc, s, pictures, yes):
    """The goal rows of one scene's summary ``s``."""
    rows = []
    objs = s["objects"]
    listing = "; ".join(f"#{o['id']} az {o['azimuth_deg']:+.1f}° {o['distance_m']:.2f} m "
                        f"({o['cells']} cells, looks {o['looks']}, heard "
                        f"{o['heard_nats']:.0f} nats"
                        + (f", v {o['speed_m_s']:.2f} m/s" if o["velocity_m_s"] else "") + ")"
                        for o in objs)
    if name == "two_speakers":
        ok_all = True
        notes = []
        for label in ("objects", "objects_now"):
            lst = s[label]
            matched = 0
            for n in ("speaker_right", "speaker_left"):
                az, near = scene_truth(sc, sc_object(sc, n))
                hit = [o for o in lst if abs(o["azimuth_deg"] - az) <= 5.0
                       and abs(o["distance_m"] - near) <= 0.25]
                matched += len(hit) == 1
                notes.append(f"{label} {n} (az {az:+.1f}°, near {near:.2f} m): {len(hit)}")
            ok = matched == 2 and len(lst) == 2
            ok_all &= ok
        rows.append((f"{name} {dur:g} s: objects = exactly the two speakers, each within 5° "
                     f"and 0.25 m of its near surface, in objects and objects_now",
                     "2 and 2", f"{len(s['objects'])} and {len(s['objects_now'])}", "",
                     yes(ok_all), "; ".join(notes) + f". objects: {listing}"))
        rows.append((f"{name}: map_final.png, map_strip.png written", "both",
                     f"{pictures[0]}, {pictures[1]}", "", yes(all(pictures)),
                     f"{s['steps']} steps, {s['filter_steps']} map updates"))
    else:
        mover = next(o for o in sc.objects if np.any(np.asarray(o.velocity) != 0))
        v_true = float(np.linalg.norm(mover.velocity))
        moving = [o for o in objs if o["velocity_m_s"]]
        ok = len(objs) == 1 and len(moving) == 1 and \
            abs(moving[0]["speed_m_s"] - v_true) <= 0.3 * v_true
        rows.append((f"{name} {dur:g} s: the mover reported once, speed within 30 %",
                     f"1 object, {v_true:.2f} m/s ± 30 %",
                     f"{len(objs)} objects, " + (f"{moving[0]['speed_m_s']:.2f} m/s"
                                                  if moving else "no velocity"),
                     "", yes(ok), f"objects: {listing}"))
    return rows


def sc_object(sc, name):
    return next(o for o in sc.objects if o.name == name)


# ------------------------------------------------------------------------------------------

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no 0.5° N=40")
    ap.add_argument("--memory", action="store_true",
                    help="the working memory's goals: the memory model against today's "
                         "uniform one, and the simulated scenes through impep-run")
    ap.add_argument("--no-scenes", action="store_true", help="with --memory: skip the scenes")
    args = ap.parse_args()
    if args.memory:
        memory_main(args)
        return
    reps = 4 if args.quick else 15
    rows = []

    def row(what, size, t, goal=None, nbytes=None, mem=None, note=""):
        floor = nbytes / bw if nbytes else None
        verdict = "" if goal is None else ("meets" if t <= goal else "misses")
        cpu = CPU.pop("last", None)
        rows.append((what, size, f"{t * 1e3:.2f}", "" if cpu is None else f"{cpu * 1e3:.1f}",
                     "" if goal is None else f"≤ {goal * 1e3:g}",
                     verdict, "" if nbytes is None else f"{nbytes / MB:.1f}",
                     "" if floor is None else f"{floor * 1e3:.2f}",
                     "" if floor is None else f"{t / floor:.2f}",
                     "" if mem is None else mem, note))

    import os

    import numba
    load = os.getloadavg()[0]
    try:
        with open("/sys/devices/system/cpu/cpu0/cache/index3/size") as fh:
            l3 = fh.read().strip()
    except OSError:
        l3 = "?"
    rows.append(("machine", f"{os.cpu_count()} cores, {numba.get_num_threads()} numba threads, "
                 f"L3 {l3}", "", "", "", "", "", "", "", "",
                 f"load average {load:.2f} at start (others' work on the cores slows every "
                 f"2-thread row); a state that fits the L3 can beat the copy floor"))
    seed_grid = Grid(10, 1.0, 2.5, 1 * DEG, 2 * DEG)
    state_bytes = seed_grid.memory_bytes(27)["state"]
    bw, bw_name, bws = copy_bandwidth(state_bytes, reps)
    CPU.clear()
    for name, b in bws.items():
        rows.append((f"copy bandwidth: {name}", f"{state_bytes / MB:.0f} MB", "", "", "", "",
                     f"{2 * state_bytes / MB:.0f}", "", "", "", f"{b / 1e9:.1f} GB/s"
                     + (" (floor basis)" if name == bw_name else "")))

    rng = np.random.default_rng(0)

    def filter_case(g, motions, goal, label, numpy_too=False, marginals=True):
        f = OccupancyFilter(g, motions=motions, marginals=marginals)
        l1 = rng.normal(0, 1, g.shape).astype(np.float32)
        l0 = np.zeros(g.shape, np.float32)
        t = best_of(lambda: f.step(l1, l0), reps)
        sb = g.memory_bytes(f.n_motions)["state"]
        moved = 2 * sb + l1.nbytes + l0.nbytes
        peak = peak_memory(lambda: (f.step(l1, l0), f.occupancy()))
        mem = f"{(f.nbytes + peak) / MB:.0f} MB = {(f.nbytes + peak) / sb:.2f}× state"
        row(label, f"{g.size:,} × {f.n_motions}", t, goal, moved, mem)
        if numpy_too:
            tn = best_of(lambda: numpy_filter_step(f.buffer, l0, l1, f.motions, f.epsilon,
                                                   f.motion_mix, f.prior, g.wraps_theta), 1)
            row("  before: numpy filter step", f"{g.size:,} × {f.n_motions}", tn, None, moved,
                note=f"numba is {tn / t:.0f}× faster")
        f = None
        gc.collect()
        return t

    t_step = filter_case(seed_grid, 27, 0.012, "filter step N=10, Δθ=1°, Δφ=2°", numpy_too=True)
    filter_case(seed_grid, 27, None, "  same without the fused P(O=1)", marginals=False)

    # exploration (goal: ≤ 5 ms at 324,000 cells): what the live loop does (the
    # step's last pass finds the frontier terms, Explorer.attach) against the whole map's
    # entropy in the step, and against a separate pass over the state
    from impep.bvm.exploration import Explorer
    l1 = rng.normal(0, 1, seed_grid.shape).astype(np.float32)
    l0 = np.zeros(seed_grid.shape, np.float32)
    ex = Explorer(seed_grid)
    for label, kw, full in (("  + frontier terms (live loop: Explorer.attach)", {}, False),
                            ("  + the whole map's entropy fused", {"fused_entropy": True},
                             True)):
        f = OccupancyFilter(seed_grid, **kw)
        if not full:
            ex.attach(f)
        t = best_of(lambda: f.step(l1, l0), reps)
        row(label, f"{seed_grid.size:,} × 27", t, None, 2 * state_bytes + 2 * l1.nbytes,
            note=f"{(t - t_step) * 1e3:+.2f} ms on the step" + (
                "; random evidence puts frontiers at every distance, so the step mostly "
                "sums the whole entropy instead (filter.FRONTIER_SWITCH); on the fake lab "
                "scene the frontier needs a quarter of the runs" if not full else ""))
        t_ev = best_of(lambda: ex.evaluate(f, full_entropy=full), reps)
        row("exploration: frontier, ‖∇H‖, utility" + (" (frontier terms from the step)"
                                                        if not full else " (whole map)"),
            f"{seed_grid.size:,} cells", t_ev, 0.005)
        f = None
        gc.collect()
    f = OccupancyFilter(seed_grid, marginals=False)
    f.step(l1, l0)
    t_sep = best_of(lambda: (f._stale(), ex.evaluate(f, full_entropy=True)), reps)
    row("exploration with a separate entropy pass", f"{seed_grid.size:,} cells", t_sep, 0.005,
        state_bytes, note="what the fused terms save")
    f = None
    gc.collect()
    f = OccupancyFilter(seed_grid)
    f.step(None, None)
    f.rotate_head(0.0, 2.1 * DEG)        # a tilt: the state did not come from a step
    from impep.bvm import explore_kernels
    ent = np.empty(seed_grid.shape, np.float32)
    occ = np.empty(seed_grid.shape, np.float32)
    t_ent = best_of(lambda: explore_kernels.entropy_and_occupancy(f.buffer, ent, occ, 0), reps)
    row("  entropy and P(O=1) as a separate pass", f"{seed_grid.size:,} × 27", t_ent, None,
        seed_grid.memory_bytes(27)["state"] + 2 * ent.nbytes,
        note="what the fused last pass saves")
    f = None
    gc.collect()
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    filter_case(seed_grid, 27, None, "  same on 1 thread")
    numba.set_num_threads(threads)
    f = OccupancyFilter(seed_grid)
    l1 = rng.normal(0, 1, seed_grid.shape).astype(np.float32)
    l0 = np.zeros(seed_grid.shape, np.float32)

    def pan_and_step():
        f.rotate_head(1.3 * DEG)
        f.step(l1, l0)
    t_pan = best_of(pan_and_step, reps)
    sb = seed_grid.memory_bytes(27)["state"]
    row("  egomotion pan + filter step", f"{seed_grid.size:,} × 27", t_pan, None,
        2 * sb + 2 * l1.nbytes, f"{f.nbytes / MB:.0f} MB = {f.nbytes / sb:.2f}× state",
        note="a pan relabels the rows: no data moves")
    f = None
    gc.collect()
    filter_case(Grid(20, 1.0, 2.5, 1 * DEG, 2 * DEG), 27, 0.025, "filter step N=20")
    filter_case(seed_grid, 9, 0.005, "filter step N=10, 9 motions")

    # vision
    frame = depth_frame()
    vm = VisionModel(seed_grid)
    t_vis = best_of(lambda: vm(frame), reps)
    in_bytes = 5 * frame.rho.size * 4
    out_bytes = 2 * seed_grid.size * 4
    acc_bytes = vm._acc.nbytes + vm._wsum.nbytes
    row("vision model 640×480", f"{frame.rho.size:,} px", t_vis, 0.008,
        in_bytes + out_bytes + 3 * acc_bytes, note=f"{vm.last_pixels_used:,} pixels used")
    numba.set_num_threads(1)
    vm1 = VisionModel(seed_grid)
    row("  same on 1 thread", f"{frame.rho.size:,} px", best_of(lambda: vm1(frame), reps), None,
        in_bytes + out_bytes + 3 * acc_bytes // 2)
    numba.set_num_threads(threads)
    t_vnp = best_of(lambda: numpy_vision(vm, frame), 1)
    row("  before: numpy vision model", f"{frame.rho.size:,} px", t_vnp,
        note=f"numba is {t_vnp / t_vis:.0f}× faster")

    # audition
    am = AuditoryModel(seed_grid, cue_table())
    th, ph = 36 * DEG, 20 * DEG
    cues = SimpleNamespace(tau=0.3 / 343 * math.sin(th) * math.cos(ph),
                           ild=10 * math.sin(th) * math.cos(ph) * np.sqrt(
                               am.table.centre_freqs / 8000), active=True)
    t_aud = best_of(lambda: am(cues), reps)
    row("auditory model (16 ILD channels)", f"{seed_grid.size:,} cells", t_aud, 0.003,
        am._mu.nbytes + am._inv.nbytes + out_bytes)

    # OctoMap, same frame
    try:
        import pyoctomap
    except ImportError:
        rows.append(("OctoMap insertion", "", "", "", "", "", "", "", "", "",
                     "pyoctomap not installed (pip install pyoctomap)"))
    else:
        ok = np.isfinite(frame.rho)
        r, t_, p_ = (np.asarray(a, float)[ok] for a in (frame.rho, frame.theta, frame.phi))
        pts = np.stack([r * np.cos(p_) * np.sin(t_), r * np.sin(p_),
                        r * np.cos(p_) * np.cos(t_)], axis=1)
        bvm_frame = t_vis + t_step
        for res in (0.05, 0.02):
            def insert(res=res):
                tree = pyoctomap.OcTree(res)
                tree.insertPointCloud(pts, np.zeros(3), max_range=-1.0)
                return tree
            t_oct = best_of(insert, 1 if args.quick else 2)
            row(f"OctoMap insertPointCloud, {res * 100:g} cm", f"{len(pts):,} points", t_oct,
                note=f"{t_oct / bvm_frame:.0f}× the BVM's vision model + filter step "
                     f"({bvm_frame * 1e3:.1f} ms)")

    # scale
    for dth in (1.0, 0.5):
        for n in (5, 10, 20, 40):
            if args.quick and n == 40 and dth == 0.5:
                continue
            g = Grid(n, 1.0, 2.5, dth * DEG, 2 * DEG)
            f = OccupancyFilter(g)
            l1 = rng.normal(0, 1, g.shape).astype(np.float32)
            l0 = np.zeros(g.shape, np.float32)
            t = best_of(lambda: f.step(l1, l0), max(2, reps // 2))
            sb = g.memory_bytes(27)["state"]
            row(f"scale: N={n}, Δθ={dth:g}°", f"{g.size:,} × 27", t, None,
                2 * sb + 2 * l1.nbytes, f"{f.nbytes / MB:.0f} MB")
            f = l1 = l0 = None
            gc.collect()

    head = ("what", "size", "time (ms)", "CPU, all threads (ms)", "goal (ms)", "",
            "bytes moved (MB)",
            "bandwidth floor (ms)", "× floor", "memory", "note")
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r_ in rows:
        print("| " + " | ".join(str(x) for x in r_) + " |")


if __name__ == "__main__":
    main()
