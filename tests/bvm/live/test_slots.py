"""The real-time step grid: which slot a step takes after an overrun (impep/bvm/live/slots.py)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from impep.bvm.live.slots import next_slot

DT = 0.1


def test_on_time_the_next_slot():
    assert next_slot(3, 0.31, DT, 0.5) == (4, 0)          # early: wait for slot 4
    assert next_slot(3, 0.40, DT, 0.5) == (4, 0)          # exactly on time


def test_a_little_late_the_step_still_takes_its_slot():
    assert next_slot(3, 0.44, DT, 0.5) == (4, 0)          # 40 ms late: runs at once
    assert next_slot(3, 0.46, DT, 0.5) == (5, 1)          # 60 ms late: slot 5 instead


def test_a_long_overrun_skips_every_slot_it_cannot_make():
    assert next_slot(3, 0.93, DT, 0.5) == (9, 5)          # 30 ms late for slot 9
    assert next_slot(3, 0.97, DT, 0.5) == (10, 6)         # 70 ms late for 9: wait for 10


def test_zero_tolerance_is_the_strict_grid():
    assert next_slot(3, 0.4001, DT, 0.0) == (5, 1)
    assert next_slot(3, 0.3999, DT, 0.0) == (4, 0)


@given(slot=st.integers(0, 10_000), elapsed=st.floats(0.0, 2_000.0),
       dt=st.floats(1e-3, 1.0), late=st.floats(0.0, 0.99))
def test_the_first_slot_still_in_time(slot, elapsed, dt, late):
    k, skipped = next_slot(slot, elapsed, dt, late)
    assert k > slot and skipped == k - slot - 1
    tol = 1e-9 * max(1.0, elapsed / dt)
    assert elapsed / dt - k <= late + tol             # k can still start in time
    if k > slot + 1:                                  # and the one before it could not
        assert elapsed / dt - (k - 1) > late - tol


@pytest.mark.parametrize("dt,late", [(0.0, 0.5), (-1.0, 0.5), (DT, 1.0), (DT, -0.1),
                                     (DT, math.nan)])
def test_bad_arguments_are_refused(dt, late):
    with pytest.raises(ValueError, match="late_start"):
        next_slot(0, 1.0, dt, late)
