"""The head's motion as the cue integration sees it: moves from the PTU's poses and commands."""

import math

from impep.bvm.live.audition import HeadMotion


def test_a_commanded_move_counts_until_a_still_step_and_stays_recorded():
    m = HeadMotion()
    m.pose(0.0, 0.0, 0.0)
    m.pose(0.1, 0.0, 0.0)
    assert not m(0.0, 0.1)                    # still so far
    m.commanded(0.1)
    assert m(0.12, 0.15)                      # sent: moving until seen to stop
    m.pose(0.2, math.radians(5), 0.0)         # moving
    m.pose(0.3, math.radians(10), 0.0)
    m.pose(0.4, math.radians(10), 0.0)        # still between 0.3 and 0.4: the move ended
    m.pose(0.5, math.radians(10), 0.0)
    assert m(0.15, 0.25) and m(0.25, 0.28)
    assert not m(0.41, 0.5)                   # after the move: buffers integrate again
    assert not m(-1.0, 0.05)                  # before it


def test_encoder_noise_is_not_a_move():
    m = HeadMotion()
    for k in range(10):
        m.pose(0.1 * k, 1e-5 * (-1) ** k, 0.0)
    assert not m(0.0, 1.0)
