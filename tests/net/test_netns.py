"""Host and client on two network stacks: two namespaces made here, joined by a veth pair
(addresses that exist only inside them). Skipped with the reason where namespaces cannot be
made (not root, no ip command, a sandbox without CAP_SYS_ADMIN)."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from .conftest import child, free_port, wait_text

HOST_IP, CLIENT_IP = "10.213.7.1", "10.213.7.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def namespaces():
    if shutil.which("ip") is None:
        pytest.skip("no ip command (iproute2) to make network namespaces")
    tag = f"impep{os.getpid() % 100000}"
    host_ns, client_ns = f"{tag}h", f"{tag}c"
    r = _ip("netns", "add", host_ns)
    if r.returncode != 0:
        pytest.skip(f"network namespaces not permitted here: {r.stderr.strip()}")
    try:
        steps = [("netns", "add", client_ns),
                 ("link", "add", f"{tag}a", "type", "veth", "peer", "name", f"{tag}b"),
                 ("link", "set", f"{tag}a", "netns", host_ns),
                 ("link", "set", f"{tag}b", "netns", client_ns),
                 ("-n", host_ns, "addr", "add", f"{HOST_IP}/24", "dev", f"{tag}a"),
                 ("-n", client_ns, "addr", "add", f"{CLIENT_IP}/24", "dev", f"{tag}b"),
                 ("-n", host_ns, "link", "set", f"{tag}a", "up"),
                 ("-n", client_ns, "link", "set", f"{tag}b", "up"),
                 ("-n", host_ns, "link", "set", "lo", "up"),
                 ("-n", client_ns, "link", "set", "lo", "up")]
        for s in steps:
            r = _ip(*s)
            if r.returncode != 0:
                pytest.skip(f"cannot set up the veth pair (ip {' '.join(s)}): "
                            f"{r.stderr.strip()}")
        yield host_ns, client_ns
    finally:
        for ns in (host_ns, client_ns):
            _ip("netns", "del", ns)   # takes its end of the veth pair with it


def test_host_and_client_in_two_namespaces(namespaces, start_host, tmp_path):
    host_ns, client_ns = namespaces
    port = free_port()
    host, _ = start_host("--listen", f"tcp/{HOST_IP}:{port}", "--insecure", kinds="ptu,imu",
                         prefix_cmd=["ip", "netns", "exec", host_ns])
    code = f"""
import math
from impep.drivers import open_imu, open_pantilt
p = open_pantilt('zenoh://{HOST_IP}:{port}/ptu', timeout=5.0)
i = open_imu('zenoh://{HOST_IP}:{port}/imu', timeout=5.0)
p.move_to(math.radians(5), 0.0, wait=True, timeout=10)
s = [i.read() for _ in range(10)]
print('pan', round(math.degrees(p.position()[0]), 1), 'imu', len(s), flush=True)
p.close(); i.close()
"""
    proc, log = child(code, tmp_path, "ns-client", ["ip", "netns", "exec", client_ns])
    try:
        proc.wait(timeout=40)
        text = wait_text(log, "pan", 1)
        assert "pan 5.0 imu 10" in text
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    # the loopback of this machine does not reach the host in its namespace
    from impep.drivers import open_pantilt
    from impep.drivers.errors import DeviceNotFound
    with pytest.raises(DeviceNotFound):
        open_pantilt(f"zenoh://127.0.0.1:{port}/ptu", timeout=0.5)
