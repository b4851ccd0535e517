"""RealAnt's benchmark tasks: rewards and terminations from the estimated pose.

Pure functions of the torso pose and twist as aruco_pose estimates them (never
simulator ground truth), so they are tested against hand-computed values and
shared by the reward monitor and any offline analysis of recorded episodes.

- walk:  r = forward velocity, the torso's velocity along the arena's walk
         direction (m/s; x by default);
- stand: r = -(z - z_target)², z_target = 0.12 m;
- turn:  r = -(yaw_target - yaw)², the yaw difference wrapped to [-π, π].
"""
import math
from dataclasses import dataclass

import numpy as np

from graph_common import transforms as tf

TASKS = ('stand', 'turn', 'walk')


@dataclass
class TaskSettings:
    task: str = 'stand'
    stand_height: float = 0.12          # m, torso centre
    turn_target_yaw: float = math.pi / 2  # rad, in the arena frame
    walk_direction: float = 0.0         # rad, direction in the arena the robot should walk
    max_tilt: float = math.radians(60.0)  # |roll| or |pitch| beyond this: flipped
    arena_min: tuple = (-0.05, -0.35)   # x, y bounds the torso must stay within (m)
    arena_max: tuple = (0.75, 0.35)


def reward(settings: TaskSettings, position, quaternion, linear_velocity) -> float:
    if settings.task == 'walk':
        direction = np.array([math.cos(settings.walk_direction), math.sin(settings.walk_direction)])
        return float(np.dot(np.asarray(linear_velocity, dtype=np.float64)[:2], direction))
    if settings.task == 'stand':
        return -float((position[2] - settings.stand_height) ** 2)
    if settings.task == 'turn':
        yaw = tf.quaternion_to_euler(quaternion)[2]
        return -float(tf.wrap_angle(settings.turn_target_yaw - yaw) ** 2)
    raise ValueError(f"unknown task '{settings.task}' (choose one of {', '.join(TASKS)})")


def termination_reason(settings: TaskSettings, position, quaternion) -> str:
    """'' while the episode may go on, else why it must end (a true termination, not a time limit)."""
    roll, pitch, _ = tf.quaternion_to_euler(quaternion)
    if abs(roll) > settings.max_tilt or abs(pitch) > settings.max_tilt:
        return 'flipped'
    x, y = position[0], position[1]
    if not (settings.arena_min[0] <= x <= settings.arena_max[0] and settings.arena_min[1] <= y <= settings.arena_max[1]):
        return 'left_arena'
    return ''
