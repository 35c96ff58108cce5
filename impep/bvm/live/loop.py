"""The live loop (``impep-run``): devices → perception → BVM → exploration → gaze → PTU.

One reader thread per streaming device keeps its newest output (the stereo frame, the binaural
cues since the last step, the inertial estimate). The loop runs regular time steps (Ferreira
et al. 2011, sec. 6): step k is due at t0 + k·Δt (a step up to ``rig.runtime.late_start`` of a
period late still takes its slot, a later one the next it can make: :mod:`.slots`); it waits for a
stereo frame newer than the last one it used (so steps stay evenly spaced and never reuse a
frame), then

1. egomotion: the head's rotation since the last step, from the PTU's encoders (the index
   shift of Ferreira et al. 2011, sec. 4.1.1); the inertial estimate is logged beside it;
2. vision: the frame goes to the depth thread (:mod:`.depth_worker`, ``rig.runtime.
   depth_thread``), which hands back the previous frame's cyclopean depth and vision-model
   log-likelihoods, moved by the cells the map turned since (one step of latency; in real
   time the step waits for a thread still busy with the previous frame only until
   ``rig.runtime.depth_wait`` of a period past its slot: then this frame is left out and the
   step ends here, the map turned with the head, the cues since dropped; that evidence
   enters at a later step, moved by all the turn since; with ``depth_thread = false`` the
   step computes its own frame's depth instead);
3. the auditory sensor model on the cue vectors since the last step (pooled);
4. one filter step with the summed log-likelihoods;
5. exploration: entropy, frontier, utility; the gaze chooser;
6. a non-blocking gaze command to the PTU.

On a simulated clock running as fast as possible the loop is the clock's controller: it
advances time to each step and waits (in wall time) until every reader has caught up, so a
fake run is reproducible and runs as fast as the machine allows.

A stop request (Ctrl-C), the end of ``duration``, or a device failing ends the loop cleanly:
the PTU halted, every device closed, the last map written, and the reason in the summary.
A device that goes away and comes back is a gap, not a failure (:mod:`.readers`): without
the cameras the steps run on audition alone (neutral visual evidence), without audio or the
IMU on what is left; without the PTU the steps are held (no gaze command: the head must not
move blind) until it is back, and the run stops only when it has been away longer than
``rig.runtime.ptu_outage_s``. The status line names what is away; the summary lists the gaps.
"""


import gc
import logging
import math
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np

from impep.drivers.bag import ReplayClock
from impep.drivers.errors import DeviceError, DeviceLost, DeviceTimeout, EndOfRecording
from impep.sched import DEVICE_NICE

from .audition import AUDIO_STEP_LOGODDS, HeadMotion, auditory_salience, pool_cues
from .depth_worker import untilt
from .objects import ObjectTrack, ObjectTracker
from .readers import NO_FRAME, CueBuffer, InertialState, LatestFrame, PtuGone, PtuWatch, Reader
from .slots import next_slot
from .summary import LATE_START_NOTICE_MS, Gaps, RunSummary
from ..snapshot import OutputError, write_json

log = logging.getLogger("impep.bvm.live")

def shift_like_map(a: np.ndarray, si: int, sj: int, wrap_theta: bool) -> np.ndarray:
    """``a`` (n, nθ, nφ) moved by (si, sj) whole cells as the filter's egomotion shift moves
    the map; what enters from outside is 0."""
    if si:
        a = np.roll(a, si, axis=1)
        if not wrap_theta:
            if si > 0:
                a[:, :si] = 0.0
            else:
                a[:, si:] = 0.0
    if sj:
        a = np.roll(a, sj, axis=2)
        if sj > 0:
            a[:, :, :sj] = 0.0
        else:
            a[:, :, sj:] = 0.0
    return a

# --------------------------------------------------------------------------------------------
# The loop


@dataclass
class _Pace:
    """Where a run is on its step grid, and what it has measured of its own timing."""

    t_start: float
    slot: int = 0
    last_seq: int = 0
    last_status: float = -math.inf
    without: str = ""             # the status line's words for the devices away
    last_snapshot: float = field(default=-math.inf)
    last_objects: float = field(default=-math.inf)
    step_times: list[float] = field(default_factory=list)
    start_lateness: list[float] = field(default_factory=list)   # s after the slot's time

    def __post_init__(self) -> None:
        self.last_snapshot = self.last_objects = self.t_start


class Runtime:
    """The BVM live loop on a set of opened devices.

    Parameters
    ----------
    rig : :class:`impep.config.RigConfig`.
    ptu, stereo, audio, imu : opened devices (audio and imu may be None).
    stereo_rig : :class:`impep.vision.StereoRig` of the cameras.
    cue_table : :class:`impep.calibration.binaural_table.BinauralTable` or None (no audition).
    out : directory for snapshots, pictures and the summary (None: nothing written).
    status : called with a status line about once a second.
    """

    def __init__(self, rig, *, ptu, stereo, audio=None, imu=None, stereo_rig, cue_table=None,
                 out: Path | None = None, status: Callable[[str], None] | None = None,
                 snapshot_every: float = 5.0, record=None, scenario: str | None = None,
                 rate_hz: float | None = None,
                 tap: Callable[[str, object], None] | None = None) -> None:
        from impep.bvm import AuditoryModel, Grid, OccupancyFilter, VisionModel
        from impep.bvm.exploration import Explorer, GazeChooser

        self.rig = rig
        self.ptu, self.stereo, self.audio, self.imu = ptu, stereo, audio, imu
        self.stereo_rig = stereo_rig
        self.clock = ptu.clock
        self.fast = math.isinf(self.clock.rate)
        self.rate_hz = float(rate_hz or rig.runtime.rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.grid = Grid.from_config(rig.bvm)
        self.filter = OccupancyFilter.from_config(rig.bvm, self.grid, step_s=self.dt)
        self.vision = VisionModel(self.grid, prior=rig.bvm.prior_occupancy)
        self.audition = (AuditoryModel(self.grid, cue_table)
                         if cue_table is not None and audio is not None else None)
        self.explorer = Explorer(self.grid)
        self.explorer.attach(self.filter)   # the step finds the frontier terms
        self._table_phi = None
        if cue_table is not None:
            half = 0.5 * (float(np.max(np.diff(cue_table.elevations))) if
                          len(cue_table.elevations) > 1 else 0.0)
            self._table_phi = (float(cue_table.elevations[0]) - half,
                               float(cue_table.elevations[-1]) + half)
        self.chooser = GazeChooser(self.grid, ptu.limits)
        self.out = Path(out) if out is not None else None
        self.status = status
        self.snapshot_every = snapshot_every
        self._undrawn: list[Path] = []  # snapshots whose pictures are drawn at the end
        self._snapshots: list[Path] = []    # every snapshot, for the strip (map_strip.png)
        self.record = record
        self.tap = tap            # the bag recording: (stream kind, item), never blocking
        self.scenario = scenario
        self.stop_event = threading.Event()
        self.readers: list[Reader] = []
        self._loose: set[str] = set()         # readers the steps do not wait for
        self.frames = LatestFrame()
        self.cues = None
        self.head_motion = HeadMotion()     # gaze shifts, for the cue integration
        self.inertial = None
        self.summary = RunSummary(scenario=scenario)
        self.gaps = Gaps()
        self.ptu_watch = PtuWatch(ptu, self.gaps, self.clock, rig.runtime.ptu_outage)
        self._stage: dict[str, list[float]] = defaultdict(list)
        cam = rig.cameras
        self.objects = ObjectTracker(self.grid, rig.bvm.threshold,
                                     (math.atan2(cam.width / 2, cam.focal_px),
                                      math.atan2(cam.height / 2, cam.focal_px)))
        self.objects_every = 0.5        # s of clock time between object searches
        self.depth_worker = None        # started with the readers (rig.runtime.depth_thread)
        self._threads: tuple[int | None, int | None] = (None, None)   # (loop, depth): run()
        self._depth_shift = 0           # θ cells the map turned since the depth job's step
        self._slot_due: float | None = None   # real time: the clock time of this step's slot
        self._t0 = self.clock.now()     # the run's start (its outputs' time base): run()
        self._wall0 = time.monotonic()
        self._out_broken = False        # a write to ``out`` failed: nothing more is tried

    # ------------------------------------------------------------------ readers
    def _start_readers(self) -> None:
        if self.rig.runtime.depth_thread:
            from impep.bvm import VisionModel

            from .depth_worker import DepthWorker
            vision = VisionModel(self.grid, prior=self.rig.bvm.prior_occupancy)
            self.depth_worker = DepthWorker(self.stereo_rig, vision=vision,
                                            threads=self._threads[1])
        # a replay's stream that does not hold its clock (the IMU's: the steps never read
        # the inertial estimate, only log it) is read beside the steps, at low priority
        self._loose = {k for k in ("stereo", "audio", "imu")
                       if isinstance(self.clock, ReplayClock) and not self.clock.holds(k)}
        timeout = max(0.5, 3 * self.dt)
        tap = (lambda kind: None) if self.tap is None else \
            (lambda kind: lambda item: self.tap(kind, item))
        gap = {"gaps": self.gaps, "clock": self.clock}
        self.readers.append(Reader("stereo", lambda: self.stereo.grab(timeout),
                                   self.frames.put, tap("stereo"), source=self.stereo, **gap))
        if self.audio is not None:
            from impep.audition import CueStream
            self.cues = CueBuffer(CueStream(self.audio.samplerate, motion=self.head_motion))
            self.cues.tap = tap("cues")
            block = int(self.rig.audio.block)
            self.readers.append(Reader("audio", lambda: self.audio.read_block(block, timeout),
                                       self.cues.put, tap("audio"), source=self.audio,
                                       **gap))
        if self.imu is not None:
            from impep.inertial import VestibularFilter
            self.inertial = InertialState(VestibularFilter(
                n_particles=self.rig.inertial.n_particles, seed=self.rig.inertial.seed))
            self.inertial.tap = tap("attitude")
            self.readers.append(Reader("imu", lambda: self.imu.read(timeout), self.inertial.put,
                                       tap("imu"), source=self.imu,
                                       nice=DEVICE_NICE if "imu" in self._loose else 0, **gap))
        for r in self.readers:
            r.start()

    def _failed_reader(self) -> Reader | None:
        return next((r for r in self.readers if r.error is not None), None)

    def _stereo_away(self) -> bool:
        return any(r.device == "stereo" and r.lost for r in self.readers)

    # ------------------------------------------------------------------ one step
    def _timed(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        self._stage[name].append((t1 - t0) * 1e3)
        return t1

    def step(self, t: float, frame, pan: float, tilt: float) -> None:
        """One step at clock time ``t`` on ``frame`` with the head at (pan, tilt): the six
        stages of the module's docstring."""
        t0 = time.perf_counter()
        self.head_motion.pose(t, pan, tilt)
        si = self._egomotion(pan, tilt)                                   # 1
        t0 = self._timed("egomotion", t0)
        evidence, t0 = self._vision_evidence(frame, pan, tilt, si, t0)    # 2
        if evidence is None:
            self._leave_frame_out(t, frame, pan)
            return
        l1, l0 = evidence
        t0 = self._timed("vision_model", t0)
        salience = self._auditory_evidence(l1, l0)                        # 3
        t0 = self._timed("auditory_model", t0)
        self.filter.step(l1, l0)                                          # 4
        t0 = self._timed("filter", t0)
        target = self._explore(t, pan, tilt, salience)                    # 5
        t0 = self._timed("exploration", t0)
        self._command_gaze(t, target)                                     # 6
        self._timed("gaze", t0)
        if self.tap is not None:
            self.tap("map", (t, self.filter.occupancy(), pan))
        if self.record is not None and frame is not None:   # the map's frame: panned
            self.record.log_step(t, frame, self.filter, target, pan, 0.0)

    def _egomotion(self, pan: float, tilt: float) -> int:
        """Turn the map with the pan since the last step; the θ cells it turned."""
        # the map turns with the pan (an exact index shift in θ) and is stabilised in tilt:
        # a tilt is not an index shift except on the gaze meridian, so it enters through the
        # sensor models instead (the depth map's lines of sight rotated into the map's frame)
        si, sj = self.filter.rotate_head(pan - self._pan, 0.0)
        self._pan, self._tilt = pan, tilt
        if self._occupancy is not None and (si or sj):
            self._occupancy = shift_like_map(self._occupancy, si, sj, self.grid.wraps_theta)
        return si

    def _vision_evidence(self, frame, pan: float, tilt: float, si: int, t0: float):
        """The vision model's (log P(Z|O=1), log P(Z|O=0)) for this step, or None when the
        busy depth thread could not take the frame; and the stage clock. No frame (the
        cameras away): neutral evidence, the step runs on what else it senses."""
        if frame is None:
            self._depth_shift += si          # (a job still with the depth thread moves on)
            z = np.zeros(self.grid.shape, np.float32)
            return (z, z.copy()), t0
        if self.depth_worker is None:
            from impep.vision import cyclopean_depth

            # on the matcher's grid: the mixture-pooled vision model needs no interpolated
            # pixels
            depth = untilt(cyclopean_depth(frame.left, frame.right, self.stereo_rig,
                                           full_resolution=False), tilt)
            t0 = self._timed("stereo", t0)
            l1, l0 = self.vision.loglik(depth)
            return (np.asarray(l1, np.float32), np.asarray(l0, np.float32)), t0
        # this frame goes to the depth thread; the previous frame's evidence comes back in
        # the map's frame of the step that handed it over: moved by the cells turned since
        self._depth_shift += si
        if self.fast:
            job, taken = self.depth_worker.swap(frame, pan, tilt), True
        else:   # a bounded wait: until runtime.depth_wait of a period past the slot
            wait = 0.0
            if self._slot_due is not None:
                wait = (self._slot_due + self.rig.runtime.depth_wait * self.dt
                        - self.clock.now()) / self.clock.rate
            job, taken = self.depth_worker.offer(frame, pan, tilt, wait=wait)
        t0 = self._timed("stereo_wait", t0)
        if not taken:
            return None, t0
        shift, self._depth_shift = self._depth_shift, 0
        if job is None:            # the first frame: no evidence yet
            z = np.zeros(self.grid.shape, np.float32)
            return (z, z.copy()), t0
        self._stage["depth_thread"].append(job.compute_ms)
        # its parts: on a real rig the read is a copy; on the simulated one, the rendering
        for part, ms in (("read", job.read_ms), ("stereo", job.stereo_ms),
                         ("vision_model", job.model_ms)):
            self._stage[f"depth_thread.{part}"].append(ms)
        l1, l0 = (shift_like_map(a, shift, 0, self.grid.wraps_theta) for a in job.loglik)
        return (l1, l0), t0

    def _leave_frame_out(self, t: float, frame, pan: float) -> None:
        """No new visual evidence: the map only turns with the head."""
        # a filter step without it would be a bare prediction that the motion model spreads
        # over every cell in view, then restored by the next frame: a map that blinks. The
        # cues heard meanwhile were heard at a pose the head has left: dropped
        self.summary.frames_left_out += 1
        if self.cues is not None:
            self.cues.take()
        if self.record is not None:
            self.record.log_step(t, frame, self.filter, None, pan, 0.0)

    def _auditory_evidence(self, l1: np.ndarray, l0: np.ndarray) -> np.ndarray | None:
        """Add the step's pooled cues to (l1, l0) in place; the voice's salience for the
        gaze, or None when nothing was heard."""
        if self.audition is None or self.cues is None:
            return None
        active = [c for c in self.cues.take() if c.active]
        if not active:
            return None
        s1, s0 = self.audition.loglik(pool_cues(active))
        salience = auditory_salience(np.subtract(s1, s0), self.grid, self._table_phi)
        # a voice alone never confirms a cell (bvm.audio_ceiling), and never moves one by
        # more than AUDIO_STEP_LOGODDS nats a step, so it cannot jump the report threshold
        before = l1 - l0
        self.audition.add_capped(l1, l0, s1, s0, self._occupancy,
                                 float(self.rig.bvm.audio_ceiling), AUDIO_STEP_LOGODDS)
        self.objects.hear(l1 - l0 - before, self._pan)      # what each object was heard for
        self._heard += len(active)
        return salience

    def _explore(self, t: float, pan: float, tilt: float,
                 salience: np.ndarray | None) -> tuple[float, float] | None:
        """The gaze target (pan, tilt) the exploration chooses, or None to stay."""
        # the entropy only around the frontier (the map's mean is taken for the status line)
        emap = self.explorer.evaluate(self.filter, full_entropy=False)
        self._occupancy = emap.occupancy          # after this step: the next step's ceiling
        return self.chooser.choose(t, emap.utility, pan, 0.0, salience, gaze=(pan, tilt))

    def _command_gaze(self, t: float, target: tuple[float, float] | None) -> None:
        """Send the gaze to the PTU without waiting for the move."""
        if target is None or self.ptu_watch.away:
            return
        self.head_motion.commanded(t)
        try:
            self.ptu.move_to(target[0], target[1], wait=False)
        except DeviceLost as exc:        # gone since the step read its position: hold
            self.ptu_watch.lost(exc)
            return
        self.summary.gaze.append([round(t - self._t0, 3), round(math.degrees(target[0]), 2),
                                  round(math.degrees(target[1]), 2)])

    # ------------------------------------------------------------------ the loop
    def warm_up(self) -> None:
        """Load every compiled kernel the step calls before the clock starts: the first call
        of each reads it from numba's cache (tens of ms each), which made the first steps
        miss their slots. Neutral inputs; the map is not touched (a throwaway filter on a
        coarse grid runs the filter's kernels: compiled code depends on types, not sizes)."""
        from impep.bvm import Grid, OccupancyFilter
        from impep.vision.stereo import CyclopeanDepth

        g = self.grid
        tiny = Grid(2, g.rho_min, g.rho_max, math.radians(45.0), math.radians(45.0),
                    theta_min=g.theta_min, theta_max=g.theta_max, phi_min=g.phi_min,
                    phi_max=g.phi_max)
        f = OccupancyFilter(tiny, motions=self.filter.motions, epsilon=self.filter.epsilon,
                            motion_mix=self.filter.motion_mix, prior=self.filter.prior,
                            frontier_threshold=self.filter.frontier_threshold)
        z = np.zeros(tiny.shape, np.float32)
        from impep.bvm.exploration import Explorer
        explorer = Explorer(tiny)
        explorer.attach(f)
        f.step(z, z)
        f.marginals()
        explorer.evaluate(f, full_entropy=False)
        f.rotate_head(math.radians(50.0), 0.0)    # the occupancy of a turned map
        f.occupancy()
        f.fused_entropy = True                    # a status line's step
        f.step(z, z)
        explorer.evaluate(f, full_entropy=False)
        if self.audition is not None:
            m = len(self.audition.table.centre_freqs)
            self.audition.loglik(SimpleNamespace(tau=0.0, ild=np.zeros(m), active=True))
            self.audition.add_capped(z.copy(), z.copy(), z, z, z, 0.5, 0.2)
        # the depth pipeline's and the vision model's kernels, on a small flat pair with a
        # rig of its own
        r = self.stereo_rig
        if r is not None:
            from impep.vision.stereo import StereoRig, cyclopean_depth
            small = StereoRig.from_rectified(r.focal_px / 8, r.baseline_m, 40.0, 30.0, 80, 60,
                                             lr_check=r.lr_check, refine=r.refine)
            flat = np.full((60, 80), 128, np.uint8)
            depth = cyclopean_depth(flat, flat, small, full_resolution=False)
        else:
            nan = np.full((2, 2), np.nan, np.float32)
            depth = CyclopeanDepth(nan, nan, nan, nan, np.zeros((2, 2), np.float32), nan)
        self.vision.loglik(depth)

    def _await_first_frame(self, timeout: float = 10.0) -> None:
        """Real time: the clock's step grid starts once the cameras' first frame is here and
        read (a camera takes a moment to start streaming; the simulated one renders its
        first frame while loading its compiled kernels, ~0.3 s). The frame is the first
        step's. Errors are left to the loop, which reports them."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.stop_event.is_set():
            frame, seq = self.frames.get()
            if seq > 0:
                frame.left, frame.right          # (a simulated frame renders on first read)
                return
            if self._failed_reader() is not None:
                return
            time.sleep(0.005)

    def run(self, duration: float | None = None) -> RunSummary:
        head = self.ptu_watch.pose()      # (None: away already; the steps wait for it)
        self._pan, self._tilt = head if head is not None else (0.0, 0.0)
        self._entropy = float("nan")
        self._occupancy = None
        self._heard = 0
        if self.out is not None:
            try:
                self.out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise OutputError.of(exc, self.out) from None
        self.warm_up()
        from .depth_worker import ParallelThreads, thread_counts
        self._threads = thread_counts(self.rig.runtime.split_cores, throughput_bound=self.fast) \
            if self.rig.runtime.depth_thread else (None, None)
        # this thread's kernels (the depth worker sets its own)
        counts = None if self._threads[0] is None else \
            ParallelThreads(self._threads[0], opencv=False)
        try:
            return self._run(duration)
        finally:
            if counts is not None:
                counts.restore()

    def _run(self, duration: float | None) -> RunSummary:
        s = self.summary
        # what the set-up made (modules, kernels, devices, the map) leaves the cyclic
        # collector's reach before the clock starts: no full collection inside a step
        gc.collect()
        gc.freeze()
        # a simulated world stood still while the rig opened and the kernels loaded: its
        # scripted time starts with the loop
        self.clock.begin()
        self._start_readers()
        if not self.fast:
            self._await_first_frame()
        t_start = self.clock.now()
        self._t0 = t_start
        wall0 = time.monotonic()
        pace = _Pace(t_start)
        self._pace, self._wall0 = pace, wall0
        try:
            while not self.stop_event.is_set():
                t_due = self._next_slot(pace)
                if duration is not None and t_due - t_start > duration + 1e-9:
                    break
                self.clock.advance_to(t_due)
                if self.fast:
                    self._await_readers(t_due)
                frame = self._await_new_frame(pace, t_due)   # never a frame used before
                if frame is None:
                    break
                pace.start_lateness.append(self.clock.now() - t_due)   # before the PTU answers
                self._slot_due = None if self.fast else t_due
                head = self.ptu_watch.pose()
                if head is None:      # the PTU is away: the step is held, the head still
                    self._between_steps(self.clock.now(), pace)
                    continue
                pan, tilt = head
                frame = None if frame is NO_FRAME else frame
                now = self.clock.now()
                pace.step_times.append(now)
                # the status line's mean entropy is summed by the step's last pass
                self.filter.fused_entropy = bool(
                    self.status and time.monotonic() - pace.last_status >= 1.0 - self.dt)
                self.step(now, frame, pan, tilt)
                s.steps += 1
                self._between_steps(now, pace)
        except PtuGone as exc:
            s.stopped = f"device failed: {exc}"
            s.failed = True
        except EndOfRecording as exc:       # a replayed recording ran out
            s.stopped = exc.message
        except DeviceError as exc:
            s.stopped = f"device failed: {exc}"
            s.failed = True
        except OutputError as exc:
            s.stopped = str(exc)
            s.failed = True
            self._out_broken = True
        except KeyboardInterrupt:
            s.stopped = "interrupted"
        finally:
            gc.unfreeze()
            if self.stop_event.is_set() and s.stopped == "duration reached":
                s.stopped = "stopped on request"
            self._finish(t_start, wall0, pace.step_times, pace.start_lateness)
        return s

    def _next_slot(self, pace: "_Pace") -> float:
        """The clock time of the next step's slot on the grid t0 + k·Δt."""
        if self.fast:
            pace.slot += 1
        else:
            # a step a little late runs at once, one too late for its slot takes the next it
            # can make, rather than drifting (the slots skipped are counted)
            pace.slot, skipped = next_slot(pace.slot, self.clock.now() - pace.t_start,
                                           self.dt, self.rig.runtime.late_start)
            self.summary.late_slots += skipped
        return pace.t_start + pace.slot * self.dt

    def _await_readers(self, t_due: float) -> None:
        """As fast as possible: every reader catches up with the clock before the step,
        but for a replay's loose streams (see _start_readers)."""
        for r in self.readers:
            if r.device in self._loose:
                continue
            r.wait_for(t_due - (2.0 / self.stereo_fps() if r.device == "stereo" else 0.05),
                       wall_timeout=10.0)

    def _await_new_frame(self, pace: "_Pace", t_due: float):
        """A stereo frame the loop has not used yet (None when asked to stop): the step
        waits for it, so that steps stay evenly spaced and never reuse a frame. A replay
        whose next frame is recorded after the slot has none for it (NO_FRAME)."""
        limit = max(2.0, 5 * self.dt)
        deadline = time.monotonic() + limit
        while True:
            frame, seq = self.frames.get()
            bad = self._failed_reader()
            if bad is not None:
                raise bad.error
            if self.stop_event.is_set():
                return None
            if self._stereo_away():
                return NO_FRAME
            if seq > pace.last_seq:
                pace.last_seq = seq
                return frame
            if (self.fast and self.stereo.delivered_until() > t_due
                    and seq == self.frames.get()[1]):
                return NO_FRAME
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"no stereo frame for {limit:g} s", device="stereo",
                                    port=self.stereo.port,
                                    hint="check the cameras' cable and trigger")
            time.sleep(0.001)

    def _between_steps(self, now: float, pace: "_Pace") -> None:
        """What runs at its own period after a step: objects, snapshots, the status line."""
        if now - pace.last_objects >= self.objects_every:
            self.track_objects(now - pace.t_start)
            pace.last_objects = now
        if self.out is not None and now - pace.last_snapshot >= self.snapshot_every:
            # the map and the summary so far, each replaced atomically: a kill or a full
            # disk later keeps both as they were now
            self.write_snapshot(now)
            self._fill_summary(pace.step_times, pace.start_lateness)
            write_json(self.out / "summary.json",
                       dict(self.summary.__dict__, stopped="running: the run so far"))
            pace.last_snapshot = now
        # once a second, and at once when a device goes or comes back
        without = self.gaps.status()
        if self.status and (time.monotonic() - pace.last_status >= 1.0
                            or without != pace.without):
            pace.last_status = time.monotonic()
            pace.without = without
            self._entropy = self.mean_entropy()
            self.status(self.status_line(now - pace.t_start, self.summary.steps,
                                         pace.step_times))

    @property
    def tracks(self) -> list[ObjectTrack]:
        return self.objects.tracks

    def track_objects(self, t: float) -> list[ObjectTrack]:
        """Find the objects in the map now and merge them into the run's objects (each
        physical object once: :class:`.objects.ObjectTracker`); those in the map now."""
        return self.objects.update(t, self.filter.occupancy(copy=False), self._pan,
                                   self._tilt)

    def stereo_fps(self) -> float:
        return float(self.stereo.fps or self.rig.cameras.fps)

    def mean_entropy(self) -> float:
        """The map's mean joint entropy per cell (nats; NaN before the first step): summed
        by the last step when it was asked to (the loop does, before a status line), else a
        pass over the whole state."""
        if self.filter.steps == 0:
            return float("nan")
        return float(self.filter.marginals()[0].mean())

    def status_line(self, elapsed: float, k: int, step_times: list[float]) -> str:
        rate = (len(step_times) - 1) / (step_times[-1] - step_times[0]) if len(step_times) > 1 \
            else 0.0
        stages = " ".join(f"{n} {np.mean(v[-10:]):.0f}" for n, v in self._stage.items()
                          if n in ("stereo", "depth_thread", "vision_model",
                                   "auditory_model", "filter", "exploration"))
        return (f"t {elapsed:6.1f} s  step {k:5d}  {rate:5.1f} Hz  ms: {stages}  gaze pan "
                f"{math.degrees(self._pan):6.1f} tilt {math.degrees(self._tilt):5.1f}  "
                f"H {self._entropy:.3f}  heard {self._heard}  objects "
                f"{sum(tr.present for tr in self.tracks)}{self.gaps.status()}")

    # ------------------------------------------------------------------ ending
    def _fill_summary(self, step_times: list[float], start_lateness: list[float],
                      now: float | None = None) -> None:
        """The summary's figures of the run until ``now`` (clock time; default now)."""
        s = self.summary
        now = self.clock.now() if now is None else now
        s.duration_s = round(now - self._t0, 3)
        s.wall_s = round(time.monotonic() - self._wall0, 3)
        if len(step_times) > 1:
            d = np.diff(step_times)
            s.rate_hz = round(float(len(d) / (step_times[-1] - step_times[0])), 3)
            s.jitter_ms = round(float(np.std(d) * 1e3), 3)
        s.filter_steps = s.steps - s.frames_left_out
        s.gaps = self.gaps.as_list(self._t0, now)
        if start_lateness:
            late = np.asarray(start_lateness) * 1e3
            # (as fast as possible the loop sets the clock to each slot: every lateness 0)
            s.late_starts = int(np.count_nonzero(late > LATE_START_NOTICE_MS))
            s.start_lateness_ms = {"p50": round(float(np.percentile(late, 50)), 3),
                                   "p95": round(float(np.percentile(late, 95)), 3),
                                   "max": round(float(late.max()), 3)}
        s.stage_ms = {n: {"mean": round(float(np.mean(v)), 3),
                          "p95": round(float(np.percentile(v, 95)), 3)}
                      for n, v in self._stage.items() if v}
        s.objects = self.objects.report()

    def _finish(self, t_start: float, wall0: float, step_times: list[float],
                start_lateness: list[float]) -> None:
        s = self.summary
        for r in self.readers:     # a loose stream's reader may lag the steps: catch up
            if r.device in self._loose:
                r.wait_for(self.clock.now() - 0.05, wall_timeout=10.0)
        for r in self.readers:
            r.stop()
        if self.depth_worker is not None:
            self.depth_worker.close()
        try:
            self.ptu.halt()
        except DeviceError as exc:
            log.warning("could not halt the PTU: %s", exc)
        t_end = self.clock.now()         # the summary's, the objects' and the final map's
        self._fill_summary(step_times, start_lateness, t_end)
        self._entropy = self.mean_entropy()
        s.mean_entropy = round(float(self._entropy), 5) if math.isfinite(self._entropy) else 0.0
        self.track_objects(t_end - t_start)
        s.objects_now = self.objects.report(present_only=True)
        s.objects = self.objects.report()
        for r in self.readers:
            r.join(timeout=2.0)
        if self.out is not None and not self._out_broken:
            try:
                self.write_snapshot(t_end, final=True)
                write_json(self.out / "summary.json", s.__dict__)
                self.draw_pictures()
                self.draw_strip()
            except OutputError as exc:   # what was written before stays
                s.stopped, s.failed = str(exc), True

    def write_snapshot(self, t: float, final: bool = False) -> None:
        """The map now to ``map_<t>s.npz`` (a few ms); its picture is drawn at the end of
        the run (:meth:`draw_pictures`: a matplotlib picture takes longer than a
        step), except the final one, drawn now."""
        from impep.bvm.snapshot import save_picture, save_snapshot

        t = t - self._t0          # every output: seconds since the run's start
        name = "map_final" if final else f"map_{t:07.2f}s"
        occ = self.filter.occupancy()
        path = save_snapshot(self.out / f"{name}.npz", occ, self.grid, t, self._pan, 0.0,
                             gaze_tilt=self._tilt)
        self._snapshots.append(path)
        if final:
            save_picture(self.out / f"{name}.png", occ, self.grid, self.rig.bvm.threshold,
                         self._pan, 0.0, title=f"t = {t:.1f} s", gaze_tilt=self._tilt,
                         objects=self.objects.report(present_only=True))
        else:
            self._undrawn.append(path)

    def draw_pictures(self) -> None:
        """The pictures of the snapshots written during the run, from their files."""
        from impep.bvm.snapshot import load_snapshot, save_picture

        while self._undrawn:
            path = self._undrawn.pop(0)
            try:
                head, occ = load_snapshot(path)
            except (OSError, ValueError) as exc:
                log.warning("could not draw %s: %s", path, exc)
                continue
            save_picture(path.with_suffix(".png"), occ, self.grid, self.rig.bvm.threshold,
                         head["pan"], head["tilt"], title=f"t = {head['t']:.1f} s",
                         gaze_tilt=head["gaze_tilt"])

    def draw_strip(self) -> None:
        """``map_strip.png``: frontal and top views of the map at several instants of the
        run, from the snapshots (like Fig. 16 of Ferreira et al. 2011)."""
        from impep.bvm.snapshot import save_strip

        try:
            save_strip(self.out / "map_strip.png", self._snapshots, self.grid,
                       self.rig.bvm.threshold)
        except (OSError, ValueError) as exc:
            log.warning("could not draw the strip: %s", exc)
