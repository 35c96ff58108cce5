"""What a run reports: its summary (written to ``summary.json``).

``objects`` lists each physical object of the run once, ``objects_now`` those in the final
map (:meth:`impep.bvm.live.objects.ObjectTracker.report`): id; centre ``azimuth_deg``,
``elevation_deg`` (neck frame {PT}, degrees, positive left and up), ``distance_m``; ``extent``
([lo, hi] of each); ``p_max``, ``cells``; ``first_seen_s``, ``last_seen_s`` (in the cameras'
view), ``last_in_map_s``; ``looks``, ``in_view_s``; ``heard``, ``heard_nats`` (the auditory
log-odds its cells drew); ``velocity_m_s`` ([x left, y up, z forward]) and ``speed_m_s`` when
it moves, else null.
"""


import threading
from dataclasses import dataclass, field

#: a step that starts more than this after its slot's time counts as a late start (the
#: summary's ``late_starts``; well above the small lateness of the frame poll itself)
LATE_START_NOTICE_MS = 10.0

@dataclass
class RunSummary:
    steps: int = 0
    rate_hz: float = 0.0
    duration_s: float = 0.0
    wall_s: float = 0.0
    stage_ms: dict = field(default_factory=dict)
    jitter_ms: float = 0.0
    gaze: list = field(default_factory=list)        # [t, pan_deg, tilt_deg] per gaze shift
    objects: list = field(default_factory=list)     # every object of the run, each once
    objects_now: list = field(default_factory=list)  # those in the final map
    mean_entropy: float = 0.0
    stopped: str = "duration reached"
    late_slots: int = 0          # step slots skipped because the loop could not keep up
    late_starts: int = 0         # steps started > LATE_START_NOTICE_MS after their slot
    frames_left_out: int = 0     # real time: steps whose frame the busy depth thread could
    #                              not take (the map turned with the head, no filter step)
    filter_steps: int = 0        # steps that updated the map (steps - frames_left_out)
    start_lateness_ms: dict = field(default_factory=dict)   # p50, p95, max after the slot
    scenario: str | None = None
    failed: bool = False
    gaps: list = field(default_factory=list)   # devices away: Gaps.as_list()


#: what the loop runs without, per device away (the status line's words)
WITHOUT = {"stereo": "no vision", "audio": "no audition", "imu": "no inertial",
           "ptu": "PTU away: head still, no gaze"}


@dataclass
class Gap:
    """One device away during a run: from ``start`` to ``end`` (the run's clock, s; None
    while still away), and what its driver saw."""

    device: str
    start: float
    cause: str
    end: float | None = None


class Gaps:
    """The devices away during a run (thread-safe: the readers open and close them)."""

    def __init__(self) -> None:
        self._gaps: list[Gap] = []
        self._lock = threading.Lock()

    def open(self, device: str, t: float, cause: str) -> None:
        """``device`` is away from time ``t`` (no-op if it already is)."""
        with self._lock:
            if not any(g.device == device and g.end is None for g in self._gaps):
                self._gaps.append(Gap(device, float(t), cause))

    def record(self, device: str, start: float, end: float | None, cause: str) -> None:
        """An outage as the device's driver saw it (``end`` None: still away): opens, closes
        or adds the device's gap."""
        with self._lock:
            g = next((g for g in self._gaps if g.device == device and g.end is None), None)
            if g is None:
                g = Gap(device, float(start), cause)
                self._gaps.append(g)
            else:
                g.start = min(g.start, float(start))
            if end is not None:
                g.end = max(float(end), g.start)

    def close(self, device: str, t: float) -> None:
        """``device`` is back at time ``t``."""
        with self._lock:
            for g in self._gaps:
                if g.device == device and g.end is None:
                    g.end = float(t)

    def away(self) -> list[str]:
        """The devices away now."""
        with self._lock:
            return [g.device for g in self._gaps if g.end is None]

    def away_since(self, device: str) -> float | None:
        with self._lock:
            return next((g.start for g in self._gaps if g.device == device and g.end is None),
                        None)

    def __len__(self) -> int:
        return len(self._gaps)

    def status(self) -> str:
        """The status line's words for what the run is without now ('' if nothing)."""
        away = self.away()
        return ("  [" + ", ".join(WITHOUT.get(d, f"{d} away") for d in away) + "]") if away \
            else ""

    def as_list(self, t0: float, t_end: float) -> list[dict]:
        """Each gap with times from the run's start ``t0`` (s); one still open ends at
        ``t_end`` and says so."""
        with self._lock:
            out = []
            for g in self._gaps:
                end = t_end if g.end is None else g.end
                out.append({"device": g.device, "start_s": round(g.start - t0, 3),
                            "end_s": round(end - t0, 3), "duration_s": round(end - g.start, 3),
                            "back": g.end is not None, "cause": g.cause})
            return out
