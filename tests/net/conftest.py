"""Helpers of the network tests: a device host in its own process on loopback, bounded in
time (``--duration``) and killed at the end whatever happens."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh", reason="eclipse-zenoh is not installed (pip install 'impep[net]')")

PY = sys.executable
SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HostProcess:
    """``python -m impep.cli.serve`` in a child process; stderr in a file."""

    def __init__(self, tmp: Path, args: list[str], prefix_cmd: list[str] | None = None,
                 ready_timeout: float = 40.0) -> None:
        self.log = tmp / f"host-{len(list(tmp.glob('host-*.log')))}.log"
        self._fh = open(self.log, "w")
        cmd = (prefix_cmd or []) + [PY, "-m", "impep.cli.serve", *args]
        self.proc = subprocess.Popen(cmd, stdout=self._fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, cwd=tmp)
        end = time.monotonic() + ready_timeout
        while "serving" not in self.text():
            if self.proc.poll() is not None or time.monotonic() > end:
                self.stop()
                pytest.fail(f"the device host did not start: {self.text()[-2000:]}")
            time.sleep(0.05)

    def text(self) -> str:
        return self.log.read_text() if self.log.exists() else ""

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._fh.close()


@pytest.fixture
def rig_file(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(SMALL)
    return p


@pytest.fixture
def start_host(tmp_path, rig_file):
    hosts: list[HostProcess] = []

    def start(*extra: str, kinds: str = "all", port: int | None = None,
              duration: float = 45.0, prefix_cmd=None) -> tuple[HostProcess, int]:
        port = port or free_port()
        args = ["--serve", kinds, "--config", str(rig_file), "--duration", str(duration)]
        if not any(a == "--listen" for a in extra):
            args += ["--listen", f"tcp/127.0.0.1:{port}"]
        h = HostProcess(tmp_path, args + list(extra), prefix_cmd)
        hosts.append(h)
        return h, port

    yield start
    for h in hosts:
        h.stop()


def child(code: str, tmp: Path, name: str, prefix_cmd=None) -> tuple[subprocess.Popen, Path]:
    """Run ``code`` in a Python child with output in a file."""
    log = tmp / f"{name}.log"
    fh = open(log, "w")
    proc = subprocess.Popen((prefix_cmd or []) + [PY, "-c", code], stdout=fh,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    fh.close()
    return proc, log


def wait_text(path: Path, needle: str, timeout: float, proc=None) -> str:
    end = time.monotonic() + timeout
    while True:
        text = path.read_text() if path.exists() else ""
        if needle in text:
            return text
        if time.monotonic() > end or (proc is not None and proc.poll() is not None
                                      and needle not in (path.read_text())):
            raise AssertionError(f"{needle!r} not seen in {path.name}: {text[-2000:]}")
        time.sleep(0.05)
