"""Devices that come back: how long after its port returns each driver is back, and the live
loop through unplugs in real time.

1. **Back after the port returns** (each driver on its fake, real time): the device in use,
   its cable pulled for ``--away`` s, then restored; the time from the return to the first
   call that succeeds, and the calls that failed meanwhile. Peers side by side: the default
   back-off cap (``devices.retry_max_s`` = 0.5 s) and a short one (0.05 s), and for the PTU
   a pty against a TCP socket. The PTU's time includes its whole start-up (banner drained,
   13 queries); a power cycle adds the unit's own initialisation.
2. **The live loop in real time** (``--loop``): the simulated rig at rate 1, a 2 s unplug of
   the PTU, the IMU, the cameras and the audio one after the other; the gaps the summary
   lists against the plan. ``--random N --duration S``: N random unplugs (0.5–3 s each) in an
   S-second run (the issue's 20 in 2 minutes), with the threads left at the end.

Run: ``python benchmarks/bench_recovery.py [--reps 5] [--loop] [--random 20 --duration 120]``.
Prints Markdown.
"""

from __future__ import annotations

import argparse
import math
import statistics
import threading
import time

import numpy as np


def _first_ok(call, limit: float = 10.0) -> tuple[float, int]:
    from impep.drivers import DeviceLost
    t0 = time.monotonic()
    failed = 0
    while time.monotonic() - t0 < limit:
        try:
            call()
            return time.monotonic() - t0, failed
        except DeviceLost:
            failed += 1
            time.sleep(0.005)
    return math.inf, failed


def _realtime_world(scenario: str | None = None):
    from impep.fakes.sim.world import SimClock, World
    return World.from_scenario(scenario, rate=1.0) if scenario else World(clock=SimClock(rate=1.0))


def _open(kind: str, transport: str, retry: float):
    from impep.config import CameraConfig
    from impep.drivers import open_audio, open_imu, open_pantilt, open_stereo
    if kind == "ptu":
        d = open_pantilt(f"fake://?transport={transport}", timeout=0.5, max_retry=retry)
        return d, d.position, d.fake.link.unplug, d.fake.link.replug
    if kind == "imu":
        d = open_imu(f"fake://?transport={transport}", world=_realtime_world(), max_retry=retry)
        return d, lambda: d.read(timeout=0.3), d.fake.link.unplug, d.fake.link.replug
    if kind == "stereo":
        d = open_stereo("fake://", world=_realtime_world("lab"), max_retry=retry,
                        config=CameraConfig(width=160, height=120, focal_px=175.0))
        return (d, lambda: d.grab(timeout=0.3), d.unplug, d.replug)
    d = open_audio("fake://", world=_realtime_world(), max_retry=retry)
    return (d, lambda: d.read_block(1024, timeout=0.3), d.unplug, d.replug)


def back_after_return(reps: int, away: float) -> None:
    print("## Back after the port returns (real time, fakes)\n")
    print(f"{reps} unplugs of {away:g} s each; median and max of the time from the return to "
          f"the first successful call.\n")
    print("| device | transport | retry_max_s | back, median (s) | back, max (s) | "
          "failed calls while away (median) |")
    print("|---|---|---|---|---|---|")
    for kind, transport in (("ptu", "pty"), ("ptu", "tcp"), ("imu", "pty"),
                            ("stereo", "fake"), ("audio", "fake")):
        for retry in (0.5, 0.05):
            dev, use, unplug, replug = _open(kind, transport, retry)
            times, fails = [], []
            try:
                for _ in range(reps):
                    for _ in range(3):
                        use()
                    unplug()
                    t_end = time.monotonic() + away
                    n = 0
                    while time.monotonic() < t_end:
                        try:
                            use()
                        except Exception:
                            n += 1
                        time.sleep(0.01)
                    replug()
                    took, failed = _first_ok(use)
                    times.append(took)
                    fails.append(n + failed)
            finally:
                dev.close()
            print(f"| {kind} | {transport} | {retry:g} | {statistics.median(times):.3f} | "
                  f"{max(times):.3f} | {statistics.median(fails):.0f} |")
    # the PTU power cycle: its own initialisation on top
    from impep.drivers import open_pantilt
    d = open_pantilt("fake://", timeout=0.5, max_retry=0.05)
    try:
        times = []
        for _ in range(reps):
            d.fake.emulator.power_cycle(off_for=away)
            t0 = time.monotonic()
            _first_ok(lambda: _lost_once(d), 10.0)
            took, _ = _first_ok(d.position, 20.0)
            times.append(time.monotonic() - t0 - away)
    finally:
        d.close()
    print(f"\nPTU power cycle ({away:g} s off, then {0.3:g} s of initialisation): back "
          f"{statistics.median(times):.3f} s (median), {max(times):.3f} s (max) after the "
          f"power returned; this includes the silent unit's detection (two timeouts of "
          f"0.5 s and the resynchronisation).\n")


def _lost_once(d) -> None:
    from impep.drivers import DeviceLost
    try:
        d.position()
    except DeviceLost:
        return
    raise DeviceLost("still there", device="ptu")


COARSE = """
[cameras]
width = 160
height = 120
focal_px = 175.0
[bvm]
n = 5
dtheta_deg = 4.0
dphi_deg = 6.0
"""


def live_loop(plan: dict, duration: float, retry: float) -> None:
    from impep.bvm.live import Runtime, open_rig
    from impep.config import parse_rig

    r = parse_rig(COARSE + f"[devices]\nretry_max_s = {retry}\n", "bench-rig.toml")
    before = set(threading.enumerate())
    opened = open_rig(r, fake=True, scenario="lab", rate=1.0)
    rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, scenario="lab")
    try:
        rt.warm_up()                     # (run() warms up again, from the cache: fast)
        w0 = rt.clock.now()              # the plan is from here on the world's clock
        plan = {k: [(a + w0, b + w0) for a, b in v] for k, v in plan.items()}
        opened.ptu.fake.link.plan_outages(plan.get("ptu", []))
        opened.imu.fake.link.plan_outages(plan.get("imu", []))
        opened.stereo.off_bus.extend(plan.get("stereo", []))
        opened.audio.stream_lost.extend(plan.get("audio", []))
        s = rt.run(duration)
    finally:
        opened.close()
    left = [t.name for t in threading.enumerate() if t not in before and t.is_alive()]
    # the summary's times are from the run's first step: back onto the plan's times
    t1 = rt.clock.now() - s.duration_s
    plan = {k: [(a - w0, b - w0) for a, b in v] for k, v in plan.items()}
    t0 = t1 - w0
    print(f"## The live loop in real time: {sum(map(len, plan.values()))} unplugs in "
          f"{duration:g} s (retry_max_s = {retry:g})\n")
    print(f"stopped: {s.stopped}; failed: {s.failed}; {s.steps} steps at {s.rate_hz:.2f} Hz; "
          f"late slots {s.late_slots}; threads left: {left or 'none'}\n")
    print("| device | unplugged (s) | replugged (s) | gap start (s) | gap end (s) | "
          "back after the replug (s) |")
    print("|---|---|---|---|---|---|")
    want = sorted((d, a, b) for d, ws in plan.items() for a, b in ws)
    got = [(g["device"], g["start_s"] + t0, g["end_s"] + t0, g["back"]) for g in s.gaps]
    n_gaps = len(got)
    lags = []
    for dev, a, b in want:
        mine = [g for g in got if g[0] == dev]
        if not mine:
            print(f"| {dev} | {a:.2f} | {b:.2f} | – | – | no gap |")
            continue
        _, gs, ge, back = min(mine, key=lambda g: abs(g[1] - a))
        got.remove((dev, gs, ge, back))
        lag = ge - b if back else math.inf
        lags.append(lag)
        print(f"| {dev} | {a:.2f} | {b:.2f} | {gs:.2f} | {ge:.2f} | "
              f"{lag:.2f}{'' if back else ' (not back)'} |")
    if n_gaps != len(want) or got:
        print(f"\n{n_gaps} gaps for {len(want)} unplugs ({len(got)} matching none)")
    if lags:
        print(f"\nback after the replug: median {statistics.median(lags):.2f} s, max "
              f"{max(lags):.2f} s\n")


def random_plan(n: int, duration: float, seed: int) -> dict:
    kinds = ("ptu", "imu", "stereo", "audio")
    rng = np.random.default_rng(seed)
    plan: dict = {k: [] for k in kinds}
    while sum(map(len, plan.values())) < n:
        dev = kinds[int(rng.integers(len(kinds)))]
        t0, d = float(rng.uniform(3.0, duration - 5.0)), float(rng.uniform(0.5, 3.0))
        if any(a - 1.0 < t0 + d and t0 < b + 1.0 for a, b in plan[dev]):
            continue
        plan[dev].append((round(t0, 2), round(t0 + d, 2)))
    return plan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--away", type=float, default=2.0)
    ap.add_argument("--loop", action="store_true", help="the live loop, one unplug a device")
    ap.add_argument("--random", type=int, default=0, help="N random unplugs in the loop")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--retry", type=float, default=0.5)
    ap.add_argument("--skip-drivers", action="store_true")
    a = ap.parse_args()
    if not a.skip_drivers:
        back_after_return(a.reps, a.away)
    if a.loop:
        # (the world's clock starts when the rig opens: the plan is from then)
        live_loop({"ptu": [(6.0, 8.0)], "imu": [(10.0, 12.0)], "stereo": [(14.0, 16.0)],
                   "audio": [(18.0, 20.0)]}, 20.0, a.retry)
    if a.random:
        live_loop(random_plan(a.random, a.duration, seed=20), a.duration, a.retry)


if __name__ == "__main__":
    main()
