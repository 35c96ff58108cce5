"""The wire between a device emulator and a real driver: a pseudo-terminal or a TCP socket.

An emulator subclasses :class:`Emulator` and implements ``on_bytes`` (what the unit does with
what it receives) and optionally ``on_tick`` (what it does on its own: streaming, unsolicited
messages). :class:`PtyLink` serves it on ``pty.openpty()``: the driver opens the slave path
exactly as it would open ``/dev/ttyUSB0``. :class:`TcpLink` serves it on a localhost port for
``socket://127.0.0.1:PORT`` (network PTUs speak on TCP 4000).

Faults common to every serial device live here, switched on by the test: garbage bytes
injected, bytes dropped, replies split into pieces, a disconnect (the link closes its end),
and an unplug: :meth:`Link.unplug` / :meth:`Link.replug` (or a plan of outages on a clock,
:meth:`Link.plan_outages`). Unplugged, the port vanishes as a USB-serial adapter's does: the
pty is closed (the driver's open port fails with EIO) and its stable path — a symlink, as
udev's ``/dev/serial/by-id/…`` — is removed until the replug makes a new pty behind it; a TCP
unit closes its connection and stops listening, and listens again on the same port.

Limit: a host that stops reading fills the pty's buffer; the emulator waits for it up to
``Link.overrun_after_s`` (0.5 s of wall time), then drops what it could not write, as a
UART's receiver overruns (counted in ``Link.overrun_bytes``), so an unread port never holds
the emulator's thread, nor its ``close()``.
"""

from __future__ import annotations

import errno
import os
import select
import shutil
import socket
import tempfile
import termios
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from impep.sched import DEVICE_NICE, lower_priority


#: termios speed constant → baud (B9600 → 9600), built once: an emulator checks the line on
#: every frame it sends (100+ a second), and scanning dir(termios) each time cost more than
#: the frame itself
_TERMIOS_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios)
                   if n.startswith("B") and n[1:].isdigit()}


@dataclass
class WireFaults:
    """Faults on the wire, applied to what the emulator sends. Probabilities per write."""

    garbage: float = 0.0         # chance a write is preceded by a few random bytes
    drop_byte: float = 0.0       # chance one byte of a write is lost
    split: bool = False          # writes go out in small pieces with pauses
    disconnected: bool = False   # the unit is unplugged: nothing is read or sent


class Emulator:
    """The device's side of a serial protocol. Subclasses implement :meth:`on_bytes`."""

    #: wall seconds between on_tick calls (the emulator's own scheduling granularity)
    tick_interval = 0.002
    #: nice added to the link's thread: a simulated device yields to the loop (impep.sched)
    nice = DEVICE_NICE

    def __init__(self, seed: int = 0) -> None:
        self.faults = WireFaults()
        self.rng = np.random.default_rng(seed)
        self._link: "Link | None" = None

    def attach(self, link: "Link") -> None:
        self._link = link

    def send(self, data: bytes) -> None:
        """Put bytes on the wire towards the driver (faults applied)."""
        if self._link is not None:
            self._link.send(data)

    def on_connect(self) -> None:
        """Called once when the link is up (start-up banner, WakeUp …)."""

    def on_bytes(self, data: bytes) -> None:  # pragma: no cover - abstract in spirit
        raise NotImplementedError

    def on_tick(self) -> None:
        """Called every ``tick_interval`` wall seconds from the link's thread."""

    def on_unplug(self) -> None:
        """The cable was pulled (the unit keeps its power unless it is powered over it)."""

    def on_replug(self) -> None:
        """The cable is back."""

    def plan_clock(self):
        """The clock a plan of outages is timed on (an emulator with a world: its clock)."""
        return None


class Link:
    """Runs an emulator on a thread, moving bytes between it and a file descriptor."""

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        emulator.attach(self)
        self._fd: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wlock = threading.Lock()
        self.bytes_in = 0
        self.bytes_out = 0
        #: bytes lost because the host did not read for ``overrun_after_s`` (s, wall time)
        self.overrun_bytes = 0
        self.overrun_after_s = 0.5
        self.plugged = True
        self.unplugs = 0
        self._plan: list[tuple[float, float]] = []   # (t_out, t_back) on the plan's clock
        self._plan_clock = None
        self._plan_out = False
        self._plug_lock = threading.RLock()
        #: [t_unplugged, t_replugged or None] of each unplug, on the plan's clock
        self.history: list[list[float | None]] = []

    # -- unplug and replug (the module's notes)
    def unplug(self) -> None:
        """Pull the cable: the port vanishes."""
        with self._plug_lock:
            if not self.plugged:
                return
            self.plugged = False
            self.unplugs += 1
            self.history.append([self._plan_now(), None])
            with self._wlock:
                self._pull()
        self.emulator.on_unplug()

    def replug(self) -> None:
        """Plug the cable back: the port appears again at the same path or address."""
        with self._plug_lock:
            if self.plugged or self._stop.is_set():
                return
            self._plug()
            self.plugged = True
            if self.history:
                self.history[-1][1] = self._plan_now()
        self.emulator.on_replug()

    def plan_outages(self, outages, clock=None) -> None:
        """Unplug at each ``t_out`` and replug at ``t_back`` (pairs, s on ``clock``: by
        default the emulator's :meth:`Emulator.plan_clock`, else wall time), checked on the
        link's thread, so a simulated clock running as fast as possible sees them on time."""
        self._plan_clock = clock if clock is not None else self.emulator.plan_clock()
        self._plan = sorted((float(a), float(b)) for a, b in outages)
        self._plan_out = False

    def _plan_now(self) -> float:
        c = self._plan_clock
        return c.now() if c is not None else time.monotonic()

    def _apply_plan(self) -> None:
        if not self._plan:
            return
        now = self._plan_now()
        t_out, t_back = self._plan[0]
        if now < t_out:
            return
        if self.plugged and not self._plan_out:
            # (a window the clock jumped over while this thread waited is still an unplug,
            # a late one: the replug comes on a later pass, so the driver sees it)
            self._plan_out = True
            self.unplug()
        elif now >= t_back:
            self._plan.pop(0)
            self._plan_out = False
            self.replug()

    def _pull(self) -> None:  # pragma: no cover - each transport has its own
        raise NotImplementedError

    def _plug(self) -> None:  # pragma: no cover
        raise NotImplementedError

    # -- subclass plumbing
    def _read_fd(self) -> int | None:
        return self._fd

    def _write(self, data: bytes) -> None:
        fd = self._read_fd()
        if fd is None:
            return
        view = memoryview(data)
        blocked_since = None
        while view:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                # the host's buffer is full: wait for its reader, but a host that stopped
                # reading loses the bytes, as a UART's receiver overruns (and a close stops it)
                now = time.monotonic()
                blocked_since = now if blocked_since is None else blocked_since
                if self._stop.is_set() or now - blocked_since > self.overrun_after_s:
                    self.overrun_bytes += len(view)
                    return
                time.sleep(0.001)
                continue
            except OSError:
                return
            view = view[n:]
            blocked_since = None

    def send(self, data: bytes) -> None:
        f = self.emulator.faults
        if f.disconnected or not data:
            return
        rng = self.emulator.rng
        if f.garbage and rng.random() < f.garbage:
            data = bytes(rng.integers(0, 256, int(rng.integers(1, 6)), dtype=np.uint8)) + data
        if f.drop_byte and rng.random() < f.drop_byte and len(data) > 1:
            k = int(rng.integers(0, len(data)))
            data = data[:k] + data[k + 1:]
        with self._wlock:
            self.bytes_out += len(data)
            if f.split:
                for i in range(0, len(data), 3):
                    self._write(data[i:i + 3])
                    time.sleep(0.002)
            else:
                self._write(data)

    def start(self) -> "Link":
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__}",
                                        daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        lower_priority(self.emulator.nice)
        connected = False
        while not self._stop.is_set():
            self._apply_plan()
            fd = self._read_fd() if self.plugged else None
            if fd is None:
                time.sleep(self.emulator.tick_interval)
                continue
            if not connected:
                connected = True
                self.emulator.on_connect()
            try:
                r, _, _ = select.select([fd], [], [], self.emulator.tick_interval)
            except (OSError, ValueError):
                if self._on_lost():
                    connected = False
                    continue
                break
            if r:
                try:
                    data = os.read(fd, 4096)
                except OSError as exc:
                    if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                        continue
                    if self._on_lost():
                        connected = False
                        continue
                    break
                if not data:
                    if self._on_lost():
                        connected = False
                        continue
                    break
                if not self.emulator.faults.disconnected:
                    self.bytes_in += len(data)
                    self.emulator.on_bytes(data)
            self.emulator.on_tick()

    def _on_lost(self) -> bool:
        """The other side went away. Return True to keep serving (wait for a new peer)."""
        return False

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def _close_fds(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None


class PtyLink(Link):
    """The emulator on a pseudo-terminal. ``path`` is the slave device for the driver."""

    def __init__(self, emulator: Emulator) -> None:
        super().__init__(emulator)
        self._dir = tempfile.mkdtemp(prefix="impep-serial-")
        #: the stable path the driver opens (a symlink to the current pty, like udev's
        #: /dev/serial/by-id links): it vanishes on unplug and returns on replug
        self.path = os.path.join(self._dir, "ttyFAKE0")
        self._slave: int | None = None
        self._plug()

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)   # no echo, no line discipline: bytes pass as on a real UART
        os.set_blocking(master, False)
        self._fd = master
        self._slave = slave  # kept open so the pty survives the driver reopening it
        self.tty = os.ttyname(slave)
        os.symlink(self.tty, self.path + ".new")
        os.replace(self.path + ".new", self.path)

    def _pull(self) -> None:
        try:
            os.unlink(self.path)
        except OSError:
            pass
        Link._close_fds(self)
        if self._slave is not None:
            try:
                os.close(self._slave)
            except OSError:
                pass
            self._slave = None

    def _on_lost(self) -> bool:
        # a pty master sees EIO while no process holds the slave; we hold it, so keep going
        time.sleep(0.005)
        return not self._stop.is_set()

    def _close_fds(self) -> None:
        with self._wlock:
            self._pull()
        shutil.rmtree(self._dir, ignore_errors=True)

    @property
    def url(self) -> str:
        return self.path

    def line_settings(self) -> tuple[int | None, int] | None:
        """(baud, stop bits) the driver set on the slave, read back with termios.

        A pty moves bytes whatever the speed; an emulator that models a unit's baud rate and
        stop bits compares its own with these (baud is None for a non-standard speed).
        None when the pty is gone.
        """
        if self._slave is None:
            return None
        try:
            attrs = termios.tcgetattr(self._slave)
        except (termios.error, OSError):
            return None
        return _TERMIOS_SPEEDS.get(attrs[5]), 2 if attrs[2] & termios.CSTOPB else 1


class TcpLink(Link):
    """The emulator on a TCP port of 127.0.0.1, one client at a time (like a network PTU)."""

    def __init__(self, emulator: Emulator, port: int = 0) -> None:
        super().__init__(emulator)
        self.port = port
        self._conn: socket.socket | None = None
        self._server: socket.socket | None = None
        self._plug()

    def _plug(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", self.port))
        server.listen(1)
        server.settimeout(0.05)
        self.port = server.getsockname()[1]
        self._server = server

    def _pull(self) -> None:
        conn, self._conn = self._conn, None
        server, self._server = self._server, None
        if conn is not None:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()
        if server is not None:
            server.close()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def _read_fd(self) -> int | None:
        if self._conn is None:
            server = self._server
            if server is None:
                return None
            try:
                conn, _ = server.accept()
            except (socket.timeout, OSError):
                return None
            conn.setblocking(False)
            self._conn = conn
        conn = self._conn
        return None if conn is None else conn.fileno()

    def _on_lost(self) -> bool:
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()
        return not self._stop.is_set()

    def _close_fds(self) -> None:
        with self._wlock:
            self._pull()


def start_link(emulator: Emulator, transport: str, device: str) -> PtyLink | TcpLink:
    """Serve ``emulator`` on a pseudo-terminal (``"pty"``) or a localhost TCP port
    (``"tcp"``) and start it; ``device`` names the fake in the error for anything else."""
    if transport == "pty":
        link: PtyLink | TcpLink = PtyLink(emulator)
    elif transport == "tcp":
        link = TcpLink(emulator)
    else:
        raise ValueError(f"fake {device} transport must be 'pty' or 'tcp', got {transport!r}")
    link.start()
    return link
