"""Time sources.

Every driver, fake and loop asks a :class:`Clock` for the time and sleeps through it, so the
same code runs against live devices (:class:`WallClock`) and against the simulated world
(:class:`impep.fakes.sim.world.SimClock`), where a six-hour calibration sweep can run in minutes.

Times are seconds as floats on a monotonic scale; only differences are meaningful.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """A monotonic time source that can also wait."""

    #: simulated seconds per wall second; ``inf`` when time only moves when someone waits.
    rate: float = 1.0

    @abstractmethod
    def now(self) -> float:
        """Current time in seconds."""

    @abstractmethod
    def sleep(self, dt: float) -> None:
        """Let ``dt`` seconds of this clock's time pass (a controller's wait).

        On a simulated clock running as fast as possible this *advances* time.
        """

    def begin(self) -> None:
        """Let a clock that stands until its user is ready run; a clock that always runs
        ignores it (the live loop calls it once its set-up is done)."""

    def advance_to(self, t: float) -> None:
        """Sleep until the clock reads ``t`` (no-op if it already does)."""
        dt = t - self.now()
        if dt > 0:
            self.sleep(dt)

    def wait_until(self, t: float, wall_timeout: float | None = None) -> bool:
        """Block until the clock reads ``t`` without driving it (a follower's wait).

        Device emulators pace themselves with this: on a real-time clock it sleeps; on a
        simulated clock in as-fast-as-possible mode it waits for a controller to advance time.
        Returns False if ``wall_timeout`` wall seconds passed first.
        """
        dt = t - self.now()
        if dt <= 0:
            return True
        if wall_timeout is not None and dt / self.rate > wall_timeout:
            time.sleep(wall_timeout)
            return self.now() >= t
        self.sleep(dt)
        return True

    def wall_seconds(self, dt: float) -> float:
        """Wall-clock seconds that ``dt`` seconds of this clock take (0 when rate is inf).

        Drivers use it to turn an expected duration in clock time into a read timeout.
        """
        return 0.0 if self.rate == float("inf") else dt / self.rate


class WallClock(Clock):
    """The machine's monotonic clock (``time.monotonic``)."""

    rate = 1.0

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)

    def __repr__(self) -> str:
        return "WallClock()"
