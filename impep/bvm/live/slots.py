"""The live loop's step grid in real time: which slot the next step takes.

Steps stay on the grid t0 + k·Δt (Ferreira et al. 2011, sec. 6: evenly spaced time steps). When a
step (or the machine) overruns, the next step is late. A step that can still start within
``late_start`` of a period after its slot's time runs at once, late, and the grid goes on
from it; a slot whose time is further in the past than that is skipped (counted as a late
slot), and the step takes the first slot it can still start in time for. With
``late_start = 0`` every overrun, however small, skips a slot.

The usual fixed-rate policies: ROS's ``Rate.sleep`` runs a late cycle at once and resets
the grid when a whole period is lost; Java's ``scheduleAtFixedRate`` catches up every
missed run. Here a late step catches up to half a period by default; more and its evidence
is closer to the next slot's time than to its own, so that slot is taken instead.
"""

from __future__ import annotations

import math


def next_slot(slot: int, elapsed: float, dt: float, late_start: float) -> tuple[int, int]:
    """The slot the step after ``slot`` takes, and how many slots it skips.

    Parameters
    ----------
    slot : the slot of the last step (0 before the first one; slot k is due at k·dt).
    elapsed : time since the grid's start, now (s).
    dt : the step period (s), > 0.
    late_start : how late a step may start, as a fraction of ``dt``, in [0, 1).

    Returns
    -------
    (k, skipped) : k > slot, the first slot with ``elapsed - k·dt <= late_start·dt``;
    ``skipped = k - slot - 1`` slots were missed.
    """
    if not dt > 0 or not 0.0 <= late_start < 1.0:
        raise ValueError(f"next_slot: dt = {dt!r} must be > 0 and late_start = "
                         f"{late_start!r} in [0, 1)")
    k = slot + 1
    lag = elapsed / dt - k            # in periods; > late_start: k's time has gone by
    if lag > late_start:
        # the first k' with elapsed/dt - k' <= late_start
        k = max(k, math.ceil(elapsed / dt - late_start))
        if elapsed / dt - k > late_start:         # rounding at the boundary
            k += 1
    return k, k - slot - 1
