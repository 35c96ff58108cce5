"""The binaural cues of a step: pooled into one observation, and the salience they give the gaze.
"""


import math
from dataclasses import replace

import numpy as np


def pool_cues(active: list):
    """One observation from a step's active cue vectors (one per 50 ms buffer): they are far
    from independent, so they are pooled into their mean (ITD and each ILD) — one
    evaluation of the auditory model per step instead of one per buffer."""
    if len(active) == 1:
        return active[0]
    return replace(active[-1], tau=float(np.mean([a.tau for a in active])),
                   ild=np.mean([a.ild for a in active], axis=0))

#: the most one step of audition may raise a cell's log-odds (nats). With the default ceiling
#: (0.45) a cell's own odds would stop at 0.5, but the prediction mixes in its neighbours
#: (local motion), which lifts a voiced region further; with (ceiling, step) = (0.45, 0.2)
#: audio-only cells stay below the 0.75 report threshold on the single_speaker scene
AUDIO_STEP_LOGODDS = 0.2


def auditory_salience(log_odds: np.ndarray, grid, phi_range: tuple[float, float] | None = None,
                      horizon_sigma: float = math.radians(20.0)) -> np.ndarray | None:
    """Per line of sight, how strongly the cues just heard point there: the best log-odds
    along the ray, above its median over the map, scaled to [0, 1]; None when flat.

    Binaural cues cannot tell front from back (the table is built symmetric, Pinho et al.
    2008): the map keeps both images, but for the gaze the back image is folded onto the front one
    (θ ↔ π − θ), which the cameras can then check. Beyond a metre binaural cues fix the
    azimuth well and the elevation poorly (Pinho et al. 2008: cones of confusion), so the salience
    of an azimuth is its best support over the calibrated elevations, spread over elevation with a
    horizon prior (Gaussian, σ = ``horizon_sigma``): the gaze takes the voice's azimuth and
    lets vision find its height.
    """
    best = log_odds.max(axis=0)
    best = best - np.median(best)
    th = grid.theta_centres()
    back = np.abs(th) > np.pi / 2
    if back.any() and grid.wraps_theta:
        mirror = grid.theta_index(np.where(th >= 0, np.pi - th, -np.pi - th))
        front = ~back & (mirror >= 0)
        best[front] = np.maximum(best[front], best[mirror[front]])
        best[back] = 0.0
    ph = grid.phi_centres()
    if phi_range is not None:
        best[:, (ph < phi_range[0]) | (ph > phi_range[1])] = -np.inf
    per_azimuth = best.max(axis=1)
    top = float(per_azimuth.max())
    if not top > 1.0:        # less than e:1 over the typical direction: nothing stands out
        return None
    s = np.clip(per_azimuth / top, 0.0, 1.0)
    return s[:, None] * np.exp(-0.5 * (ph[None, :] / horizon_sigma) ** 2)


class HeadMotion:
    """When the head moved, from the PTU's pose at each step and the gaze commands sent: the
    cue integration asks it so that buffers heard while the head turned are not pooled with
    the ones heard before (:class:`impep.audition.CueStream`'s ``motion``).

    Called from two threads (the loop records, the audio reader asks); times are the PTU's
    clock, which the devices share.
    """

    #: a pose change smaller than this between two steps is encoder noise, not a move (rad)
    STILL = math.radians(0.05)

    def __init__(self, history: int = 512) -> None:
        import threading
        from collections import deque

        self._lock = threading.Lock()
        self._moves: deque[tuple[float, float]] = deque(maxlen=history)
        self._last: tuple[float, float, float] | None = None
        self._commanded: float | None = None    # a command whose move has not been seen to end

    def commanded(self, t: float) -> None:
        """A gaze command was sent at ``t``: the head moves from then until a still step."""
        with self._lock:
            if self._commanded is None:
                self._commanded = t

    def pose(self, t: float, pan: float, tilt: float) -> None:
        """The PTU's measured pose at step time ``t``."""
        with self._lock:
            if self._last is not None:
                t0, p0, q0 = self._last
                if abs(pan - p0) > self.STILL or abs(tilt - q0) > self.STILL:
                    self._moves.append((t0, t))
                elif self._commanded is not None and t0 > self._commanded:
                    self._moves.append((self._commanded, t0))
                    self._commanded = None
            self._last = (t, pan, tilt)

    def __call__(self, t0: float, t1: float) -> bool:
        """Whether the head moved at any time in [t0, t1]."""
        with self._lock:
            if self._commanded is not None and t1 >= self._commanded:
                return True
            return any(a <= t1 and b >= t0 for a, b in self._moves)


class RecordedHeadMotion:
    """:class:`HeadMotion` for a replay whose audio is read ahead of the steps: the poses and
    gaze commands of the recorded steps, told to a :class:`HeadMotion` as the steps would tell
    it. A step at ``t_start + k·dt`` reports the recorded pose at its time, then its command
    (if the recording sent one within half a step of it); a block of audio ending at
    ``t_end`` is heard knowing the steps before ``t_end``, as in a run whose clock waits for
    every block: such a run hears the block only when the clock reaches its end, after the
    steps before it. So the cues are the same as in the recorded run, however far ahead of
    the steps the reader runs.

    ``pose_at(t)``: the recorded pose (pan, tilt) rad at clock time t; ``commands``: clock
    times (s) of the recorded commands."""

    def __init__(self, pose_at, commands: np.ndarray, t_start: float, dt: float) -> None:
        self._pose_at = pose_at
        self._t_start, self._dt = float(t_start), float(dt)
        k = np.rint((np.asarray(commands, float) - self._t_start) / self._dt).astype(np.int64)
        self._commanded = set(k.tolist())
        self._motion = HeadMotion()
        self._told = 0                   # steps 1 .. _told told (the loop's first slot is 1)

    def known_until(self, t_end: float) -> None:
        """The next answers are for a block ending at ``t_end``: tell the steps before it."""
        while True:
            k = self._told + 1
            t = self._t_start + k * self._dt        # the loop's slot time, computed alike
            if not t < t_end:
                return
            pan, tilt = self._pose_at(t)
            self._motion.pose(t, pan, tilt)
            if k in self._commanded:
                self._motion.commanded(t)
            self._told = k

    def __call__(self, t0: float, t1: float) -> bool:
        return self._motion(t0, t1)
