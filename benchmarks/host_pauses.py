"""The host's pauses: time in which this machine ran nothing of ours at all.

On a virtual machine the host can stop every vCPU at once (on this project's Firecracker
guest: for 20–120 ms, about every 0.5 s, with no steal time reported in ``/proc/stat``). A
real-time loop cannot keep a 100 ms slot through a 120 ms pause, whatever it does, so the live
benchmark measures them beside the loop and reports the loop's step times with and without
them.

The probe is a process of its own (its own interpreter lock): it sleeps 1 ms at a time and
records every wake-up that came more than ``threshold`` late. It asks for real-time priority
(SCHED_FIFO, allowed for root or with CAP_SYS_NICE), so that the loop's own threads cannot
delay it; without it the probe runs at normal priority and says so, and its pauses then
include waiting for a core.

    with HostPauseProbe() as probe:
        ...                                  # the measured work
    probe.pauses                             # [(start, end)] in time.monotonic() seconds
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass, field

# the probe's own program: stops at EOF on stdin (the parent closed it, or died)
_PROBE = r"""
import json, os, select, sys, time
rt = True
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except (AttributeError, OSError):
    rt = False
threshold = float(sys.argv[1])
pauses = []
last = time.monotonic()
print("ready", flush=True)
while True:
    ready, _, _ = select.select([sys.stdin], [], [], 0.001)
    now = time.monotonic()
    if now - last > 0.001 + threshold:
        pauses.append((last + 0.001, now))
    last = now
    if ready and not sys.stdin.buffer.read1(1):
        break
print(json.dumps({"realtime": rt, "pauses": pauses}), flush=True)
"""


@dataclass
class HostPauseProbe:
    """Records the host's pauses longer than ``threshold`` s while the ``with`` block runs."""

    threshold: float = 0.005
    realtime: bool = False
    pauses: list[tuple[float, float]] = field(default_factory=list)
    t0: float = 0.0
    t1: float = 0.0
    failed: str | None = None          # why the probe gave no result (then no pauses known)

    def __enter__(self) -> "HostPauseProbe":
        self._proc = subprocess.Popen([sys.executable, "-c", _PROBE, str(self.threshold)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._proc.stdout.readline()          # "ready": the probe is running
        self.t0 = time.monotonic()
        return self

    def __exit__(self, *exc_info) -> None:
        self.t1 = time.monotonic()
        try:
            out, _ = self._proc.communicate(timeout=10.0)
            d = json.loads(out.strip().splitlines()[-1])
            self.realtime = bool(d["realtime"])
            self.pauses = [(a, b) for a, b in d["pauses"] if a >= self.t0]
        except (subprocess.TimeoutExpired, ValueError, IndexError) as err:
            self.failed = f"the probe gave no result ({type(err).__name__})"
            self._proc.kill()
            self._proc.wait()

    def paused_within(self, a: float, b: float) -> float:
        """Seconds of host pause inside [a, b] (time.monotonic())."""
        return sum(max(0.0, min(b, e) - max(a, s)) for s, e in self.pauses)

    def summary(self) -> dict:
        """Count, total share of the time, longest and the number longer than 50 ms."""
        d = [e - s for s, e in self.pauses]
        span = max(self.t1 - self.t0, 1e-9)
        return {"count": len(d), "share": sum(d) / span, "max_ms": max(d, default=0.0) * 1e3,
                "over_50ms": sum(x > 0.05 for x in d), "seconds": span,
                "realtime": self.realtime, "failed": self.failed}


def describe(s: dict) -> str:
    if s.get("failed"):
        return f"not measured: {s['failed']}"
    return (f"{s['count']} pauses > 5 ms in {s['seconds']:.0f} s ({s['share'] * 100:.1f} % of "
            f"the time), {s['over_50ms']} longer than 50 ms, longest {s['max_ms']:.0f} ms"
            + ("" if s["realtime"] else " (probe at normal priority: includes waiting for "
                                        "a core)"))


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    with HostPauseProbe() as probe:
        time.sleep(seconds)
    print("idle machine:", describe(probe.summary()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
