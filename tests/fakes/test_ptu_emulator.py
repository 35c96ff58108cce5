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
