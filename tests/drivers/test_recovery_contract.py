"""Every driver comes back: its port or device goes away and returns, the driver reports the
loss (:class:`DeviceLost`), re-runs its start-up and carries on, within 2 s of the return.

On the fakes the fault is the emulator's (a pty or socket that vanishes and returns, a
camera pair off the bus, an audio stream lost). Opt-in on hardware: with ``IMPEP_REPLUG=1``
and the device's variable set (``IMPEP_PTU``, ``IMPEP_IMU``, ``IMPEP_STEREO``,
``IMPEP_AUDIO``), ``pytest -m hardware tests/drivers/test_recovery_contract.py`` asks the
operator to pull the cable and plug it back, and checks the same things.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import pytest

from impep.drivers import (DeviceGone, DeviceLost, DeviceNotFound, Recovery, open_audio,
                           open_imu, open_pantilt, open_stereo)

#: the issue's goal: a device is back within this of its port returning
BACK_WITHIN_S = 2.0


@dataclass
class Rig:
    """One device under test and how to pull and restore its cable."""

    dev: Any
    use: Callable[[Any], Any]            # one ordinary call (a read, a position query)
    unplug: Callable[[], None]
    replug: Callable[[], None]
    hardware: bool = False


def _operator(kind: str, what: str) -> Callable[[], None]:
    def ask() -> None:
        print(f"\n>>> {what} the {kind} now", file=sys.stderr, flush=True)
    return ask


def _hardware(kind: str, env: str, opener, use) -> Rig:
    url = os.environ.get(env)
    if not url or not os.environ.get("IMPEP_REPLUG"):
        pytest.skip(f"set {env} and IMPEP_REPLUG=1 (an operator pulls and restores the cable)")
    dev = opener(url, max_retry=0.5)
    return Rig(dev, use, _operator(kind, "UNPLUG"), _operator(kind, "PLUG BACK"), True)


def _realtime_world(scenario: str | None = None):
    from impep.fakes.sim.world import SimClock, World
    if scenario:
        return World.from_scenario(scenario, rate=1.0)
    return World(clock=SimClock(rate=1.0))


@pytest.fixture(params=["ptu-pty", "ptu-tcp", "imu-pty", "imu-tcp", "stereo-fake",
                        "audio-fake",
                        pytest.param("ptu-hardware", marks=pytest.mark.hardware),
                        pytest.param("imu-hardware", marks=pytest.mark.hardware),
                        pytest.param("stereo-hardware", marks=pytest.mark.hardware),
                        pytest.param("audio-hardware", marks=pytest.mark.hardware)])
def rig(request):
    kind, how = request.param.split("-")
    uses = {"ptu": lambda d: d.position(), "imu": lambda d: d.read(timeout=0.5),
            "stereo": lambda d: d.grab(timeout=0.5),
            "audio": lambda d: d.read_block(1024, timeout=0.5)}
    openers = {"ptu": open_pantilt, "imu": open_imu, "stereo": open_stereo,
               "audio": open_audio}
    if how == "hardware":
        r = _hardware(kind, f"IMPEP_{kind.upper()}", openers[kind], uses[kind])
    elif kind in ("ptu", "imu"):
        opts = {"timeout": 0.5} if kind == "ptu" else {}
        if kind == "imu":
            opts["world"] = _realtime_world()
        dev = openers[kind](f"fake://?transport={how}", max_retry=0.1, **opts)
        r = Rig(dev, uses[kind], dev.fake.link.unplug, dev.fake.link.replug)
    elif kind == "stereo":
        from impep.config import CameraConfig
        dev = open_stereo("fake://", world=_realtime_world("lab"), max_retry=0.1,
                          config=CameraConfig(width=160, height=120, focal_px=175.0))
        r = Rig(dev, uses[kind], dev.unplug, dev.replug)
    else:
        dev = open_audio("fake://", world=_realtime_world(), max_retry=0.1)
        r = Rig(dev, uses[kind], dev.unplug, dev.replug)
    yield r
    r.dev.close()


def _until(what: Callable[[], bool], limit: float) -> float:
    """Poll ``what`` until true; the seconds it took (fails after ``limit``)."""
    t0 = time.monotonic()
    while not what():
        assert time.monotonic() - t0 < limit, "timed out"
        time.sleep(0.01)
    return time.monotonic() - t0


def _works(r: Rig) -> bool:
    try:
        r.use(r.dev)
        return True
    except DeviceLost:
        return False


def test_unplugged_the_device_is_lost_then_back_and_carries_on(rig):
    r = rig
    for _ in range(3):
        r.use(r.dev)
    r.unplug()
    # the loss is reported as such, within a call's timeout, never a hang
    _until(lambda: not _works(r), 60.0 if r.hardware else 3.0)
    assert r.dev.lost and r.dev.outage is not None
    with pytest.raises(DeviceLost, match="away for") as exc:
        r.use(r.dev)
    assert not isinstance(exc.value, DeviceGone) and exc.value.cause
    time.sleep(0.0 if r.hardware else 1.0)
    r.replug()
    took = _until(lambda: _works(r), 60.0 if r.hardware else 5.0)
    if not r.hardware:
        assert took < BACK_WITHIN_S
    assert not r.dev.lost
    out = r.dev.outages[-1]
    assert out.back is not None and out.away_s > 0
    for _ in range(5):                  # carries on
        r.use(r.dev)


def test_ptu_back_runs_its_start_up_again():
    ptu = open_pantilt("fake://", timeout=0.5, speed=math.radians(30), max_retry=0.05)
    try:
        emu = ptu.fake.emulator
        limits = ptu.limits
        ptu.move_to(math.radians(5), 0.0)
        n_ed = emu.commands_seen.count("ED")
        emu.speed = [500, 500]                 # (a unit reset behind the driver's back)
        ptu.fake.link.unplug()
        with pytest.raises(DeviceLost):
            ptu.position()
        ptu.fake.link.replug()
        _until(lambda: not _lost_call(ptu.position), 3.0)
        assert emu.commands_seen.count("ED") == n_ed + 1      # the start-up again
        for q in ("PN", "PX", "TN", "TX", "PU", "PA", "PS"):
            assert emu.commands_seen.count(q) >= 2
        assert ptu.limits == limits
        assert emu.speed[0] == round(math.radians(30) / ptu.resolution[0])   # speed re-set
        ptu.move_to(math.radians(-5), math.radians(2))
        assert ptu.position()[0] == pytest.approx(math.radians(-5), abs=2 * ptu.resolution[0])
    finally:
        ptu.close()


def _lost_call(call) -> bool:
    try:
        call()
        return False
    except DeviceLost:
        return True


def test_ptu_power_cycle_banner_means_restarted_and_it_comes_back():
    ptu = open_pantilt("fake://", timeout=0.5, max_retry=0.05)
    try:
        emu = ptu.fake.emulator
        emu.power_cycle(off_for=0.3)
        # silent while off (or the banner after): either way a loss, then back
        _until(lambda: _lost_call(ptu.position), 10.0)
        t = _until(lambda: not _lost_call(ptu.position), 10.0)
        assert t < BACK_WITHIN_S + emu.proto.power_init_s + 0.3
        assert emu.echo is False and emu.verbose is False     # terse, echo off again
        assert ptu.outages[-1].back is not None
    finally:
        ptu.close()


def test_ptu_banner_seen_unprompted_is_a_restart():
    ptu = open_pantilt("fake://", timeout=0.5, max_retry=0.05)
    try:
        emu = ptu.fake.emulator
        # a unit that restarted while the driver was not looking: its banner waits in the
        # line, echo and verbose feedback back on
        emu.echo, emu.verbose = True, True
        emu.say("Pan-Tilt Controller v2.14.0, (C)1991-2007 Directed Perception, Inc.")
        emu.say("Initializing...")
        time.sleep(0.05)
        with pytest.raises(DeviceLost, match="restarted"):
            ptu.position()
        assert ptu.restarts == 1
        _until(lambda: not _lost_call(ptu.position), 3.0)
        assert emu.echo is False and emu.verbose is False
    finally:
        ptu.close()


def test_ptu_unsolicited_text_is_read_past():
    ptu = open_pantilt("fake://", timeout=0.5)
    try:
        before = ptu.position()
        ptu.fake.emulator.say("Pan-Tilt Controller v2.14.0 ready")   # no mark: not a reply
        ptu.fake.emulator.say("!P")                                   # a limit hit
        time.sleep(0.05)
        assert ptu.position() == pytest.approx(before)
        assert not ptu.lost and ptu.limit_hits
    finally:
        ptu.close()


def test_imu_comes_back_already_streaming_and_is_configured_again():
    from impep.drivers.xsens_codec import MID
    imu = open_imu("fake://", world=_realtime_world(), rate_hz=50.0, max_retry=0.05)
    try:
        emu = imu.fake.emulator
        for _ in range(5):
            imu.read()
        n_cfg = sum(m.mid == MID.SET_PERIOD for m in emu.received)
        imu.fake.link.unplug()
        _until(lambda: _lost_call(lambda: imu.read(timeout=0.3)), 3.0)
        assert emu.state == "off"
        imu.fake.link.replug()
        # the unit wakes and streams by itself before the driver reconnects
        _until(lambda: emu.state == "measurement", 3.0)
        _until(lambda: not _lost_call(lambda: imu.read(timeout=0.3)), BACK_WITHIN_S)
        assert sum(m.mid == MID.SET_PERIOD for m in emu.received) > n_cfg   # configured again
        assert imu.rate_hz == pytest.approx(50.0, rel=0.02)
        assert imu.stats.extra["reconnects"] == 1
        s = [imu.read() for _ in range(10)]
        assert all(math.isfinite(x.acc[0]) for x in s)
    finally:
        imu.close()


def test_given_up_after_max_outage():
    ptu = open_pantilt("fake://", timeout=0.3, max_outage=0.3, max_retry=0.05)
    try:
        ptu.fake.link.unplug()
        with pytest.raises(DeviceLost):
            ptu.position()
        t0 = time.monotonic()
        while True:
            try:
                ptu.position()
            except DeviceGone as exc:
                assert "given up" in str(exc) and "max_outage" in str(exc)
                break
            except DeviceLost:
                assert time.monotonic() - t0 < 3.0
                time.sleep(0.02)
        ptu.fake.link.replug()
        time.sleep(0.2)
        with pytest.raises(DeviceGone):       # no more attempts once given up
            ptu.position()
    finally:
        ptu.close()


def test_recovery_policy_is_checked():
    with pytest.raises(ValueError, match="max_outage"):
        Recovery(max_outage=0)
    with pytest.raises(ValueError, match="back-off"):
        Recovery(first_retry=1.0, max_retry=0.5)
    r = Recovery(first_retry=0.05, max_retry=0.4)
    assert [r.delay(k) for k in range(5)] == [0.05, 0.1, 0.2, 0.4, 0.4]


def test_rig_keys_reach_every_driver():
    from impep.config import parse_rig
    from impep.drivers.rig_devices import device_options
    rig = parse_rig("[devices]\nmax_outage_s = 12\nretry_max_s = 0.25\n", "t.toml")
    for kind in ("ptu", "imu", "audio", "stereo"):
        opts = device_options(rig, kind, "fake://")
        assert opts["max_outage"] == 12 and opts["max_retry"] == 0.25
    ptu = open_pantilt("fake://", max_outage=12, max_retry=0.25)
    try:
        assert ptu.recovery == Recovery(max_outage=12, first_retry=0.05, max_retry=0.25)
    finally:
        ptu.close()


def test_no_such_port_at_open_is_not_a_loss():
    with pytest.raises(DeviceNotFound) as exc:
        open_pantilt("/dev/ttyNOPE")
    assert not isinstance(exc.value, DeviceLost)


def test_ptu_move_cut_by_a_power_cycle_raises_instead_of_returning():
    from impep.drivers import MoveInterrupted
    from impep.fakes.sim.world import SimClock, World
    world = World(clock=SimClock(rate=1.0))
    ptu = open_pantilt("fake://", world=world, timeout=0.5, max_retry=0.05,
                       speed=math.radians(20))
    try:
        threading_timer = __import__("threading").Timer(
            0.5, lambda: ptu.fake.emulator.power_cycle(off_for=0.3))
        threading_timer.start()
        with pytest.raises(MoveInterrupted, match="went away during the move"):
            ptu.move_to(math.radians(40), 0.0, wait=True, timeout=10.0)
        threading_timer.join()
    finally:
        ptu.close()
