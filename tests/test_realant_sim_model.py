"""The simulated RealAnt's body and servos (PyBullet directly, no ROS)."""
import math

import numpy as np
import pytest

from graph_common import transforms as tf
from realant_bringup import robot_spec
from sim_bridge.ax12_servo import UNITS_PER_RAD, AX12Parameters
from sim_bridge.realant_world import RealAntWorld


@pytest.fixture
def world():
    w = RealAntWorld()
    yield w
    w.close()


def settle(world, seconds=0.5):
    world.step(seconds)


def test_robot_stands_at_its_designed_height(world):
    settle(world, 1.0)
    position, orientation, _, _ = world.torso_pose()
    expected = world.dims.standing_height(robot_spec.NEUTRAL_POSE[1])
    assert abs(position[2] - expected) < 0.006
    roll, pitch, _ = tf.quaternion_to_euler(orientation)
    assert abs(roll) < math.radians(2) and abs(pitch) < math.radians(2)
    assert 0.10 < position[2] < 0.14   # RealAnt's torso stands about 0.12 m high


def test_goals_beyond_the_joint_limits_are_clamped(world):
    goals = np.where(np.arange(8) % 2 == 0, 1.5, 0.0)   # hips far past +40°, ankles below 30°
    world.set_joint_goals(goals)
    world.step(1.0)
    position, _, _ = world.joint_state()
    tolerance = 2.0 / UNITS_PER_RAD
    assert np.all(position <= robot_spec.JOINT_UPPER + tolerance)
    assert np.all(position >= robot_spec.JOINT_LOWER - tolerance)
    # ...and the servos did go to the limit, not somewhere else.
    np.testing.assert_allclose(position[0::2], robot_spec.JOINT_UPPER[0::2], atol=3 * tolerance)


def test_servo_step_response_is_fast_but_speed_limited(world):
    settle(world)
    goals = robot_spec.NEUTRAL_POSE.copy()
    goals[0] = math.radians(30.0)
    world.set_joint_goals(goals)
    trace, velocities = [], []
    for _ in range(40):                    # 200 ms in 5 ms steps
        world.step(0.005)
        position, velocity, _ = world.joint_state()
        trace.append(position[0])
        velocities.append(velocity[0])
    no_load = AX12Parameters().no_load_speed
    assert max(velocities) <= no_load * 1.05          # the motor cannot beat its no-load speed
    assert max(velocities) > 0.5 * no_load            # but an unloaded hip gets near it
    assert abs(trace[-1] - math.radians(30.0)) <= 2.0 / UNITS_PER_RAD   # there within 200 ms
    assert abs(trace[3] - math.radians(30.0)) > math.radians(10.0)      # not there after 20 ms


def test_readings_are_quantised_to_servo_units(world):
    settle(world)
    position, _, _ = world.joint_state()
    units = (position - robot_spec.NEUTRAL_POSE) * UNITS_PER_RAD
    np.testing.assert_allclose(units, np.round(units), atol=1e-6)


def test_deadband_ignores_tiny_goal_changes():
    world = RealAntWorld(servo=AX12Parameters(deadband_units=4.0))
    try:
        settle(world)
        start, _, _ = world.joint_state()
        goals = start.copy()
        goals[0] += 3.0 / UNITS_PER_RAD          # inside the compliance margin: no drive
        world.set_joint_goals(goals)
        world.step(0.3)
        assert abs(world.joint_state()[0][0] - start[0]) <= 1.0 / UNITS_PER_RAD
        goals[0] = start[0] + 12.0 / UNITS_PER_RAD   # well outside it: the servo moves
        world.set_joint_goals(goals)
        world.step(0.3)
        assert world.joint_state()[0][0] - start[0] >= 7.0 / UNITS_PER_RAD
    finally:
        world.close()


def test_lower_torque_limit_makes_a_slower_servo():
    def time_to_reach(torque_limit):
        world = RealAntWorld(servo=AX12Parameters(torque_limit=torque_limit))
        try:
            settle(world)
            goals = robot_spec.NEUTRAL_POSE.copy()
            goals[1] = robot_spec.JOINT_UPPER[1]      # push one ankle down: it lifts the torso's corner
            world.set_joint_goals(goals)
            for step in range(1, 200):
                world.step(0.005)
                if abs(world.joint_state()[0][1] - goals[1]) < math.radians(3):
                    return step * 0.005
            return math.inf
        finally:
            world.close()
    assert time_to_reach(0.25) > 1.3 * time_to_reach(1.0)
