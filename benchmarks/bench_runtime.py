"""The live loop's speed: the perception pipeline alone, and the whole loop on the fake rig.

    python benchmarks/bench_runtime.py [--steps 60] [--live 15] [--scenario two_speakers]
    python benchmarks/bench_runtime.py --pipelined-only --repeats 15 --live 0
    python benchmarks/bench_runtime.py --matchers 20 --repeats 6 [--replay BAGDIR]

1. Pipeline alone (devices excluded): frames and cue vectors are rendered first; then each step
   runs egomotion, cyclopean depth, the vision and auditory sensor models, the filter step and
   the exploration, at the paper's map size (10 × 360 × 90 cells × 27 motions), side by side in
   the same run with 640×480 (the Guppy's) and 320×240 images, and with 9 motions. The paper's
   GPU ran the whole loop at 6–10 Hz (Ferreira et al. 2011, sec. 6); the goal here is ≥ 30 Hz.
2. The live loop on the simulated rig in real time (``--speed 1``) at 10 Hz, fakes included:
   the achieved rate, the step jitter and the per-stage times.
3. ``--bag S``: the ROS 2 bag recording's cost, paired runs of S s with and without
   ``--bag`` (interleaved, ``--bag-repeats`` pairs) in real time and as fast as possible, what
   the bag holds of the streams, and the fast bag replayed as fast as possible (``bag://``).
4. ``--matchers S``: the depth thread in real time with c2f and with coarse, interleaved
   runs of S s, on the simulated rig or (``--replay DIR``) replaying a recorded bag, whose
   frames arrive in memory as a real camera's do; the depth thread's parts from the summary.
Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np


def _process_cpu_s() -> float:
    """CPU time (user + system, s) of this process's threads so far."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _stats(v):
    v = np.asarray(v)
    return f"{v.mean():.1f}", f"{np.percentile(v, 95):.1f}"


def recorded_inputs(opened, steps: int) -> tuple[list, list]:
    """``steps`` stereo frames (rendered now, so that rendering is not timed) with the PTU's
    position, and the active cue vectors of 0.1 s of audio after each; the head panning.
    The callers close the devices afterwards: the fake IMU's link thread, unread, would
    otherwise retry its full pipe every millisecond while the pipeline is timed."""
    from impep.audition import CueStream

    # a single controller here: let the fakes drive the simulated clock themselves
    opened.stereo.advance_clock = True
    opened.audio.advance_clock = True
    frames, cue_sets = [], []
    stream = CueStream(opened.audio.samplerate)
    opened.ptu.move_to(0.3, 0.0, wait=False)
    for _ in range(steps):
        frame = opened.stereo.grab(5.0)
        frame.left                           # the fake renders on first read
        frames.append((frame, opened.ptu.position()))
        block = opened.audio.read_block(4410, 5.0)
        cue_sets.append([c for c in stream.push(block.data, block.t) if c.active])
    return frames, cue_sets


def add_audition(l1: np.ndarray, l0: np.ndarray, audition, cues: list) -> None:
    """The step's cue vectors, pooled into one observation as the live loop does, added to
    the log-likelihoods in place."""
    from impep.bvm.live.audition import pool_cues
    if cues:
        a1, a0 = audition.loglik(pool_cues(cues))
        l1 += a1
        l0 += a0


def pipeline(scenario: str, steps: int, rig) -> dict:
    from impep.bvm import AuditoryModel, Grid, OccupancyFilter, VisionModel
    from impep.bvm.exploration import Explorer, GazeChooser
    from impep.bvm.live import open_rig
    from impep.vision import cyclopean_depth

    opened = open_rig(rig, fake=True, scenario=scenario, rate=math.inf)
    try:
        pan, tilt = opened.ptu.position()
        frames, cue_sets = recorded_inputs(opened, steps)
        limits = opened.ptu.limits
        opened.close()          # devices excluded: none of their threads runs while timed
        grid = Grid.from_config(rig.bvm)
        filt = OccupancyFilter.from_config(rig.bvm, grid)
        vision = VisionModel(grid, prior=rig.bvm.prior_occupancy)
        audition = AuditoryModel(grid, opened.cue_table)
        explorer = Explorer(grid)
        explorer.attach(filt)               # as the live loop does
        chooser = GazeChooser(grid, limits)
        srig = opened.stereo_rig
        times = {k: [] for k in ("egomotion", "stereo", "vision_model", "auditory_model",
                                 "filter", "exploration", "total")}
        last = (pan, tilt)
        # one warm-up step loads the kernels, the auditory ones with the first cues heard
        heard = next((c for c in cue_sets if c), [])
        for k, ((frame, (p, t)), cues) in enumerate([(frames[0], heard)] +
                                                   list(zip(frames, cue_sets))):
            t0 = time.perf_counter()
            filt.rotate_head(p - last[0], t - last[1])
            last = (p, t)
            t1 = time.perf_counter()
            depth = cyclopean_depth(frame.left, frame.right, srig, full_resolution=False)
            t2 = time.perf_counter()
            l1, l0 = vision.loglik(depth)
            l1 = np.asarray(l1, np.float32)
            l0 = np.asarray(l0, np.float32)
            t3 = time.perf_counter()
            add_audition(l1, l0, audition, cues)
            t4 = time.perf_counter()
            filt.step(l1, l0)
            t5 = time.perf_counter()
            m = explorer.evaluate(filt, full_entropy=False)
            chooser.choose(k * 0.1, m.utility, p, t)
            t6 = time.perf_counter()
            if k == 0:
                continue
            for name, a, b in (("egomotion", t0, t1), ("stereo", t1, t2),
                               ("vision_model", t2, t3), ("auditory_model", t3, t4),
                               ("filter", t4, t5), ("exploration", t5, t6), ("total", t0, t6)):
                times[name].append((b - a) * 1e3)
        return times
    finally:
        opened.close()


def pipelined(scenario: str, steps: int, rig) -> dict:
    """The same stages as the live loop runs them (rig.runtime.depth_thread): stereo and the
    vision model of frame k on the depth thread while the map absorbs frame k − 1 on this
    one. Returns the throughput (frames/s) and this thread's stage times."""
    from impep.bvm import AuditoryModel, Grid, OccupancyFilter, VisionModel
    from impep.bvm.live.depth_worker import DepthWorker, ParallelThreads, thread_counts
    from impep.bvm.exploration import Explorer, GazeChooser
    from impep.bvm.live.loop import shift_like_map
    from impep.bvm.live import open_rig

    opened = open_rig(rig, fake=True, scenario=scenario, rate=math.inf)
    try:
        frames, cue_sets = recorded_inputs(opened, steps + 3)
        limits = opened.ptu.limits
        opened.close()          # devices excluded: none of their threads runs while timed
        grid = Grid.from_config(rig.bvm)
        filt = OccupancyFilter.from_config(rig.bvm, grid)
        audition = AuditoryModel(grid, opened.cue_table)
        explorer = Explorer(grid)
        explorer.attach(filt)               # as the live loop does
        chooser = GazeChooser(grid, limits)
        # as fast as it can: throughput-bound, so "auto" splits the cores
        loop_threads, depth_threads = thread_counts(rig.runtime.split_cores, True)
        worker = DepthWorker(opened.stereo_rig.with_settings(),
                             vision=VisionModel(grid, prior=rig.bvm.prior_occupancy),
                             threads=depth_threads)
        counts = ParallelThreads(loop_threads, opencv=False) if loop_threads else None
        times = {k: [] for k in ("stereo_wait", "auditory_model", "filter", "exploration",
                                 "depth_thread", "depth_thread.stereo",
                                 "depth_thread.vision_model")}
        last = frames[0][1]
        t_start = None
        z = np.zeros(grid.shape, np.float32)        # the auditory kernels loaded untimed
        add_audition(z, z.copy(), audition, next((c for c in cue_sets if c), []))
        try:
            for k, ((frame, (p, t)), cues) in enumerate(zip(frames, cue_sets)):
                if k == 3:                   # three warm-up steps compile the kernels
                    t_start = time.perf_counter()
                    cpu_start = _process_cpu_s()
                    times = {n: [] for n in times}
                si, _ = filt.rotate_head(p - last[0], t - last[1])
                last = (p, t)
                t0 = time.perf_counter()
                job = worker.swap(frame, p, t)
                t1 = time.perf_counter()
                if job is None:
                    l1 = np.zeros(grid.shape, np.float32)
                    l0 = np.zeros(grid.shape, np.float32)
                else:
                    times["depth_thread"].append(job.compute_ms)
                    times["depth_thread.stereo"].append(job.stereo_ms)
                    times["depth_thread.vision_model"].append(job.model_ms)
                    l1, l0 = (shift_like_map(a, si, 0, grid.wraps_theta) for a in job.loglik)
                add_audition(l1, l0, audition, cues)
                t2 = time.perf_counter()
                filt.step(l1, l0)
                t3 = time.perf_counter()
                m = explorer.evaluate(filt, full_entropy=False)
                chooser.choose(k * 0.1, m.utility, p, t)
                t4 = time.perf_counter()
                for name, a, b in (("stereo_wait", t0, t1), ("auditory_model", t1, t2),
                                   ("filter", t2, t3), ("exploration", t3, t4)):
                    times[name].append((b - a) * 1e3)
            wall = time.perf_counter() - t_start
            cpu = _process_cpu_s() - cpu_start
        finally:
            worker.close()
            if counts is not None:
                counts.restore()
        times["rate_hz"] = steps / wall
        times["cpu_ms_per_frame"] = cpu / steps * 1e3
        return times
    finally:
        opened.close()


def live(scenario: str, seconds: float) -> dict:
    """The live loop in real time, the host's pauses measured beside it (host_pauses.py):
    each step's wall time, and the same without the host's pauses inside it."""
    from host_pauses import HostPauseProbe

    from impep.bvm.live import Runtime
    from impep.bvm.live import open_rig
    from impep.config import RigConfig

    rig = RigConfig()
    opened = open_rig(rig, fake=True, scenario=scenario, rate=1.0)
    spans = []
    try:
        rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     out=None, scenario=scenario)
        step = rt.step

        def timed_step(*a, **k):        # the steps that updated the map
            n, t0 = rt.filter.steps, time.monotonic()
            step(*a, **k)
            if rt.filter.steps > n:
                spans.append((t0, time.monotonic()))
        rt.step = timed_step
        with HostPauseProbe() as probe:
            s = rt.run(seconds)
    finally:
        opened.close()
    wall = np.array([b - a for a, b in spans]) * 1e3
    own = np.array([b - a - probe.paused_within(a, b) for a, b in spans]) * 1e3
    return {"steps": s.steps, "rate_hz": s.rate_hz, "jitter_ms": s.jitter_ms,
            "wall_s": s.wall_s, "duration_s": s.duration_s, "stage_ms": s.stage_ms,
            "late_slots": s.late_slots, "late_starts": s.late_starts,
            "filter_steps": s.filter_steps,
            "start_lateness_ms": s.start_lateness_ms, "pauses": probe.summary(),
            "step_wall_ms": wall, "step_own_ms": own, "dt_ms": rt.dt * 1e3}


def bag_run(scenario: str, seconds: float, bag: str | None, speed: float) -> dict:
    """One ``impep-run --fake`` run as the CLI makes it (with ``--bag`` when ``bag`` is a
    directory): its summary, the CPU time of the process during it, the bag's counts."""
    from impep.bvm.live import Runtime, open_rig
    from impep.cli.run import _open_bag
    from impep.config import RigConfig

    rig = RigConfig()
    opened = open_rig(rig, fake=True, scenario=scenario, rate=speed)
    recorder, ptu = (None, opened.ptu) if bag is None else \
        _open_bag(bag, rig, opened, scenario, seconds)
    spans = []
    try:
        rt = Runtime(rig, ptu=ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                     stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=None,
                     scenario=scenario, tap=None if recorder is None else recorder.tap)
        step = rt.step

        def timed_step(*a, **k):
            t0 = time.monotonic()
            step(*a, **k)
            spans.append(time.monotonic() - t0)
        rt.step = timed_step
        cpu0 = _process_cpu_s()
        s = rt.run(seconds)
        cpu = _process_cpu_s() - cpu0
        fps = opened.stereo.fps
    finally:
        counts = recorder.close() if recorder is not None else None
        opened.close()
    return {"summary": s, "cpu_s": cpu, "step_ms": np.array(spans) * 1e3, "counts": counts,
            "fps": fps}


def bag_replay(bag: str) -> dict:
    """The bag replayed as fast as possible through the rig file it holds."""
    from impep.bvm.live import Runtime, open_rig
    from impep.config import load_rig

    rig = load_rig(f"{bag}/replay.toml")
    opened = open_rig(rig, fake=False, rate=math.inf)
    try:
        _, duration = opened.stereo.recorded_run()
        rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     out=None)
        s = rt.run(duration)
    finally:
        opened.close()
    return {"summary": s}


def matcher_run(matcher: str, seconds: float, scenario: str, bag: str | None) -> dict:
    """One real-time run of the live loop with ``matcher``: on the simulated rig (its
    frames rendered in the depth thread) or replaying ``bag`` (frames already in memory, as
    a real camera gives them). Returns the summary's stage times, frames left out and late
    slots."""
    from dataclasses import replace

    from impep.bvm.live import Runtime, open_rig
    from impep.config import RigConfig, load_rig

    rig = load_rig(f"{bag}/replay.toml") if bag else RigConfig()
    rig = replace(rig, cameras=replace(rig.cameras, matcher=matcher))
    opened = open_rig(rig, fake=not bag, scenario=None if bag else scenario, rate=1.0)
    try:
        rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     out=None, scenario=None if bag else scenario)
        s = rt.run(seconds)
    finally:
        opened.close()
    return {"stage_ms": s.stage_ms, "left_out": s.frames_left_out, "late": s.late_slots}


def matcher_pairs(seconds: float, repeats: int, scenario: str, bag: str | None) -> None:
    """The live loop's depth thread with c2f and with coarse, runs interleaved."""
    runs: dict[str, list] = {"c2f": [], "coarse": []}
    for i in range(repeats):
        for m in (("c2f", "coarse") if i % 2 == 0 else ("coarse", "c2f")):
            runs[m].append(matcher_run(m, seconds, scenario, bag))
    where = f"replaying {bag} (frames in memory)" if bag else \
        f"the simulated rig, {scenario} (its frames rendered in the depth thread: read)"
    print(f"\n## The depth thread in real time, c2f against coarse: {where}\n")
    print(f"{repeats} runs of {seconds:g} s each, the two matchers alternating; medians over "
          f"the runs of each run's mean (ms).\n")
    parts = ("depth_thread", "depth_thread.read", "depth_thread.stereo",
             "depth_thread.vision_model", "filter")
    print("| matcher | " + " | ".join(parts) + " | frames left out | late slots |")
    print("|---|" + "---|" * (len(parts) + 2))
    for m, r in runs.items():
        cells = [f"{np.median([x['stage_ms'][p]['mean'] for x in r]):.1f}" for p in parts]
        print(f"| {m} | " + " | ".join(cells) + f" | {sum(x['left_out'] for x in r)} | "
              f"{sum(x['late'] for x in r)} |")
    ratio = [a["stage_ms"]["depth_thread"]["mean"] / b["stage_ms"]["depth_thread"]["mean"]
             for a, b in zip(runs["c2f"], runs["coarse"])]
    print(f"\nc2f / coarse, the depth thread, run by run: "
          f"{', '.join(f'{x:.2f}' for x in ratio)}; median **{np.median(ratio):.2f}**.")


def bag_pairs(scenario: str, seconds: float, repeats: int) -> None:
    """Print the recording's cost (paired runs) and the replay's speed."""
    import shutil
    import tempfile

    tmp = tempfile.mkdtemp(prefix="bench_bag_")
    rows = []
    try:
        bag_run(scenario, 0.5, None, math.inf)     # kernels loaded before the first pair
        for speed, label in ((1.0, "real time"), (math.inf, "as fast as possible")):
            for k in range(repeats):
                for with_bag in (False, True):      # interleaved: the host's phases fall alike
                    path = f"{tmp}/{label[:4]}{k}" if with_bag else None
                    r = bag_run(scenario, seconds, path, speed)
                    rows.append((label, with_bag, r, path))
        print(f"\n## ROS 2 bag recording (impep-run --fake --bag), {seconds:g} s runs, "
              f"{repeats} interleaved pairs per pace\n")
        print("| pace | --bag | steps | map updates | late slots | step mean / p95 ms | wall s "
              "| CPU s | frames in the bag / exposed | IMU written / read | audio blocks "
              "written / read | dropped |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
        for label, with_bag, r, path in rows:
            s, c = r["summary"], r["counts"]
            if c is not None:   # the frames exposed while the cameras were read
                from impep.drivers.bag import BagRecording
                t = np.asarray(BagRecording(path).topics["/impep/left/image_raw"].times)
                exposed = int(round((t[-1] - t[0]) * 1e-9 * r["fps"])) + 1
            bag_cols = ("–", "–", "–", "–") if c is None else (
                f"{len(t)} / {exposed} ({100 * len(t) / exposed:.0f} %)",
                f"{c.written['imu']} / {c.tapped['imu']}",
                f"{c.written['audio']} / {c.tapped['audio']}",
                str(sum(c.dropped.values()) + sum(c.failed.values())))
            m, p = _stats(r["step_ms"])
            print(f"| {label} | {'yes' if with_bag else 'no'} | {s.steps} | {s.filter_steps} | "
                  f"{s.late_slots} | {m} / {p} | {s.wall_s:.1f} | {r['cpu_s']:.1f} | "
                  + " | ".join(bag_cols) + " |")
        print("\n| pace | step mean, with / without --bag (median of pairs) | wall, with / "
              "without | CPU, with / without |\n|---|---|---|---|")
        for label in ("real time", "as fast as possible"):
            pairs = [(a[2], b[2]) for a, b in zip(rows[0::2], rows[1::2]) if a[0] == label]
            step = np.median([b["step_ms"].mean() / a["step_ms"].mean() for a, b in pairs])
            wall = np.median([b["summary"].wall_s / a["summary"].wall_s for a, b in pairs])
            cpu = np.median([b["cpu_s"] / a["cpu_s"] for a, b in pairs])
            print(f"| {label} | {step:.3f} | {wall:.3f} | {cpu:.3f} |")
        print("\nGoal: at least 90 % of the frames, every IMU sample and audio block, the loop "
              "slowed by at most 10 % (the real-time step ratio; as fast as possible the wall "
              "ratio also carries the simulator rendering the frames the loop skips).\n")
        fast = [r for r in rows if r[0] == "as fast as possible" and r[1]]
        print(f"The host's speed now: reference filter step {reference_step_ms(5):.1f} ms "
              f"(load average {os.getloadavg()[0]:.1f}).\n")
        print("| replay (bag://, --speed max) | steps | recorded s | wall s | × real time | "
              "wall of the fake run it recorded / of the replay |\n|---|---|---|---|---|---|")
        for _, _, r, path in fast:
            rr = bag_replay(path)["summary"]
            print(f"| {path.rsplit('/', 1)[-1]} | {rr.steps} | {rr.duration_s:.1f} | "
                  f"{rr.wall_s:.1f} | {rr.duration_s / rr.wall_s:.2f} | "
                  f"{r['summary'].wall_s / rr.wall_s:.2f} |")
        print("\nGoal: a replay as fast as possible at least 3× real time on two cores (the "
              "replay renders nothing: its speed is the map's pipeline's).")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def reference_step_ms(repeats: int = 7) -> float:
    """The host's speed now: the median wall time of one filter step at the paper's map size on
    a prior map with no evidence (all cores). The same code on the same data each time, so
    it moves only with the machine (this project's host has slow phases in which it takes
    well over its usual time); printed at the start and the end of a run, so that runs on
    different days can be compared with the host's speed in view."""
    from impep.bvm import Grid, OccupancyFilter
    from impep.config import RigConfig

    rig = RigConfig()
    grid = Grid.from_config(rig.bvm)
    f = OccupancyFilter.from_config(rig.bvm, grid)
    z = np.zeros(grid.shape, np.float32)
    f.step(z, z)                                   # compiled kernels loaded
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f.step(z, z)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _median_run(runs: list[dict]) -> dict:
    """The run with the median throughput."""
    return sorted(runs, key=lambda t: t["rate_hz"])[(len(runs) - 1) // 2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--live", type=float, default=15.0, metavar="S")
    ap.add_argument("--scenario", default="two_speakers")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved pipelined runs")
    ap.add_argument("--pipelined-only", action="store_true",
                    help="only the pipelined runs of the default rig and of the other "
                         "matcher (--repeats of each; the host's speed drifts, so many runs "
                         "give the distribution)")
    ap.add_argument("--bag", type=float, default=0.0, metavar="S",
                    help="paired runs of S s with and without --bag, and their replay (0: "
                         "skip; the issue's goal is stated for 30)")
    ap.add_argument("--bag-repeats", type=int, default=2, metavar="N")
    ap.add_argument("--bag-only", action="store_true", help="only the --bag pairs")
    ap.add_argument("--matchers", type=float, default=0.0, metavar="S",
                    help="only the depth thread in real time with c2f and with coarse: "
                         "--repeats interleaved runs of S s each, on the simulated rig or, "
                         "with --replay DIR, replaying that bag")
    ap.add_argument("--replay", default=None, metavar="DIR",
                    help="with --matchers: a bag recorded by impep-run --bag")
    args = ap.parse_args(argv)
    if args.matchers > 0:
        print(f"# depth thread benchmark (load average {os.getloadavg()[0]:.2f}, "
              f"{os.cpu_count()} cores)")
        matcher_pairs(args.matchers, args.repeats, args.scenario, args.replay)
        return 0
    if args.bag_only:
        bag_pairs(args.scenario, args.bag or 30.0, args.bag_repeats)
        return 0
    print(f"# live loop benchmark (load average {os.getloadavg()[0]:.2f}, "
          f"{os.cpu_count()} cores; the host's speed: reference filter step "
          f"{reference_step_ms():.1f} ms at the start)\n")
    from dataclasses import replace

    from impep.config import RigConfig
    base = RigConfig()
    variants = {
        "640x480, 27 motions": base,
        "320x240, 27 motions": replace(base, cameras=replace(base.cameras, width=320,
                                                              height=240, focal_px=350.0)),
        "640x480, 9 motions": replace(base, bvm=replace(base.bvm, motions=9)),
    }
    if not args.pipelined_only:
        rows = {name: pipeline(args.scenario, args.steps, rig) for name, rig in variants.items()}
        print("## Perception pipeline alone, the paper's map size (324,000 cells × 27 motions)\n")
        print("| stage | " + " | ".join(f"{m}: mean ms | p95 ms" for m in rows) + " |")
        print("|---|" + "---|---|" * len(rows))
        for stage in ("egomotion", "stereo", "vision_model", "auditory_model", "filter",
                      "exploration", "total"):
            cells = []
            for m in rows:
                cells += list(_stats(rows[m][stage]))
            print(f"| {stage} | " + " | ".join(cells) + " |")
        print("| rate (1 / mean total) | " + " | ".join(
            f"{1e3 / np.mean(t['total']):.1f} Hz | " for t in rows.values()) + "")
        print("\nGoal ≥ 30 Hz at the paper's map size; its GPU loop ran at 6–10 Hz.")
    pvariants = dict(variants)
    pvariants["640x480, 27 motions, cores not split"] = replace(
        base, runtime=replace(base.runtime, split_cores="never"))
    if args.pipelined_only:
        pvariants = {"640x480, 27 motions": base}
    # the other matcher beside the default (docs/vision.md), as the depth thread runs it
    other = "coarse" if base.cameras.matcher == "c2f" else "c2f"
    pvariants[f"640x480, 27 motions, matcher {other}"] = replace(
        base, cameras=replace(base.cameras, matcher=other))
    # interleaved repeats: the host's slow phases then fall on every variant alike
    runs = {name: [] for name in pvariants}
    for _ in range(args.repeats):
        for name, rig in pvariants.items():
            ref = reference_step_ms(5)          # the host's speed just before the run
            runs[name].append(pipelined(args.scenario, args.steps, rig) | {"ref_ms": ref})
    prow = {name: _median_run(r) for name, r in runs.items()}
    print("\n## The same, pipelined as the live loop runs it (depth thread)\n")
    every = "; ".join(f"{m}: " + ", ".join(f"{t['rate_hz']:.1f}" for t in r)
                      for m, r in runs.items())
    print("Stereo and the vision model of frame k on the depth thread while this thread moves "
          "the map with frame k − 1 (rig runtime.depth_thread); throughput in frames/s. The "
          "two threads split the cores between their parallel kernels and OpenCV (rig "
          "runtime.split_cores" + ("" if args.pipelined_only else
                                   "; the column \"cores not split\": both on all cores")
          + f"); the column \"matcher {other}\" runs the other matcher. Of "
          f"{args.repeats} interleaved runs per column, the one with the median throughput "
          f"(every run, Hz: {every}).\n")
    print("| stage | " + " | ".join(f"{m}: mean ms | p95 ms" for m in prow) + " |")
    print("|---|" + "---|---|" * len(prow))
    for stage in ("depth_thread", "depth_thread.stereo", "depth_thread.vision_model",
                  "stereo_wait", "auditory_model", "filter", "exploration"):
        cells = []
        for m in prow:
            cells += list(_stats(prow[m][stage]))
        print(f"| {stage} | " + " | ".join(cells) + " |")
    print("| throughput | " + " | ".join(f"{t['rate_hz']:.1f} Hz | " for t in prow.values()))
    print("\nEach run: its throughput, the CPU time its frames took (both threads, per frame: the "
          "same work each run, so it moves with the speed the host gives this machine's cores) "
          "and the host's speed just before it (reference filter step):\n")
    print("| variant | run | Hz | CPU ms per frame | reference step ms |\n|---|---|---|---|---|")
    for m, r in runs.items():
        for i, t in enumerate(r):
            print(f"| {m} | {i + 1} | {t['rate_hz']:.1f} | {t['cpu_ms_per_frame']:.1f} | "
                  f"{t['ref_ms']:.1f} |")
    mine, theirs = runs[next(iter(runs))], runs[f"640x480, 27 motions, matcher {other}"]
    print(f"\nThe depth thread's time per frame, the default matcher "
          f"({base.cameras.matcher}) against {other}, run by run (the runs of a repeat were "
          f"taken back to back):\n")
    print(f"| repeat | {base.cameras.matcher}: depth thread / its stereo, mean ms | "
          f"{other}: the same | ratio of the depth threads | ratio of their stereo |\n"
          "|---|---|---|---|---|")
    ratios = []
    for i, (a, b) in enumerate(zip(mine, theirs)):
        da, db = np.mean(a["depth_thread"]), np.mean(b["depth_thread"])
        sa, sb = np.mean(a["depth_thread.stereo"]), np.mean(b["depth_thread.stereo"])
        ratios.append((da / db, sa / sb))
        print(f"| {i + 1} | {da:.1f} / {sa:.1f} | {db:.1f} / {sb:.1f} | {da / db:.2f} | "
              f"{sa / sb:.2f} |")
    r = np.median(np.array(ratios), axis=0)
    print(f"| median | | | **{r[0]:.2f}** | **{r[1]:.2f}** |")
    print("\n| variant | runs | median Hz | quartiles Hz | min – max Hz | runs ≥ 30 Hz |\n"
          "|---|---|---|---|---|---|")
    for m, r in runs.items():
        hz = np.array([t["rate_hz"] for t in r])
        q1, q2, q3 = np.percentile(hz, [25, 50, 75])
        print(f"| {m} | {len(hz)} | {q2:.1f} | {q1:.1f} – {q3:.1f} | {hz.min():.1f} – "
              f"{hz.max():.1f} | {int(np.count_nonzero(hz >= 30))} |")
    if args.live > 0:
        from host_pauses import HostPauseProbe, describe
        with HostPauseProbe() as idle:
            time.sleep(min(10.0, args.live))
        r = live(args.scenario, args.live)
        slots = int(round(args.live * 1e3 / r["dt_ms"]))
        print(f"\n## Live loop on the simulated rig, real time, 10 Hz, {args.live:g} s\n")
        print("| steps of slots | map updates | late slots skipped | late starts (> 10 ms) | "
              "start lateness p95 / max ms | rate Hz | jitter ms | wall s |\n"
              "|---|---|---|---|---|---|---|---|")
        sl = r["start_lateness_ms"]
        print(f"| {r['steps']} of {slots} | {r['filter_steps']} | {r['late_slots']} | "
              f"{r['late_starts']} | "
              f"{sl.get('p95', 0):.1f} / {sl.get('max', 0):.1f} | {r['rate_hz']:.2f} | "
              f"{r['jitter_ms']:.1f} | {r['wall_s']:.1f} |")
        print(f"\nThe host's pauses (benchmarks/host_pauses.py: no thread of this machine ran), "
              f"idle before the run: {describe(idle.summary())}; during the run: "
              f"{describe(r['pauses'])}.\n")
        w, o, dt = r["step_wall_ms"], r["step_own_ms"], r["dt_ms"]
        print("Steps that updated the map (a step whose frame the busy depth thread could not "
              "take only turns the map):\n")
        print("| step | mean ms | p95 ms | max ms | longer than a period |\n|---|---|---|---|---|")
        for name, v in (("wall", w), ("wall less the host's pauses in it", o)):
            print(f"| {name} | {v.mean():.1f} | {np.percentile(v, 95):.1f} | {v.max():.1f} | "
                  f"{int(np.count_nonzero(v > dt))} |")
        print("\n| stage | mean ms | p95 ms |\n|---|---|---|")
        for name, v in r["stage_ms"].items():
            print(f"| {name} | {v['mean']:.1f} | {v['p95']:.1f} |")
    if args.bag > 0:
        bag_pairs(args.scenario, args.bag, args.bag_repeats)
    print(f"\nThe host's speed at the end: reference filter step {reference_step_ms():.1f} ms "
          f"(see reference_step_ms).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
