"""The live loop with each stereo matcher and each pooling of a column's pixels, side by side.

Rows: the matcher (``c2f``, the default, and ``coarse``) × the vision model's count of
readings per column: per matching window (κ = min(Σλ / pixels_per_match, 1), today's) and per
pixel (κ = min(Σλ, 1), the pooling before it, whose weight saturates once Σλ ≥ 1).

Columns: the Fig. 16 acceptance probe (two_speakers, 20 s of simulated time at 320 × 240, as
``tests/bvm/live/test_acceptance.py``): confident cells (P(O=1) > 0.75, summed over the
steps), the stray ones among them (not within 0.2 m of an object) against the test's bound of
0.5 %, and when each speaker was found; and the crossing scene (12 s at the rig's 640 × 480):
the objects reported and the mover's speed (the scenario's 0.25 m/s).

Run: ``python benchmarks/bench_live_matchers.py``. Prints Markdown.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "bvm" / "live"))

from test_acceptance import SMALL, SceneProbe  # noqa: E402

import impep.bvm  # noqa: E402
from impep.bvm.live import Runtime, open_rig  # noqa: E402
from impep.bvm.vision_model import VisionModel  # noqa: E402
from impep.config import parse_rig  # noqa: E402
from impep.sched import passive_openmp  # noqa: E402


def run(scenario: str, duration: float, matcher: str, rig_text: str, probe=None):
    """(summary, wall s) of one simulated run with ``matcher``."""
    rig = parse_rig(rig_text, "bench.toml")
    opened = open_rig(rig, fake=True, scenario=scenario, rate=math.inf)
    opened.stereo_rig = opened.stereo_rig.with_settings(matcher=matcher)
    if probe is not None:
        probe.world = opened.world
    rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=None,
                 scenario=scenario, record=probe)
    t = time.perf_counter()
    try:
        s = rt.run(duration)
    finally:
        opened.close()
    return s, time.perf_counter() - t


def main() -> None:
    passive_openmp()          # as the programs run (impep.cli): before any parallel kernel
    print("| matcher | readings per column | Fig. 16: stray / confident cells (bound 0.5 %) "
          "| speakers found (s) | crossing: objects | mover's speed (m/s, 0.25 ± 30 %) "
          "| wall (s) |")
    print("|---|---|---:|---|---:|---:|---:|")
    for matcher in ("c2f", "coarse"):
        for label, m in (("per matching window (today)", None), ("per pixel (before)", 1.0)):
            # the loop builds its vision model from impep.bvm: give it this pooling
            impep.bvm.VisionModel = functools.partial(VisionModel, pixels_per_reading=m)
            try:
                probe = SceneProbe(None, ("speaker_right", "speaker_left"))
                _, w1 = run("two_speakers", 20.0, matcher, SMALL, probe)
                s, w2 = run("crossing", 12.0, matcher, "")
            finally:
                impep.bvm.VisionModel = VisionModel
            speeds = [o["speed_m_s"] for o in s.objects if o["speed_m_s"] is not None]
            print(f"| {matcher} | {label} | {probe.stray} / {probe.confident} "
                  f"({probe.stray / max(probe.confident, 1):.2%}) | "
                  f"right {probe.found['speaker_right']}, left {probe.found['speaker_left']} "
                  f"| {len(s.objects)} | {', '.join(f'{v:.2f}' for v in speeds) or '–'} "
                  f"| {w1 + w2:.0f} |", flush=True)


if __name__ == "__main__":
    main()
