"""``impep-run``: the rig's live tool.

    impep-run --check --fake                 open every simulated device, say what it is
    impep-run --check --config RIG.toml      the same on the devices the rig file names
    impep-run --example-config > rig.toml    the documented rig file to start from
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from typing import Any, Callable, Sequence

from .common import EXIT_FAILURE, EXIT_OK, Parser, UsageError, add_verbose, run_main

PROG = "impep-run"

# (kind, rig.devices attribute, opener name in impep.drivers.base, label)
DEVICES = (("ptu", "ptu", "open_pantilt", "pan-tilt"),
           ("imu", "imu", "open_imu", "inertial"),
           ("audio", "audio", "open_audio", "audio"),
           ("stereo", "stereo", "open_stereo", "stereo"))


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run the IMPEP head: check the devices of a rig.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--fake", action="store_true", help="use the simulated rig")
    src.add_argument("--config", metavar="RIG.toml", help="rig file naming the devices")
    p.add_argument("--scenario", metavar="NAME",
                   help="scenario of the simulated rig (with --fake); default from the rig file")
    p.add_argument("--check", action="store_true",
                   help="open each configured device, print what it is, close it")
    p.add_argument("--example-config", action="store_true",
                   help="print the documented example rig file and exit")
    add_verbose(p)
    return p


def _load(args: argparse.Namespace):
    from impep.config import RigConfig, load_rig

    if args.config:
        return load_rig(args.config)
    return RigConfig()


def _describe(info: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in info.items())


def _backend_present(kind: str, url: str) -> bool:
    from impep.drivers import base

    table = base._BACKENDS[kind]
    scheme = base.scheme_of(url)
    target = table.get(scheme)
    if target is None:
        return True   # let the opener raise its clear "unknown scheme" error
    return importlib.util.find_spec(target.split(":")[0]) is not None


def check(rig, fake: bool, scenario: str | None, out: Callable[[str], None]) -> int:
    """Open, describe and close each device. Returns the exit code."""
    from impep.drivers import base

    world = None
    urls = {kind: "fake://" if fake else getattr(rig.devices, attr)
            for kind, attr, _, _ in DEVICES}
    if any(base.scheme_of(u) == "fake" for u in urls.values()):
        # one world for every fake, so they behave as one rig
        from impep.fakes.world import World
        # real time: streaming fakes pace themselves on the clock
        world = World.from_scenario(scenario or rig.devices.scenario, rate=1.0,
                                    geometry=rig.head_geometry())
    failures = 0
    for kind, attr, opener, label in DEVICES:
        url = urls[kind]
        if not _backend_present(kind, url):
            out(f"{label:9s} skipped  {url}: no {kind} backend in this version of impep")
            continue
        opts: dict[str, Any] = {"world": world} if base.scheme_of(url) == "fake" else {}
        opts.update(_device_options(rig, kind, base.scheme_of(url) == "fake"))
        try:
            dev = getattr(base, opener)(url, **opts)
        except base.DeviceError as exc:
            failures += 1
            out(f"{label:9s} FAILED   {exc}")
            continue
        try:
            out(f"{label:9s} ok       {_describe(dev.info())}")
        except base.DeviceError as exc:
            failures += 1
            out(f"{label:9s} FAILED   {exc}")
        finally:
            dev.close()
    return EXIT_FAILURE if failures else EXIT_OK


def _device_options(rig, kind: str, fake: bool) -> dict[str, Any]:
    """Driver options from the rig file (the fake takes the same ones)."""
    if kind == "ptu":
        return {"baudrate": rig.ptu.baudrate, "timeout": rig.ptu.timeout,
                "pan_sign": rig.ptu.pan_sign, "tilt_sign": rig.ptu.tilt_sign}
    return {}


def body(args: argparse.Namespace) -> int:
    if args.example_config:
        from impep.config import example_rig_text
        sys.stdout.write(example_rig_text())
        return EXIT_OK
    rig = _load(args)
    if args.scenario and not args.fake:
        raise UsageError("--scenario applies to the simulated rig: add --fake")
    if args.check:
        return check(rig, args.fake, args.scenario, print)
    raise UsageError("nothing to do: give --check (the live loop is not part of this version)")


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(PROG, body, build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
