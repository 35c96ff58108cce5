"""Host and client as two processes on loopback: every device served, the motor side's
limits and watchdog, the live loop on served fakes, and a host that dies mid-run."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from impep.drivers import open_audio, open_imu, open_pantilt, open_stereo
from impep.drivers.errors import DeviceNotFound, LimitError
from impep.net import wire

from .conftest import SMALL, child, free_port, wait_text


def url(port: int, kind: str) -> str:
    return f"zenoh://127.0.0.1:{port}/{kind}"


def test_every_device_served_behind_its_interface(start_host):
    _host, port = start_host()
    ptu = open_pantilt(url(port, "ptu"), timeout=3.0)
    imu = open_imu(url(port, "imu"), timeout=3.0, rate_hz=100.0, baudrate=0)
    audio = open_audio(url(port, "audio"), timeout=3.0, samplerate=44100, block=2048)
    cam = open_stereo(url(port, "stereo"), timeout=3.0, fps=15.0, pair_tolerance=0.005)
    try:
        (p0, p1), (t0, t1) = ptu.limits
        assert p0 < 0 < p1 and t0 < 0 < t1
        sent = ptu.move_to(math.radians(10), math.radians(-5), wait=True, timeout=10)
        pan, tilt = ptu.position()
        assert pan == pytest.approx(sent[0], abs=math.radians(0.2))
        assert tilt == pytest.approx(sent[1], abs=math.radians(0.2))
        assert not ptu.is_moving()
        # clamped by the interface as a local driver would
        assert ptu.move_to(10.0, 0.0, wait=False)[0] == pytest.approx(p1)
        ptu.halt()

        frames = [cam.grab() for _ in range(3)]
        assert all(f.left.shape == (240, 320) and f.left.dtype == np.uint8 for f in frames)
        assert frames[0].index < frames[1].index < frames[2].index
        # the capture times are the host's (the simulated rig's clock, frame k at k / fps)
        assert all(f.t == pytest.approx(f.index / cam.fps) for f in frames)
        rig = cam.true_rig()
        assert (rig.width, rig.height) == (320, 240)
        assert rig.focal_px == pytest.approx(350, rel=0.05)

        samples = [imu.read() for _ in range(20)]
        counters = [s.counter for s in samples]
        assert counters == sorted(counters) and len(set(counters)) == 20
        assert np.linalg.norm(samples[-1].acc) == pytest.approx(9.81, rel=0.1)
        assert imu.rate_hz == 100.0

        a = audio.read_block(1000)
        b = audio.read_block(3000)
        assert a.data.shape == (1000, 2) and b.data.shape == (3000, 2)
        # contiguous, on the host's times, unless a loaded host or client lost blocks between
        # the reads, which is then counted as a gap
        gaps = audio.stats.gaps
        assert b.t == pytest.approx(a.t + 1000 / 44100, abs=1e-9) or \
            (gaps > 0 and b.t > a.t + 1000 / 44100), (a.t, b.t, gaps)
        # playrec runs on the host (the binaural calibration's sweep uses it)
        tone = 0.3 * np.sin(2 * np.pi * 1000 * np.arange(4410) / 44100)
        rec = audio.playrec(tone, timeout=3.0)
        assert rec.shape == (4410, 2) and rec.dtype == np.float32
        assert np.sqrt(np.mean(rec[:, 0] ** 2)) > 1e-3     # the loudspeaker was heard
        assert "served" in ptu.info() and "host firmware" in ptu.info()
    finally:
        for d in (ptu, imu, audio, cam):
            d.close()


def test_host_refuses_beyond_limits_whatever_the_client_sends(start_host):
    _host, port = start_host(kinds="ptu")
    ptu = open_pantilt(url(port, "ptu"), timeout=3.0)
    try:
        before = ptu.position()
        (p0, p1), _ = ptu.limits
        # bypass the interface's clamp: a raw command straight onto the wire
        with pytest.raises(LimitError, match="refused by the device host.*outside"):
            ptu._call("move_to", pan=p1 + 0.3, tilt=0.0)
        with pytest.raises(LimitError, match="refused by the device host.*speed"):
            ptu._call("set_speed", pan_speed=100.0, tilt_speed=0.5)
        with pytest.raises(ValueError, match="does not know the command 'selfdestruct'"):
            ptu._call("selfdestruct")
        time.sleep(0.3)
        assert ptu.position() == pytest.approx(before, abs=1e-6)   # nothing moved
        assert not ptu.is_moving()
    finally:
        ptu.close()


def test_no_host_is_a_clear_device_not_found():
    port = free_port()
    with pytest.raises(DeviceNotFound, match="no device host serving ptu.*--serve ptu"):
        open_pantilt(url(port, "ptu"), timeout=0.5)
    with pytest.raises(ValueError, match="names device 'imu'; a ptu URL"):
        open_pantilt(f"zenoh://127.0.0.1:{port}/imu")
    with pytest.raises(ValueError, match="unknown parameter"):
        open_imu(f"zenoh://127.0.0.1:{port}/imu?colour=red")


def test_client_killed_mid_move_host_halts_the_ptu(start_host, tmp_path):
    host, port = start_host("--heartbeat-timeout", "0.5", kinds="ptu")
    code = f"""
import math, time
from impep.drivers import open_pantilt
p = open_pantilt({url(port, 'ptu')!r}, timeout=3.0)
p.set_speed(math.radians(10), math.radians(10))
p.move_to(p.limits[0][0], 0.0, wait=False)       # a long, slow move to the far limit
print('moving', flush=True)
time.sleep(60)
"""
    proc, log = child(code, tmp_path, "client")
    try:
        wait_text(log, "moving", 30, proc)
        # watch the published PTU state, as any observer would (no commands: no heartbeat)
        from impep.net.client import keys, open_session, zenoh_config
        states = []
        session = open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]), "observer")
        sub = session.declare_subscriber(keys("impep", "ptu")["stream"], lambda s: states.append(
            (time.monotonic(), wire.decode(s.payload.to_bytes()).fields)))
        try:
            end = time.monotonic() + 10
            while not (states and states[-1][1]["moving"]) and time.monotonic() < end:
                time.sleep(0.05)
            assert states and states[-1][1]["moving"], "the PTU never started moving"
            # another client, alive and beating but never commanding, must not cover for it
            bystander = open_pantilt(url(port, "ptu"), timeout=3.0)
            proc.kill()
            proc.wait(timeout=5)
            t_kill = time.monotonic()
            end = t_kill + 5
            while not (states and not states[-1][1]["moving"]) and time.monotonic() < end:
                time.sleep(0.02)
            last = states[-1][1]
            assert not last["moving"] and last["watchdog_halts"] == 1
            stopped_at = next(t for t, f in states if t > t_kill and not f["moving"])
            # halted after the timeout (0.5 s), the watchdog's tick and the unit's reply; the
            # slack is for a loaded machine (unhalted, the move would go on for ~25 s)
            assert stopped_at - t_kill < 0.5 + 2.0
            pan_then = last["pan"]
            time.sleep(0.4)
            assert states[-1][1]["pan"] == pytest.approx(pan_then, abs=1e-4)   # stays put
            assert states[-1][1]["pan"] > math.radians(-150)   # far from the far limit
            bystander.close()
        finally:
            sub.undeclare()
            session.close()
        assert "PTU halted" in host.text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


def _runtime(port: int):
    from impep.bvm.live import Runtime
    from impep.bvm.live.rig import fake_cue_table_path
    from impep.calibration.binaural_table import BinauralTable
    from impep.config import parse_rig

    rig = parse_rig(SMALL, "client-rig.toml")
    devs = dict(ptu=open_pantilt(url(port, "ptu"), timeout=3.0),
                stereo=open_stereo(url(port, "stereo"), timeout=3.0),
                audio=open_audio(url(port, "audio"), timeout=3.0),
                imu=open_imu(url(port, "imu"), timeout=3.0))
    rt = Runtime(rig, **devs, stereo_rig=devs["stereo"].true_rig(),
                 cue_table=BinauralTable.load(fake_cue_table_path()))
    return rt, devs


def write_stereo_yaml(rig, path) -> None:
    """The served cameras' rig as the stereo.yaml impep-calibrate stereo writes (rectified:
    identity rotations, no distortion)."""
    import cv2
    f, cx, cy, b = rig.focal_px, rig.cx, rig.cy, rig.baseline_m
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    P1 = np.hstack([K, np.zeros((3, 1))])
    P2 = P1.copy()
    P2[0, 2] += rig.doff
    P2[0, 3] = -f * b
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, m in (("K1", K), ("D1", np.zeros((1, 5))), ("R1", np.eye(3)), ("P1", P1),
                    ("K2", K), ("D2", np.zeros((1, 5))), ("R2", np.eye(3)), ("P2", P2)):
        fs.write(name, m)
    fs.write("image_width", int(rig.width))
    fs.write("image_height", int(rig.height))
    fs.release()


def test_live_loop_on_served_devices_then_host_dies(start_host, tmp_path):
    import subprocess
    import sys

    from impep.bvm.live.rig import fake_cue_table_path

    host, port = start_host()
    # 1. impep-run itself, every device served from the host process
    cam = open_stereo(url(port, "stereo"), timeout=3.0)
    try:
        write_stereo_yaml(cam.true_rig(), tmp_path / "stereo.yaml")
    finally:
        cam.close()
    client_rig = tmp_path / "client.toml"
    client_rig.write_text(
        "[devices]\n" + "".join(f'{k} = "{url(port, k)}"\n' for k in ("ptu", "imu", "audio",
                                                                        "stereo"))
        + SMALL + f'calibration = "{tmp_path / "stereo.yaml"}"\n'
        + f'[audio]\ncalibration = "{fake_cue_table_path()}"\n')
    run = subprocess.run([sys.executable, "-m", "impep.cli.run", "--config", str(client_rig),
                          "--duration", "2", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "steps in" in run.stdout and "duration reached" in run.stdout, run.stdout
    import json
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["steps"] >= 3 and not summary["failed"]
    # 2. the loop in this process; the host dies under it
    rt, devs = _runtime(port)
    try:
        def kill_after_a_step():      # the host dies once the loop runs, however slow the host
            deadline = time.monotonic() + 60.0
            while rt.summary.steps < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            host.kill()

        killer = threading.Thread(target=kill_after_a_step, daemon=True)
        killer.start()
        s = rt.run(30.0)
        killer.join(timeout=70.0)
        assert s.steps >= 1
        assert s.failed
        assert "device host" in s.stopped and ("fell silent" in s.stopped
                                               or "did not answer" in s.stopped), s.stopped
        assert all(not r.is_alive() for r in rt.readers)
        assert rt.inertial.estimate is not None  # the IMU was read while the host lived
    finally:
        for d in devs.values():
            d.close()
