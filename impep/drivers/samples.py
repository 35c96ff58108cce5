"""What devices deliver: timestamped samples in SI units (seconds, m/s², rad/s, radians)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    """One inertial measurement, in the sensor frame {I}.

    t: host monotonic time of arrival (s); acc (3,) m/s²; gyr (3,) rad/s; mag (3,) in units
    of the earth field (arbitrary scale); quat (4,) w, x, y, z sensor → world as the unit
    estimates it, or None; counter: the unit's sample counter, or None; t_device: the unit's
    own time stamp (s), or None.
    """

    t: float
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None = None
    quat: np.ndarray | None = None
    counter: int | None = None
    t_device: float | None = None


@dataclass(frozen=True)
class StereoFrame:
    """A left/right image pair exposed together.

    t: capture time (s, the clock of the capturing machine); left, right: (H, W) uint8 mono
    or (H, W, 3) uint8 BGR; index: frame number since the stream started.
    """

    t: float
    left: np.ndarray
    right: np.ndarray
    index: int = 0

    @property
    def pixels_ready(self) -> bool:
        """Whether ``left`` and ``right`` are there to read (a simulated frame renders on its
        first read: see :class:`impep.fakes.cameras.RenderedOnRead`)."""
        return True


@dataclass(frozen=True)
class AudioBlock:
    """Binaural samples: data (n, 2) float32 in [-1, 1], left then right; t: capture time of
    the first sample (s); samplerate (Hz)."""

    t: float
    data: np.ndarray
    samplerate: float


@dataclass(frozen=True)
class PanTiltState:
    """Where the head is: pan, tilt (rad) measured by the unit, and whether it is moving."""

    t: float
    pan: float
    tilt: float
    moving: bool = False


@dataclass
class StreamStats:
    """Counters a stream keeps so that nothing is lost silently."""

    samples: int = 0
    gaps: int = 0          # samples the unit skipped (counter jumps)
    wraps: int = 0         # counter wrap-arounds
    dropped: int = 0       # frames dropped by the host (checksum, overrun, unpaired)
    overruns: int = 0
    extra: dict[str, int] = field(default_factory=dict)
