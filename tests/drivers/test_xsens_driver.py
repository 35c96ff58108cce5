"""The real Xsens driver against the wire-level emulator on a pty, both unit models."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from impep.drivers import open_imu
from impep.drivers import xsens_codec as xc
from impep.drivers.errors import DeviceClosed, DeviceRefused, DeviceTimeout
from impep.drivers.xsens import XsensDriver
from impep.drivers.xsens_codec import MID
from impep.fakes.sim.world import SimClock, World
from impep.fakes.xsens import XsensFaults, open_fake_imu


def realtime_world(rate: float = 1.0) -> World:
    return World(clock=SimClock(rate=rate))


@pytest.mark.parametrize("mode,product", [("legacy", "MTi-28A53G35"), ("mtdata2", "MTi-300")])
def test_both_modes_identify_configure_and_stream_at_rest(mode, product):
    with open_imu(f"fake://?mode={mode}") as imu:
        info = imu.info()
        assert info["mode"] == mode and info["product_code"].startswith(product)
        assert info["rate_hz"] == pytest.approx(100.0)
        assert int(info["device_id"], 16) == imu.fake.emulator.device_id
        assert info["firmware"].startswith("2.8.1" if mode == "legacy" else "1.8.2")
        samples = [imu.read() for _ in range(15)]
    acc = np.array([s.acc for s in samples])
    gyr = np.array([s.gyr for s in samples])
    # upright and still: the accelerometer feels +g along z, the gyro only bias and noise
    np.testing.assert_allclose(acc.mean(0), [0, 0, 9.80665], atol=0.1)
    assert np.abs(gyr.mean(0)).max() < math.radians(1.5)
    counters = [s.counter for s in samples]
    assert np.all(np.diff(counters) == 1)
    assert imu.stats.gaps == 0 and imu.stats.samples == 15
    t_dev = np.array([s.t_device for s in samples])
    np.testing.assert_allclose(np.diff(t_dev), 0.01, atol=1e-3)
    assert all(s.quat is not None and abs(np.linalg.norm(s.quat) - 1) < 1e-6 for s in samples)


def test_auto_falls_back_to_legacy_on_error_0x04():
    with open_imu("fake://", mode="legacy", driver_mode="auto") as imu:
        got = [m.mid for m in imu.fake.emulator.received]
        assert MID.SET_OUTPUT_CONFIGURATION in got and MID.SET_OUTPUT_MODE in got
        assert imu.info()["mode"] == "legacy"


def test_mtdata2_forced_on_a_legacy_unit_is_refused_with_the_meaning():
    with pytest.raises(DeviceRefused, match="invalid or unimplemented message"):
        open_imu("fake://", mode="legacy", driver_mode="mtdata2")


def test_mtdata2_applied_rate_is_what_the_unit_says():
    # the newer unit outputs at 400/k Hz: 120 Hz is applied as 133 Hz and the driver says so
    with open_imu("fake://?mode=mtdata2", rate_hz=120) as imu:
        assert imu.rate_hz == pytest.approx(133.0)


def test_legacy_invalid_period_refused():
    with pytest.raises(DeviceRefused, match="invalid period"):
        open_imu("fake://", mode="legacy", driver_mode="legacy", rate_hz=2.0)


def test_baud_detection_finds_the_units_rate():
    with open_imu("fake://", emulator={"baudrate": 230400}, baudrate=0, timeout=0.3) as imu:
        assert imu.info()["baudrate"] == 230400
        assert imu.read().counter is not None


def test_wrong_fixed_baud_times_out_with_a_hint():
    with pytest.raises(DeviceTimeout, match="baud rate"):
        open_imu("fake://", emulator={"baudrate": 57600}, baudrate=115200, timeout=0.3)


def test_pre_2008_unit_needs_two_stop_bits_and_gets_them():
    faults = XsensFaults(stream_at_start=True)
    with open_imu("fake://", emulator={"stopbits": 2}, faults=faults, baudrate=115200,
                  stopbits=1, timeout=0.5) as imu:
        assert imu.info()["stopbits"] == 2
        imu.read()


def test_streaming_before_configuration_with_ignored_and_late_acks():
    faults = XsensFaults(stream_at_start=True, ignore_goto_config=2, late_ack_frames=8)
    with open_imu("fake://", faults=faults) as imu:
        em = imu.fake.emulator
        n_goto = sum(m.mid == MID.GO_TO_CONFIG for m in em.received)
        assert n_goto >= 3            # resent past the two ignored ones
        assert imu.read().counter is not None


def test_delayed_config_replies_are_waited_for():
    faults = XsensFaults(ack_delay=0.15)
    with open_imu("fake://", faults=faults, timeout=1.0) as imu:
        assert imu.info()["product_code"] == "MTi-28A53G35"


def test_power_up_wakeup_is_acknowledged():
    with open_imu("fake://", emulator={"power_up_after": 0.3}, baudrate=115200) as imu:
        assert imu.wakeups == 1
        assert MID.WAKE_UP_ACK in [m.mid for m in imu.fake.emulator.received]
        imu.read()


def test_corrupted_checksums_dropped_and_counted_as_gaps():
    with open_imu("fake://") as imu:
        imu.fake.emulator.unit_faults.bad_checksum = 0.3
        samples = [imu.read() for _ in range(30)]
    assert imu.stats.dropped > 0
    span = (samples[-1].counter - samples[0].counter) & 0xFFFF
    assert imu.stats.gaps == span - (len(samples) - 1) > 0


def test_counter_wrap_and_lost_frames():
    with open_imu("fake://", emulator={"counter0": 65530}) as imu:
        imu.fake.emulator.unit_faults.lose_frame = 0.2
        samples = [imu.read() for _ in range(25)]
    assert imu.stats.wraps == 1
    span = (samples[-1].counter - samples[0].counter) & 0xFFFF
    assert imu.stats.gaps == span - 24
    t_dev = np.array([s.t_device for s in samples])
    assert np.all(np.diff(t_dev) > 0)          # device time keeps running through the wrap


@pytest.mark.parametrize("fault", ["garbage", "drop_byte", "split"])
def test_wire_faults_do_not_stop_the_stream(fault):
    with open_imu("fake://") as imu:
        f = imu.fake.emulator.faults
        if fault == "split":
            f.split = True
        else:
            setattr(f, fault, 0.3)
        samples = [imu.read(timeout=2.0) for _ in range(10)]
    assert all(np.isfinite(s.acc).all() for s in samples)
    assert all(abs(s.acc[2] - 9.8) < 0.5 for s in samples)   # no garbage parsed as data


def test_disconnect_times_out_and_error_message_raises_its_meaning():
    with open_imu("fake://") as imu:
        imu.read()
        imu.fake.emulator.send(xc.error(0x2A))
        with pytest.raises(DeviceRefused, match="buffer overflow"):
            for _ in range(20):
                imu.read()
        imu.fake.emulator.faults.disconnected = True
        time.sleep(0.05)
        imu._queue.clear()
        imu._ser.reset_input_buffer()
        with pytest.raises(DeviceTimeout, match="no data"):
            imu.read(timeout=0.2)


def test_data_overflow_at_low_baud_is_refused():
    with pytest.raises(DeviceRefused, match="data overflow"):
        open_imu("fake://", emulator={"baudrate": 9600}, baudrate=9600)


def test_close_stops_the_emulator_and_reads_after_close_fail():
    imu = open_imu("fake://")
    link = imu.fake.link
    imu.close()
    assert not link._thread.is_alive()
    with pytest.raises(DeviceClosed):
        imu.read()


def test_gyro_feels_the_ptu_pan_on_a_simulated_clock():
    world = World(clock=SimClock())           # as fast as possible: this test drives time
    with open_fake_imu(world=world, mode="mtdata2") as imu:
        clock = world.clock
        t0 = clock.now()
        world.head.pan_axis.move(t0, math.radians(40))
        samples = []
        while len(samples) < 80:
            # the unit measures every 10 ms from when it started (t0): run time to each tick
            clock.advance_to(t0 + 0.01 * (len(samples) + 1) + 1e-6)
            samples.append(imu.read(timeout=2.0))
    gyr = np.array([s.gyr for s in samples])
    t = np.array([s.t for s in samples])
    true = np.array([world.head.joint_rates(ti)[0] for ti in t])
    # pan turns about the vertical = the upright IMU's z axis
    assert true.max() > math.radians(30)
    np.testing.assert_allclose(gyr[:, 2], true, atol=math.radians(3))
    assert np.abs(gyr[:, :2]).max() < math.radians(3)


def test_tcp_transport():
    with open_imu("fake://?transport=tcp&mode=mtdata2") as imu:
        assert imu.port.startswith("socket://") and imu.read().counter is not None


def test_bad_arguments_are_refused_before_opening():
    with pytest.raises(ValueError, match="mode"):
        XsensDriver("/dev/null", mode="nmea")
    with pytest.raises(ValueError, match="stopbits"):
        XsensDriver("/dev/null", stopbits=3)
    with pytest.raises(ValueError, match="baudrate"):
        XsensDriver("/dev/null", baudrate=1234)


def test_unit_restart_while_streaming_resumes_without_a_false_gap():
    with open_imu("fake://", emulator={"counter0": 500}) as imu:
        before = [imu.read() for _ in range(5)]
        imu.fake.emulator.power_cycle(0.05)   # brown-out: WakeUp, 500 ms, then measuring
        for _ in range(100):                   # frames already on the wire come first
            if imu.wakeups:
                break
            imu.read(timeout=2.0)
        after = [imu.read(timeout=2.0) for _ in range(5)]
    assert before[0].counter == 500 and after[0].counter < 5
    assert imu.stats.extra["wakeups"] == 1 and imu.stats.gaps == 0
