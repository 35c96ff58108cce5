"""Served over Zenoh against the local driver, side by side in one run.

Rows:
- PTU command round trip: ``position()`` (a query the unit answers) and ``move_to(wait=False)``
  on the fake PTU (the real DP driver on a pseudo-terminal at 9600 baud) opened locally, then
  the same unit served by ``impep-run --serve`` in another process and opened as
  ``zenoh://127.0.0.1:PORT/ptu`` (the unit's serial round trip is inside both).
- IMU sample latency: the driver's arrival time minus the unit's sample instant
  (``t - t_device``) above its minimum over the run (the constant offset between the unit's
  counter and the clock removed), in the reader's hands. Served: that on the host, plus the
  network leg, publication on the host to arrival here (``t_pub`` of the wire format, both
  ``time.monotonic()`` of this one machine), also given alone.
- Stereo across: 640 x 480 mono pairs encoded with the wire format, published as fast as
  possible from one Zenoh session to another over loopback TCP (the transport's capacity);
  and the served fake pair read through ``zenoh://…/stereo`` (paced by the cameras' 15 fps).

Run: ``python benchmarks/bench_net.py`` (``--seconds S`` per measurement, default 3).
Prints one Markdown table. Needs ``eclipse-zenoh`` (``pip install 'impep[net]'``).
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stats_ms(xs) -> str:
    a = np.asarray(xs) * 1e3
    return f"{np.median(a):.2f} / {np.percentile(a, 95):.2f}"


def ptu_round_trips(ptu, seconds: float) -> tuple[list[float], list[float]]:
    pos, mov = [], []
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        t0 = time.perf_counter()
        ptu.position()
        pos.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ptu.move_to(math.radians(2.0 if k % 2 else -2.0), 0.0, wait=False)
        mov.append(time.perf_counter() - t0)
        k += 1
    ptu.halt()
    return pos, mov


def imu_local(seconds: float) -> list[float]:
    from impep.drivers import open_imu
    from impep.fakes.sim.world import World

    w = World.from_scenario("lab", rate=1.0)
    imu = open_imu("fake://", world=w, rate_hz=100.0)
    lat = []
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            s = imu.read(1.0)
            lat.append(s.t - s.t_device)
    finally:
        imu.close()
    a = np.asarray(lat)
    return list(a - a.min())


def imu_served(port: int, seconds: float) -> tuple[list[float], list[float]]:
    from impep.net import wire
    from impep.net.client import keys, open_session, zenoh_config

    lat = []
    session = open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]), "bench")

    def on(sample):
        now = time.monotonic()
        m = wire.decode(sample.payload.to_bytes())
        lat.append((m.fields["t"] - m.fields["t_device"], now - m.fields["t_pub"]))

    sub = session.declare_subscriber(keys("impep", "imu")["stream"], on)
    time.sleep(seconds)
    sub.undeclare()
    session.close()
    a = np.asarray(lat)
    unit = a[:, 0] - a[:, 0].min()
    return list(unit + a[:, 1]), list(a[:, 1])


def stereo_transport(seconds: float) -> tuple[float, float]:
    from impep.net import wire
    from impep.drivers.samples import StereoFrame
    from impep.net.client import open_session, zenoh_config

    port = free_port()
    pub_s = open_session(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), "bench-pub")
    sub_s = open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]), "bench-sub")
    got = {"n": 0, "bytes": 0}
    done = threading.Event()

    def on(sample):
        b = sample.payload.to_bytes()
        wire.to_frame(wire.decode(b))
        got["n"] += 1
        got["bytes"] += len(b)

    sub = sub_s.declare_subscriber("bench/stereo", on)
    pub = pub_s.declare_publisher("bench/stereo")
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (480, 640), dtype=np.uint8)
    time.sleep(0.5)
    k = 0
    t0 = time.perf_counter()
    end = t0 + seconds
    while time.perf_counter() < end:
        pub.put(wire.encode(wire.from_frame(StereoFrame(k / 15, img, img, k))))
        k += 1
    time.sleep(0.3)
    wall = time.perf_counter() - t0
    n, nbytes = got["n"], got["bytes"]
    done.set()
    sub.undeclare()
    pub.undeclare()
    sub_s.close()
    pub_s.close()
    return n / wall, nbytes / wall / 1e6


def stereo_served(port: int, seconds: float) -> tuple[float, float]:
    from impep.drivers import open_stereo

    cam = open_stereo(f"zenoh://127.0.0.1:{port}/stereo", timeout=3.0)
    try:
        cam.grab()
        n, nbytes = 0, 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            f = cam.grab()
            n += 1
            nbytes += f.left.nbytes + f.right.nbytes
        wall = time.perf_counter() - t0
    finally:
        cam.close()
    return n / wall, nbytes / wall / 1e6


def stereo_local(seconds: float) -> tuple[float, float]:
    from impep.drivers import open_stereo
    from impep.fakes.sim.world import World

    w = World.from_scenario("lab", rate=1.0)
    cam = open_stereo("fake://", world=w, advance_clock=False)
    try:
        cam.grab()
        n, nbytes = 0, 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            f = cam.grab()
            n += 1
            nbytes += f.left.nbytes + f.right.nbytes
        wall = time.perf_counter() - t0
    finally:
        cam.close()
    return n / wall, nbytes / wall / 1e6


def start_host(port: int, tmp: str, kinds: str) -> subprocess.Popen:
    log = open(os.path.join(tmp, f"host-{port}.log"), "w")
    proc = subprocess.Popen([sys.executable, "-m", "impep.cli.serve", "--serve",
                             kinds, "--fake", "--scenario", "lab", "--duration",
                             "300", "--listen", f"tcp/127.0.0.1:{port}"],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    end = time.monotonic() + 60
    while "serving" not in open(log.name).read():
        if proc.poll() is not None or time.monotonic() > end:
            proc.kill()
            raise SystemExit(f"the device host did not start: {open(log.name).read()}")
        time.sleep(0.05)
    return proc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="per measurement (default 3)")
    args = ap.parse_args(argv)
    from impep.drivers import open_pantilt
    from impep.fakes.sim.world import World

    sec = args.seconds
    rows = []
    ptu = open_pantilt("fake://", world=World.from_scenario("lab", rate=1.0))
    try:
        lp, lm = ptu_round_trips(ptu, sec)
    finally:
        ptu.close()
    li = imu_local(sec)
    ls = stereo_local(sec)
    lt = stereo_transport(sec)
    with tempfile.TemporaryDirectory() as tmp:
        # the renderer of the fake cameras is CPU-bound: served from its own process so that
        # it does not delay the IMU's and the PTU's host (on a real rig it is the bus's DMA)
        port, cam_port = free_port(), free_port()
        host = start_host(port, tmp, "ptu,imu")
        cam_host = start_host(cam_port, tmp, "stereo")
        try:
            ptu = open_pantilt(f"zenoh://127.0.0.1:{port}/ptu", timeout=3.0)
            try:
                sp, sm = ptu_round_trips(ptu, sec)
            finally:
                ptu.close()
            si, st = imu_served(port, sec)
            ss = stereo_served(cam_port, sec)
        finally:
            for h in (host, cam_host):
                h.terminate()
                try:
                    h.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    h.kill()
                    h.wait(timeout=5)
    rows.append(("PTU `position()` round trip, ms (median / p95)", stats_ms(lp), stats_ms(sp)))
    rows.append(("PTU `move_to(wait=False)` round trip, ms", stats_ms(lm), stats_ms(sm)))
    rows.append(("IMU sample latency above the unit's best case (unit → reader), ms",
                 stats_ms(li), stats_ms(si)))
    rows.append(("IMU sample, host's driver → reader here (the network leg), ms",
                 "0 (same process)", stats_ms(st)))
    rows.append(("stereo 640×480 pairs, fake cameras (15 fps), frames/s; MB/s",
                 f"{ls[0]:.1f}; {ls[1]:.1f}", f"{ss[0]:.1f}; {ss[1]:.1f}"))
    rows.append(("stereo 640×480 pairs, transport flat out, frames/s; MB/s",
                 "–", f"{lt[0]:.0f}; {lt[1]:.0f}"))
    load = os.getloadavg()[0]
    print(f"| measurement ({sec:g} s each, load {load:.1f}) | local driver | served over Zenoh |")
    print("|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
