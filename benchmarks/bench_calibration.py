"""Binaural calibration: the 10,800-measurement sweep of Pinho et al. on the simulated head, timed.

The goal: ``impep-calibrate binaural --fake`` runs the full plan (2 distances ×
45 azimuths × 6 elevations × 20 repetitions, Pinho et al., CogSys 2008) in at
most 3 minutes of wall time on two cores: ≥ 60 measurements/s, ≤ ~16 ms per measurement.

This runs :func:`impep.calibration.binaural.run_binaural` exactly as the CLI does (``RigConfig()``
defaults, ``fake=True``, no localisation check, a temporary output directory) and times the
calls around each stage by wrapping the objects' methods:

- **playrec**: ``FakeAudio.playrec`` (render 1 s of the loudspeaker through the spherical
  head, Duda & Martens 1998, plus microphone noise);
- **cues**: the sweep's cue function (``impep.audition`` on the 1 s recording);
- **commit**: ``Journal.commit`` (one SQLite transaction, WAL, synchronous=FULL);
- **PTU**: ``move_to`` and ``position`` of the PTU driver (over its pty to the emulator),
  once per cell;
- **other**: the rest of the wall time (stimulus generation, scheduling, progress).

Peers, side by side in the same run, on one 1 s calibration recording: the fake's rendering
with its static-span path against its general per-hop path (the head forced to count as
moving), and ``binaural_cues`` against a reused :class:`~impep.audition.BinauralUnit` and
against ``threads=2`` (the cochlea's next instant filtered while this one is transformed).

``--cue-mode thread|process``, ``--cue-workers N`` and ``--cue-threads N`` run the sweep with
another cue extraction than its own (``impep.calibration.binaural.CUE_MODE``, ``CUE_WORKERS``,
``CUE_THREADS``): run it once per setting to compare them on the same machine.

``--stimuli``: the noise stimulus and the exponential sine sweep (Farina, AES 108th
Convention, 2000) side by side on a reduced plan (2 distances × 9 azimuths × 2 elevations × 2
repetitions), the sweep also estimating the responses and writing them as SOFA
(``--sofa``): wall ms per measurement of each, and of the responses' estimation and writing.

Run: ``python benchmarks/bench_calibration.py`` (the whole seed plan, ~3 min when fast) or
``--quick`` (a 1/10 plan: 2 repetitions per cell instead of 20, every cell and move kept).
Prints Markdown.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import tempfile
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

import impep.calibration.binaural as binaural
from impep.calibration.journal import Journal
from impep.config import RigConfig


class Timers:
    """Accumulated wall time and call counts per stage."""

    def __init__(self) -> None:
        self.s: dict[str, float] = defaultdict(float)
        self.n: dict[str, int] = defaultdict(int)
        self.cues_elsewhere = False     # "cues" is the worker processes' CPU time

    def wrap(self, stage: str, fn: Callable) -> Callable:
        def timed(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.s[stage] += time.perf_counter() - t0
                self.n[stage] += 1
        return timed


def run_sweep(rig: RigConfig, out: Path, cue_threads: int | None = None,
              cue_workers: int | None = None, cue_mode: str | None = None,
              sofa: Path | None = None) -> tuple[Any, Timers, float]:
    """One instrumented sweep; returns (outcome, timers, wall s). ``cue_threads``,
    ``cue_workers``, ``cue_mode``: the sweep's cue extraction (None: its own,
    ``binaural.CUE_THREADS``, ``CUE_WORKERS``, ``CUE_MODE``). On threads the cue calls are
    timed; in worker processes the ``cues`` column is the workers' CPU time instead."""
    timers = Timers()
    real_rig, real_cues, real_commit = binaural.FakeRig, binaural._cue_function, Journal.commit
    real = (binaural.CUE_WORKERS, binaural.CUE_MODE, binaural.CUE_THREADS)

    class TimedRig(real_rig):
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            self.audio.playrec = timers.wrap("playrec", self.audio.playrec)
            self.ptu.move_to = timers.wrap("ptu", self.ptu.move_to)
            self.ptu.position = timers.wrap("ptu", self.ptu.position)

    def cue_function(samplerate: float) -> Callable:
        f = real_cues(samplerate)
        # a process worker runs binaural_cues itself: a wrapper would put it on a thread
        return f if binaural.CUE_MODE == "process" else timers.wrap("cues", f)

    def commit(self: Journal, record: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return real_commit(self, record)
        finally:
            timers.s["commit"] += time.perf_counter() - t0
            timers.n["commit"] += 1

    real_sofa = binaural.write_measured_sofa
    binaural.write_measured_sofa = timers.wrap("sofa", real_sofa)
    binaural.FakeRig, binaural._cue_function, Journal.commit = TimedRig, cue_function, commit
    binaural.CUE_WORKERS = cue_workers or real[0]
    binaural.CUE_MODE = cue_mode or real[1]
    binaural.CUE_THREADS = cue_threads or real[2]
    try:
        t0 = time.perf_counter()
        c0 = os.times()
        outcome = binaural.run_binaural(rig, fake=True, out=out, localisation_sources=0,
                                        stream=io.StringIO(), sofa=sofa)
        wall = time.perf_counter() - t0
        if binaural.CUE_MODE == "process":
            c1 = os.times()
            timers.s["cues"] = (c1.children_user + c1.children_system
                                - c0.children_user - c0.children_system)
            timers.n["cues"] = outcome.measured
            timers.cues_elsewhere = True
    finally:
        binaural.FakeRig, binaural._cue_function, Journal.commit = real_rig, real_cues, real_commit
        binaural.write_measured_sofa = real_sofa
        binaural.CUE_WORKERS, binaural.CUE_MODE, binaural.CUE_THREADS = real
    return outcome, timers, wall


def sweep_table(outcome: Any, timers: Timers, wall: float) -> str:
    n = outcome.measured
    sim_h = sum(s.get("clock_s", 0.0) for s in outcome.sessions) / 3600.0
    # in worker processes the cues are CPU time elsewhere, not part of the sweep's wall time
    staged = sum(timers.s[k] for k in ("playrec", "commit", "ptu")) + (
        0.0 if timers.cues_elsewhere else timers.s["cues"])
    ms = {k: 1e3 * timers.s[k] / max(n, 1) for k in ("playrec", "cues", "commit", "ptu")}
    other = 1e3 * (wall - staged) / max(n, 1)
    rows = ["| measurements | wall s | meas/s | ms/meas | playrec | cues | commit | PTU | other "
            "| simulated h | complete |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
            f"| {n} | {wall:.1f} | {n / wall:.1f} | {1e3 * wall / max(n, 1):.2f} | "
            f"{ms['playrec']:.2f} | {ms['cues']:.2f} | {ms['commit']:.2f} | {ms['ptu']:.2f} | "
            f"{other:.2f} | {sim_h:.2f} | {'yes' if outcome.complete else 'NO'} |"]
    return "\n".join(rows)


def _median_ms(fn: Callable[[], Any], runs: int) -> float:
    fn()                                   # warm: numba, caches, FFT plans
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def peers_table(runs: int) -> str:
    """One measurement's stages, this implementation beside its general paths."""
    from impep.audition import BinauralUnit, binaural_cues
    from impep.calibration.binaural_plan import Measurement, SweepPlan, stimulus
    from impep.fakes.audio import open_fake_audio
    from impep.fakes.sim.world import World, load_scenario

    rig = RigConfig()
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    world = World(load_scenario("empty"), geometry=rig.head_geometry(), seed=0)
    audio = open_fake_audio(world=world, samplerate=rig.audio.samplerate)
    audio.speaker_position = np.array([0.0, 0.0, plan.distances[0]])
    stim = stimulus(plan, Measurement(0, 0, 3, 2, 0), 0)
    fs = audio.samplerate
    r = audio.renderer
    try:
        static_ms = _median_ms(lambda: audio.playrec(stim), runs)
        r.static_spans = False
        hop_ms = _median_ms(lambda: audio.playrec(stim), runs)
        r.static_spans = True
        rec = audio.playrec(stim)
    finally:
        audio.close()
    # the proposed pipelining: cues of measurement k in a worker thread while k + 1 plays
    # (the numba cochlea and pocketfft release the GIL); per-measurement wall ms
    from concurrent.futures import ThreadPoolExecutor

    audio = open_fake_audio(world=world, samplerate=rig.audio.samplerate)
    audio.speaker_position = np.array([0.0, 0.0, plan.distances[0]])
    n_pipe = 4 * runs

    def measure() -> np.ndarray:
        out = audio.playrec(stim)
        world.clock.advance_to(world.clock.now() + plan.pause)
        return out
    try:
        measure()
        binaural_cues(rec, fs)
        t0 = time.perf_counter()
        for _ in range(n_pipe):
            binaural_cues(measure(), fs)
        in_turn_ms = 1e3 * (time.perf_counter() - t0) / n_pipe
        with ThreadPoolExecutor(1, thread_name_prefix="bench-cues") as pool:
            t0 = time.perf_counter()
            pending = None
            for _ in range(n_pipe):
                r = measure()
                if pending is not None:
                    pending.result(timeout=60)
                pending = pool.submit(binaural_cues, r, fs)
            pending.result(timeout=60)
            piped_ms = 1e3 * (time.perf_counter() - t0) / n_pipe
    finally:
        audio.close()
    unit = BinauralUnit(fs)

    def reused() -> None:
        unit.reset()
        unit.process(rec)
    unit_ms = _median_ms(reused, runs)
    fresh_ms = _median_ms(lambda: binaural_cues(rec, fs), runs)
    two_ms = _median_ms(lambda: binaural_cues(rec, fs, threads=2), runs)
    return "\n".join([
        f"Median of {runs} runs, wall ms.\n",
        "| stage (1 s at 44.1 kHz) | this | peer | peer ms |",
        "|---|---:|---|---:|",
        f"| playrec, static head | {static_ms:.2f} | per-hop rendering (head taken as moving)"
        f" | {hop_ms:.2f} |",
        f"| cues, `binaural_cues` | {fresh_ms:.2f} | one `BinauralUnit` reset per call | "
        f"{unit_ms:.2f} |",
        f"| cues, `binaural_cues` | {fresh_ms:.2f} | `binaural_cues(..., threads=2)` | "
        f"{two_ms:.2f} |",
        f"| playrec then cues, in turn (mean of {n_pipe}) | {in_turn_ms:.2f} | cues of k in a "
        f"worker thread while k + 1 plays | {piped_ms:.2f} |"])


def stimuli_table() -> str:
    """Noise against the sweep (with its responses written as SOFA), same reduced plan, run
    alternately twice each (the first run also fills the renderer's caches); each kind's
    faster run is shown."""
    import math
    rig = RigConfig()
    plan = replace(rig.binaural_calibration, azimuth_count=9, azimuth_step=math.radians(10),
                   elevation_count=2, repetitions=2)
    rows = ["| stimulus | measurements | wall s | ms/meas | playrec ms/meas | responses + "
            "SOFA ms/meas | complete |", "|:---|---:|---:|---:|---:|---:|:---:|"]
    best: dict[str, tuple] = {}
    for kind in ("noise", "sweep", "noise", "sweep"):
        r = replace(rig, binaural_calibration=replace(plan, stimulus_type=kind))
        with tempfile.TemporaryDirectory(prefix="bench_calibration_") as tmp:
            sofa = Path(tmp) / "head.sofa" if kind == "sweep" else None
            run = run_sweep(r, Path(tmp) / "out", sofa=sofa)
        if kind not in best or run[2] < best[kind][2]:
            best[kind] = run
    for kind, (outcome, timers, wall) in best.items():
        n = max(outcome.measured, 1)
        sofa_ms = f"{1e3 * timers.s['sofa'] / n:.2f}" if kind == "sweep" else "–"
        rows.append(f"| {kind} | {outcome.measured} | {wall:.1f} | {1e3 * wall / n:.2f} | "
                    f"{1e3 * timers.s['playrec'] / n:.2f} | {sofa_ms} | "
                    f"{'yes' if outcome.complete else 'NO'} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="a 1/10 plan: 2 repetitions per cell instead of 20")
    ap.add_argument("--peers-only", action="store_true", help="skip the sweep")
    ap.add_argument("--cue-threads", type=int, default=None,
                    help="run the sweep's cues as binaural_cues(..., threads=N) (the "
                         "proposed sweep change) instead of the sweep's own cue function")
    ap.add_argument("--cue-workers", type=int, default=None,
                    help="recordings whose cues are extracted at once (default: the "
                         "sweep's, impep.calibration.binaural.CUE_WORKERS)")
    ap.add_argument("--cue-mode", choices=("thread", "process"), default=None,
                    help="where the cues are extracted (default: the sweep's, CUE_MODE)")
    ap.add_argument("--stimuli", action="store_true",
                    help="only the noise and sweep stimuli side by side on a reduced plan")
    args = ap.parse_args()
    if args.stimuli:
        print(f"# Binaural sweep: noise against the exponential sine sweep (load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)\n")
        print(stimuli_table())
        return
    rig = RigConfig()
    if args.quick:
        rig = replace(rig, binaural_calibration=replace(rig.binaural_calibration,
                                                        repetitions=2))
    load = os.getloadavg()[0]
    print(f"# Binaural calibration sweep ({'1/10 plan' if args.quick else 'seed plan'}, "
          f"load average {load:.2f} on {os.cpu_count()} cores)\n")
    if not args.peers_only:
        with tempfile.TemporaryDirectory(prefix="bench_calibration_") as tmp:
            outcome, timers, wall = run_sweep(rig, Path(tmp), args.cue_threads,
                                              args.cue_workers, args.cue_mode)
        mode = args.cue_mode or binaural.CUE_MODE
        how = (f"cues by binaural_cues(threads={args.cue_threads or binaural.CUE_THREADS}) "
               f"in {args.cue_workers or binaural.CUE_WORKERS} worker {mode}(es), one "
               f"recording each" + ("; cues column: the workers' CPU ms per measurement"
                                    if mode == "process" else "; cues column: wall ms per "
                                    "call, summed over the workers"))
        print(f"{how}; load average {os.getloadavg()[0]:.2f} at the end\n")
        print(sweep_table(outcome, timers, wall))
        if outcome.stopped:
            print(f"\nstopped: {outcome.stopped}")
        print()
    print(peers_table(5 if args.quick else 15))


if __name__ == "__main__":
    main()
