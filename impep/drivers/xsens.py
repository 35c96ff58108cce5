"""Driver for the Xsens MTi inertial unit (MT binary protocol over a serial line).

Start-up, after the MTi/MTx user manual (MT0100P) and the MT low-level protocol (MT0101P):

1. open the port; if ``baudrate=0`` find the unit's rate by trying the standard rates in
   turn (any valid frame, streamed data or an ack, proves the rate);
2. get into config state even while the unit streams: send GoToConfig, read past data frames
   while waiting for the ack, resend it (some units ignore the first one, acks come late);
   answer a power-up WakeUp with WakeUpAck so the unit stays in config state;
   if the unit's data arrive but it never acks, it may be a pre-2008 unit that needs two stop
   bits: retry with ``stopbits=2``;
3. identify it: device id, product code, firmware revision;
4. configure the output — ``mode="mtdata2"``: SetOutputConfiguration, then check the
   configuration the unit says it applied; ``mode="legacy"``: SetPeriod, SetOutputSkipFactor,
   SetOutputMode (calibrated + orientation), SetOutputSettings (sample counter, quaternion,
   float32), the period read back; ``mode="auto"``: MTData2 first, legacy when the unit
   answers Error 0x04 (an old MTi does not know SetOutputConfiguration);
5. GoToMeasurement; then :meth:`read` returns :class:`ImuSample` with the unit's counter,
   gaps and wraps counted in ``stats``.

An Error message from the unit raises :class:`DeviceRefused` with the meaning of its code.

Coming back (the recovery policy of :mod:`impep.drivers.interfaces`): the port failing (the
USB cable pulled: an MTi powered over it restarts when it returns and, unacknowledged, starts
measuring by itself) raises :class:`DeviceLost`; ``_reopen`` opens the port again and runs
steps 2–5 above at the rate found at open, so a unit that comes back already streaming is
taken into config state, configured again and measuring as before.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from typing import Any

import numpy as np

from impep.clock import Clock

try:   # a tty gone under tcdrain raises termios.error, not OSError
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - no termios off POSIX
    _TermiosError = OSError
#: what a port that vanished under an open driver raises (pyserial's fd is None once closed)
_PORT_ERRORS = (OSError, _TermiosError, AttributeError, TypeError)
from impep.drivers import xsens_codec as xc
from .errors import (DeviceError, DeviceLost, DeviceNotFound, DeviceRefused, DeviceTimeout,
                     ProtocolError)
from .interfaces import InertialSensor, Recovery
from .samples import ImuSample
from impep.drivers.xsens_codec import MID, DataId, OutputMode, OutputSettings

#: rates tried by the detection, most likely first (115200 is the factory default)
BAUD_SCAN = (115200, 460800, 921600, 230400, 57600, 38400, 19200, 9600)

LEGACY_MODE = OutputMode.CALIBRATED | OutputMode.ORIENTATION            # 0x0006
LEGACY_SETTINGS = OutputSettings.SAMPLE_COUNTER | OutputSettings.ORIENT_QUATERNION  # float32


class XsensDriver(InertialSensor):
    """An Xsens MTi (legacy MTData or MTData2) on a serial port or any pyserial URL.

    Parameters
    ----------
    url : str
        ``/dev/ttyUSB0``, ``socket://host:port`` … (passed to ``serial.serial_for_url``).
    clock : Clock, optional
        Time stamps of the samples (default: the machine's monotonic clock).
    baudrate : int
        The unit's baud rate, or 0 to detect it over the standard rates.
    stopbits : int
        1, or 2 for units made before 2008.
    rate_hz : float
        Output rate to configure (Hz).
    timeout : float
        Default read timeout and the budget of each handshake step (wall seconds).
    mode : str
        "auto", "legacy" or "mtdata2".
    max_outage, max_retry : float, optional
        The recovery policy (:class:`~impep.drivers.interfaces.Recovery`): seconds away
        before giving up, the longest back-off between reconnection attempts.
    """

    def __init__(self, url: str, *, clock: Clock | None = None, baudrate: int = 0,
                 stopbits: int = 1, rate_hz: float = 100.0, timeout: float = 1.0,
                 mode: str = "auto", max_outage: float | None = None,
                 max_retry: float | None = None) -> None:
        super().__init__(port=url, clock=clock, timeout=timeout,
                         recovery=Recovery.from_options(max_outage, max_retry))
        if mode not in ("auto", "legacy", "mtdata2"):
            raise ValueError(f"mode must be 'auto', 'legacy' or 'mtdata2', got {mode!r}")
        if baudrate != 0 and baudrate not in xc.BAUD_TO_CODE:
            raise ValueError(f"baudrate must be 0 (detect) or one of {sorted(xc.BAUD_TO_CODE)}, "
                             f"got {baudrate!r}")
        if stopbits not in (1, 2):
            raise ValueError(f"stopbits must be 1 or 2 (2 for MTi units made before 2008), "
                             f"got {stopbits!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
        self.requested_rate = float(rate_hz)
        self.requested_mode = mode
        self.baudrate = baudrate
        self.stopbits = stopbits
        self.mode = ""
        self.device_id = 0
        self.product_code = ""
        self.firmware: xc.Firmware | None = None
        self._rate = float(rate_hz)
        self._decoder = xc.Decoder()
        self._queue: deque[xc.Message] = deque()
        self._last_rx = time.monotonic()
        self._last_counter: int | None = None
        self._counter_total = 0
        self._t0_device: float | None = None
        self._t_first: float | None = None    # clock time of the unit's time 0
        self._t_shift = 0.0                   # added to the unit's time after a reconnection
        self._reanchor = False
        self.output_config: list[tuple[int, int]] = []
        self.wakeups = 0
        import serial   # pyserial, imported with the driver

        self._serial_mod = serial
        self._ser = self._open_port()
        try:
            self._connect()
        except BaseException:
            self._close_port()
            raise

    def _open_port(self):
        serial = self._serial_mod
        try:
            return serial.serial_for_url(
                self.port, baudrate=self.baudrate or BAUD_SCAN[0],
                stopbits=serial.STOPBITS_TWO if self.stopbits == 2 else serial.STOPBITS_ONE,
                timeout=0.02, write_timeout=max(1.0, self.timeout))
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self.error(DeviceNotFound, f"cannot open the port: {exc}",
                             "check the path, the cable and the permissions (dialout group)"
                             ) from exc

    def _reopen(self) -> None:
        """Open the port again and re-run the start-up (the module's notes)."""
        try:
            self._ser.close()
        except Exception:
            pass
        self._decoder.reset()
        self._queue.clear()
        self._ser = self._open_port()
        try:
            self._connect()
        except BaseException:
            self._close_port()
            raise
        self.stats.extra["reconnects"] = self.stats.extra.get("reconnects", 0) + 1
        self._reanchor = True

    # ---------------------------------------------------------------------------- wire
    def _write(self, frame: bytes) -> None:
        try:
            self._ser.write(frame)
        except (self._serial_mod.SerialException, *_PORT_ERRORS) as exc:
            raise self.error(DeviceLost, f"writing to the port failed: {exc}",
                             "is the unit still connected?",
                             cause=f"writing to the port failed: {exc}") from exc

    def _pump(self, wait: float) -> None:
        """Read what arrives within about ``wait`` s (at most 20 ms) into the queue."""
        ser = self._ser
        try:
            # the port's own timeout stays at 20 ms (changing it re-programs the port)
            n = ser.in_waiting
            data = ser.read(n if n > 0 else 1)
            if data and ser.in_waiting:
                data += ser.read(ser.in_waiting)
        except (self._serial_mod.SerialException, *_PORT_ERRORS) as exc:
            raise self.error(DeviceLost, f"reading the port failed: {exc}",
                             "is the unit still connected?",
                             cause=f"reading the port failed: {exc}") from exc
        now = time.monotonic()
        if data:
            self._last_rx = now
            self._queue.extend(self._decoder.feed(data))
        elif self._decoder.pending and now - self._last_rx > 0.1:
            self._queue.extend(self._decoder.flush())   # quiet line: a stuck header was noise
        self.stats.dropped = self._decoder.stats.bad_checksum

    def _next_message(self, deadline: float) -> xc.Message | None:
        while not self._queue:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._pump(remaining)
        return self._queue.popleft()

    def _refused(self, msg: xc.Message, what: str) -> DeviceRefused:
        code = msg.data[0] if msg.data else -1
        return self.error(DeviceRefused, f"{what}: the unit answered Error 0x{code & 0xFF:02X}, "
                          f"{xc.error_meaning(code)}", reply=f"Error 0x{code & 0xFF:02X}")

    def _request(self, frame: bytes, reply_mid: int, what: str, *, retries: int = 2,
                 allow_error: bool = False) -> xc.Message:
        """Send ``frame``, return the reply with ``reply_mid``, skipping data frames."""
        for _ in range(retries):
            self._write(frame)
            deadline = time.monotonic() + self.timeout
            while True:
                msg = self._next_message(deadline)
                if msg is None:
                    break
                if msg.mid == reply_mid:
                    return msg
                if msg.mid == MID.ERROR:
                    if allow_error:
                        return msg
                    raise self._refused(msg, what)
                if msg.mid == MID.WAKE_UP:
                    self._on_wakeup()
        raise self.error(DeviceTimeout, f"no reply to {what} within {self.timeout:g} s",
                         "check the baud rate and that the unit is powered")

    def _on_wakeup(self) -> None:
        # MT0100P: a WakeUpAck within 500 ms keeps the unit in config state
        self.wakeups += 1
        self._write(xc.wake_up_ack())

    # ---------------------------------------------------------------------------- start-up
    def _connect(self) -> None:
        if self.baudrate == 0:
            self.baudrate = self._detect_baud()
        if not self._go_to_config():
            if self.stopbits == 1:
                self.log.info("no GoToConfig ack with 1 stop bit; trying 2 (pre-2008 unit)")
                self._set_line(self.baudrate, 2)
                if self._go_to_config():
                    self.stopbits = 2
                else:
                    self._set_line(self.baudrate, 1)
                    raise self._no_config()
            else:
                raise self._no_config()
        self._identify()
        self._configure()
        msg = self._request(xc.go_to_measurement(), MID.GO_TO_MEASUREMENT_ACK,
                            "GoToMeasurement")
        del msg
        self._last_counter = None
        self.log.info("%s %s fw %s: %s at %.1f Hz, %d baud", self.product_code,
                      f"{self.device_id:08X}", self.firmware, self.mode, self._rate,
                      self.baudrate)

    def _no_config(self) -> DeviceError:
        return self.error(DeviceTimeout, "the unit never acknowledged GoToConfig",
                          "check the baud rate, the stop bits (2 for units before 2008) and "
                          "the cable")

    def _set_line(self, baud: int, stopbits: int) -> None:
        s = self._serial_mod
        self._ser.baudrate = baud
        self._ser.stopbits = s.STOPBITS_TWO if stopbits == 2 else s.STOPBITS_ONE
        self._ser.reset_input_buffer()
        self._decoder.reset()
        self._queue.clear()

    def _detect_baud(self) -> int:
        """Try the standard rates until a valid frame arrives (two passes over the list)."""
        window = max(0.2, min(self.timeout, 0.5))
        for _ in range(2):
            for baud in BAUD_SCAN:
                self._set_line(baud, self.stopbits)
                self._write(xc.go_to_config())
                deadline = time.monotonic() + window
                while time.monotonic() < deadline:
                    self._pump(deadline - time.monotonic())
                    if self._queue:
                        self.log.info("unit found at %d baud", baud)
                        return baud
        raise self.error(DeviceNotFound, f"no Xsens frame at any of the standard rates "
                         f"{', '.join(map(str, BAUD_SCAN))}",
                         "check power, cable, port and stop bits (2 for units before 2008)")

    def _go_to_config(self) -> bool:
        """GoToConfig until acked, resent every 0.1 s, reading past data (True on ack)."""
        deadline = time.monotonic() + self.timeout * 1.5
        while time.monotonic() < deadline:
            self._write(xc.go_to_config())
            resend = min(deadline, time.monotonic() + 0.1)
            while True:
                msg = self._next_message(resend)
                if msg is None:
                    break
                if msg.mid == MID.GO_TO_CONFIG_ACK:
                    self._queue.clear()
                    return True
                if msg.mid == MID.WAKE_UP:
                    self._on_wakeup()
                    break
        return False

    def _identify(self) -> None:
        self.device_id = xc.parse_device_id(
            self._request(xc.req_did(), MID.DEVICE_ID, "ReqDID").data)
        self.product_code = xc.parse_product_code(
            self._request(xc.req_product_code(), MID.PRODUCT_CODE, "ReqProductCode").data)
        try:
            self.firmware = xc.parse_firmware(
                self._request(xc.req_fw_rev(), MID.FIRMWARE_REV, "ReqFWRev").data)
        except xc.XsensCodecError as exc:
            raise self.error(ProtocolError, f"firmware revision: {exc}") from exc

    def _configure(self) -> None:
        if self.requested_mode in ("auto", "mtdata2"):
            if self._configure_mtdata2(strict=self.requested_mode == "mtdata2"):
                self.mode = "mtdata2"
                return
        self._configure_legacy()
        self.mode = "legacy"

    def _configure_mtdata2(self, strict: bool) -> bool:
        f = int(round(self.requested_rate))
        wanted = [(DataId.PACKET_COUNTER, DataId.EVERY), (DataId.SAMPLE_TIME_FINE, DataId.EVERY),
                  (DataId.QUATERNION, f), (DataId.ACCELERATION, f), (DataId.RATE_OF_TURN, f),
                  (DataId.MAGNETIC_FIELD, f)]
        reply = self._request(xc.set_output_configuration(wanted),
                              MID.SET_OUTPUT_CONFIGURATION_ACK, "SetOutputConfiguration",
                              allow_error=True)
        if reply.mid == MID.ERROR:
            if not strict and reply.data[:1] == b"\x04":
                return False                      # an old MTi: fall back to legacy
            raise self._refused(reply, "SetOutputConfiguration")
        try:
            applied = xc.parse_output_configuration(reply.data)
        except xc.XsensCodecError as exc:
            raise self.error(ProtocolError, f"SetOutputConfiguration reply: {exc}") from exc
        got = {xc.base_id(d): fr for d, fr in applied}
        for did, name in ((DataId.ACCELERATION, "acceleration"),
                          (DataId.RATE_OF_TURN, "rate of turn")):
            if did not in got:
                raise self.error(DeviceRefused, f"the unit left {name} out of the output "
                                 f"configuration it applied", reply=reply.data.hex())
        rate = float(got[DataId.ACCELERATION])
        if rate != f:
            self.log.warning("asked for %d Hz, the unit applied %g Hz", f, rate)
        self.output_config = applied
        self._rate = rate
        return True

    def _configure_legacy(self) -> None:
        ticks = xc.period_ticks(self.requested_rate)
        self._request(xc.set_period(ticks), MID.SET_PERIOD_ACK, "SetPeriod")
        self._request(xc.set_output_skip_factor(0), MID.SET_OUTPUT_SKIP_FACTOR_ACK,
                      "SetOutputSkipFactor")
        self._request(xc.set_output_mode(LEGACY_MODE), MID.SET_OUTPUT_MODE_ACK, "SetOutputMode")
        self._request(xc.set_output_settings(LEGACY_SETTINGS), MID.SET_OUTPUT_SETTINGS_ACK,
                      "SetOutputSettings")
        # read back what the unit applied (a Set with an empty payload is the request)
        back = self._request(xc.encode(MID.SET_PERIOD), MID.SET_PERIOD_ACK, "SetPeriod (read)")
        applied = struct.unpack(">H", back.data)[0] if len(back.data) == 2 else ticks
        self._rate = xc.PERIOD_CLOCK_HZ / applied

    # ---------------------------------------------------------------------------- streaming
    def _rate_hz(self) -> float:
        return self._rate

    def _read(self, timeout: float) -> ImuSample:
        deadline = time.monotonic() + timeout
        while True:
            msg = self._next_message(deadline)
            if msg is None:
                raise self.error(DeviceTimeout, f"no data within {timeout:g} s",
                                 "is the unit connected and measuring?")
            if msg.mid in (MID.MT_DATA, MID.MT_DATA2):
                sample = self._sample(msg)
                if sample is not None:
                    return sample
            elif msg.mid == MID.ERROR:
                raise self._refused(msg, "while streaming")
            elif msg.mid == MID.WAKE_UP:
                # the unit restarted; without an ack it resumes measuring by itself, its
                # sample counter from 0 (not a gap)
                self.wakeups += 1
                self._last_counter = None
                self.stats.extra["wakeups"] = self.wakeups
            # late acks and other replies are read past

    def _sample(self, msg: xc.Message) -> ImuSample | None:
        t = self.clock.now()
        try:
            if msg.mid == MID.MT_DATA:
                if self.mode != "legacy":
                    return None
                d = xc.parse_mtdata(msg.data, LEGACY_MODE, LEGACY_SETTINGS)
            else:
                if self.mode != "mtdata2":
                    return None
                d = xc.parse_mtdata2(msg.data)
        except xc.XsensCodecError as exc:
            self.stats.dropped += 1
            self.stats.extra["malformed"] = self.stats.extra.get("malformed", 0) + 1
            self.log.warning("dropped a malformed data message: %s", exc)
            return None
        if d.acc is None or d.gyr is None:
            self.stats.extra["incomplete"] = self.stats.extra.get("incomplete", 0) + 1
            return None
        t_device = None
        if d.counter is not None:
            self._count(d.counter)
            t_device = self._counter_total / self._rate
        if d.sample_time is not None:
            t_device = d.sample_time
        if t_device is not None:
            t_device = self._device_time(t, t_device)
        quat = d.quat
        if quat is not None:
            quat = quat / np.linalg.norm(quat)
        return ImuSample(t=t, acc=d.acc, gyr=d.gyr, mag=d.mag, quat=quat, counter=d.counter,
                         t_device=t_device)

    def _device_time(self, t: float, raw: float) -> float:
        """The unit's time, continued across a reconnection: a unit that restarted counts
        from 0 again, so its time is moved on by what passed on the clock meanwhile (the
        samples of the outage are a gap, not a rewind)."""
        if self._t_first is None:
            self._t_first = t - raw
        if self._reanchor:
            self._reanchor = False
            self._t_shift = (t - self._t_first) - raw
        return raw + self._t_shift

    def _count(self, c: int) -> None:
        last = self._last_counter
        self._last_counter = c
        if last is None:
            return
        step = (c - last) & 0xFFFF
        if c < last:
            self.stats.wraps += 1
        if step == 0:
            self.stats.extra["repeated"] = self.stats.extra.get("repeated", 0) + 1
            return
        if step > 1:
            self.stats.gaps += step - 1
        self._counter_total += step

    # ---------------------------------------------------------------------------- info, close
    def info(self) -> dict[str, Any]:
        return {"port": self.port, "device": "Xsens MT",
                "device_id": f"{self.device_id:08X}", "product_code": self.product_code,
                "firmware": str(self.firmware) if self.firmware else "", "mode": self.mode,
                "rate_hz": self._rate, "baudrate": self.baudrate, "stopbits": self.stopbits}

    def _close_port(self) -> None:
        ser = getattr(self, "_ser", None)
        if ser is None:
            return
        try:
            if ser.is_open:
                try:
                    ser.write(xc.go_to_config())   # leave the unit quiet in config state
                    ser.flush()
                except Exception:
                    pass
                ser.close()
        except Exception:
            pass

    def _close(self) -> None:
        self._close_port()
