"""What a run reports: its summary (written to ``summary.json``).

``objects`` lists each physical object of the run once, ``objects_now`` those in the final
map (:meth:`impep.bvm.live.objects.ObjectTracker.report`): id; centre ``azimuth_deg``,
``elevation_deg`` (neck frame {PT}, degrees, positive left and up), ``distance_m``; ``extent``
([lo, hi] of each); ``p_max``, ``cells``; ``first_seen_s``, ``last_seen_s`` (in the cameras'
view), ``last_in_map_s``; ``looks``, ``in_view_s``; ``heard``, ``heard_nats`` (the auditory
log-odds its cells drew); ``velocity_m_s`` ([x left, y up, z forward]) and ``speed_m_s`` when
it moves, else null.
"""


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
