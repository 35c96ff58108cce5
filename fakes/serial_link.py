"""The wire between a device emulator and a real driver: a pseudo-terminal or a TCP socket.

An emulator subclasses :class:`Emulator` and implements ``on_bytes`` (what the unit does with
what it receives) and optionally ``on_tick`` (what it does on its own: streaming, unsolicited
messages). :class:`PtyLink` serves it on ``pty.openpty()``: the driver opens the slave path
exactly as it would open ``/dev/ttyUSB0``. :class:`TcpLink` serves it on a localhost port for
``socket://127.0.0.1:PORT`` (network PTUs speak on TCP 4000).

Faults common to every serial device live here, switched on by the test: garbage bytes
injected, bytes dropped, replies split into pieces, a disconnect (the link closes its end).
"""

from __future__ import annotations

import errno
import os
import select
import socket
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

    # -- subclass plumbing
    def _read_fd(self) -> int | None:
        return self._fd

    def _write(self, data: bytes) -> None:
        fd = self._read_fd()
        if fd is None:
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            except OSError:
                return
            view = view[n:]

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
            fd = self._read_fd()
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
        master, slave = os.openpty()
        tty.setraw(slave)   # no echo, no line discipline: bytes pass as on a real UART
        self._fd = master
        self._slave = slave  # kept open so the pty survives the driver reopening it
        self.path = os.ttyname(slave)
        os.set_blocking(master, False)

    def _on_lost(self) -> bool:
        # a pty master sees EIO while no process holds the slave; we hold it, so keep going
        time.sleep(0.005)
        return not self._stop.is_set()

    def _close_fds(self) -> None:
        super()._close_fds()
        if self._slave is not None:
            try:
                os.close(self._slave)
            except OSError:
                pass
            self._slave = None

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
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen(1)
        self._server.settimeout(0.05)
        self.port = self._server.getsockname()[1]
        self._conn: socket.socket | None = None

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def _read_fd(self) -> int | None:
        if self._conn is None:
            try:
                conn, _ = self._server.accept()
            except (socket.timeout, OSError):
                return None
            conn.setblocking(False)
            self._conn = conn
        return self._conn.fileno()

    def _on_lost(self) -> bool:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        return not self._stop.is_set()

    def _close_fds(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._server.close()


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
