"""A stepper axis with a trapezoidal speed profile: the motor model of the fake PTU.

Positions are in motor steps (floats inside, as a stepper's microstep phase is continuous for
our purposes), times in seconds of the world's clock. A move starts from the axis' current
position *and velocity*, so a new target issued mid-move (the gaze loop does that) blends
instead of teleporting: the axis brakes if it must reverse, then accelerates towards the new
target. Acceleration and maximum speed come from the unit's PA/PS settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class _Segment:
    t0: float
    x0: float
    v0: float
    a: float
    t1: float


@dataclass
class Axis:
    """One axis. ``speed`` and ``accel`` are positions/s and positions/s² (> 0)."""

    speed: float
    accel: float
    position0: float = 0.0
    segments: list[_Segment] = field(default_factory=list)
    target: float = 0.0
    _t_origin: float = 0.0

    def __post_init__(self) -> None:
        self.target = self.position0

    # -- state at time t
    def _segment_at(self, t: float) -> _Segment | None:
        for seg in self.segments:
            if seg.t0 <= t < seg.t1:
                return seg
        return None

    def state(self, t: float) -> tuple[float, float]:
        """(position, velocity) at time t."""
        if not self.segments or t < self.segments[0].t0:
            return (self.position0 if not self.segments else self.segments[0].x0), 0.0
        seg = self._segment_at(t)
        if seg is None:
            last = self.segments[-1]
            dt = last.t1 - last.t0
            return last.x0 + last.v0 * dt + 0.5 * last.a * dt * dt, 0.0
        dt = t - seg.t0
        return seg.x0 + seg.v0 * dt + 0.5 * seg.a * dt * dt, seg.v0 + seg.a * dt

    def position(self, t: float) -> float:
        return self.state(t)[0]

    def velocity(self, t: float) -> float:
        return self.state(t)[1]

    def end_time(self) -> float:
        return self.segments[-1].t1 if self.segments else -math.inf

    def moving(self, t: float) -> bool:
        return bool(self.segments) and t < self.segments[-1].t1

    # -- commands
    def move(self, t: float, target: float) -> float:
        """Start a move to ``target`` at time t. Returns the time the axis arrives."""
        x, v = self.state(t)
        self.target = float(target)
        self.segments = _plan(t, x, v, float(target), self.speed, self.accel)
        if not self.segments:
            self.position0 = x
        return self.end_time() if self.segments else t

    def halt(self, t: float) -> float:
        """Decelerate to a stop at full acceleration. Returns the stop time."""
        x, v = self.state(t)
        if v == 0.0:
            self.segments = []
            self.position0 = x
            self.target = x
            return t
        stop = x + math.copysign(v * v / (2 * self.accel), v)
        tb = abs(v) / self.accel
        self.segments = [_Segment(t, x, v, -math.copysign(self.accel, v), t + tb)]
        self.target = stop
        return t + tb

    def set_position(self, t: float, x: float) -> None:
        """Teleport (used at reset and start-up only)."""
        self.segments = []
        self.position0 = float(x)
        self.target = float(x)


def _plan(t: float, x: float, v: float, target: float, vmax: float, a: float) -> list[_Segment]:
    """Segments taking the axis from (x, v) to rest at ``target``."""
    segs: list[_Segment] = []
    d = target - x
    if abs(d) < 1e-9 and abs(v) < 1e-9:
        return segs
    # moving away from the target, or too fast to stop before it: brake to rest first
    stop_dist = v * v / (2 * a)
    if v != 0.0 and (math.copysign(1, v) != math.copysign(1, d) or stop_dist > abs(d) + 1e-9):
        tb = abs(v) / a
        acc = -math.copysign(a, v)
        segs.append(_Segment(t, x, v, acc, t + tb))
        x = x + v * tb + 0.5 * acc * tb * tb
        t, v = t + tb, 0.0
        d = target - x
        if abs(d) < 1e-9:
            return segs
    s = math.copysign(1.0, d)
    D = abs(d)
    u = abs(v)                       # current speed towards the target
    u = min(u, vmax)
    # peak speed reachable: accelerate from u to vp then brake to 0 within D
    vp = math.sqrt(max(a * D + 0.5 * u * u, 0.0))
    if vp <= vmax:
        t_acc = (vp - u) / a
        t_dec = vp / a
        segs.append(_Segment(t, x, s * u, s * a, t + t_acc))
        x1 = x + s * (u * t_acc + 0.5 * a * t_acc * t_acc)
        segs.append(_Segment(t + t_acc, x1, s * vp, -s * a, t + t_acc + t_dec))
    else:
        t_acc = (vmax - u) / a
        d_acc = u * t_acc + 0.5 * a * t_acc * t_acc
        d_dec = vmax * vmax / (2 * a)
        t_cruise = (D - d_acc - d_dec) / vmax
        t_dec = vmax / a
        segs.append(_Segment(t, x, s * u, s * a, t + t_acc))
        x1 = x + s * d_acc
        segs.append(_Segment(t + t_acc, x1, s * vmax, 0.0, t + t_acc + t_cruise))
        x2 = x1 + s * vmax * t_cruise
        segs.append(_Segment(t + t_acc + t_cruise, x2, s * vmax, -s * a,
                             t + t_acc + t_cruise + t_dec))
    return [sg for sg in segs if sg.t1 > sg.t0]


def move_duration(distance: float, vmax: float, accel: float) -> float:
    """Time a trapezoidal move of ``distance`` takes from rest to rest (the test oracle)."""
    D = abs(distance)
    if D <= vmax * vmax / accel:
        return 2.0 * math.sqrt(D / accel)
    return D / vmax + vmax / accel
