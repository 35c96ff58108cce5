"""``impep-calibrate binaural``: the 10,800-measurement sweep (Pinho et al. 2008), resumable.

    impep-calibrate binaural --fake --out DIR [--report]
    impep-calibrate binaural --config RIG.toml --out DIR [--session N] [--resume] [--keep-raw]
    impep-calibrate binaural --fake --out DIR --stimulus sweep --sofa HEAD.sofa

Ctrl-C (or SIGTERM) finishes the measurement in flight, keeps everything measured and exits
1 with the command that resumes; a second Ctrl-C abandons the measurement in flight.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from .common import Body, RunFailure, UsageError, add_verbose


def add_binaural(sub: argparse._SubParsersAction) -> Body:
    p = sub.add_parser(
        "binaural", help="run the binaural sweep and fit the cue table",
        description="Turn the head through the plan (binaural_calibration of the rig file; "
                    "default Pinho et al.'s 2 x 45 x 6 x 20 = 10,800 measurements), play the 1 s "
                    "stimulus (noise, or an exponential sine sweep) and record both "
                    "microphones at each position, journal every measurement, and fit "
                    "DIR/binaural_table.npz (mean and deviation of ITD and ILDs for S=1 and "
                    "S=0); with the sweep, --sofa also writes the head-related impulse "
                    "responses as a SOFA file.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fake", action="store_true", help="the simulated rig")
    src.add_argument("--config", metavar="RIG.toml", help="the rig file (devices.ptu, "
                     "devices.audio, [binaural_calibration])")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the journal, "
                   "the table and the report")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep journaled in DIR where it stopped")
    p.add_argument("--session", type=int, action="append", metavar="N",
                   help="run only session N (1 = the first distance); repeatable")
    p.add_argument("--report", action="store_true", help="draw PNG plots into DIR/report")
    p.add_argument("--keep-raw", action="store_true",
                   help="journal the recordings too (about 150 kB per measurement)")
    p.add_argument("--bag", metavar="DIR",
                   help="also write the sweep as a ROS 2 bag in DIR: the PTU's pose and both "
                        "microphones' recording of each measurement (implies --keep-raw; "
                        "needs the bag extra: pip install 'impep[bag]')")
    p.add_argument("--stimulus", choices=["noise", "sweep"], default=None,
                   help="noise: Pinho et al.'s broadband noise; sweep: an exponential sine "
                        "sweep (Farina 2000), which also gives each measurement's impulse "
                        "response (default: the rig file's binaural_calibration.stimulus_type, "
                        "noise)")
    p.add_argument("--sofa", metavar="FILE",
                   help="with the sweep: write the measured head-related impulse responses "
                        "(each direction's mean over its repetitions) as a SOFA "
                        "SimpleFreeFieldHRIR file (implies --keep-raw; needs sofar: "
                        "pip install 'impep[sofa]')")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the stimuli (and the fake); default 0 (a resumed sweep keeps "
                        "the seed it started with)")
    p.add_argument("--plan", choices=["seed", "quick"], default=None,
                   help="with --fake: 'quick' is a 2 x 4 x 2 x 3 plan for a first try "
                        "(default: the rig file's plan, Pinho et al.'s)")
    add_verbose(p, sub=True)
    return run


def _check_bag(path: str) -> None:
    """--bag DIR: refused before the sweep when it cannot be written."""
    import importlib.util
    if importlib.util.find_spec("mcap_ros2") is None:
        raise UsageError("--bag needs mcap and mcap-ros2-support: pip install 'impep[bag]'")
    p = Path(path)
    if p.exists() and (not p.is_dir() or (p / "metadata.yaml").exists()):
        raise UsageError(f"--bag {p}: a bag or a file is there already; give a new directory")


def _write_bag(journal: Path, path: str, samplerate: float) -> None:
    from impep.bvm.live.bag_recording import BagUnavailable, sweep_to_bag
    try:
        c = sweep_to_bag(journal, path, samplerate)
    except BagUnavailable as exc:
        print(f"impep-calibrate: {exc}", file=sys.stderr)
        return
    print(f"wrote the bag {path}: {c.written['ptu']} poses, {c.written['audio']} recordings",
          file=sys.stderr)


def _check_sofa(path: str, stimulus_type: str) -> Path:
    """--sofa FILE: refused before the sweep when it cannot be written."""
    import importlib.util

    from .common import check_out_file
    if stimulus_type != "sweep":
        raise UsageError(f"--sofa {path}: the responses need the sweep stimulus: add "
                         f"--stimulus sweep")
    if importlib.util.find_spec("sofar") is None:
        raise UsageError(f"--sofa {path}: writing SOFA files needs sofar: "
                         f"pip install 'impep[sofa]'")
    check_out_file(path, "--sofa")
    return Path(path)


def _quick(rig):
    from dataclasses import replace
    import math
    b = replace(rig.binaural_calibration, azimuth_count=4, azimuth_step=math.radians(20),
                elevation_count=2, repetitions=3)
    return replace(rig, binaural_calibration=b)


def run(args: argparse.Namespace) -> int:
    from impep.calibration.binaural import CalibrationUsageError, run_binaural
    from impep.calibration.journal import JournalError, JournalFull
    from impep.calibration.sofa import SofaError
    from impep.config import RigConfig, load_rig

    from .common import check_out_dir
    if args.resume:
        # a resumed sweep continues with the stimuli's seed it started with (the plan and
        # the rig are checked against the journal's): a seed given is refused, not ignored
        if args.seed is not None:
            raise UsageError("--seed cannot change a sweep being resumed (it continues with "
                             "the seed it started with): drop --seed, or start a new sweep "
                             "in another --out")
    seed = 0 if args.seed is None else args.seed
    rig = RigConfig() if args.fake else load_rig(args.config)
    if args.plan == "quick":
        if not args.fake:
            raise UsageError("--plan quick applies to --fake; set the plan in the rig file")
        rig = _quick(rig)
    if args.stimulus is not None:
        from dataclasses import replace
        rig = replace(rig, binaural_calibration=replace(rig.binaural_calibration,
                                                        stimulus_type=args.stimulus))
    sofa = _check_sofa(args.sofa, rig.binaural_calibration.stimulus_type) if args.sofa \
        else None
    from impep.drivers.registry import scheme_of
    simulated = args.fake or scheme_of(rig.devices.ptu) == scheme_of(rig.devices.audio) == "fake"
    if simulated:           # its scenario (the room, a SOFA head) refused before a journal
        from impep.fakes.sim.world import check_head, load_scenario
        check_head(load_scenario(rig.devices.scenario), rig.audio.samplerate)
    sessions = None if not args.session else [s - 1 for s in args.session]
    out = check_out_dir(args.out)
    journal = out / "journal.sqlite"
    if args.resume and not journal.is_file():
        raise UsageError(f"--resume: no journal in {out} ({journal.name}); run without "
                         f"--resume to start a sweep")
    if not args.resume and journal.exists():
        raise UsageError(f"{journal} already exists: continue it with --resume, or choose "
                         f"another --out")
    live_sessions = len(rig.binaural_calibration.distances) if sessions is None else len(sessions)
    if not simulated and live_sessions > 1 and not sys.stdin.isatty():
        raise UsageError("the plan has several distances and the loudspeaker is moved by "
                         "hand between them: run one session at a time with --session N")

    def ask(prompt: str) -> None:
        # the operator moves the loudspeaker; with one session and no terminal, just go on
        if sys.stdin.isatty():
            input(prompt + " ")

    stop = threading.Event()
    presses = {"n": 0}

    def on_signal(signum, frame):
        presses["n"] += 1
        if presses["n"] == 1:
            print("\nstopping after the measurement in flight (Ctrl-C again to abandon it)",
                  file=sys.stderr)
            stop.set()
        else:
            raise KeyboardInterrupt

    if args.bag:
        _check_bag(args.bag)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        outcome = run_binaural(rig, fake=args.fake, out=out, resume=args.resume,
                               sessions=sessions, keep_raw=args.keep_raw or bool(args.bag),
                               report=args.report, seed=seed, stop=stop,
                               ask=None if simulated else ask, sofa=sofa)
    except JournalFull as exc:      # at run time: what was journaled is kept
        raise RunFailure(str(exc)) from None
    except JournalError as exc:
        raise UsageError(str(exc)) from None
    except CalibrationUsageError as exc:
        raise UsageError(str(exc)) from None
    except SofaError as exc:
        raise UsageError(str(exc)) from None
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if args.bag and (out / "journal.sqlite").is_file():   # what was measured, kept
            _write_bag(out / "journal.sqlite", args.bag, rig.audio.samplerate)
    if outcome.table:
        print(f"wrote {outcome.table}")
        if outcome.sofa:
            print(f"wrote {outcome.sofa}")
        if outcome.localisation:
            print("\nlocalisation check (fake sources off the plan):\n"
                  + outcome.localisation["markdown"])
        return 0
    how = f"impep-calibrate binaural {'--fake' if args.fake else '--config ' + args.config} " \
          f"--out {out} --resume"
    raise RunFailure(f"{outcome.stopped or 'sweep incomplete'}; measured so far kept in "
                     f"{out / 'journal.sqlite'}; continue with: {how}")
