"""The wire's own limits: a host that stops reading a streaming unit."""

from __future__ import annotations

import os
import threading
import time

from fakes.serial_link import Emulator, PtyLink


class _Streamer(Emulator):
    """A unit that streams 1 kB on every tick, whoever listens."""

    def on_bytes(self, data: bytes) -> None:
        pass

    def on_tick(self) -> None:
        self.send(bytes(1024))


def test_an_unread_port_overruns_instead_of_holding_the_emulator_and_its_close():
    link = PtyLink(_Streamer())
    link.overrun_after_s = 0.05
    fd = os.open(link.path, os.O_RDWR | os.O_NOCTTY)    # the host opens it, then never reads
    try:
        link.start()
        deadline = time.monotonic() + 10.0
        while link.overrun_bytes == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link.overrun_bytes > 0          # the pty's buffer filled and bytes were lost
        closer = threading.Thread(target=link.close)
        closer.start()
        closer.join(timeout=5.0)
        assert not closer.is_alive()           # before: close() waited on the write forever
        assert not link._thread.is_alive()
    finally:
        os.close(fd)
