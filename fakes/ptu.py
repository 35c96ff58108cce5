"""The pan-tilt unit's side of the Directed Perception ASCII protocol, moving the world's head.

Modelled on the PTU-D46-17 as its user's manual (Directed Perception, v2.14) describes it:
resolution 185.1428″ per position (half-step), limits PN −3090 / PX 3090 / TN −907 / TX 604,
speed bound PU 2902 positions/s, lower speed bound 31 positions/s, echo on and verbose
feedback at power-up, a start-up banner ending in ``Initializing...``, ``! Illegal Command
Entered`` for what it does not know, refusals in the unit's words for targets and speeds out
of range, unsolicited ``!P``/``!T`` when an axis with limits disabled reaches its hard stop.
Texts the notes do not quote (the banner, the version string, the verbose wording of some
queries) are modelled on the quoted ones.

Motion: each axis is a :class:`~impep.fakes.motor.Axis` of the world's head (radians), driven
with trapezoidal profiles at the unit's speed (PS/TS) and acceleration (PA/TA), in the world's
simulated time. ``A`` answers when the moves are done; on a clock running as fast as possible
the emulator advances the clock to that moment itself (the controller is blocked on ``A``).

Faults, switched on by a test through :attr:`PtuEmulator.faults` (wire) and the attributes of
:class:`PtuFaults` (protocol): garbage bytes, dropped bytes, split writes, a dropped reply, a
late reply, a unit still initialising, unsolicited limit hits, a disconnect.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlparse

from impep.drivers.ptu import ARCSEC, PtuDriver

from .serial_link import Emulator, start_link
from .sim.world import World

_CMD = re.compile(r"^([A-Za-z]{1,2}?)([-+]?\d+)?$")


@dataclass
class PtuModel:
    """The unit's fixed characteristics (PTU-D46-17, half-step)."""

    resolution_arcsec: float = 185.1428
    pan_min: int = -3090
    pan_max: int = 3090
    tilt_min: int = -907
    tilt_max: int = 604
    speed_max: int = 2902          # PU / TU
    speed_floor: int = 31          # hardware minimum for PL / TL
    accel_max: int = 20000
    firmware: str = "Pan-Tilt Controller v2.14.0, (C)1991-2007 Directed Perception, Inc."
    banner: str = ("Pan-Tilt Controller v2.14.0, (C)1991-2007 Directed Perception, Inc., "
                   "All Rights Reserved\r\nInitializing...")
    line_end: str = "\r\n"         # the D46 ends lines with "\r" alone; newer units "\r\n"


@dataclass
class PtuFaults:
    """Protocol-level faults. Counts are consumed as they fire."""

    drop_replies: int = 0            # the next n replies are never sent
    late_replies: int = 0            # the next n replies are sent ``late_by`` wall s late
    late_by: float = 0.5
    initialising_for: float = 0.0    # wall s after connect during which commands are ignored
    limit_hit_after: float | None = None  # wall s after connect: send an unprompted "!P"
    fired: list[str] = field(default_factory=list)


class PtuEmulator(Emulator):
    """The unit. Construct with the world whose head it moves."""

    #: not lowered: the loop's gaze command waits for the unit's answer, which a real PTU gives
    #: within a few ms and a lowered emulator on a busy machine would not
    nice = 0

    def __init__(self, world: World, model: PtuModel | None = None, seed: int = 0) -> None:
        super().__init__(seed=seed)
        self.world = world
        self.model = model or PtuModel()
        self.proto = PtuFaults()
        self.res = self.model.resolution_arcsec * ARCSEC   # rad per position
        self.head = world.head
        self._inbuf = ""
        self._outq: list[tuple[float, str]] = []      # (wall time to send, text)
        self._await_until: float | None = None        # sim time an "A" completes
        self._await_echo = ""
        self._connected_at = time.monotonic()
        self.commands_seen: list[str] = []
        self._backlog: list[str] = []
        self._events: list[tuple[float, str]] = []    # (sim time, unsolicited line)
        self._power_up()

    # ------------------------------------------------------------------ state
    def _power_up(self) -> None:
        m = self.model
        self.echo = True
        self.verbose = True
        self.limits_enabled = True
        self.immediate = True
        self.speed = [1000, 1000]
        self.accel = [2000, 2000]
        self.base = [100, 100]
        self.lower = [m.speed_floor, m.speed_floor]
        self.upper = [m.speed_max, m.speed_max]
        self.pending_target: list[int | None] = [None, None]
        self.saved: dict[str, Any] | None = None
        self._apply_motor_params()

    def _axis(self, k: int):
        return self.head.pan_axis if k == 0 else self.head.tilt_axis

    def _apply_motor_params(self) -> None:
        for k in (0, 1):
            ax = self._axis(k)
            ax.speed = self.speed[k] * self.res
            ax.accel = self.accel[k] * self.res

    def _now(self) -> float:
        return self.world.clock.now()

    def position_steps(self, k: int) -> int:
        return int(round(self._axis(k).position(self._now()) / self.res))

    def _limits(self, k: int) -> tuple[int, int]:
        m = self.model
        return (m.pan_min, m.pan_max) if k == 0 else (m.tilt_min, m.tilt_max)

    # ------------------------------------------------------------------ wire
    def on_connect(self) -> None:
        self._connected_at = time.monotonic()
        self._inbuf = ""
        self._emit(self.model.banner, immediate=True)

    def _emit(self, text: str, immediate: bool = False) -> None:
        """Queue one line for the driver, applying the dropped / late reply faults."""
        if not immediate:
            if self.proto.drop_replies > 0:
                self.proto.drop_replies -= 1
                self.proto.fired.append(f"dropped {text!r}")
                return
            if self.proto.late_replies > 0:
                self.proto.late_replies -= 1
                self.proto.fired.append(f"late {text!r}")
                self._outq.append((time.monotonic() + self.proto.late_by,
                                   text + self.model.line_end))
                return
        self._outq.append((time.monotonic(), text + self.model.line_end))

    def on_bytes(self, data: bytes) -> None:
        initialising = time.monotonic() - self._connected_at < self.proto.initialising_for
        for ch in data.decode("ascii", errors="replace"):
            if ch in " \r\n":
                token, self._inbuf = self._inbuf, ""
                if token and not initialising:
                    self._handle(token)
            elif len(self._inbuf) < 64:
                self._inbuf += ch

    def on_tick(self) -> None:
        now_wall = time.monotonic()
        p = self.proto
        if p.limit_hit_after is not None and now_wall - self._connected_at >= p.limit_hit_after:
            p.limit_hit_after = None
            p.fired.append("limit hit !P")
            self._outq.append((now_wall, "!P" + self.model.line_end))
        due = [e for e in self._events if e[0] <= self._now()]
        if due:
            self._events = [e for e in self._events if e[0] > self._now()]
            for _, text in sorted(due):
                self._outq.append((now_wall, text + self.model.line_end))
        if self._await_until is not None and self._now() >= self._await_until:
            self._await_until = None
            self._emit(self._await_echo)
            backlog, self._backlog = self._backlog, []
            for token in backlog:
                self._handle(token)
        # a serial unit answers in order: a late reply holds back everything behind it
        while self._outq and self._outq[0][0] <= now_wall:
            _, text = self._outq.pop(0)
            self.send(text.encode("ascii"))

    # ------------------------------------------------------------------ replies
    def _reply_ok(self, echo: str, result: str | None = None, verbose: str | None = None) -> None:
        body = "*"
        if result is not None:
            body = f"* {verbose if (self.verbose and verbose) else result}"
        self._emit(f"{echo} {body}" if self.echo else body)

    def _reply_err(self, echo: str, message: str) -> None:
        self._emit(f"{echo} ! {message}" if self.echo else f"! {message}")

    # ------------------------------------------------------------------ commands
    def _handle(self, token: str) -> None:
        self.commands_seen.append(token)
        if self._await_until is not None:
            # the unit is inside "A": what comes in waits until the moves are done
            self._backlog.append(token)
            return
        m = _CMD.match(token)
        if not m:
            self._reply_err(token, "Illegal Command Entered")
            return
        cmd, arg = m.group(1).upper(), m.group(2)
        value = int(arg) if arg is not None else None
        handler = getattr(self, f"_cmd_{cmd}", None)
        if handler is None:
            self._reply_err(token, "Illegal Command Entered")
            return
        handler(token, value)

    # --- positions
    def _set_target(self, echo: str, k: int, target: int) -> None:
        lo, hi = self._limits(k)
        name = "Pan" if k == 0 else "Tilt"
        if self.limits_enabled and target > hi:
            return self._reply_err(echo, f"Maximum allowable {name} position is {hi}")
        if self.limits_enabled and target < lo:
            return self._reply_err(echo, f"Minimum allowable {name} position is {lo}")
        if self.immediate:
            self._start_move(k, target)
        else:
            self.pending_target[k] = target
        self._reply_ok(echo)

    def _start_move(self, k: int, target: int) -> None:
        lo, hi = self._limits(k)
        hard = min(max(target, lo - 50), hi + 50)   # the hard stops sit just past the limits
        ax = self._axis(k)
        t_end = ax.move(self._now(), hard * self.res)
        if hard != target or (not self.limits_enabled and not lo <= target <= hi):
            # an axis driven past its range stops at the hard stop and says so, unprompted,
            # when it gets there
            self._events.append((t_end, "!P" if k == 0 else "!T"))

    def _pos_cmd(self, echo: str, k: int, value: int | None, relative: bool) -> None:
        name = "Pan" if k == 0 else "Tilt"
        if value is None:
            if relative:   # PO/TO as a query: the desired position
                want = int(round(self._axis(k).target / self.res))
                return self._reply_ok(echo, str(want), f"Desired {name} position is {want}")
            pos = self.position_steps(k)
            return self._reply_ok(echo, str(pos), f"Current {name} position is {pos}")
        base = int(round(self._axis(k).target / self.res)) if relative else 0
        self._set_target(echo, k, base + value)

    def _cmd_PP(self, e, v): self._pos_cmd(e, 0, v, False)
    def _cmd_TP(self, e, v): self._pos_cmd(e, 1, v, False)
    def _cmd_PO(self, e, v): self._pos_cmd(e, 0, v, True)
    def _cmd_TO(self, e, v): self._pos_cmd(e, 1, v, True)

    # --- fixed facts
    def _fact(self, echo: str, value: Any, verbose: str, arg: int | None) -> None:
        if arg is not None:
            return self._reply_err(echo, "Illegal argument")
        self._reply_ok(echo, str(value), verbose)

    def _cmd_PR(self, e, v):
        r = self.model.resolution_arcsec
        self._fact(e, f"{r:.4f}", f"{r:.4f} seconds arc per Pan position", v)

    def _cmd_TR(self, e, v):
        r = self.model.resolution_arcsec
        self._fact(e, f"{r:.4f}", f"{r:.4f} seconds arc per Tilt position", v)

    def _cmd_PN(self, e, v): self._fact(e, self.model.pan_min, f"Minimum Pan position is {self.model.pan_min}", v)
    def _cmd_PX(self, e, v): self._fact(e, self.model.pan_max, f"Maximum Pan position is {self.model.pan_max}", v)
    def _cmd_TN(self, e, v): self._fact(e, self.model.tilt_min, f"Minimum Tilt position is {self.model.tilt_min}", v)
    def _cmd_TX(self, e, v): self._fact(e, self.model.tilt_max, f"Maximum Tilt position is {self.model.tilt_max}", v)

    def _cmd_V(self, e, v): self._fact(e, self.model.firmware, self.model.firmware, v)

    def _cmd_PD(self, e, v):
        s = int(round(self._axis(0).velocity(self._now()) / self.res))
        self._fact(e, s, f"Current Pan speed is {s} positions/sec", v)

    def _cmd_TD(self, e, v):
        s = int(round(self._axis(1).velocity(self._now()) / self.res))
        self._fact(e, s, f"Current Tilt speed is {s} positions/sec", v)

    # --- speeds and accelerations
    def _speed_cmd(self, echo: str, k: int, value: int | None) -> None:
        name = "Pan" if k == 0 else "Tilt"
        if value is None:
            s = self.speed[k]
            return self._reply_ok(echo, str(s), f"Target {name} speed is {s} positions/sec")
        if value > self.upper[k]:
            return self._reply_err(echo, f"{name} speed cannot exceed {self.upper[k]} "
                                         f"positions/sec")
        if value < self.lower[k]:
            return self._reply_err(echo, f"{name} speed cannot be less than {self.lower[k]} "
                                         f"positions/sec")
        self.speed[k] = value
        self._apply_motor_params()
        self._reply_ok(echo)

    def _cmd_PS(self, e, v): self._speed_cmd(e, 0, v)
    def _cmd_TS(self, e, v): self._speed_cmd(e, 1, v)

    def _accel_cmd(self, echo: str, k: int, value: int | None) -> None:
        name = "Pan" if k == 0 else "Tilt"
        if value is None:
            a = self.accel[k]
            return self._reply_ok(echo, str(a), f"{name} acceleration is {a} "
                                                f"positions/sec^2")
        if not 1 <= value <= self.model.accel_max:
            return self._reply_err(echo, f"{name} acceleration must be between 1 and "
                                         f"{self.model.accel_max} positions/sec^2")
        self.accel[k] = value
        self._apply_motor_params()
        self._reply_ok(echo)

    def _cmd_PA(self, e, v): self._accel_cmd(e, 0, v)
    def _cmd_TA(self, e, v): self._accel_cmd(e, 1, v)

    def _bound_cmd(self, echo: str, table: list[int], k: int, value: int | None,
                   what: str) -> None:
        name = "Pan" if k == 0 else "Tilt"
        if value is None:
            return self._reply_ok(echo, str(table[k]), f"{what} {name} speed is {table[k]} "
                                                       f"positions/sec")
        if value < self.model.speed_floor:
            return self._reply_err(echo, f"Motor speed cannot be less than "
                                         f"{self.model.speed_floor} pos/sec")
        if value > self.model.speed_max:
            return self._reply_err(echo, f"Motor speed cannot exceed {self.model.speed_max} "
                                         f"pos/sec")
        table[k] = value
        self._reply_ok(echo)

    def _cmd_PU(self, e, v): self._bound_cmd(e, self.upper, 0, v, "Maximum")
    def _cmd_TU(self, e, v): self._bound_cmd(e, self.upper, 1, v, "Maximum")
    def _cmd_PL(self, e, v): self._bound_cmd(e, self.lower, 0, v, "Minimum")
    def _cmd_TL(self, e, v): self._bound_cmd(e, self.lower, 1, v, "Minimum")

    def _base_cmd(self, echo: str, k: int, value: int | None) -> None:
        name = "Pan" if k == 0 else "Tilt"
        if value is None:
            b = self.base[k]
            return self._reply_ok(echo, str(b), f"{name} base speed is {b} positions/sec")
        if not 0 <= value <= self.upper[k]:
            return self._reply_err(echo, f"{name} base speed must be between 0 and "
                                         f"{self.upper[k]} positions/sec")
        self.base[k] = value
        self._reply_ok(echo)

    def _cmd_PB(self, e, v): self._base_cmd(e, 0, v)
    def _cmd_TB(self, e, v): self._base_cmd(e, 1, v)

    # --- execution
    def _no_arg(self, echo: str, value: int | None) -> bool:
        if value is not None:
            self._reply_err(echo, "Illegal argument")
            return False
        return True

    def _cmd_I(self, e, v):
        if self._no_arg(e, v):
            self.immediate = True
            self._reply_ok(e)

    def _cmd_S(self, e, v):
        if self._no_arg(e, v):
            self.immediate = False
            self._reply_ok(e)

    def _cmd_A(self, e, v):
        if not self._no_arg(e, v):
            return
        for k in (0, 1):
            if self.pending_target[k] is not None:
                self._start_move(k, self.pending_target[k])
                self.pending_target[k] = None
        end = max(self.head.pan_axis.end_time(), self.head.tilt_axis.end_time())
        if end <= self._now():
            return self._reply_ok(e)
        self._await_until = end
        self._await_echo = f"{e} *" if self.echo else "*"
        clock = self.world.clock
        if math.isinf(clock.rate):
            clock.advance_to(end)   # the controller is blocked on A: time runs to the end

    def _halt_axes(self, echo: str, value: int | None, axes: tuple[int, ...]) -> None:
        if self._no_arg(echo, value):
            for k in axes:
                self._axis(k).halt(self._now())
                self.pending_target[k] = None
            self._reply_ok(echo)

    def _cmd_H(self, e, v): self._halt_axes(e, v, (0, 1))
    def _cmd_HP(self, e, v): self._halt_axes(e, v, (0,))
    def _cmd_HT(self, e, v): self._halt_axes(e, v, (1,))

    def _cmd_R(self, e, v):
        """Reset: each axis runs to both stops and back to 0, reporting each limit hit."""
        if not self._no_arg(e, v):
            return
        now = self._now()
        dur = 0.0
        for k in (0, 1):
            lo, hi = self._limits(k)
            vmax = self.speed[k]
            dur += (abs(hi - lo) * 2 + abs(hi)) / vmax
            self._axis(k).set_position(now, 0.0)
        self._await_until = now + dur
        self._await_echo = f"{e} !T!T!P!P*" if self.echo else "!T!T!P!P*"
        if math.isinf(self.world.clock.rate):
            self.world.clock.advance_to(now + dur)

    # --- modes and settings
    def _flag(self, echo: str, value: int | None, attr: str, state: bool) -> None:
        if self._no_arg(echo, value):
            setattr(self, attr, state)
            self._reply_ok(echo)

    def _cmd_EE(self, e, v): self._flag(e, v, "echo", True)

    def _cmd_ED(self, e, v):
        if self._no_arg(e, v):
            self.echo = False
            self._reply_ok("")   # the reply already goes out with echo off

    def _cmd_FV(self, e, v): self._flag(e, v, "verbose", True)
    def _cmd_FT(self, e, v): self._flag(e, v, "verbose", False)
    def _cmd_LE(self, e, v): self._flag(e, v, "limits_enabled", True)
    def _cmd_LD(self, e, v): self._flag(e, v, "limits_enabled", False)

    def _cmd_L(self, e, v):
        state = "enabled" if self.limits_enabled else "disabled"
        self._fact(e, state.upper(), f"Position limits {state}", v)

    def _cmd_CI(self, e, v):
        if self._no_arg(e, v):
            self._reply_ok(e)

    # CV (pure velocity control) is not emulated: the fake refuses it rather than pretend.

    def _cmd_DS(self, e, v):
        if self._no_arg(e, v):
            self.saved = {"speed": list(self.speed), "accel": list(self.accel),
                          "base": list(self.base), "lower": list(self.lower),
                          "upper": list(self.upper)}
            self._reply_ok(e)

    def _cmd_DR(self, e, v):
        if self._no_arg(e, v):
            if self.saved:
                for key, val in self.saved.items():
                    setattr(self, key, list(val))
                self._apply_motor_params()
            self._reply_ok(e)

    def _cmd_DF(self, e, v):
        if self._no_arg(e, v):
            echo, verbose = self.echo, self.verbose
            self._power_up()
            self.echo, self.verbose = echo, verbose
            self._reply_ok(e)


# --------------------------------------------------------------------------------------------


class FakePtu:
    """An emulator served on a pty (or TCP), with the world it moves."""

    def __init__(self, world: World | None = None, transport: str = "pty",
                 model: PtuModel | None = None, seed: int = 0) -> None:
        self.world = world if world is not None else World()
        self.emulator = PtuEmulator(self.world, model, seed=seed)
        self.link = start_link(self.emulator, transport, "PTU")

    @property
    def url(self) -> str:
        return self.link.url

    def close(self) -> None:
        self.link.close()


def open_fake_pantilt(url: str = "fake://", *, world: World | None = None,
                      transport: str | None = None, model: PtuModel | None = None,
                      seed: int = 0, **driver_opts: Any) -> PtuDriver:
    """Start the emulator and return the real :class:`PtuDriver` connected to it.

    ``fake://`` serves it on a pseudo-terminal, ``fake://?transport=tcp`` on a localhost TCP
    port (``socket://`` as for a network unit). The emulator stops when the driver closes;
    the driver's ``fake`` attribute gives tests the emulator for fault injection.
    """
    query = parse_qs(urlparse(url).query)
    transport = transport or query.get("transport", ["pty"])[0]
    fake = FakePtu(world, transport, model, seed)
    driver_opts.setdefault("clock", fake.world.clock)
    try:
        driver = PtuDriver(fake.url, **driver_opts)
    except BaseException:
        fake.close()
        raise
    driver.fake = fake  # type: ignore[attr-defined]
    driver.add_close_hook(fake.close)
    return driver
