"""``impep-calibrate``: the rig's calibration tools, one subcommand each.

    impep-calibrate stereo --fake | --config RIG.toml --out DIR [--views N] [-v]

Each subcommand is registered in :data:`SUBCOMMANDS` by a function that adds its subparser
and returns the body to run (``add_stereo`` below); adding a tool is adding one such function.
Exit codes (docs/design.md): 0 done, 1 failed at run time (nothing usable collected: no file is
written), 2 bad usage or bad configuration.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from .calibrate_binaural import add_binaural
from .common import Body, Parser, RunFailure, UsageError, add_verbose, run_main



# --------------------------------------------------------------------------------------------
# stereo


def add_stereo(sub: argparse._SubParsersAction) -> Body:
    p = sub.add_parser(
        "stereo", help="calibrate the stereo pair and measure sigma_min",
        description="Collect views of the chessboard, calibrate both cameras and the pair "
                    "(OpenCV), rectify, report the RMS reprojection error per view, measure "
                    "sigma_min (the smallest depth error of the rig) and write DIR/stereo.yaml "
                    "(OpenCV FileStorage) and DIR/left.yaml, DIR/right.yaml (ROS camera_info).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fake", action="store_true",
                     help="the simulated rig: the board at a scripted set of poses")
    src.add_argument("--config", metavar="RIG.toml", help="the rig file (devices.stereo, "
                     "[stereo_calibration]); live: move the board until enough views are taken")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the files")
    p.add_argument("--views", type=int, metavar="N",
                   help="views to take (default: stereo_calibration.views of the rig)")
    p.add_argument("--timeout", type=float, default=300.0, metavar="S",
                   help="live: give up after S seconds (default 300)")
    p.add_argument("--seed", type=int, default=0, help="fake: seed of the pose script")
    add_verbose(p, sub=True)
    return run_stereo


def _fake_views(rig, board, n_views: int, seed: int):
    """The fake: the board at ``n_views`` scripted poses before the simulated head."""
    from impep.calibration.stereo import detect_view
    from impep.fakes.sim.camera_render import (StereoRenderer, calibration_poses, render_calibration_views)
    from impep.fakes.sim.world import World, load_scenario
    world = World(load_scenario("empty"), geometry=rig.head_geometry(), seed=seed)
    renderer = StereoRenderer(world, rig.cameras)
    poses = calibration_poses(renderer, board, n_views, seed=seed)
    views = []
    for k, pair, T_C1_B in render_calibration_views(renderer, board, poses):
        view = detect_view(pair.left.image, pair.right.image, board, k, T_C1_B)
        if view is None:
            print(f"view {k}: board not found in both images, skipped", file=sys.stderr)
        else:
            views.append(view)
    truth = (f"renderer: focal {rig.cameras.focal_px:.2f} px, baseline "
             f"{world.head.geometry.baseline * 1000:.2f} mm")
    return views, len(poses), truth, (rig.cameras.focal_px, world.head.geometry.baseline)


def _live_views(rig, board, n_views: int, timeout: float):
    import math

    import impep.drivers as drivers
    from impep.calibration.stereo import collect_live_views
    from impep.drivers.rig_devices import open_from_rig
    world = None
    if drivers.scheme_of(rig.devices.stereo) == "fake":   # the simulated rig of the scenario
        from impep.fakes.sim.world import World
        world = World.for_rig(rig, rate=math.inf)
    camera = open_from_rig(rig, "stereo", world=world)
    try:
        print(f"move the {board.cols}x{board.rows} board in front of both cameras; "
              f"{n_views} views to take", file=sys.stderr)
        views = collect_live_views(camera, board, n_views, timeout=timeout,
                                   feedback=lambda line: print(line, file=sys.stderr))
    finally:
        camera.close()
    return views, max(len(views), n_views)


def run_stereo(args: argparse.Namespace) -> int:
    from impep.calibration.stereo import CalibrationError, Chessboard, calibrate
    from impep.config import RigConfig, load_rig
    rig = RigConfig() if args.fake else load_rig(args.config)
    sc = rig.stereo_calibration
    n_views = sc.views if args.views is None else args.views
    if n_views < 3:
        raise UsageError(f"--views {n_views}: need at least 3 views")
    if not args.timeout > 0:
        raise UsageError(f"--timeout {args.timeout}: give a number of seconds > 0")
    from .common import check_out_dir
    out = check_out_dir(args.out)
    board = Chessboard(sc.board_cols, sc.board_rows, sc.square)
    truth = None
    try:
        if args.fake:
            views, taken, truth_line, truth = _fake_views(rig, board, n_views, args.seed)
        else:
            views, taken = _live_views(rig, board, n_views, args.timeout)
        cal = calibrate(views, board, (rig.cameras.width, rig.cameras.height),
                        min_views=min(6, n_views), sigma_min_range_m=rig.bvm.rho_min,
                        views_taken=taken)
    except CalibrationError as exc:
        raise RunFailure(f"{exc}; no file written") from None
    print(cal.report())
    if truth is not None:
        f_true, b_true = truth
        print(f"\n{truth_line}; recovered focal {cal.focal_px:.2f} px "
              f"({100 * (cal.focal_px / f_true - 1):+.3f}%), baseline "
              f"{cal.baseline_m * 1000:.2f} mm ({100 * (cal.baseline_m / b_true - 1):+.3f}%)")
    for path in cal.save(out):
        print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------------------------

#: subcommand name -> function adding its subparser and returning its body
SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], Body]] = {
    "stereo": add_stereo,
    "binaural": add_binaural,
}


def build_parser() -> tuple[Parser, dict[str, Body]]:
    parser = Parser(prog="impep-calibrate", description="Calibrate the IMPEP rig.")
    add_verbose(parser)      # before or after the subcommand
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=Parser)
    bodies = {name: add(sub) for name, add in SUBCOMMANDS.items()}
    return parser, bodies


def main(argv: Sequence[str] | None = None) -> int:
    parser, bodies = build_parser()
    return run_main("impep-calibrate", lambda args: bodies[args.command](args), parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
