"""``impep-run``: the rig's live tool.

    impep-run --fake [--scenario NAME] [--duration S] [--out DIR]   the live loop, simulated
    impep-run --fake --config RIG.toml ...            the simulated rig with a rig file's grid,
                                                      rates and calibration (devices ignored)
    impep-run --config RIG.toml [--duration S] [--out DIR]          the live loop on a head
    impep-run --check --fake | --config RIG.toml                    say what each device is
    impep-run --example-config > rig.toml                           the documented rig file
    impep-run --build-kernels                         compile the loop's kernels (once)

Every option and file is checked before a device opens or a kernel is built: ``--out`` and
``--record`` must be writable with space free, the rig file, the scenario and the
calibration files the rig names must load.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Sequence

from .common import EXIT_FAILURE, EXIT_OK, Parser, UsageError, add_verbose, run_main

PROG = "impep-run"

def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run the IMPEP head: the BVM live loop with "
                                      "entropy-based active exploration, or a device check.")
    p.add_argument("--fake", action="store_true",
                   help="use the simulated rig (with --config: the file's grid, rates and "
                        "calibration, its devices not opened)")
    p.add_argument("--config", metavar="RIG.toml", help="rig file naming the devices")
    p.add_argument("--build-kernels", action="store_true",
                   help="compile the live loop's kernels into numba's cache and exit (the "
                        "first run does it otherwise; a few minutes, once)")
    p.add_argument("--scenario", metavar="NAME",
                   help="scenario of the simulated rig (with --fake); default from the rig file")
    p.add_argument("--check", action="store_true",
                   help="open each configured device, print what it is, close it")
    p.add_argument("--example-config", action="store_true",
                   help="print the documented example rig file and exit")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S seconds (of simulated time with --fake); default: the "
                        "scenario's duration with --fake, until Ctrl-C otherwise")
    p.add_argument("--out", metavar="DIR", help="write map snapshots, pictures and "
                   "summary.json here")
    p.add_argument("--speed", default="1", metavar="X",
                   help="with --fake or a replayed bag (devices bag://DIR): simulated seconds "
                        "per wall second, or 'max' to run as fast as the machine allows "
                        "(default 1: real time)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="loop rate (default runtime.rate_hz of the rig, 10 Hz)")
    p.add_argument("--snapshot-every", type=float, default=5.0, metavar="S",
                   help="seconds between map snapshots in --out (default 5)")
    p.add_argument("--record", metavar="RUN.rrd",
                   help="write a Rerun recording (needs the rerun-sdk extra: pip install "
                        "'impep[viz]')")
    p.add_argument("--bag", metavar="DIR",
                   help="record every device stream as a ROS 2 bag (rosbag2, MCAP) in DIR, "
                        "with DIR/replay.toml to replay it (needs the bag extra: pip install "
                        "'impep[bag]'; see docs/recording.md)")
    from .serve import add_serve_arguments
    add_serve_arguments(p)
    add_verbose(p)
    return p


def _load(args: argparse.Namespace):
    from impep.config import RigConfig, load_rig

    if args.config:
        return load_rig(args.config)
    return RigConfig()


def _describe(info: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in info.items())


def _world(rig, scenario: str | None, **kw):
    """The simulated world of ``rig`` (``scenario`` or the rig's); a bad scenario is a
    usage error naming it."""
    from impep.fakes.sim.world import ScenarioError, World
    try:
        return World.for_rig(rig, scenario, **kw)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def check(rig, fake: bool, scenario: str | None, out: Callable[[str], None]) -> int:
    """Load the calibration files the rig names; open, describe and close each device.
    Returns the exit code."""
    import impep.drivers as drivers
    from impep.bvm.live.rig import RigError, load_calibration
    from impep.drivers.rig_devices import device_url, open_from_rig

    try:
        stereo_rig, table = load_calibration(rig, fake=fake)
    except RigError as exc:
        raise UsageError(str(exc)) from None
    if stereo_rig is not None:
        out(f"{'stereo calibration':9s} ok       {rig.cameras.calibration}: focal "
            f"{stereo_rig.focal_px:.1f} px, baseline {stereo_rig.baseline_m * 1000:.1f} mm, "
            f"{stereo_rig.width}x{stereo_rig.height}")
    if table is not None:
        out(f"{'binaural table':9s} ok       {rig.audio.calibration or 'the fake head table'}: "
            f"{len(table.azimuths)} azimuths x {len(table.elevations)} elevations x "
            f"{len(table.centre_freqs)} channels")
    urls = {kind: "fake://" if fake else device_url(rig, kind) for kind in drivers.KINDS}
    world = None
    if any(drivers.scheme_of(u) == "fake" for u in urls.values()):
        world = _world(rig, scenario)      # one world for every fake: one rig
    failures = 0
    for kind, spec in drivers.KINDS.items():
        url = urls[kind]
        if not drivers.backend_present(kind, url):
            out(f"{spec.label:9s} skipped  {url}: no {kind} backend in this version of impep")
            continue
        try:
            dev = open_from_rig(rig, kind, url=url, world=world)
        except drivers.DeviceError as exc:
            failures += 1
            out(f"{spec.label:9s} FAILED   {exc}")
            continue
        try:
            out(f"{spec.label:9s} ok       {_describe(dev.info())}")
        except drivers.DeviceError as exc:
            failures += 1
            out(f"{spec.label:9s} FAILED   {exc}")
        finally:
            dev.close()
    return EXIT_FAILURE if failures else EXIT_OK


def body(args: argparse.Namespace) -> int:
    if args.example_config:
        from impep.config import example_rig_text
        sys.stdout.write(example_rig_text())
        return EXIT_OK
    if args.build_kernels:
        from impep.kernels_build import build, cache_dir
        say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
        say(f"{PROG}: building the compiled kernels into {cache_dir()}")
        say(f"{PROG}: kernels built in {build(say):.0f} s")
        return EXIT_OK
    rig = _load(args)
    if args.serve:
        from .serve import serve
        return serve(rig, args)
    if args.scenario and not args.fake:
        raise UsageError("--scenario applies to the simulated rig: add --fake")
    if args.check:
        if not args.fake and not args.config:
            raise UsageError("give --fake (the simulated rig) or --config RIG.toml to check")
        return check(rig, args.fake, args.scenario, print)
    if not args.fake and not args.config:
        raise UsageError("give --fake (the simulated rig) or --config RIG.toml")
    return live(rig, args)


def _speed(text: str) -> float:
    import math
    if text == "max":
        return math.inf
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v > 0:
        raise UsageError(f"--speed {text!r}: give a number > 0 or 'max'")
    return v


def live(rig, args: argparse.Namespace) -> int:
    import math
    import signal

    from impep.bvm.live import RigError, Runtime, open_rig

    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration {args.duration}: give a number of seconds > 0")
    if args.rate is not None and not 0 < args.rate <= 100:
        raise UsageError(f"--rate {args.rate}: give a rate in ]0, 100] Hz")
    if not args.snapshot_every > 0:
        raise UsageError(f"--snapshot-every {args.snapshot_every}: give a number of seconds "
                         f"> 0")
    from impep.drivers.bag import replays
    replay = not args.fake and replays(rig)
    speed = _speed(args.speed) if args.fake or replay else 1.0
    # everything a run writes, and reads, is checked before anything starts
    from .common import check_out_dir, check_out_file
    out = check_out_dir(args.out) if args.out else None
    if args.record:
        check_out_file(args.record, "--record")
    if args.fake:
        _world(rig, args.scenario)
    from impep.bvm.live.rig import load_calibration
    try:
        load_calibration(rig, fake=args.fake)
    except RigError as exc:
        raise UsageError(str(exc)) from None
    from impep.kernels_build import ensure_built
    ensure_built(lambda line: print(line, file=sys.stderr, flush=True), PROG)
    record = None
    if args.record:
        from impep.bvm.live.recording import RecordingUnavailable, RerunRecording
        try:
            record = RerunRecording(args.record)
        except RecordingUnavailable as exc:
            raise UsageError(str(exc)) from None
    from impep.drivers.bag import BagError
    try:
        opened = open_rig(rig, fake=args.fake, scenario=args.scenario, rate=speed)
    except (RigError, BagError) as exc:
        raise UsageError(str(exc)) from None
    for note in opened.notes:
        print(f"{PROG}: {note}", file=sys.stderr)
    duration = args.duration
    scenario = None
    if args.fake:
        scenario = opened.world.scenario.name
        if duration is None:
            duration = opened.world.scenario.duration
    elif replay:    # as fast as possible the recorded run's steps; paced, to the end
        scenario, recorded = opened.stereo.recorded_run()
        if duration is None and math.isinf(speed):
            duration = recorded
    bag, ptu = None, opened.ptu
    if args.bag:
        bag, ptu = _open_bag(args.bag, rig, opened, scenario, duration)
    runtime = Runtime(rig, ptu=ptu, stereo=opened.stereo, audio=opened.audio,
                      imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                      out=out, status=lambda line: print(line, file=sys.stderr, flush=True),
                      snapshot_every=args.snapshot_every, record=record, scenario=scenario,
                      rate_hz=args.rate, tap=None if bag is None else bag.tap)

    def on_signal(signum, frame):
        runtime.stop_event.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = runtime.run(duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if bag is not None:
            _close_bag(bag)
        opened.close()
        if record is not None:
            record.close()
    objs = "; ".join(f"az {o['azimuth_deg']:+.1f} el {o['elevation_deg']:+.1f} deg "
                     f"{o['distance_m']:.2f} m p {o['p_max']:.2f} ({o['cells']} cells)"
                     for o in summary.objects) or "none"
    late = f", {summary.late_slots} late slots skipped" if summary.late_slots else ""
    if summary.late_starts:
        late += (f", {summary.late_starts} steps started late (p95 "
                 f"{summary.start_lateness_ms['p95']:.0f} ms)")
    if summary.frames_left_out:
        late += (f", {summary.frames_left_out} frames left out by the busy depth thread: "
                 f"{summary.filter_steps} map updates")
    print(f"{summary.steps} steps in {summary.duration_s:.1f} s ({summary.rate_hz:.1f} Hz, "
          f"jitter {summary.jitter_ms:.1f} ms, {summary.wall_s:.1f} s wall{late}), "
          f"{len(summary.gaze)} gaze shifts; objects: {objs}; {summary.stopped}"
          + (f"; wrote {out}/summary.json" if out else ""))
    if summary.failed:
        print(f"{PROG}: {summary.stopped}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def _open_bag(path: str, rig, opened, scenario, duration):
    """The bag recorder for ``--bag`` and the PTU that reports to it."""
    from impep.bvm import Grid
    from impep.bvm.live.bag_recording import BagRecorder, BagUnavailable, TappedPanTilt
    from impep.bvm.live.rig import fake_cue_table_path

    table = rig.audio.calibration or (str(fake_cue_table_path()) if opened.world is not None
                                      else None)
    try:
        bag = BagRecorder(path, clock=opened.ptu.clock, rig=rig, stereo_rig=opened.stereo_rig,
                          devices={"ptu": opened.ptu, "stereo": opened.stereo,
                                   "audio": opened.audio, "imu": opened.imu},
                          grid=Grid.from_config(rig.bvm), threshold=rig.bvm.threshold,
                          cue_table=table if opened.cue_table is not None else None,
                          scenario=scenario, duration=duration)
    except BagUnavailable as exc:
        opened.close()
        raise UsageError(str(exc)) from None
    return bag, TappedPanTilt(opened.ptu, bag.tap)


def _close_bag(bag) -> None:
    c = bag.close()
    lost = sum(c.dropped.values()) + sum(c.failed.values())
    print(f"{PROG}: bag {bag.path}: {sum(c.written.values())} items written"
          + (f", {lost} lost ({dict(c.dropped + c.failed)})" if lost else "")
          + f"; replay: impep-run --config {bag.path}/replay.toml", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(PROG, body, build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
