"""Driver for Directed Perception pan-tilt units (PTU-46 and the D/E series ASCII protocol).

Opens any pyserial URL: a serial path (``/dev/ttyUSB0``, 9600 8N1) or ``socket://host:4000``
for network units. The protocol itself is in :mod:`impep.drivers.ptu_codec`; this module owns
the port, the one-command-at-a-time exchange, and the unit's geometry.

On open the driver drains whatever the unit prints at start-up (model, version,
``Initializing...``), turns echo off and terse feedback on, keeps the position limits enabled,
selects immediate execution, and *asks* the unit for everything it needs: resolution (PR/TR),
position limits (PN PX TN TX), speed bounds (PL PU TL TU), acceleration (PA TA) and speed (PS
TS). Nothing about the unit is hard-coded.

Replies are matched to commands: one command is in flight at a time; a reply whose shape does
not fit the command (a bare ``*`` when a query's result is due, a result when a bare ``*`` is
due) is a stale answer of an earlier command and is skipped; after a timeout the driver
resynchronises — drains, then sends ``V`` and reads until the firmware string it recorded at
open comes back — so one lost reply never shifts every later answer by one.

Coming back (the recovery policy of :mod:`impep.drivers.interfaces`): the port failing (a
USB-serial adapter unplugged, a network unit's socket closed), the unit printing its start-up
banner unasked (it was power-cycled: its settings are back to their power-up values), or the
unit not answering even the resynchronisation's ``V`` raise :class:`DeviceLost`; ``_reopen``
opens the port again and re-runs the whole start-up above (echo, feedback, limits, immediate
mode, every query, the configured speed).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from impep.clock import Clock

try:   # a tty gone under tcdrain raises termios.error, not OSError
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - no termios off POSIX
    _TermiosError = OSError
#: what a port that vanished under an open driver raises (pyserial's fd is None once closed)
_PORT_ERRORS = (OSError, _TermiosError, AttributeError, TypeError)

from .errors import (DeviceLost, DeviceNotFound, DeviceRefused, DeviceSilent, DeviceTimeout,
                     MoveInterrupted, ProtocolError)
from .interfaces import PanTilt, Recovery
from .ptu_codec import LineSplitter, Reply, encode, is_query, parse_line

ARCSEC = math.pi / (180.0 * 3600.0)


def _trapezoid_time(distance: float, vmax: float, accel: float) -> float:
    d = abs(distance)
    if vmax <= 0 or accel <= 0:
        return 0.0
    if d <= vmax * vmax / accel:
        return 2.0 * math.sqrt(d / accel)
    return d / vmax + vmax / accel


class PtuDriver(PanTilt):
    """A Directed Perception PTU on a pyserial URL.

    Parameters
    ----------
    url : serial path or pyserial URL.
    clock : the clock moves are timed on (the world's clock for the fake).
    baudrate : serial speed (the unit's default is 9600).
    timeout : seconds to wait for a reply (wall time).
    pan_sign, tilt_sign : +1 when the unit's positive direction is impep's (pan left, tilt up).
    speed : slew speed to set at open (rad/s), or None to keep the unit's.
    clamp : targets beyond the limits clamped (True) or refused (False) by default.
    startup_timeout : seconds to keep trying while a unit still initialising does not answer.
    max_outage, max_retry : the recovery policy (:class:`~impep.drivers.interfaces.Recovery`):
        seconds away before giving up, and the longest back-off between reconnection attempts.
    """

    #: the start-up's wait for a unit still initialising, on each reconnection attempt (the
    #: back-off repeats the attempts)
    REOPEN_STARTUP_S = 1.0

    def __init__(self, url: str, *, clock: Clock | None = None, baudrate: int = 9600,
                 timeout: float = 2.0, pan_sign: int = 1, tilt_sign: int = 1,
                 speed: float | None = None, clamp: bool = True, startup_timeout: float = 10.0,
                 max_outage: float | None = None, max_retry: float | None = None,
                 **serial_opts: Any) -> None:
        super().__init__(port=url, clock=clock, timeout=timeout,
                         recovery=Recovery.from_options(max_outage, max_retry))
        self.clamp = bool(clamp)
        if pan_sign not in (1, -1) or tilt_sign not in (1, -1):
            raise ValueError("pan_sign and tilt_sign must be 1 or -1")
        self.sign = (pan_sign, tilt_sign)
        self._lock = threading.RLock()
        self._lines = LineSplitter()
        self._pending: list[str] = []
        self.limit_hits: list[tuple[float, str]] = []
        self.stale_replies = 0
        self.resyncs = 0
        self.retries = 0
        self.firmware = ""
        self._expected_done = -math.inf
        self._baudrate, self._serial_opts = baudrate, dict(serial_opts)
        self._speed_opt = speed
        self.restarts = 0            # power cycles seen (the banner printed unasked)
        self._reopened = False
        self._target: list[int] | None = None   # steps of the last move commanded
        self._ser = self._open_port(url, baudrate, serial_opts)
        try:
            self._startup(startup_timeout)
            if speed is not None:
                self.set_speed(speed, speed)
        except BaseException:
            self._ser.close()
            self._closed = True
            raise

    def _reopen(self) -> None:
        """Open the port again and re-run the start-up (the module's notes)."""
        with self._lock:
            try:
                self._ser.close()
            except Exception:
                pass
            self._lines.clear()
            self._pending.clear()
            self._ser = self._open_port(self.port, self._baudrate, self._serial_opts)
            try:
                self._startup(self.REOPEN_STARTUP_S)
                if self._speed_opt is not None:
                    self._set_speed(self._speed_opt, self._speed_opt)
            except BaseException:
                self._ser.close()
                raise
            self._expected_done = -math.inf
            self._reopened = True     # a move in flight may not have finished: wait checks

    # ------------------------------------------------------------------ port
    def _open_port(self, url: str, baudrate: int, opts: dict[str, Any]):
        import serial  # pyserial

        try:
            return serial.serial_for_url(url, baudrate=baudrate, timeout=0.02,
                                         write_timeout=self.timeout, **opts)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self.error(DeviceNotFound, f"cannot open the port: {exc}",
                             "check the cable, the device path or host:port, and that no "
                             "other program holds the port") from None

    def _read_chunk(self) -> bytes:
        import serial

        try:
            n = self._ser.in_waiting
            return self._ser.read(n if n > 0 else 1)
        except (serial.SerialException, *_PORT_ERRORS) as exc:
            # (a port closed under a reader: pyserial's fd is None)
            raise self.error(DeviceLost, f"the port failed: {exc}",
                             "the unit was unplugged or powered off",
                             cause=f"the port failed: {exc}") from None

    def _write(self, data: bytes) -> None:
        import serial

        try:
            self._ser.write(data)
            self._ser.flush()
        except (serial.SerialException, *_PORT_ERRORS) as exc:
            raise self.error(DeviceLost, f"cannot write to the port: {exc}",
                             "the unit was unplugged or powered off",
                             cause=f"cannot write to the port: {exc}") from None

    def _next_line(self, deadline: float) -> str | None:
        """The next complete line, or None at the (wall-time) deadline."""
        while not self._pending:
            if time.monotonic() >= deadline:
                return None
            chunk = self._read_chunk()
            if chunk:
                self._pending.extend(self._lines.feed(chunk))
        return self._pending.pop(0)

    def _drain(self, quiet: float, limit: float) -> list[str]:
        """Read and return lines until the unit has been quiet for ``quiet`` s (at most
        ``limit`` s): start-up text, or stale replies before a resynchronisation."""
        got: list[str] = []
        end = time.monotonic() + limit
        last = time.monotonic()
        while time.monotonic() < end and time.monotonic() - last < quiet:
            chunk = self._read_chunk()
            if chunk:
                last = time.monotonic()
                got.extend(self._lines.feed(chunk))
        got.extend(self._pending)
        self._pending.clear()
        if self._lines.pending():
            got.append(self._lines.pending())
            self._lines.clear()
        return got

    # ------------------------------------------------------------------ exchange
    def _note_hits(self, hits: tuple[str, ...]) -> None:
        for axis in hits:
            self.limit_hits.append((self.clock.now(), axis))
            self.log.warning("%s axis hit its limit", "pan" if axis == "P" else "tilt")

    #: commands that must not be sent twice (relative moves, reset)
    NOT_IDEMPOTENT = frozenset({"PO", "TO", "R"})

    def command(self, cmd: str, value: int | None = None, timeout: float | None = None,
                resync: bool = True, retry: bool | None = None) -> Reply:
        """Send one command and return the unit's reply to *it*.

        Raises :class:`DeviceRefused` on ``!``. When no fitting reply comes within
        ``timeout`` s the driver resynchronises and, for a command that is safe to repeat
        (every query and absolute setting; not PO/TO/R), sends it once more; a second
        silence raises :class:`DeviceTimeout`.
        """
        self._check_open()
        if retry is None:
            retry = resync and (cmd.upper() not in self.NOT_IDEMPOTENT or value is None)
        with self._lock:
            try:
                return self._exchange(cmd, value, timeout)
            except DeviceTimeout:
                if resync and not self._resync():
                    raise self._silent(cmd) from None
                if not retry:
                    raise
                self.retries += 1
                self.log.warning("no reply to %s%s; resynchronised, sending it again", cmd,
                                 "" if value is None else value)
                try:
                    return self._exchange(cmd, value, timeout)
                except DeviceTimeout:
                    if not self._resync():
                        raise self._silent(cmd) from None
                    raise

    def _silent(self, cmd: str) -> DeviceSilent:
        return self.error(DeviceSilent, f"the unit stopped answering (no reply to {cmd}, nor to "
                          f"V)", "check its power and cable", cause="the unit stopped answering")

    def _exchange(self, cmd: str, value: int | None, timeout: float | None) -> Reply:
        data = encode(cmd, value)
        sent = data.decode().strip()
        want_result = is_query(cmd, value)
        self._write(data)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            line = self._next_line(deadline)
            if line is None:
                raise self.error(DeviceTimeout, f"no reply to {sent!r}",
                                 "check power and cable; a unit still initialising after "
                                 "power-up answers late")
            parsed = parse_line(line, sent)
            if parsed is None:
                if self.firmware and "initializ" in line.lower():
                    self.restarts += 1
                    raise self.error(DeviceLost, f"the unit restarted (it printed {line!r})",
                                     "its power was cut: the start-up runs again",
                                     cause="the unit restarted (power cycle)")
                self.log.debug("ignored line %r", line)
                continue
            if isinstance(parsed, tuple):
                self._note_hits(parsed)
                continue
            self._note_hits(parsed.limit_hits)
            if not parsed.ok:
                raise self.error(DeviceRefused, f"refused {sent!r}: {parsed.text}",
                                 reply=parsed.text)
            if want_result != bool(parsed.text) and not parsed.echo:
                # the shape does not fit this command: an earlier command's late answer
                self.stale_replies += 1
                self.log.debug("skipped stale reply %r to %r", line, sent)
                continue
            return parsed

    def _resync(self) -> bool:
        """Get back in step: drain, then ask for the firmware string and read up to it.
        False when the unit did not answer at all (True before the firmware is known)."""
        self.resyncs += 1
        drained = self._drain(quiet=0.15, limit=1.0)
        if self.firmware and any("initializ" in line.lower() for line in drained):
            self.restarts += 1
            raise self.error(DeviceLost, "the unit restarted (it printed its start-up banner)",
                             "its power was cut: the start-up runs again",
                             cause="the unit restarted (power cycle)")
        if not self.firmware:
            return True
        self._write(encode("V"))
        deadline = time.monotonic() + self.timeout
        while True:
            line = self._next_line(deadline)
            if line is None:
                return False
            parsed = parse_line(line, "V")
            if isinstance(parsed, Reply) and parsed.ok and parsed.text == self.firmware:
                return True

    def query_int(self, cmd: str) -> int:
        try:
            return self.command(cmd).integer()
        except ValueError as exc:
            raise self.error(ProtocolError, f"unexpected answer to {cmd}: {exc}") from None

    def query_float(self, cmd: str) -> float:
        try:
            return self.command(cmd).number()
        except ValueError as exc:
            raise self.error(ProtocolError, f"unexpected answer to {cmd}: {exc}") from None

    # ------------------------------------------------------------------ start-up
    def _startup(self, startup_timeout: float) -> None:
        self.firmware = ""           # (a banner during the start-up is expected, not a restart)
        banner = self._drain(quiet=0.3, limit=min(3.0, startup_timeout))
        if banner:
            self.log.debug("start-up text: %r", banner)
        end = time.monotonic() + startup_timeout
        while True:
            try:
                # echo may still be on: the codec strips it, so ED's reply is recognised
                self.command("ED", timeout=min(1.0, self.timeout), resync=False)
                break
            except DeviceTimeout:
                if time.monotonic() >= end:
                    raise self.error(
                        DeviceTimeout, f"no answer for {startup_timeout:g} s",
                        "check that the unit is powered, the cable, and the baud rate "
                        "(PTU default 9600 8N1; network units on TCP port 4000)") from None
                self._drain(quiet=0.1, limit=0.5)
        self.command("FT")
        self.command("LE")   # keep the limits on: a unit without them drives into its stops
        self.command("I")
        self.firmware = self.command("V").text
        self.res = (self.query_float("PR") * ARCSEC, self.query_float("TR") * ARCSEC)
        if not all(r > 0 for r in self.res):
            raise self.error(ProtocolError, f"resolution reported as {self.res}")
        self.steps_limits = ((self.query_int("PN"), self.query_int("PX")),
                             (self.query_int("TN"), self.query_int("TX")))
        self.steps_speed_bounds = ((self.query_int("PL"), self.query_int("PU")),
                                   (self.query_int("TL"), self.query_int("TU")))
        self.steps_accel = (self.query_int("PA"), self.query_int("TA"))
        self.steps_speed = [self.query_int("PS"), self.query_int("TS")]
        self._last_steps = [self.query_int("PP"), self.query_int("TP")]

    # ------------------------------------------------------------------ units
    def _to_steps(self, axis: int, angle: float) -> int:
        return int(round(self.sign[axis] * angle / self.res[axis]))

    def _to_rad(self, axis: int, steps: float) -> float:
        return self.sign[axis] * steps * self.res[axis]

    def _axis_range(self, axis: int, lo: int, hi: int) -> tuple[float, float]:
        a, b = self._to_rad(axis, lo), self._to_rad(axis, hi)
        return (min(a, b), max(a, b))

    @property
    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return (self._axis_range(0, *self.steps_limits[0]),
                self._axis_range(1, *self.steps_limits[1]))

    @property
    def speed_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        (pl, pu), (tl, tu) = self.steps_speed_bounds
        return ((pl * self.res[0], pu * self.res[0]), (tl * self.res[1], tu * self.res[1]))

    @property
    def resolution(self) -> tuple[float, float]:
        """Radians per position step (pan, tilt), as the unit reported."""
        return self.res

    def info(self) -> dict[str, Any]:
        (p0, p1), (t0, t1) = self.limits
        return {"port": self.port, "firmware": self.firmware,
                "resolution_arcsec": [round(r / ARCSEC, 4) for r in self.res],
                "pan_limits_deg": [round(math.degrees(p0), 3), round(math.degrees(p1), 3)],
                "tilt_limits_deg": [round(math.degrees(t0), 3), round(math.degrees(t1), 3)],
                "speed_bounds_deg_s": [[round(math.degrees(v), 2) for v in ax]
                                       for ax in self.speed_limits]}

    # ------------------------------------------------------------------ hooks
    def _move_to(self, pan: float, tilt: float) -> tuple[float, float]:
        steps = []
        for axis, angle in ((0, pan), (1, tilt)):
            s = self._to_steps(axis, angle)
            lo, hi = self.steps_limits[axis]
            steps.append(min(max(s, lo), hi))   # never send beyond the reported range
        with self._lock:
            self.command("PP", steps[0])
            self.command("TP", steps[1])
            # the previous target bounds the distance (the head may be short of it): the
            # estimate only sizes the wait's timeout, so it errs long, never short
            t_move = max(
                _trapezoid_time(steps[k] - self._last_steps[k], self.steps_speed[k],
                                self.steps_accel[k]) for k in (0, 1))
            self._expected_done = max(self._expected_done, self.clock.now()) + t_move
            self._last_steps = steps
            self._target = list(steps)
            self._reopened = False
        return self._to_rad(0, steps[0]), self._to_rad(1, steps[1])

    def _wait(self, timeout: float | None) -> None:
        if timeout is None:
            remaining = max(0.0, self._expected_done - self.clock.now())
            timeout = self.clock.wall_seconds(remaining) * 1.5 + self.timeout
        self.command("A", timeout=timeout)
        if self._reopened and self._target is not None:
            # the unit went away during the move (a power cycle homes it): never report a
            # move done that the head did not make
            self._reopened = False
            at = [self.query_int("PP"), self.query_int("TP")]
            if any(abs(a - t) > 2 for a, t in zip(at, self._target)):
                raise self.error(MoveInterrupted, f"the unit went away during the move: the "
                                 f"head is at pan {math.degrees(self._to_rad(0, at[0])):.2f}°, "
                                 f"tilt {math.degrees(self._to_rad(1, at[1])):.2f}°, not at the "
                                 f"target", "command the move again")

    def _position(self) -> tuple[float, float]:
        with self._lock:
            return self._to_rad(0, self.query_int("PP")), self._to_rad(1, self.query_int("TP"))

    def _is_moving(self) -> bool:
        # speed alone misses the instant a move starts: compare with the desired position too
        with self._lock:
            if self.query_int("PD") != 0 or self.query_int("TD") != 0:
                return True
            return (self.query_int("PP") != self.query_int("PO")
                    or self.query_int("TP") != self.query_int("TO"))

    def _halt(self) -> None:
        self.command("H")
        self._expected_done = self.clock.now()

    def _set_speed(self, pan_speed: float, tilt_speed: float) -> None:
        ps = int(round(pan_speed / self.res[0]))
        ts = int(round(tilt_speed / self.res[1]))
        self.command("PS", ps)
        self.command("TS", ts)
        self.steps_speed = [ps, ts]

    def _close(self) -> None:
        try:
            self._ser.close()
        except Exception:
            pass
