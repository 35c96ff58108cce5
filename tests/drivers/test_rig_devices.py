"""Every documented device key of the rig file reaches the driver, on every path that opens one.

The paths: the live loop (``open_rig``), ``impep-run --check``, ``impep-run --serve``, the live
stereo calibration and the binaural sweep. The drivers' openers are replaced by a recorder, so
the test sees exactly the options each path passes, with every key set to a value other than
its default.
"""

from __future__ import annotations

import math
import textwrap

import pytest

from impep.config import documented_keys, parse_rig
from impep.drivers import registry
from impep.drivers.rig_devices import NOT_DRIVER_OPTIONS

RIG = textwrap.dedent("""
    [devices]
    ptu = "/dev/ttyPTU"
    imu = "/dev/ttyIMU"
    audio = "FA-66"
    stereo = "dc1394://00a0f4a2b3c4d5e6,00a0f4a2b3c4d5e7"
    [ptu]
    baudrate = 19200
    timeout = 3.5
    pan_sign = -1
    tilt_sign = -1
    speed_deg_s = 45.0
    clamp = false
    [imu]
    baudrate = 57600
    rate_hz = 50.0
    stopbits = 2
    timeout = 2.5
    [cameras]
    width = 800
    height = 600
    fps = 7.5
    focal_px = 650.0
    pair_tolerance = 0.01
    [audio]
    samplerate = 48000
    block = 1024
    channels_in = [2, 3]
""")

#: (section, key) -> (device kind, driver option, the value the driver must receive)
EXPECTED = {
    ("ptu", "baudrate"): ("ptu", "baudrate", 19200),
    ("ptu", "timeout"): ("ptu", "timeout", 3.5),
    ("ptu", "pan_sign"): ("ptu", "pan_sign", -1),
    ("ptu", "tilt_sign"): ("ptu", "tilt_sign", -1),
    ("ptu", "speed_deg_s"): ("ptu", "speed", math.radians(45.0)),
    ("ptu", "clamp"): ("ptu", "clamp", False),
    ("imu", "baudrate"): ("imu", "baudrate", 57600),
    ("imu", "rate_hz"): ("imu", "rate_hz", 50.0),
    ("imu", "stopbits"): ("imu", "stopbits", 2),
    ("imu", "timeout"): ("imu", "timeout", 2.5),
    ("cameras", "width"): ("stereo", "mode", "800x600_MONO8"),
    ("cameras", "height"): ("stereo", "mode", "800x600_MONO8"),
    ("cameras", "fps"): ("stereo", "fps", 7.5),
    ("cameras", "pair_tolerance"): ("stereo", "pair_tolerance", 0.01),
    ("audio", "samplerate"): ("audio", "samplerate", 48000),
    ("audio", "block"): ("audio", "block", 1024),
    ("audio", "channels_in"): ("audio", "channels_in", (2, 3)),
}
DEVICE_SECTIONS = ("ptu", "imu", "cameras", "audio")


class _Stop(BaseException):
    """Raised by a recorded device at its first use: the test only wants the options."""


class _Recorded:
    """Stands for an opened device: closes, describes itself, and stops at anything else."""

    def __init__(self, kind: str) -> None:
        self.kind = kind

    def close(self) -> None:
        pass

    def info(self) -> dict:
        return {"recorded": self.kind}

    def __getattr__(self, name: str):
        raise _Stop(name)


@pytest.fixture
def opened(monkeypatch):
    calls: dict[str, dict] = {}

    def backend(kind, url):
        def open_(url_, **opts):
            calls[kind] = opts
            return _Recorded(kind)
        return open_

    monkeypatch.setattr(registry, "backend", backend)
    return calls


def _live(rig, tmp_path):
    from impep.bvm.live import open_rig
    open_rig(rig, fake=False)


def _check(rig, tmp_path):
    from impep.cli.run import check
    check(rig, False, None, lambda line: None)


def _serve(rig, tmp_path):
    from impep.cli.serve import open_devices
    open_devices(rig, ["ptu", "imu", "audio", "stereo"], False, None)


def _calibrate_stereo(rig, tmp_path):
    from impep.calibration.stereo import Chessboard
    from impep.cli.calibrate import _live_views
    _live_views(rig, Chessboard(9, 6, 0.04), 3, 1.0)


def _calibrate_binaural(rig, tmp_path):
    from impep.calibration.binaural import run_binaural
    run_binaural(rig, fake=False, out=tmp_path / "cal")


PATHS = {"live loop": (_live, {"ptu", "imu", "audio", "stereo"}),
         "--check": (_check, {"ptu", "imu", "audio", "stereo"}),
         "--serve": (_serve, {"ptu", "imu", "audio", "stereo"}),
         "impep-calibrate stereo": (_calibrate_stereo, {"stereo"}),
         "impep-calibrate binaural": (_calibrate_binaural, {"ptu", "audio"})}


def test_every_documented_device_key_is_accounted_for():
    documented = {tuple(k.split(".")) for k in documented_keys()
                  if k.split(".")[0] in DEVICE_SECTIONS}
    assert documented == set(EXPECTED) | set(NOT_DRIVER_OPTIONS)


@pytest.mark.parametrize("path", list(PATHS))
def test_every_device_key_reaches_the_driver(path, opened, tmp_path):
    run, kinds = PATHS[path]
    rig = parse_rig(RIG, "rig-keys.toml")
    try:
        run(rig, tmp_path)
    except _Stop:
        pass
    assert set(opened) == kinds, f"{path} opened {sorted(opened)}"
    missing = [f"{s}.{k} -> {kind}.{opt} = {want!r} (got {opened[kind].get(opt, 'nothing')!r})"
               for (s, k), (kind, opt, want) in EXPECTED.items()
               if kind in kinds and opened[kind].get(opt) != pytest.approx(want)]
    assert not missing, f"{path} dropped: " + "; ".join(missing)
