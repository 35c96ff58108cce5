"""The binaural sweep: turn the head, play, record, extract cues, commit — 10,800 times.

A sweep that long must survive anything (DESIGN §6):

- every measurement is committed to the :class:`~impep.calibration.journal.Journal` before the
  next one starts, so SIGKILL loses at most the one in flight and ``--resume`` continues at the
  first measurement not in the journal;
- a stop request (Ctrl-C, SIGTERM) finishes the measurement in flight and returns cleanly; a
  second one abandons it (nothing half-written: the journal commit is one transaction);
- an audio overrun, a stimulus nobody heard, or a PTU that stopped answering retries that
  measurement (up to ``max_attempts``) and then stops the sweep, saying which; a full disk stops
  it at once. Everything already committed stays.

On a simulated clock running as fast as possible, each cell starts at a scheduled time and each
repetition at a fixed offset in it, so a resumed fake sweep records exactly what an
uninterrupted one would have (the fakes' noise is tied to the sample clock): the final table is
identical. On a live rig the sweep simply runs at the devices' pace.
"""

from __future__ import annotations

import math
import sqlite3
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Callable, TextIO

import numpy as np

from impep.clock import Clock
from impep.drivers.errors import DeviceError, DeviceTimeout
from impep.drivers.interfaces import AudioDevice, PanTilt
from impep.geometry import HeadGeometry

from .binaural_plan import Measurement, SweepPlan, source_in_head, stimulus
from .cue_worker import CueWorker
from .journal import (Journal, JournalError, JournalFull, Record, decode_raw, encode_raw,
                      from_pcm, to_pcm)

#: seconds reserved in the schedule for the move to a new cell (the longest move of a PTU-46
#: across the seed's plan from anywhere takes under 2.5 s at its default speed)
MOVE_ALLOWANCE = 4.0


class SweepStopped(Exception):
    """The sweep stopped before the end; the message says why and what to do."""


@dataclass
class SweepResult:
    measured: int = 0          # measurements committed in this run
    total_done: int = 0        # in the journal now
    total: int = 0             # in the plan (this session)
    retries: int = 0
    warnings: list[str] = field(default_factory=list)
    stopped: str | None = None  # why it stopped early, or None when complete
    wall_s: float = 0.0
    clock_s: float = 0.0


class Progress:
    """What a person watching a 3-hour session needs: a bar, ETA, current cell, rate,
    warnings as they happen, a summary. On a terminal the bar redraws in place; otherwise a
    line is written every ``every_s`` seconds."""

    #: the measured rate is over the measurements of the last WINDOW_S seconds
    WINDOW_S = 60.0

    def __init__(self, plan: SweepPlan, total: int, done: int, stream: TextIO | None = None,
                 every_s: float = 10.0) -> None:
        self.plan = plan
        self.total = total
        self.done0 = done
        self.done = done
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.monotonic()
        self._last = -math.inf
        self._line = ""
        # (wall time, measurements done) of recent updates: the rate is measured between
        # measurements, never from the start (opening the devices, loading the kernels and
        # the first measurement's pipeline are not the sweep's pace)
        self._marks: deque[tuple[float, int]] = deque()

    #: the rate is said once this many measurements, or MIN_SPAN_S seconds, are measured
    #: (fewer could be one burst of the cue workers' results)
    MIN_COUNT = 8
    MIN_SPAN_S = 5.0

    def rate(self) -> float | None:
        """Measurements per wall second over the recent ones; None until enough are in."""
        if len(self._marks) < 2:
            return None
        (t0, n0), (t1, n1) = self._marks[0], self._marks[-1]
        if t1 <= t0 or (n1 - n0 < self.MIN_COUNT and t1 - t0 < self.MIN_SPAN_S):
            return None
        return (n1 - n0) / (t1 - t0)

    def _eta(self) -> str:
        rate = self.rate()
        left = self.total - self.done
        unit = self.plan.estimated_seconds(left)
        if rate is None:
            return f"  rate: measuring  ETA {_hms(unit)} at the unit's pace"
        return f"{rate:6.1f} meas/s  ETA {_hms(left / rate)} (at the unit's pace {_hms(unit)})"

    def update(self, m: Measurement, tau: float) -> None:
        self.done += 1
        now = time.monotonic()
        self._marks.append((now, self.done))
        while len(self._marks) > 2 and now - self._marks[0][0] > self.WINDOW_S:
            self._marks.popleft()
        if not self.tty and self.done < self.total and (
                now - self._last < self.every_s or self.rate() is None):
            return       # a line in a log says a measured rate, or waits for one
        self._last = now
        frac = self.done / max(self.total, 1)
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        p = self.plan
        cell = (f"d={p.distances[m.distance_index]:g}m "
                f"az={math.degrees(p.azimuths[m.azimuth_index]):5.1f} "
                f"el={math.degrees(p.elevations[m.elevation_index]):5.1f} "
                f"rep {m.repetition + 1:2d}/{p.repetitions}")
        self._line = (f"[{bar}] {100 * frac:5.1f}% {self.done}/{self.total}  {cell}  "
                      f"itd {tau * 1e6:+7.1f} us  {self._eta()}")
        if self.tty:
            self.stream.write("\r" + self._line)
        else:
            self.stream.write(self._line + "\n")
        self.stream.flush()

    def warn(self, message: str) -> None:
        self.stream.write(("\n" if self.tty and self._line else "") + f"warning: {message}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._line:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--:--"
    s = int(round(s))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


class BinauralSweep:
    """Runs one session (one distance) of a plan into a journal.

    Parameters
    ----------
    plan, journal : the plan and the journal it is recorded into.
    ptu, audio : the devices (real or fake).
    geometry : the head, for the source's true position in {E}.
    source_position : (3,) m in {PT}: where the loudspeaker stands this session.
    cues : ``f(recording (n, 2), samplerate) -> BinauralCues``.
    seed : seeds the stimuli (with each measurement's cell and repetition).
    keep_raw : journal the recordings too (zlib int16, about 150 kB each).
    stop : an Event; set it to finish the measurement in flight and stop.
    cue_workers : recordings whose cues are extracted at once; they are journaled in
        measurement order.
    cue_mode : "thread" or "process": where (see :mod:`impep.calibration.cue_worker`; only
        ``binaural_cues`` itself runs in a process).
    """

    def __init__(self, plan: SweepPlan, journal: Journal, ptu: PanTilt, audio: AudioDevice, *,
                 geometry: HeadGeometry, source_position: np.ndarray,
                 cues: Callable, seed: int = 0, keep_raw: bool = False,
                 progress: Progress | None = None, stop: threading.Event | None = None,
                 max_attempts: int = 3, clock: Clock | None = None,
                 cue_workers: int = 1, cue_mode: str = "thread") -> None:
        if int(cue_workers) < 1:
            raise ValueError(f"cue_workers must be >= 1, got {cue_workers!r}")
        self.cue_workers = int(cue_workers)
        self.cue_mode = cue_mode
        self.plan, self.journal, self.ptu, self.audio = plan, journal, ptu, audio
        self.geometry = geometry
        self.source = np.asarray(source_position, float)
        self.cues = cues
        self.seed = seed
        self.keep_raw = keep_raw
        self.progress = progress
        self.stop = stop or threading.Event()
        self.max_attempts = max_attempts
        self.clock = clock or ptu.clock
        self.scheduled = math.isinf(self.clock.rate)
        self._clip_warned = False
        self._overrun_warned = False
        self._cell_period = (plan.repetitions * plan.seconds_per_measurement() + plan.settle
                             + MOVE_ALLOWANCE)

    # ------------------------------------------------------------------ schedule (fakes)
    def _at(self, t: float, what: str, result: SweepResult) -> None:
        if not self.scheduled:
            return
        # (playback ends on a whole sample, so the clock may run a few µs past a slot)
        if what == "cell" and self.clock.now() > t + 1e-3 and not self._overrun_warned:
            self._overrun_warned = True
            self._warn(result, "a move overran its time slot: a resumed fake sweep may not "
                               "reproduce this one sample for sample")
        self.clock.advance_to(t)

    def _cell_start(self, m: Measurement) -> float:
        cell_rank = m.index // self.plan.repetitions
        return cell_rank * self._cell_period

    # ------------------------------------------------------------------ one measurement
    def _warn(self, result: SweepResult, message: str) -> None:
        result.warnings.append(message)
        self.journal.event("warning", message)
        if self.progress:
            self.progress.warn(message)

    def _record(self, m: Measurement, pan: float, tilt: float, result: SweepResult
                ) -> tuple[Record, np.ndarray]:
        """Play the stimulus and record (retrying an audio overrun): the journal record of
        the recording, cues still to come, and the recording as journaled (16-bit)."""
        stim = stimulus(self.plan, m, self.seed)
        for attempt in range(1, self.max_attempts + 1):
            t_rep = (self._cell_start(m) + MOVE_ALLOWANCE + self.plan.settle
                     + m.repetition * self.plan.seconds_per_measurement())
            self._at(t_rep, "rep", result)
            overruns0 = self.audio.stats.overruns
            t_clock = self.clock.now()
            rec = self.audio.playrec(stim)
            overruns = self.audio.stats.overruns - overruns0
            if overruns:
                self._warn(result, f"audio overrun during measurement {m.index} (attempt "
                                   f"{attempt}): measuring it again")
                result.retries += 1
                continue
            if np.max(np.abs(rec)) >= 0.999 and not self._clip_warned:
                self._clip_warned = True
                self._warn(result, f"the recording clipped at measurement {m.index}: lower the "
                                   f"output or input gain (ILDs of clipped cells are biased)")
            pcm = to_pcm(rec)
            # kept recordings are compressed; one dropped when its cues are in is not
            raw = encode_raw(pcm, level=1 if self.keep_raw else 0)
            record = Record(m=m, t_wall=time.time(), t_clock=t_clock, pan=pan, tilt=tilt,
                            source=source_in_head(self.geometry, pan, tilt, self.source),
                            tau=None, ild=None, coherence=None, active=False,
                            overruns=overruns, attempts=attempt, raw=raw)
            # the cues are taken from the recording exactly as journaled, so a resumed sweep
            # that extracts them from the journal gets the same numbers
            return record, from_pcm(pcm)
        raise SweepStopped(f"measurement {m.index} failed {self.max_attempts} times (audio "
                           f"overruns): check the audio interface, then run again with "
                           f"--resume")

    def _commit(self, record: Record) -> None:
        try:
            self.journal.commit(record)
        except (sqlite3.OperationalError, JournalError) as exc:
            self._raise_journal(exc)

    def _raise_journal(self, exc: Exception) -> None:
        if isinstance(exc, JournalFull):   # says so, with what is kept
            raise SweepStopped(str(exc)) from None
        raise SweepStopped(f"the journal cannot be written ({exc}): {self.journal.count()} "
                           f"measurements are kept in {self.journal.path}; run again with "
                           f"--resume") from None

    def _complete(self, m: Measurement, c, result: SweepResult) -> bool:
        """Journal the cues of a recorded measurement; False when nobody heard the stimulus
        (the measurement is discarded, to be measured again)."""
        if not c.active:
            try:
                self.journal.discard(m.index)
            except JournalError as exc:
                self._raise_journal(exc)
            self._warn(result, f"the microphones did not hear the stimulus at measurement "
                               f"{m.index}: it will be measured again")
            result.retries += 1
            return False
        try:
            # written with the next measurement's recording (one disk sync per measurement;
            # lost to a kill, it is extracted again from the recording on resume)
            self.journal.complete(m.index, float(c.tau), np.asarray(c.ild, float),
                                  np.asarray(c.coherence, float), self.keep_raw, defer=True)
        except (sqlite3.OperationalError, JournalError) as exc:
            self._raise_journal(exc)
        result.measured += 1
        result.total_done += 1
        if self.progress:
            self.progress.update(m, float(c.tau))
        return True

    def _move(self, m: Measurement, result: SweepResult) -> tuple[float, float]:
        pan, tilt = self.plan.head_angles(m)
        for attempt in range(1, self.max_attempts + 1):
            try:
                self.ptu.move_to(pan, tilt, wait=True, clamp=False)
                self.clock.sleep(self.plan.settle)
                return self.ptu.position()
            except DeviceTimeout as exc:
                self._warn(result, f"PTU did not answer moving to cell {m.cell} (attempt "
                                   f"{attempt}): {exc}")
                result.retries += 1
        raise SweepStopped(f"the PTU stopped answering (moving to cell {m.cell}): check its "
                           f"power and cable, then run again with --resume")

    # ------------------------------------------------------------------ the session
    def run(self, distance_index: int) -> SweepResult:
        """Measure what the journal lacks of one session.

        Each recording is committed before the next measurement starts; its cues are
        extracted on a worker thread while the next stimulus plays (the cochlea and the FFTs
        release the GIL), and journaled as soon as they are in. A measurement killed before
        its cues were in keeps its recording: a resumed sweep extracts them from the journal.
        """
        fs = self.audio.samplerate
        todo_all = list(self.plan.measurements(distance_index))
        mine = {m.index: m for m in todo_all}
        result = SweepResult(total=len(todo_all))
        # recordings journaled by an interrupted run, cues not in yet
        for idx, raw in self.journal.pending():
            if idx in mine:
                self._complete(mine[idx], self.cues(decode_raw(raw), fs), result)
        done = self.journal.done()
        todo = [m for m in todo_all if m.index not in done]
        result.total_done = len(todo_all) - len(todo)
        result.measured = 0
        t0_wall, t0_clock = time.monotonic(), self.clock.now()
        worker = CueWorker(self.cues, self.cue_mode, self.cue_workers)
        inflight: deque[tuple[Measurement, Future]] = deque()
        redo: list[Measurement] = []
        unheard: dict[int, int] = {}
        cell = None
        pan = tilt = 0.0

        def finish() -> None:
            """Journal the cues of the oldest recording in flight (waiting for them)."""
            if not inflight:
                return
            m_prev, fut = inflight.popleft()
            if self._complete(m_prev, fut.result(), result):
                return
            unheard[m_prev.index] = unheard.get(m_prev.index, 0) + 1
            if unheard[m_prev.index] >= self.max_attempts:
                raise SweepStopped(
                    f"measurement {m_prev.index}: the microphones did not hear the stimulus "
                    f"{self.max_attempts} times: check the loudspeaker, the levels and the "
                    f"audio interface, then run again with --resume")
            redo.append(m_prev)

        try:
            queue = list(todo)
            while queue:
                m = queue.pop(0)
                if self.stop.is_set():
                    result.stopped = "stopped on request"
                    break
                if m.cell != cell:
                    self._at(self._cell_start(m), "cell", result)
                    pan, tilt = self._move(m, result)
                    cell = m.cell
                record, rec = self._record(m, pan, tilt, result)
                self._commit(record)               # durable before anything else happens
                if len(inflight) >= self.cue_workers:
                    finish()                        # the oldest one's cues, done meanwhile
                inflight.append((m, worker.submit(rec, fs)))
                self.clock.sleep(self.plan.pause)
                if not queue:
                    while inflight:
                        finish()                    # may put the last ones back in redo
                    queue, redo = redo, []
            while inflight:
                finish()
        except SweepStopped as exc:
            result.stopped = str(exc)
            self.journal.event("error", str(exc))
        except DeviceError as exc:
            result.stopped = (f"{exc}; {self.journal.count()} measurements are kept, run again "
                              f"with --resume")
            self.journal.event("error", result.stopped)
        finally:
            try:
                while inflight:
                    finish()                        # recordings already journaled: their cues
            except Exception:
                pass
            worker.close()
            try:
                self.journal.flush()
            except (sqlite3.OperationalError, JournalError) as exc:
                if result.stopped is None:
                    result.stopped = str(exc) if isinstance(exc, JournalFull) else \
                        f"the journal could not be written: {exc}"
            result.wall_s = time.monotonic() - t0_wall
            result.clock_s = self.clock.now() - t0_clock
        return result
