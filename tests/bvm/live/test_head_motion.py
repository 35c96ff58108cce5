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


def test_the_recorded_gaze_answers_as_the_steps_told_it_in_lockstep():
    """A replay's audio read ahead hears the recorded gaze: each block's buffers get the
    answers a run whose clock waits for every block gave them (the steps before the block's
    end told, the later ones not), wherever the block boundaries fall against the steps."""
    import numpy as np

    from impep.bvm.live.audition import RecordedHeadMotion

    rng = np.random.default_rng(7)
    t_start, dt, steps = 3.25, 0.1, 60
    t = t_start + dt * np.arange(steps + 1)
    pan = np.cumsum(np.where(rng.random(steps + 1) < 0.3, rng.normal(0, 0.1, steps + 1), 0.0))
    sent = {k for k in range(1, steps + 1) if rng.random() < 0.25}
    pose_at = lambda x: (float(np.interp(x, t, pan)), 0.0)      # noqa: E731
    block, buffer = 2048 / 44100, 0.05
    ends = t_start + block * np.arange(1, int(steps * dt / block))

    def buffers_of(t_end):                     # the 50 ms buffers a block completes
        k = np.arange(int(((t_end - t_start) - buffer) // buffer) + 1)
        b0 = t_start + k * buffer
        return [(a, a + buffer) for a in b0 if t_end - block < a + buffer <= t_end]

    live = HeadMotion()                        # the lockstep run: steps, then their blocks
    told, want = 0, []
    for e in ends:
        while t_start + (told + 1) * dt < e:
            told += 1
            live.pose(t_start + told * dt, *pose_at(t_start + told * dt))
            if told in sent:
                live.commanded(t_start + told * dt)
        want += [live(a, b) for a, b in buffers_of(e)]
    ahead = RecordedHeadMotion(pose_at, t_start + dt * np.array(sorted(sent)), t_start, dt)
    got = []
    for e in ends:
        ahead.known_until(e)
        got += [ahead(a, b) for a, b in buffers_of(e)]
    assert got == want and any(want) and not all(want)
