"""The simulated world: its clock, the head kinematics, the motor model, scenario files."""

import math
import threading
import time

import numpy as np
import pytest

from impep.fakes.motor import Axis, move_duration
from impep.fakes.sim.world import (Head, ScenarioError, SimClock, World, load_scenario,
                               scenario_names)


def test_fast_clock_moves_only_when_a_controller_waits():
    c = SimClock()
    assert c.now() == 0.0
    time.sleep(0.01)
    assert c.now() == 0.0
    c.sleep(2.5)
    assert c.now() == 2.5
    c.advance_to(1.0)          # never backwards
    assert c.now() == 2.5
    assert c.wall_seconds(100.0) == 0.0


def test_fast_clock_followers_wake_when_time_is_advanced():
    c = SimClock()
    woke = []

    def follower():
        woke.append(c.wait_until(5.0, wall_timeout=5.0))

    th = threading.Thread(target=follower)
    th.start()
    time.sleep(0.05)
    assert not woke             # nobody advanced time: the follower waits
    c.advance_to(5.0)
    th.join(2.0)
    assert woke == [True]
    assert c.wait_until(9.0, wall_timeout=0.01) is False   # bounded, never forever


def test_scaled_clock_runs_faster_than_wall_time():
    c = SimClock(rate=50.0)
    w0 = time.monotonic()
    t0 = c.now()
    c.sleep(1.0)                # 1 simulated second = 20 ms of wall time
    elapsed = c.now() - t0
    wall = time.monotonic() - w0
    # simulated time is rate × wall time, and a sleep lasts at least what was asked
    assert 1.0 <= elapsed <= 50.0 * wall + 1e-6
    assert c.wall_seconds(1.0) == pytest.approx(0.02)


def test_clock_rate_must_be_positive():
    with pytest.raises(ValueError, match="rate"):
        SimClock(rate=0)


@pytest.mark.parametrize("distance", [10.0, 200.0, 583.0, 3000.0])
def test_axis_move_takes_the_trapezoid_time(distance):
    ax = Axis(speed=1000.0, accel=2000.0)
    t_end = ax.move(0.0, distance)
    assert t_end == pytest.approx(move_duration(distance, 1000.0, 2000.0))
    assert ax.position(t_end) == pytest.approx(distance)
    assert ax.position(t_end * 0.999) < distance
    assert ax.velocity(t_end + 1) == 0.0
    # speed and acceleration never exceed the settings
    ts = np.linspace(0, t_end, 400)
    v = np.array([ax.velocity(t) for t in ts])
    assert np.max(np.abs(v)) <= 1000.0 + 1e-6
    assert np.max(np.abs(np.diff(v) / np.diff(ts))) <= 2000.0 * 1.01


def test_axis_retarget_mid_move_reverses_smoothly():
    ax = Axis(speed=1000.0, accel=2000.0)
    ax.move(0.0, 2000.0)
    x1, v1 = ax.state(0.5)
    assert v1 > 0
    t_end = ax.move(0.5, -100.0)
    ts = np.linspace(0.5, t_end, 500)
    xs = np.array([ax.position(t) for t in ts])
    assert xs[0] == pytest.approx(x1)               # no teleport
    assert np.max(np.abs(np.diff(xs))) < 10.0       # continuous
    assert ax.position(t_end) == pytest.approx(-100.0)


def test_axis_halt_brakes_to_rest():
    ax = Axis(speed=1000.0, accel=2000.0)
    ax.move(0.0, 3000.0)
    x, v = ax.state(1.0)
    t_stop = ax.halt(1.0)
    assert t_stop == pytest.approx(1.0 + v / 2000.0)
    assert ax.position(t_stop + 1) == pytest.approx(x + v * v / 4000.0)
    assert not ax.moving(t_stop + 0.01)


def test_head_angular_velocity_is_the_joint_rates():
    c = SimClock()
    h = Head(c)
    h.pan_axis.move(0.0, 1.0)
    t = 0.3
    w_w = h.angular_velocity(t, "W")
    assert w_w == pytest.approx([0.0, h.joint_rates(t)[0], 0.0])
    # numerically: R(t+dt) ≈ R(t) exp([ω_E×] dt)
    dt = 1e-6
    R0, R1 = h.orientation(t), h.orientation(t + dt)
    W = (R0.T @ R1 - np.eye(3)) / dt
    w_num = np.array([W[2, 1], W[0, 2], W[1, 0]])
    assert w_num == pytest.approx(h.angular_velocity(t, "E"), abs=1e-4)


def test_head_sensors_follow_the_pan():
    c = SimClock()
    w = World(clock=c)
    w.head.pan_axis.move(0.0, math.radians(30))
    c.sleep(5.0)
    gaze = w.head.pose("E").rotate([0, 0, 1])
    assert math.degrees(math.atan2(gaze[0], gaze[2])) == pytest.approx(30.0)


def test_shipped_scenarios_load():
    names = scenario_names()
    assert "lab" in names and "empty" in names
    for n in names:
        s = load_scenario(n)
        assert s.name
    lab = load_scenario("lab")
    person = next(o for o in lab.objects if o.name == "person")
    az = math.degrees(math.atan2(person.position[0], person.position[2]))
    assert az == pytest.approx(10.0)


def test_scenario_errors_name_the_file_and_the_key(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[[object]]\nshape = "blob"\nposition = [0, 0, 1]\n')
    with pytest.raises(ScenarioError, match=r"s.toml: object\[0\].shape = 'blob'"):
        load_scenario(str(p))
    p.write_text('[[source]]\nattached_to = "nobody"\n')
    with pytest.raises(ScenarioError, match="names no object"):
        load_scenario(str(p))
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def test_world_rngs_are_seeded_and_independent():
    a, b = World(seed=3), World(seed=3)
    assert a.rng("imu").random() == b.rng("imu").random()
    assert a.rng("imu").random() != a.rng("audio").random()
