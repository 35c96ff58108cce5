"""The real PTU driver against the emulator on a pty and over TCP: start-up, timing in
simulated time, and every fault the emulator can inject (recovered or a clear error, never a
hang)."""

import math
import time

import pytest

from impep.drivers import open_pantilt
from impep.drivers.errors import DeviceLost, DeviceNotFound, DeviceTimeout
from impep.fakes.motor import move_duration
from impep.fakes.ptu import PtuModel
from impep.fakes.sim.world import SimClock, World

DEG = math.pi / 180


@pytest.fixture
def world():
    return World()


@pytest.fixture
def ptu(world):
    dev = open_pantilt("fake://", world=world, timeout=0.4)
    yield dev
    dev.close()


def test_startup_drains_the_banner_and_sets_terse_echo_off(ptu):
    emu = ptu.fake.emulator
    assert emu.echo is False and emu.verbose is False and emu.limits_enabled
    assert emu.commands_seen[:4] == ["ED", "FT", "LE", "I"]
    for q in ("PR", "TR", "PN", "PX", "TN", "TX", "PL", "PU", "TL", "TU", "PA", "TA"):
        assert q in emu.commands_seen           # everything asked, nothing assumed
    assert ptu.firmware.startswith("Pan-Tilt Controller")


def test_resolution_is_queried_not_hard_coded(world):
    model = PtuModel(resolution_arcsec=92.5714, pan_max=6180, pan_min=-6180)  # eighth-step
    with open_pantilt("fake://", world=world, model=model) as ptu:
        assert ptu.resolution[0] == pytest.approx(92.5714 * math.pi / 180 / 3600)
        assert ptu.limits[0][1] == pytest.approx(6180 * ptu.resolution[0])


def test_pan_of_30_degrees_reaches_the_world_head_after_the_motor_time(ptu, world):
    emu = ptu.fake.emulator
    t0 = world.clock.now()
    ptu.move_to(30 * DEG, 0.0, wait=False)
    steps = round(30 * DEG / ptu.resolution[0])
    T = move_duration(steps, emu.speed[0], emu.accel[0])
    assert world.head.joint_angles(t0 + 0.9 * T)[0] < 29.5 * DEG
    ptu.wait()
    assert world.clock.now() == pytest.approx(t0 + T, abs=0.01)   # simulated, not wall time
    assert world.head.joint_angles()[0] == pytest.approx(steps * ptu.resolution[0])
    assert ptu.position()[0] == pytest.approx(30 * DEG, abs=ptu.resolution[0])


def test_real_time_clock_move(world):
    w = World(clock=SimClock(rate=20.0))
    with open_pantilt("fake://", world=w) as ptu:
        t0 = w.clock.now()
        ptu.move_to(10 * DEG, 0.0)
        steps = round(10 * DEG / ptu.resolution[0])
        T = move_duration(steps, 1000, 2000)
        assert w.clock.now() - t0 >= T * 0.95


def test_tcp_transport_with_banner():
    with open_pantilt("fake://?transport=tcp") as ptu:
        assert ptu.port.startswith("socket://127.0.0.1:")
        ptu.move_to(2 * DEG, 1 * DEG)
        assert ptu.position()[1] == pytest.approx(1 * DEG, abs=ptu.resolution[1])


def test_garbage_on_the_wire_is_survived(ptu):
    ptu.fake.emulator.faults.garbage = 0.2
    for k in range(10):
        ptu.move_to(k * DEG, 0.0, wait=False)
        assert ptu.position() is not None
    ptu.fake.emulator.faults.garbage = 0.0
    ptu.wait()
    assert ptu.position()[0] == pytest.approx(9 * DEG, abs=ptu.resolution[0])


def test_split_replies_are_assembled(ptu):
    ptu.fake.emulator.faults.split = True
    assert ptu.query_int("PN") == -3090
    assert ptu.query_float("PR") == pytest.approx(185.1428)


def test_a_dropped_reply_resynchronises_and_retries(ptu):
    ptu.fake.emulator.proto.drop_replies = 1
    assert ptu.query_int("PX") == 3090
    assert ptu.resyncs == 1 and ptu.retries == 1
    assert ptu.query_int("TX") == 604       # and every later answer is in step


def test_a_late_reply_does_not_shift_later_answers(ptu):
    emu = ptu.fake.emulator
    emu.proto.late_replies = 1
    emu.proto.late_by = 0.6                 # longer than the driver's 0.4 s timeout
    assert ptu.query_int("PN") == -3090     # timed out, resynchronised, asked again
    assert ptu.resyncs >= 1
    time.sleep(0.7)                         # the late answer lands now: it must be skipped
    assert ptu.query_int("TN") == -907
    assert ptu.query_int("TX") == 604


def test_stale_reply_of_the_wrong_shape_is_skipped(ptu):
    emu = ptu.fake.emulator
    emu.send(b"* 1234\r\n")                 # a query's answer nobody asked for
    ptu.move_to(1 * DEG, 0.0, wait=False)   # expects a bare "*"
    assert ptu.stale_replies >= 1
    assert ptu.query_int("PO") == round(1 * DEG / ptu.resolution[0])


def test_unsolicited_limit_hit_is_recorded_not_mistaken(ptu):
    ptu.fake.emulator.proto.limit_hit_after = 0.0
    time.sleep(0.05)
    assert ptu.query_int("PX") == 3090
    assert [a for _, a in ptu.limit_hits] == ["P"]


def test_unit_still_initialising_answers_late(world):
    from impep.fakes.ptu import FakePtu
    from impep.drivers.ptu import PtuDriver

    fake = FakePtu(world)
    fake.emulator.proto.initialising_for = 1.5
    try:
        ptu = PtuDriver(fake.url, clock=world.clock, timeout=0.5, startup_timeout=6.0)
        assert ptu.firmware
        ptu.close()
    finally:
        fake.close()


def test_silent_unit_gives_a_clear_timeout(world):
    from impep.fakes.ptu import FakePtu
    from impep.drivers.ptu import PtuDriver

    fake = FakePtu(world)
    fake.emulator.faults.disconnected = True
    try:
        with pytest.raises(DeviceTimeout) as err:
            PtuDriver(fake.url, clock=world.clock, timeout=0.3, startup_timeout=1.0)
    finally:
        fake.close()
    msg = str(err.value)
    assert fake.url in msg and "baud" in msg and "powered" in msg


def test_disconnect_mid_run_is_reported(ptu):
    # silent even to the resynchronisation's V: the unit is gone, the driver reconnects
    ptu.fake.emulator.faults.disconnected = True
    with pytest.raises(DeviceLost, match="stopped answering"):
        ptu.position()
    assert ptu.lost


def test_unplugged_port_raises_not_found(ptu):
    ptu.fake.close()                        # the pty goes away under the driver
    with pytest.raises((DeviceNotFound, DeviceTimeout)):
        ptu.position()


def test_no_such_port():
    with pytest.raises(DeviceNotFound, match="/dev/ttyNOPE"):
        open_pantilt("/dev/ttyNOPE")


def test_unknown_scheme_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown ptu URL scheme 'http'"):
        open_pantilt("http://x")


def test_halt_stops_the_head_short_of_the_target(ptu, world):
    ptu.move_to(100 * DEG, 0.0, wait=False)
    world.clock.sleep(0.3)
    ptu.halt()
    world.clock.sleep(2.0)
    pan = ptu.position()[0]
    assert 0 < pan < 90 * DEG
    assert not ptu.is_moving()


def test_sign_convention_flips_the_unit(world):
    with open_pantilt("fake://", world=world, pan_sign=-1) as ptu:
        ptu.move_to(5 * DEG, 0.0)
        assert world.head.joint_angles()[0] == pytest.approx(-5 * DEG, abs=ptu.resolution[0])
        assert ptu.position()[0] == pytest.approx(5 * DEG, abs=ptu.resolution[0])
