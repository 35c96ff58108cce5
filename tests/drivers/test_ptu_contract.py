"""One contract for every PanTilt: the fake on a pty, the fake over TCP, and — opt-in — a real
unit (``IMPEP_PTU=/dev/ttyUSB0 pytest -m hardware tests/drivers/test_ptu_contract.py``).

Moves are small so that a real unit finishes them in a second or two.
"""

import math
import os

import pytest

from impep.drivers import open_pantilt
from impep.drivers.errors import DeviceClosed, DeviceRefused, LimitError

DEG = math.pi / 180


@pytest.fixture(params=["fake-pty", "fake-tcp",
                        pytest.param("hardware", marks=pytest.mark.hardware)])
def ptu(request):
    if request.param == "hardware":
        url = os.environ.get("IMPEP_PTU")
        if not url:
            pytest.skip("set IMPEP_PTU to the unit's port or socket:// URL")
        dev = open_pantilt(url)
    else:
        transport = request.param.split("-")[1]
        dev = open_pantilt(f"fake://?transport={transport}")
    yield dev
    try:
        if not dev.closed:
            dev.move_to(0.0, 0.0, wait=True)
    finally:
        dev.close()


def one_step(ptu):
    return max(ptu.resolution) * 1.01


def test_limits_and_resolution_are_sane(ptu):
    (p0, p1), (t0, t1) = ptu.limits
    assert p0 < 0 < p1 and t0 < 0 < t1
    assert all(0 < r < 1 * DEG for r in ptu.resolution)
    (plo, phi), (tlo, thi) = ptu.speed_limits
    assert 0 < plo < phi and 0 < tlo < thi
    info = ptu.info()
    assert info["firmware"]


def test_move_and_read_back(ptu):
    ptu.move_to(5 * DEG, -3 * DEG)
    pan, tilt = ptu.position()
    assert abs(pan - 5 * DEG) <= one_step(ptu)
    assert abs(tilt + 3 * DEG) <= one_step(ptu)
    assert not ptu.is_moving()


def test_clamped_at_the_limits_never_sent_beyond(ptu):
    (p0, p1), _ = ptu.limits
    sent_pan, _ = ptu.move_to(p1 + 0.5, 0.0, wait=False)
    assert sent_pan == pytest.approx(p1, abs=one_step(ptu))
    ptu.halt()


def test_refused_at_the_limits_when_asked(ptu):
    (p0, p1), _ = ptu.limits
    before = ptu.position()
    with pytest.raises(LimitError, match="outside the unit's limits"):
        ptu.move_to(p1 + 0.5, 0.0, clamp=False)
    assert ptu.position() == pytest.approx(before, abs=one_step(ptu))


def test_non_blocking_move_then_wait(ptu):
    ptu.move_to(-4 * DEG, 0.0, wait=False)
    ptu.wait()
    assert ptu.position()[0] == pytest.approx(-4 * DEG, abs=one_step(ptu))


def test_speed_set_and_refused(ptu):
    (plo, phi), (tlo, thi) = ptu.speed_limits
    ptu.set_speed(plo * 2, tlo * 2)
    with pytest.raises(LimitError, match="speed"):
        ptu.set_speed(phi * 2, tlo * 2)
    ptu.set_speed(phi / 2, thi / 2)


def test_unit_refusal_carries_its_words(ptu):
    (plo, phi), _ = ptu.speed_limits
    too_fast = int(phi / ptu.resolution[0]) + 100
    with pytest.raises(DeviceRefused) as err:
        ptu.command("PS", too_fast)
    assert "speed" in err.value.reply.lower()


def test_close_is_final(ptu):
    ptu.close()
    ptu.close()   # twice is fine
    with pytest.raises(DeviceClosed):
        ptu.position()
