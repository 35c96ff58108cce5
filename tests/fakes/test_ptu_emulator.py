"""The fake PTU speaks the unit's protocol: raw exchanges over the pty, no driver."""

import time

import pytest
import serial

from impep.fakes.ptu import FakePtu
from impep.fakes.sim.world import World


@pytest.fixture
def raw():
    fake = FakePtu(World())
    port = serial.serial_for_url(fake.url, timeout=0.05)
    buf = bytearray()

    def talk(cmd: str, wait: float = 0.3, quiet: float = 0.08) -> list[str]:
        # read until the answer is complete: a line end, then a short silence
        port.write(cmd.encode())
        end = time.monotonic() + wait
        last = time.monotonic()
        while time.monotonic() < end:
            chunk = port.read(256)
            if chunk:
                buf.extend(chunk)
                last = time.monotonic()
            elif buf.endswith(b"\n") and time.monotonic() - last > quiet:
                break
        lines = [x.strip() for x in buf.decode().replace("\r", "\n").split("\n") if x.strip()]
        buf.clear()
        return lines

    talk("", 0.3)   # the banner
    yield talk, fake
    port.close()
    fake.close()


def test_banner_then_echo_on_verbose_exchanges(raw):
    talk, fake = raw
    assert talk("PP-500 ") == ["PP-500 *"]
    assert talk("A ", 2.0) == ["A *"]
    assert talk("PO ") == ["PO * Desired Pan position is -500"]
    assert talk("PP ") == ["PP * Current Pan position is -500"]
    assert talk("PR ") == ["PR * 185.1428 seconds arc per Pan position"]
    assert talk("PN ") == ["PN * Minimum Pan position is -3090"]
    assert talk("PP3200 ") == ["PP3200 ! Maximum allowable Pan position is 3090"]
    assert talk("PU ") == ["PU * Maximum Pan speed is 2902 positions/sec"]
    assert talk("PS3300 ") == ["PS3300 ! Pan speed cannot exceed 2902 positions/sec"]
    assert talk("PL20 ") == ["PL20 ! Motor speed cannot be less than 31 pos/sec"]
    assert talk("QQ ") == ["QQ ! Illegal Command Entered"]
    assert talk("CV ") == ["CV ! Illegal Command Entered"]    # velocity mode: not emulated


def test_echo_off_terse(raw):
    talk, _ = raw
    assert talk("ED ") == ["*"]
    assert talk("FT ") == ["*"]
    assert talk("TN ") == ["* -907"]
    assert talk("TX ") == ["* 604"]
    assert talk("TP-2000 ") == ["! Minimum allowable Tilt position is -907"]


def test_banner_arrives_on_connect():
    # over TCP the banner is sent when the client connects (on a pty it may come before the
    # driver opens the port, and pyserial flushes input on open, as with a real unit)
    fake = FakePtu(World(), transport="tcp")
    port = serial.serial_for_url(fake.url, timeout=0.3)
    text = port.read(400).decode()
    assert text.rstrip().endswith("Initializing...")
    port.close()
    fake.close()


def test_limits_disabled_drive_into_the_stop_and_report_it(raw):
    talk, fake = raw
    talk("ED ")
    talk("FT ")
    assert talk("LD ") == ["*"]
    assert talk("PP3300 ") == ["*"]
    assert talk("A ", 3.0) == ["!P", "*"]       # the hit comes when the axis gets there
    talk("LE ")


def test_slaved_mode_waits_for_await(raw):
    talk, fake = raw
    talk("ED ")
    talk("S ")
    talk("PP300 ")
    assert fake.world.head.pan_axis.target == 0.0      # nothing moves yet
    assert talk("A ", 2.0) == ["*"]
    assert talk("PP ") == ["* Current Pan position is 300"]


def test_power_cycle_silent_then_banner_and_power_up_settings(raw):
    talk, fake = raw
    assert talk("ED ") == ["*"]
    assert talk("FT ") == ["*"]
    fake.emulator.proto.power_init_s = 1.5
    fake.emulator.power_cycle(off_for=0.3)
    assert talk("PP ", wait=0.2) == []                # off: nothing answers
    time.sleep(0.3)
    banner = talk("", wait=0.4)
    assert banner[0].startswith("Pan-Tilt Controller") and banner[-1] == "Initializing..."
    assert talk("PP ", wait=0.2) == []                # initialising: commands ignored
    time.sleep(fake.emulator.proto.power_init_s)
    # echo and verbose feedback back on: the power-up settings
    assert talk("PP ") == ["PP * Current Pan position is 0"]
    assert fake.emulator.power_cycles == 1


def test_unsolicited_text_arrives_unasked(raw):
    talk, fake = raw
    fake.emulator.say("!T")
    assert talk("", wait=0.2) == ["!T"]


def test_unplug_removes_the_port_and_replug_brings_it_back_at_the_same_path():
    import os

    fake = FakePtu(World())
    try:
        path = fake.url
        port = serial.serial_for_url(path, timeout=0.05)
        time.sleep(0.2)
        port.read(512)                                # the banner
        fake.link.unplug()
        assert not os.path.exists(path)               # as /dev/ttyUSB0 vanishes
        with pytest.raises((serial.SerialException, OSError)):
            port.write(b"PP ")
            port.read(16)
        with pytest.raises((serial.SerialException, OSError)):
            serial.serial_for_url(path, timeout=0.05)
        port.close()
        fake.link.replug()
        assert os.path.exists(path)
        port = serial.serial_for_url(path, timeout=0.05)
        port.write(b"PP ")
        time.sleep(0.2)
        # the unit kept its power and its settings (echo on, verbose): no banner again
        assert b"Current Pan position" in port.read(256)
        port.close()
    finally:
        fake.close()


def test_tcp_unplug_closes_the_connection_and_listens_again_on_the_same_port():
    import socket

    fake = FakePtu(World(), transport="tcp")
    try:
        port_no = fake.link.port
        s = socket.create_connection(("127.0.0.1", port_no), timeout=1)
        time.sleep(0.1)
        fake.link.unplug()
        s.settimeout(1)
        data = b""
        try:
            while True:
                chunk = s.recv(256)
                if not chunk:
                    break
                data += chunk
        except OSError:
            pass
        s.close()
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port_no), timeout=0.5)
        fake.link.replug()
        assert fake.link.port == port_no
        s = socket.create_connection(("127.0.0.1", port_no), timeout=1)
        s.sendall(b"V ")
        s.settimeout(1)
        time.sleep(0.2)
        assert b"Pan-Tilt Controller" in s.recv(512)
        s.close()
    finally:
        fake.close()


def test_outage_plan_on_the_world_clock():
    from impep.fakes.sim.world import SimClock

    world = World(clock=SimClock(rate=float("inf")))
    fake = FakePtu(world)
    try:
        fake.link.plan_outages([(1.0, 2.0)])
        time.sleep(0.1)
        assert fake.link.plugged
        world.clock.advance_to(1.5)
        deadline = time.monotonic() + 2
        while fake.link.plugged and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not fake.link.plugged
        world.clock.advance_to(2.0)
        deadline = time.monotonic() + 2
        while not fake.link.plugged and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fake.link.plugged and fake.link.unplugs == 1
    finally:
        fake.close()
