"""``impep-run --serve DEVICES``: the device host (see :mod:`impep.net.host`).

    impep-run --serve all --config RIG.toml          serve the rig's devices on loopback
    impep-run --serve ptu,imu --fake                 serve the simulated rig's PTU and IMU
    impep-run --serve all --config RIG.toml --listen tls/0.0.0.0:7447 \\
        --tls-ca ca.pem --tls-cert host.pem --tls-key host.key     a lab network, mTLS

Also runnable alone: ``python -m impep.cli.serve --serve all --fake --duration 30``.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any, Sequence

from .common import EXIT_FAILURE, EXIT_OK, Parser, UsageError, add_verbose, run_main

PROG = "impep-run"


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The device host's options (``--serve`` and its companions)."""
    g = parser.add_argument_group("device host (--serve)")
    g.add_argument("--serve", metavar="DEVICES",
                   help="serve these devices over Zenoh instead of running the loop: 'all' or "
                        "a comma list of ptu, imu, audio, stereo")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; default "
                        "tcp/127.0.0.1:7447, loopback only)")
    g.add_argument("--prefix", default="impep", metavar="KEY",
                   help="key prefix the devices are served under (default impep)")
    g.add_argument("--heartbeat-timeout", type=float, default=1.0, metavar="S",
                   help="halt the PTU after S seconds without the controller's heartbeat "
                        "(default 1)")
    g.add_argument("--tls-ca", metavar="PEM", help="the lab's CA certificate (the clients' certificates must chain to it)")
    g.add_argument("--tls-cert", metavar="PEM", help="this host's certificate")
    g.add_argument("--tls-key", metavar="PEM", help="this host's private key")
    g.add_argument("--zenoh-config", metavar="JSON5",
                   help="a Zenoh configuration file, applied before the options above")
    g.add_argument("--insecure", action="store_true",
                   help="allow a plain tcp/ endpoint off loopback (a closed lab network only)")


def _kinds(text: str) -> list[str]:
    from impep.drivers import KINDS

    if text.strip() == "all":
        return list(KINDS)
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise UsageError(f"--serve {text!r}: give 'all' or a comma list of "
                         f"{', '.join(KINDS)}")
    return list(dict.fromkeys(kinds))


def host_config(args: argparse.Namespace):
    """The :class:`impep.net.host.HostConfig` the options ask for."""
    import os

    from impep.net.host import HostConfig, ServeError

    tls: dict[str, Any] = {}
    for opt, key in (("tls_ca", "root_ca_certificate"), ("tls_cert", "listen_certificate"),
                     ("tls_key", "listen_private_key")):
        path = getattr(args, opt, None)
        if path:
            if not os.path.isfile(path):
                raise UsageError(f"--{opt.replace('_', '-')} {path}: no such file")
            tls[key] = path
    if tls:
        if "root_ca_certificate" not in tls or "listen_certificate" not in tls or \
                "listen_private_key" not in tls:
            raise UsageError("TLS needs all three of --tls-ca, --tls-cert and --tls-key")
        tls["enable_mtls"] = True    # a client without the lab's certificate is refused
    if args.zenoh_config and not os.path.isfile(args.zenoh_config):
        raise UsageError(f"--zenoh-config {args.zenoh_config}: no such file")
    listen = args.listen or (["tls/127.0.0.1:7447"] if tls else None)
    cfg = HostConfig(prefix=args.prefix, heartbeat_timeout=args.heartbeat_timeout, tls=tls,
                     config_file=args.zenoh_config, insecure=args.insecure)
    if listen:
        cfg.listen = list(listen)
    try:
        cfg.validate()
    except ServeError as exc:
        raise UsageError(str(exc)) from None
    return cfg


def open_devices(rig, kinds: list[str], fake: bool, scenario: str | None) -> dict[str, Any]:
    """Open ``kinds`` with their usual drivers (the simulated rig in real time when
    ``fake``). Closes what it opened if one fails."""
    import impep.drivers as drivers
    from impep.drivers.rig_devices import device_url, open_from_rig

    urls = {kind: "fake://" if fake else device_url(rig, kind) for kind in kinds}
    if any(drivers.scheme_of(u) == "zenoh" for u in urls.values()):
        raise UsageError("a served device cannot itself be zenoh:// (set the host's rig file "
                         "to the local ports)")
    world = None
    if any(drivers.scheme_of(u) == "fake" for u in urls.values()):
        from .run import _world
        world = _world(rig, scenario)
    opened: dict[str, Any] = {}
    try:
        for kind in drivers.KINDS:
            if kind in kinds:
                # the served pair renders on its own clock: the host does not drive it
                extra = {"advance_clock": False} if kind == "stereo" and world else {}
                opened[kind] = open_from_rig(rig, kind, url=urls[kind], world=world, **extra)
    except BaseException:
        for dev in opened.values():
            dev.close()
        raise
    return opened


def serve(rig, args: argparse.Namespace) -> int:
    """Open the devices ``args.serve`` names and serve them until Ctrl-C / SIGTERM or
    ``args.duration`` wall seconds. Returns the exit code."""
    import signal

    from impep.net.host import DeviceHost

    kinds = _kinds(args.serve)
    duration = getattr(args, "duration", None)
    if duration is not None and not duration > 0:
        raise UsageError(f"--duration {duration}: give a number of seconds > 0")
    cfg = host_config(args)
    devices = open_devices(rig, kinds, bool(getattr(args, "fake", False)),
                           getattr(args, "scenario", None))
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    # Ctrl-C and SIGTERM stop serving (signals reach only the main thread: elsewhere the
    # caller stops it with --duration)
    old = ({s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
           if threading.current_thread() is threading.main_thread() else {})
    host = DeviceHost(devices, cfg, audio_block=rig.audio.block)
    try:
        host.start()
        print(f"{PROG}: serving {', '.join(kinds)} on {', '.join(cfg.listen)} under "
              f"{cfg.prefix}/ (PTU watchdog {cfg.heartbeat_timeout:g} s)", file=sys.stderr,
              flush=True)
        end = math.inf if duration is None else time.monotonic() + duration
        while not stop.wait(min(0.5, max(end - time.monotonic(), 0.0))):
            if time.monotonic() >= end:
                break
        failed = host.failed()
    finally:
        host.close()
        for dev in devices.values():
            try:
                dev.close()
            except Exception:
                pass
        for s, h in old.items():
            signal.signal(s, h)
    if failed:
        print(f"{PROG}: served devices failed: "
              + "; ".join(f"{k}: {v}" for k, v in failed.items()), file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Serve the head's devices over Zenoh.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--fake", action="store_true", help="serve the simulated rig")
    src.add_argument("--config", metavar="RIG.toml", help="rig file naming the devices")
    p.add_argument("--scenario", metavar="NAME", help="scenario of the simulated rig")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop serving after S wall seconds (default: until Ctrl-C)")
    add_serve_arguments(p)
    add_verbose(p)
    return p


def body(args: argparse.Namespace) -> int:
    from impep.config import RigConfig, load_rig

    if not args.serve:
        raise UsageError("give --serve DEVICES ('all' or ptu,imu,audio,stereo)")
    if not args.fake and not args.config:
        raise UsageError("give --fake (the simulated rig) or --config RIG.toml")
    rig = load_rig(args.config) if args.config else RigConfig()
    return serve(rig, args)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(PROG, body, build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
