"""The Xsens MTi's side of the wire, on a pseudo-terminal, measuring the simulated world.

Two models: ``"legacy"`` — an MTi of the paper's era (MT0100P: SetOutputMode/Settings/Period,
MTData 0x32, 3-byte firmware revision, Error 0x04 for the newer SetOutputConfiguration) — and
``"mtdata2"`` — a newer unit (MTi 100 series: SetOutputConfiguration, MTData2 0x36, 11-byte
firmware revision, Error 0x04 for the legacy output messages).

What it measures (:class:`ImuModel`), in the sensor frame {I} of the head
(:mod:`impep.geometry`: x forward, y left, z up when upright):

- gyro = ω of the head in {I} + bias + white noise;
- accelerometer = specific force Θᵀ(a − g) (the paper's F = Θ⁻¹(G − A) with the sign a MEMS
  accelerometer reports: +g up at rest) + noise; a includes the lever arm of the IMU;
- magnetometer = the earth field (unit norm, dip 45°, north along {W}'s forward Z) in {I};
- orientation = the unit's own estimate, here the true Θ in the unit's global frame
  (x north = {W} Z, y west = {W} X, z up = {W} Y for legacy and NWU; ENU/NED on request).

Serial line model. A pty carries bytes at any speed, so the unit compares its own baud rate
and stop bits with what the driver set on the slave (``PtyLink.line_settings``, termios):
at a different baud every byte in either direction turns into garbage (framing errors); a
pre-2008 unit that needs 2 stop bits cannot parse commands sent with 1 (the next start bit
falls where it expects the second stop bit) although the host still reads its output fine.
The output must fit the line: at GoToMeasurement an output that needs more bits per second
than the baud rate gives Error 0x29 (data overflow), as the real unit does.

Timing. Frames are stamped and paced on the world's clock with ``clock.wait_until`` (a
follower: with a clock running as fast as possible it emits when a controller advances time).
The WakeUp window (500 ms) and late acks are wall-clock behaviour of the serial line.

Faults (:class:`XsensFaults`, on top of the wire faults of :class:`WireFaults`): corrupted
checksums, frames lost (sample-counter gaps), acks sent late behind data frames, GoToConfig
ignored while streaming, streaming before configuration, power-up with WakeUp, a disconnect
(``faults.disconnected``).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from impep.drivers import xsens_codec as xc
from impep.drivers.xsens_codec import MID, DataId, MTData, OutputMode, OutputSettings
from impep.geometry import R_IMU_E, quat_from_matrix

from .serial_link import Emulator, start_link
from .sim.world import SimClock, World

# the unit's global frames from {W} (X left, Y up, Z forward = north)
L_FROM_W = {"NWU": R_IMU_E.copy(),
            "ENU": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
            "NED": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])}


@dataclass
class ImuModel:
    """The inertial sensor's physics and noise (MTi-28A data-sheet order of magnitude).

    gyro_density (rad/s/√Hz), gyro_bias_std (rad/s, the turn-on bias drawn once),
    acc_density (m/s²/√Hz), acc_bias_std (m/s²), mag_noise (earth-field units), dip (rad).
    """

    gyro_density: float = math.radians(0.05)
    gyro_bias_std: float = math.radians(0.2)
    acc_density: float = 0.002
    acc_bias_std: float = 0.02
    mag_noise: float = 0.005
    dip: float = math.radians(45.0)


class ImuSensor:
    """Measures the world's head at a time: the pure measurement model of the emulator."""

    def __init__(self, world: World, model: ImuModel | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.world = world
        self.model = model or ImuModel()
        self.rng = rng if rng is not None else world.rng("imu")
        m = self.model
        self.gyro_bias = self.rng.normal(0.0, m.gyro_bias_std, 3)
        self.acc_bias = self.rng.normal(0.0, m.acc_bias_std, 3)
        self.mag_w = np.array([0.0, -math.sin(m.dip), math.cos(m.dip)])

    def measure(self, t: float, rate_hz: float) -> MTData:
        """One sample at world time t for an output at ``rate_hz`` (sets the noise band)."""
        head = self.world.head
        R = head.pose("I", t).R          # {W} ← {I}
        w_i = head.angular_velocity(t, "I")
        a_w = head.linear_acceleration(t, "I")
        m = self.model
        bw = math.sqrt(rate_hz / 2.0)    # noise std = density × √bandwidth
        gyr = w_i + self.gyro_bias + self.rng.normal(0.0, m.gyro_density * bw, 3)
        acc = R.T @ (a_w - self.world.gravity) + self.acc_bias + \
            self.rng.normal(0.0, m.acc_density * bw, 3)
        mag = R.T @ self.mag_w + self.rng.normal(0.0, m.mag_noise, 3)
        return MTData(acc=acc, gyr=gyr, mag=mag, quat=quat_from_matrix(L_FROM_W["NWU"] @ R),
                      matrix=L_FROM_W["NWU"] @ R)

    def orientation(self, t: float, coords: str) -> np.ndarray:
        """R_L,I in the global frame ``coords`` (NWU, ENU, NED)."""
        return L_FROM_W[coords] @ self.world.head.pose("I", t).R


@dataclass
class XsensFaults:
    """Unit-level faults (the wire's own are in ``emulator.faults``).

    bad_checksum: chance a data frame goes out with a corrupted checksum; lose_frame: chance
    a sample is measured (counter advances) but never sent; late_ack_frames: data frames the
    unit still streams after GoToConfig before it acks; ack_delay: wall seconds before any
    reply in config state; ignore_goto_config: GoToConfig messages ignored while streaming;
    stream_at_start: the unit is already measuring when the host opens the port.
    """

    bad_checksum: float = 0.0
    lose_frame: float = 0.0
    late_ack_frames: int = 0
    ack_delay: float = 0.0
    ignore_goto_config: int = 0
    stream_at_start: bool = False


#: SetPeriod limits of the emulated legacy MTi (ticks of 1/115200 s: 512 Hz … 10 Hz)
PERIOD_MIN, PERIOD_MAX = 225, 11520
#: the newer unit's internal rate (outputs at 400/k Hz)
MTDATA2_BASE_HZ = 400


class XsensEmulator(Emulator):
    """An MTi on the wire. ``mode`` "legacy" or "mtdata2"; ``baudrate`` and ``stopbits``
    are the unit's own line settings; ``counter0`` the first sample counter value."""

    tick_interval = 0.002

    def __init__(self, world: World, mode: str = "legacy", *, baudrate: int = 115200,
                 stopbits: int = 1, device_id: int | None = None, counter0: int = 0,
                 model: ImuModel | None = None, power_up_after: float | None = None,
                 seed: int = 0) -> None:
        super().__init__(seed)
        if mode not in ("legacy", "mtdata2"):
            raise ValueError(f"Xsens emulator mode must be 'legacy' or 'mtdata2', got {mode!r}")
        if baudrate not in xc.BAUD_TO_CODE:
            raise ValueError(f"baud rate {baudrate} is not an MT rate; use one of "
                             f"{sorted(xc.BAUD_TO_CODE)}")
        if stopbits not in (1, 2):
            raise ValueError(f"stopbits must be 1 or 2, got {stopbits!r}")
        self.world = world
        self.mode = mode
        self.baudrate = baudrate
        self.stopbits = stopbits
        self.unit_faults = XsensFaults()
        self.sensor = ImuSensor(world, model)
        if mode == "legacy":
            self.device_id = device_id if device_id is not None else 0x00500123
            self.product_code = "MTi-28A53G35"
            self.firmware = xc.Firmware(2, 8, 1)
        else:
            self.device_id = device_id if device_id is not None else 0x03700456
            self.product_code = "MTi-300-2A8G4"
            self.firmware = xc.Firmware(1, 8, 2, 37, 0x1A2B3C4D)
        # stored configuration (survives reset, like the unit's EEPROM)
        self.period = 1152
        self.skip = 0
        self.output_mode = OutputMode.CALIBRATED | OutputMode.ORIENTATION
        self.output_settings = OutputSettings.SAMPLE_COUNTER
        self.output_config: list[tuple[int, int]] = [
            (DataId.PACKET_COUNTER, DataId.EVERY), (DataId.SAMPLE_TIME_FINE, DataId.EVERY),
            (DataId.QUATERNION, 100)]
        self._pending_baud: int | None = None
        self.counter = counter0 & 0xFFFF
        self._decoder = xc.Decoder()
        self._lock = threading.RLock()
        self.state = "off" if power_up_after is not None else "config"
        self._power_at = None if power_up_after is None else time.monotonic() + power_up_after
        self._wake_deadline: float | None = None
        self._t_next = 0.0
        self._t_start = 0.0
        self._n_packet = 0
        self._ack_after_frames: int | None = None
        self._ignored = 0
        self._delayed: list[tuple[float, bytes]] = []
        self.received: list[xc.Message] = []   # what the unit understood (for tests)
        self.frames_sent = 0

    # -- line model ---------------------------------------------------------------------
    def _line(self) -> tuple[int | None, int] | None:
        get = getattr(self._link, "line_settings", None)
        return get() if get is not None else None

    def _rx_ok(self) -> bool:
        line = self._line()
        if line is None:
            return True
        baud, stop = line
        return baud == self.baudrate and stop >= self.stopbits

    def _tx_ok(self) -> bool:
        line = self._line()
        return line is None or line[0] == self.baudrate

    def _garble(self, data: bytes) -> bytes:
        return bytes(self.rng.integers(0, 256, max(1, len(data)), dtype=np.uint8))

    def send(self, data: bytes) -> None:
        if not self._tx_ok():
            data = self._garble(data)
        super().send(data)

    # -- life cycle ---------------------------------------------------------------------
    def on_connect(self) -> None:
        with self._lock:
            if self.state == "off":
                return
            if self.unit_faults.stream_at_start:
                self._go_measure()

    def power_cycle(self, delay: float = 0.0) -> None:
        """Cut the power and switch on again after ``delay`` wall seconds (sends WakeUp)."""
        with self._lock:
            self.state = "off"
            self._power_at = time.monotonic() + delay
            if self._pending_baud is not None:
                self.baudrate, self._pending_baud = self._pending_baud, None

    def _power_on(self) -> None:
        self.state = "waking"
        self.counter = 0                     # the sample counter restarts with the unit
        self._wake_deadline = time.monotonic() + 0.5   # MT0100P: WakeUpAck within 500 ms
        self.send(xc.wake_up())

    def _go_measure(self) -> None:
        self.state = "measurement"
        self._t_start = self.world.clock.now()
        self._n_packet = 0
        self._t_next = self._t_start + self._sample_period()

    # -- configuration read-outs --------------------------------------------------------
    def _packet_rate(self) -> float:
        if self.mode == "legacy":
            return xc.PERIOD_CLOCK_HZ / self.period / (self.skip + 1)
        rates = [f for d, f in self.output_config if f != DataId.EVERY]
        return float(max(rates)) if rates else float(MTDATA2_BASE_HZ)

    def _sample_period(self) -> float:
        return 1.0 / self._packet_rate()

    def _frame_bytes(self) -> int:
        if self.mode == "legacy":
            return 5 + xc.legacy_size(self.output_mode, self.output_settings)
        return len(self._mtdata2_frame(0.0, self.sensor.measure(0.0, 100.0)))

    # -- receive ------------------------------------------------------------------------
    def on_bytes(self, data: bytes) -> None:
        if not self._rx_ok():
            data = self._garble(data)        # framing errors: the unit hears noise
        with self._lock:
            if self.state == "off":
                return
            for msg in self._decoder.feed(data):
                self._handle(msg)

    def _reply(self, data: bytes) -> None:
        if self.state == "config" and self.unit_faults.ack_delay > 0:
            self._delayed.append((time.monotonic() + self.unit_faults.ack_delay, data))
        else:
            self.send(data)

    def _handle(self, msg: xc.Message) -> None:
        self.received.append(msg)
        mid = msg.mid
        if self.state == "waking":
            if mid == MID.WAKE_UP_ACK:
                self.state = "config"
                return
            if mid == MID.GO_TO_CONFIG:
                self.state = "config"
                self._reply(xc.ack(MID.GO_TO_CONFIG))
            return
        if self.state == "measurement":
            if mid == MID.GO_TO_CONFIG:
                if self._ignored < self.unit_faults.ignore_goto_config:
                    self._ignored += 1
                    return
                if self.unit_faults.late_ack_frames > 0:
                    if self._ack_after_frames is None:   # a resend does not restart it
                        self._ack_after_frames = self.unit_faults.late_ack_frames
                else:
                    self.state = "config"
                    self.send(xc.ack(MID.GO_TO_CONFIG))
            elif mid == MID.RESET:
                self._reset()
            elif mid == MID.REQ_DATA:
                pass                                  # streaming anyway
            else:
                self.send(xc.error(0x04))             # not valid in measurement state
            return
        self._handle_config(msg)

    def _handle_config(self, msg: xc.Message) -> None:
        mid, data = msg.mid, msg.data
        legacy = self.mode == "legacy"
        if mid == MID.GO_TO_CONFIG:
            self._reply(xc.ack(mid))
        elif mid == MID.WAKE_UP_ACK:
            pass
        elif mid == MID.REQ_DID:
            self._reply(xc.ack(mid, struct.pack(">I", self.device_id)))
        elif mid == MID.REQ_PRODUCT_CODE:
            self._reply(xc.ack(mid, self.product_code.encode("ascii")))
        elif mid == MID.REQ_FW_REV:
            self._reply(xc.ack(mid, xc.pack_firmware(self.firmware)))
        elif mid == MID.SET_BAUDRATE:
            if not data:
                self._reply(xc.ack(mid, bytes([xc.BAUD_TO_CODE[self.baudrate]])))
            elif data[0] in xc.BAUD_CODES:
                self._pending_baud = xc.BAUD_CODES[data[0]]   # applies after a reset
                self._reply(xc.ack(mid))
            else:
                self._reply(xc.error(0x20))
        elif mid == MID.RESET:
            self._reset()
        elif mid == MID.GO_TO_MEASUREMENT:
            bits = self._frame_bytes() * (9 + self.stopbits) * self._packet_rate()
            if bits > self.baudrate:
                self._reply(xc.error(0x29))
            else:
                self._go_measure()
                self._reply(xc.ack(mid))
        elif mid == MID.REQ_DATA:
            self.send(self._frame(self.world.clock.now()))
        elif legacy and mid == MID.SET_PERIOD:
            self._set_u16(msg, "period", PERIOD_MIN, PERIOD_MAX, 0x03)
        elif legacy and mid == MID.SET_OUTPUT_SKIP_FACTOR:
            self._set_u16(msg, "skip", 0, 0xFFFE, 0x21)
        elif legacy and mid == MID.SET_OUTPUT_MODE:
            self._set_u16(msg, "output_mode", 0, 0xFFFF, 0x21, check=self._check_layout_mode)
        elif legacy and mid == MID.SET_OUTPUT_SETTINGS:
            if not data:
                self._reply(xc.ack(mid, struct.pack(">I", self.output_settings)))
            elif len(data) != 4:
                self._reply(xc.error(0x21))
            else:
                value = struct.unpack(">I", data)[0]
                if not self._layout_ok(self.output_mode, value) or value & OutputSettings.NED:
                    self._reply(xc.error(0x21))
                else:
                    self.output_settings = value
                    self._reply(xc.ack(mid))
        elif not legacy and mid == MID.SET_OUTPUT_CONFIGURATION:
            self._set_output_configuration(data)
        else:
            self._reply(xc.error(0x04))

    def _set_u16(self, msg, attr, lo, hi, err, check=None) -> None:
        if not msg.data:
            self._reply(xc.ack(msg.mid, struct.pack(">H", getattr(self, attr))))
            return
        if len(msg.data) != 2:
            self._reply(xc.error(0x21))
            return
        v = struct.unpack(">H", msg.data)[0]
        if not lo <= v <= hi or (check is not None and not check(v)):
            self._reply(xc.error(err))
            return
        setattr(self, attr, v)
        self._reply(xc.ack(msg.mid))

    @staticmethod
    def _layout_ok(mode: int, settings: int) -> bool:
        try:
            xc.legacy_size(mode, settings)
        except xc.XsensCodecError:
            return False
        return True

    def _check_layout_mode(self, mode: int) -> bool:
        return self._layout_ok(mode, self.output_settings)

    def _set_output_configuration(self, data: bytes) -> None:
        try:
            items = xc.parse_output_configuration(data)
        except xc.XsensCodecError:
            self._reply(xc.error(0x21))
            return
        if not data:
            self._reply(xc.ack(MID.SET_OUTPUT_CONFIGURATION,
                               xc.pack_output_configuration(self.output_config)))
            return
        known = {DataId.PACKET_COUNTER, DataId.SAMPLE_TIME_FINE, DataId.QUATERNION,
                 DataId.ROTATION_MATRIX, DataId.EULER_ANGLES, DataId.ACCELERATION,
                 DataId.RATE_OF_TURN, DataId.MAGNETIC_FIELD, DataId.STATUS_WORD,
                 DataId.TEMPERATURE}
        applied = []
        for did, freq in items:
            if xc.base_id(did) not in known or freq == 0:
                self._reply(xc.error(0x21))
                return
            if freq != DataId.EVERY:
                # the unit runs at 400 Hz and outputs at 400/k: it applies the nearest
                k = max(1, round(MTDATA2_BASE_HZ / freq))
                freq = MTDATA2_BASE_HZ // k
            elif xc.base_id(did) not in (DataId.PACKET_COUNTER, DataId.SAMPLE_TIME_FINE):
                freq = MTDATA2_BASE_HZ
            applied.append((did, freq))
        self.output_config = applied
        self._reply(xc.ack(MID.SET_OUTPUT_CONFIGURATION, xc.pack_output_configuration(applied)))

    def _reset(self) -> None:
        self.send(xc.ack(MID.RESET))
        self.power_cycle(0.05)

    # -- streaming ----------------------------------------------------------------------
    def _frame(self, t: float) -> bytes:
        sample = self.sensor.measure(t, self._packet_rate())
        if self.mode == "legacy":
            s = MTData(acc=sample.acc, gyr=sample.gyr, mag=sample.mag,
                       quat=sample.quat, matrix=sample.matrix,
                       euler=np.zeros(3), counter=self.counter, status=0, temperature=25.0)
            return xc.encode_mtdata(s, self.output_mode, self.output_settings)
        return self._mtdata2_frame(t, sample)

    def _mtdata2_frame(self, t: float, sample: MTData) -> bytes:
        rate = self._packet_rate()
        items: list[tuple[int, object]] = []
        for did, freq in self.output_config:
            if freq != DataId.EVERY and self._n_packet % max(1, round(rate / freq)):
                continue
            base = xc.base_id(did)
            coords = {0: "ENU", 4: "NED", 8: "NWU"}.get(did & DataId.COORD_MASK, "ENU")
            if base == DataId.PACKET_COUNTER:
                items.append((did, self.counter))
            elif base == DataId.SAMPLE_TIME_FINE:
                items.append((did, t % 429496.7296))
            elif base == DataId.QUATERNION:
                items.append((did, quat_from_matrix(self.sensor.orientation(t, coords))))
            elif base == DataId.ROTATION_MATRIX:
                items.append((did, self.sensor.orientation(t, coords)))
            elif base == DataId.EULER_ANGLES:
                R = self.sensor.orientation(t, coords)
                items.append((did, [math.atan2(R[2, 1], R[2, 2]), math.asin(-R[2, 0]),
                                    math.atan2(R[1, 0], R[0, 0])]))
            elif base == DataId.ACCELERATION:
                items.append((did, sample.acc))
            elif base == DataId.RATE_OF_TURN:
                items.append((did, sample.gyr))
            elif base == DataId.MAGNETIC_FIELD:
                items.append((did, sample.mag))
            elif base == DataId.STATUS_WORD:
                items.append((did, 0))
            elif base == DataId.TEMPERATURE:
                items.append((did, [25.0]))
        return xc.encode_mtdata2(items)

    def on_tick(self) -> None:
        now = time.monotonic()
        with self._lock:
            if self.state == "off":
                if self._power_at is not None and now >= self._power_at:
                    self._power_at = None
                    self._power_on()
                return
            if self.state == "waking" and self._wake_deadline is not None and \
                    now > self._wake_deadline:
                self._wake_deadline = None
                self._go_measure()           # no WakeUpAck: the unit starts measuring
            if self._delayed:
                due = [d for d in self._delayed if d[0] <= now]
                self._delayed = [d for d in self._delayed if d[0] > now]
                for _, data in due:
                    self.send(data)
            if self.state != "measurement":
                return
            t_next = self._t_next
        clock = self.world.clock
        for _ in range(200):                 # at most 200 frames per tick (a fast-clock jump)
            if not clock.wait_until(t_next, wall_timeout=self.tick_interval):
                break
            with self._lock:
                if self.state != "measurement":
                    return
                self._emit(t_next)
                t_next = self._t_next

    def _emit(self, t: float) -> None:
        uf = self.unit_faults
        frame = self._frame(t)
        if uf.bad_checksum and self.rng.random() < uf.bad_checksum:
            frame = frame[:-1] + bytes([frame[-1] ^ 0x5A])
        if not (uf.lose_frame and self.rng.random() < uf.lose_frame):
            self.send(frame)
            self.frames_sent += 1
        self.counter = (self.counter + 1) & 0xFFFF
        self._n_packet += 1
        # stamps from the start, not accumulated, so they land on the clock's ticks
        self._t_next = self._t_start + (self._n_packet + 1) * self._sample_period()
        if self._ack_after_frames is not None:
            self._ack_after_frames -= 1
            if self._ack_after_frames <= 0:
                self._ack_after_frames = None
                self.state = "config"
                self.send(xc.ack(MID.GO_TO_CONFIG))


# --------------------------------------------------------------------------------------------


class FakeXsens:
    """An emulated MTi served on a pty (or TCP), with the world it measures."""

    def __init__(self, world: World | None = None, mode: str = "legacy",
                 transport: str = "pty", faults: XsensFaults | None = None,
                 **emulator_opts: Any) -> None:
        # a standalone fake runs in real time, like a unit on a desk
        self.world = world if world is not None else World(clock=SimClock(rate=1.0))
        self.emulator = XsensEmulator(self.world, mode, **emulator_opts)
        if faults is not None:
            self.emulator.unit_faults = faults
        self.link = start_link(self.emulator, transport, "IMU")

    @property
    def url(self) -> str:
        return self.link.url

    def close(self) -> None:
        self.link.close()


def open_fake_imu(url: str = "fake://", *, world: World | None = None, mode: str = "legacy",
                  transport: str | None = None, emulator: dict[str, Any] | None = None,
                  faults: XsensFaults | None = None, driver_mode: str = "auto",
                  **driver_opts: Any):
    """Start the emulator and return the real :class:`~impep.drivers.xsens.XsensDriver` on it.

    ``fake://`` serves a legacy MTi on a pseudo-terminal; ``fake://?mode=mtdata2`` a newer
    unit; ``?transport=tcp`` a localhost socket. ``emulator`` passes options to
    :class:`XsensEmulator` (baudrate, stopbits, counter0, power_up_after …) and ``faults``
    sets unit faults before the driver connects. ``mode`` is the unit's model; the driver's
    own ``mode`` option is ``driver_mode`` here (auto by default). The emulator stops when the driver closes;
    ``driver.fake`` gives tests the emulator for fault injection.
    """
    from urllib.parse import parse_qs, urlparse

    from impep.drivers.xsens import XsensDriver

    query = parse_qs(urlparse(url).query)
    mode = query.get("mode", [mode])[0]
    transport = transport or query.get("transport", ["pty"])[0]
    fake = FakeXsens(world, mode, transport, faults, **(emulator or {}))
    driver_opts.setdefault("clock", fake.world.clock)
    try:
        driver = XsensDriver(fake.url, mode=driver_mode, **driver_opts)
    except BaseException:
        fake.close()
        raise
    driver.fake = fake  # type: ignore[attr-defined]
    driver.add_close_hook(fake.close)
    return driver
