"""The run's objects, each once: a stable id through gaze shifts, silences and partial views,
parts joined, a moving object followed with its velocity, what it drew from audition, how
often it was looked at."""

import math

import numpy as np
import pytest

from impep.bvm import Grid
from impep.bvm.live.objects import ObjectTracker, find_objects

DEG = math.pi / 180
GRID = Grid(6, 1.0, 2.5, 1 * DEG, 2 * DEG)          # (6, 360, 90), wraps
VIEW = (25 * DEG, 19 * DEG)


def theta_cell(az_deg):
    return int(GRID.theta_index(az_deg * DEG))


def phi_cell(el_deg):
    return int(GRID.phi_index(el_deg * DEG))


def blob(occ, az_deg, el_deg, k, w_cells=8, h_cells=5, p=0.95, pan=0.0):
    """Cells of an object at neck azimuth ``az_deg`` written into the map frame (which is
    at ``pan``: neck θ = map θ + pan)."""
    i = theta_cell(az_deg - math.degrees(pan))
    j = phi_cell(el_deg)
    for di in range(w_cells):
        occ[k, (i + di) % GRID.n_theta, j:j + h_cells] = p
    return occ


def empty():
    return np.full(GRID.shape, 0.1, np.float32)


def tracker():
    return ObjectTracker(GRID, 0.75, VIEW)


def test_find_objects_gives_centre_and_extent_in_the_neck_frame():
    occ = blob(empty(), 10.0, 0.0, 3, pan=30 * DEG)
    (o,) = find_objects(occ, GRID, 0.75, 30 * DEG, 0.0)
    assert o.azimuth_deg == pytest.approx(13.5, abs=1.0)       # the cells' centre
    lo, hi = o.extent["azimuth_deg"]
    assert lo < o.azimuth_deg < hi and hi - lo == pytest.approx(7.0, abs=0.5)
    assert o.extent["distance_m"][0] == o.extent["distance_m"][1]
    assert o.cells == 40


def test_a_static_object_keeps_its_id_through_gaze_shifts_and_silences():
    tr = tracker()
    for t, pan in enumerate((0.0, 20 * DEG, -15 * DEG, 40 * DEG, 0.0)):
        occ = blob(empty(), -20.0, 0.0, 3, pan=pan)
        tr.update(float(t), occ, pan)
    # the map forgot it for a while (below the threshold), then it is seen again
    tr.update(5.0, empty(), 0.0)
    assert [t.present for t in tr.tracks] == [False]
    tr.update(6.0, blob(empty(), -20.0, 0.0, 3, pan=10 * DEG), 10 * DEG)
    assert len(tr.tracks) == 1 and tr.tracks[0].id == 1
    rep = tr.report()
    assert rep[0]["first_seen_s"] == 0.0 and rep[0]["last_in_map_s"] == 6.0
    assert rep[0]["velocity_m_s"] is None


def test_an_object_seen_in_parts_is_one_object():
    tr = tracker()
    # the lower part first, at one gaze
    tr.update(0.0, blob(empty(), 14.0, -20.0, 4, h_cells=8), 0.0)
    # then the upper part at another gaze, not touching the lower one in this search...
    occ = blob(empty(), 14.0, -20.0, 4, h_cells=8, pan=30 * DEG)
    blob(occ, 14.0, 0.0, 4, h_cells=8, pan=30 * DEG)
    tr.update(1.0, occ, 30 * DEG)
    # ...and the whole speaker in the map at the end
    whole = blob(empty(), 14.0, -20.0, 4, h_cells=20)
    now = tr.update(2.0, whole, 0.0)
    assert len(tr.tracks) == 1 and len(now) == 1
    assert now[0].extent["elevation_deg"][1] - now[0].extent["elevation_deg"][0] > 35


def test_two_objects_whose_cells_meet_become_one_with_the_older_id():
    tr = tracker()
    occ = blob(empty(), 0.0, 0.0, 3)
    blob(occ, 12.0, 0.0, 3)
    tr.update(0.0, occ, 0.0)
    assert [t.id for t in tr.tracks] == [1, 2]
    bridge = blob(occ.copy(), 5.0, 0.0, 3, w_cells=8)
    tr.update(1.0, bridge, 0.0)
    assert [t.id for t in tr.tracks] == [1]


def test_two_separate_objects_stay_two():
    tr = tracker()
    for t in range(4):
        occ = blob(empty(), -22.0, 0.0, 2)
        blob(occ, 14.0, 0.0, 4)
        tr.update(float(t), occ, 0.0)
    assert sorted(t.id for t in tr.tracks) == [1, 2]


def test_a_moving_object_is_one_object_with_its_velocity():
    tr = tracker()
    k = 3
    d = float(GRID.rho_centres()[k])
    # 4 azimuth degrees a second at distance d
    for t in range(8):
        tr.update(float(t), blob(empty(), -15.0 + 4.0 * t, 0.0, k, w_cells=8), 0.0)
    assert len(tr.tracks) == 1
    v = tr.report()[0]
    true = d * 4.0 * DEG
    assert v["speed_m_s"] == pytest.approx(true, rel=0.3)
    assert v["velocity_m_s"][0] > 0                   # to the left (positive x)
    # out of view the map holds it still; the velocity seen stays its estimate
    for t in range(8, 11):
        tr.update(float(t), blob(empty(), 17.0, 0.0, k, w_cells=8, pan=-60 * DEG), -60 * DEG)
    assert len(tr.tracks) == 1
    assert tr.report()[0]["speed_m_s"] == pytest.approx(v["speed_m_s"])


def test_what_it_was_heard_for_and_how_often_it_was_looked_at():
    tr = tracker()
    occ = blob(empty(), 40.0, 0.0, 3)
    gain = np.zeros(GRID.shape, np.float32)
    gain[occ > 0.75] = 0.2
    tr.hear(gain, 0.0)
    # found (a look: vision made it), then looking away, at it, away, at it again
    for t, gaze in enumerate((0.0, 40 * DEG, 0.0, 38 * DEG)):
        tr.update(float(t), blob(empty(), 40.0, 0.0, 3, pan=gaze), gaze)
    (o,) = tr.report()
    assert o["heard"] and o["heard_nats"] == pytest.approx(40 * 0.2, rel=1e-5)
    assert o["looks"] == 3 and o["last_seen_s"] == 3.0
    quiet = tracker()
    quiet.update(0.0, occ, 0.0)
    assert not quiet.report()[0]["heard"]


def test_objects_now_are_the_ones_in_the_final_map():
    tr = tracker()
    occ = blob(empty(), 0.0, 0.0, 3)
    blob(occ, 30.0, 0.0, 3)
    tr.update(0.0, occ, 0.0)
    tr.update(1.0, blob(empty(), 30.0, 0.0, 3), 0.0)
    assert len(tr.report()) == 2
    (now,) = tr.report(present_only=True)
    assert now["azimuth_deg"] == pytest.approx(33.5, abs=1.0)


def test_a_moving_object_continues_at_its_prediction_and_what_it_left_gets_no_id():
    tr = tracker()
    k = 3
    for t in range(5):                                  # 4°/s to the left, seen
        tr.update(float(t), blob(empty(), -15.0 + 4.0 * t, 0.0, k, w_cells=8), 0.0)
    assert tr.tracks[0].moving
    # three seconds later the map still holds its cells where it was last seen (unobserved
    # since, or not yet seen free), and it is seen again where it went
    occ = blob(blob(empty(), 1.0, 0.0, k, w_cells=8), 13.0, 0.0, k, w_cells=8)
    present = tr.update(7.0, occ, 0.0)
    assert len(tr.tracks) == 1 and present == tr.tracks
    assert tr.tracks[0].azimuth_deg == pytest.approx(16.5, abs=1.0)


def test_a_moving_object_found_again_after_the_gaze_left_it_keeps_its_id():
    tr = tracker()
    k = 3
    d = float(GRID.rho_centres()[k])
    az = lambda t: -20.0 + 3.0 * t                    # noqa: E731  (3°/s to the left)
    # seen for half a second only: too short for a velocity
    for t in (0.0, 0.5):
        tr.update(t, blob(empty(), az(t), 0.0, k, w_cells=8), 0.0)
    assert not tr.tracks[0].moving
    for t in (1.0, 2.0, 3.0, 4.0):                     # the gaze is elsewhere; the map forgot
        tr.update(t, empty(), 0.0)
    for t in np.arange(5.0, 8.01, 0.5):                # found again farther on
        tr.update(float(t), blob(empty(), az(t), 0.0, k, w_cells=8), 0.0)
    (o,) = tr.report()
    assert o["id"] == 1 and o["first_seen_s"] == 0.0 and o["looks"] == 2
    assert o["speed_m_s"] == pytest.approx(d * 3.0 * DEG, rel=0.3)


def test_static_objects_are_not_stitched_to_each_other():
    tr = tracker()
    tr.update(0.0, blob(empty(), -20.0, 0.0, 3), 0.0)
    tr.update(1.0, empty(), 0.0)
    tr.update(2.0, blob(empty(), 10.0, 0.0, 3), 0.0)
    assert [o["id"] for o in tr.report()] == [1, 2]


def test_a_static_object_uncovered_by_the_gaze_is_not_moving():
    # a tall object seen at several tilts: the map keeps what it saw, so its cells grow
    # upwards and its centre rises, but its lower edge stays
    tr = tracker()
    for t in range(6):
        tr.update(float(t), blob(empty(), 5.0, -10.0, 3, h_cells=4 + 3 * t), 0.0)
    (o,) = tr.report()
    assert o["velocity_m_s"] is None, o
