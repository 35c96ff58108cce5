"""Several clients, one head: one controller of the served PTU at a time (the others read),
and no move ever ends short without an error — a controller killed, a halt from another
client, the host's watchdog halting a frozen controller. Host and clients are processes."""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import pytest

from impep.drivers import open_pantilt
from impep.drivers.errors import DeviceRefused, DeviceTimeout, MoveInterrupted

from .conftest import child, wait_text


def url(port: int, kind: str = "ptu") -> str:
    return f"zenoh://127.0.0.1:{port}/{kind}"


def _slow_long_move(port: int, then: str = "time.sleep(60)") -> str:
    """A child client that controls the PTU: a slow move towards the far pan limit."""
    return f"""
import math, time
from impep.drivers import open_pantilt
p = open_pantilt({url(port)!r}, timeout=3.0)
p.set_speed(math.radians(10), math.radians(10))
p.move_to(p.limits[0][0], 0.0, wait=False)
print('moving', flush=True)
{then}
"""


def test_one_controller_at_a_time_the_others_read(start_host):
    _host, port = start_host(kinds="ptu")
    a = open_pantilt(url(port), timeout=3.0)
    b = open_pantilt(url(port), timeout=3.0)
    try:
        a.move_to(math.radians(3), 0.0, wait=True, timeout=10)
        with pytest.raises(DeviceRefused, match="controlled by client .* may read"):
            b.move_to(math.radians(-3), 0.0, wait=False)
        with pytest.raises(DeviceRefused, match="controlled by client"):
            b.set_speed(0.5, 0.5)
        assert b.position()[0] == pytest.approx(math.radians(3), abs=math.radians(0.2))
        assert not b.is_moving()
        a.close()                        # a clean release: the control is free
        b.move_to(math.radians(-3), 0.0, wait=True, timeout=10)
        assert b.position()[0] == pytest.approx(math.radians(-3), abs=math.radians(0.2))
    finally:
        a.close()
        b.close()


def test_controller_killed_mid_move_the_other_raises_then_takes_over(start_host, tmp_path):
    _host, port = start_host("--heartbeat-timeout", "0.5", kinds="ptu")
    proc, log = child(_slow_long_move(port), tmp_path, "controller")
    other = open_pantilt(url(port), timeout=3.0)
    try:
        wait_text(log, "moving", 30, proc)
        t0 = time.monotonic()
        with pytest.raises(DeviceRefused, match="controlled by client"):
            other.move_to(math.radians(5), 0.0, wait=True, timeout=5.0)
        assert time.monotonic() - t0 < 5.0          # within its timeout, never silent
        proc.kill()
        proc.wait(timeout=5)
        # the watchdog halts the dead controller's move and frees the control
        end = time.monotonic() + 10
        while True:
            try:
                other.move_to(math.radians(5), 0.0, wait=False)
                break
            except DeviceRefused:
                assert time.monotonic() < end, "the control was never freed"
                time.sleep(0.1)
        other.set_speed(math.radians(60), math.radians(60))
        other.move_to(math.radians(5), 0.0, wait=True, timeout=20.0)
        assert other.position()[0] == pytest.approx(math.radians(5), abs=math.radians(0.2))
    finally:
        other.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


def test_a_halt_from_another_client_never_ends_a_move_silently(start_host, tmp_path):
    _host, port = start_host(kinds="ptu")
    mover = open_pantilt(url(port), timeout=3.0)
    try:
        mover.set_speed(math.radians(10), math.radians(10))
        result: dict = {}

        def move() -> None:
            t0 = time.monotonic()
            try:
                mover.move_to(mover.limits[0][0], 0.0, wait=True, timeout=40.0)
                result["returned"] = mover.position()
            except Exception as exc:   # the outcome is checked below
                result["error"] = exc
            result["took"] = time.monotonic() - t0

        th = threading.Thread(target=move)
        th.start()
        time.sleep(1.0)
        halter, log = child(f"""
from impep.drivers import open_pantilt
p = open_pantilt({url(port)!r}, timeout=3.0)
p.halt()
print('halted', flush=True)
p.close()
""", tmp_path, "halter")
        wait_text(log, "halted", 30, halter)
        halter.wait(timeout=10)
        th.join(timeout=45)
        assert not th.is_alive()
        assert "returned" not in result, f"a short move returned silently: {result}"
        err = result["error"]
        assert isinstance(err, MoveInterrupted), repr(err)
        assert "cut short" in str(err) and "halted the PTU" in str(err)
        assert result["took"] < 40.0
    finally:
        mover.close()


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP/SIGCONT")
def test_watchdog_halt_of_a_frozen_controller_raises_in_its_move(start_host, tmp_path):
    _host, port = start_host("--heartbeat-timeout", "0.5", kinds="ptu")
    code = f"""
import math, time
from impep.drivers import open_pantilt
p = open_pantilt({url(port)!r}, timeout=3.0)
p.set_speed(math.radians(10), math.radians(10))
print('moving', flush=True)
try:
    p.move_to(p.limits[0][0], 0.0, wait=True, timeout=40.0)
    print('RETURNED at', p.position(), flush=True)
except Exception as exc:
    print('RAISED', type(exc).__name__, exc, flush=True)
p.close()
"""
    proc, log = child(code, tmp_path, "frozen")
    watcher = open_pantilt(url(port), timeout=3.0)   # a second client, reading only
    try:
        wait_text(log, "moving", 30, proc)
        end = time.monotonic() + 10
        while not watcher.is_moving():
            assert time.monotonic() < end, "the PTU never started moving"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGSTOP)       # frozen: no heartbeat, no command
        time.sleep(1.5)
        assert not watcher.is_moving()          # the host's watchdog halted the head
        os.kill(proc.pid, signal.SIGCONT)
        text = wait_text(log, "RAISED", 20, proc)
        assert "RETURNED" not in text
        assert "MoveInterrupted" in text and "watchdog" in text
        proc.wait(timeout=10)
    finally:
        watcher.close()
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait(timeout=5)


def test_clients_come_back_when_the_host_restarts(start_host):
    from impep.drivers import open_imu
    from impep.drivers.errors import DeviceLost

    host, port = start_host(kinds="ptu,imu")
    ptu = open_pantilt(url(port), timeout=2.0, max_retry=0.1)
    imu = open_imu(url(port, "imu"), timeout=2.0, max_retry=0.1)
    try:
        ptu.move_to(math.radians(2), 0.0, wait=True, timeout=10)
        imu.read()
        host.kill()
        end = time.monotonic() + 15
        for call in (ptu.position, lambda: imu.read(timeout=0.5)):
            while True:
                try:
                    call()
                except DeviceLost as exc:
                    assert "fell silent" in str(exc) or "did not answer" in str(exc) or \
                        "away" in str(exc)
                    break
                except Exception as exc:   # only a loss while the host is away
                    raise AssertionError(f"not a loss: {exc!r}") from exc
                assert time.monotonic() < end, "the host's death was never noticed"
                time.sleep(0.05)
        assert ptu.lost
        start_host(kinds="ptu,imu", port=port)          # back on the same endpoint
        t0 = time.monotonic()
        for call in (ptu.position, lambda: imu.read(timeout=0.5)):
            while True:
                try:
                    call()
                    break
                except (DeviceLost, DeviceTimeout):   # (back, its first data on the way)
                    assert time.monotonic() - t0 < 10.0, "never came back"
                    time.sleep(0.05)
        assert time.monotonic() - t0 < 2.0 + 1.0      # (the host was already serving)
        # the PTU client kept its id: it can command the new host's head at once
        ptu.move_to(math.radians(-2), 0.0, wait=True, timeout=10)
        assert ptu.position()[0] == pytest.approx(math.radians(-2), abs=math.radians(0.2))
        assert not ptu.lost and ptu.outages[-1].back is not None
    finally:
        ptu.close()
        imu.close()
