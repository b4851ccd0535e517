"""The servo goals' per-step change limit, shared by the servo driver and the simulated robot.

On the robot, servo_driver moves each servo's goal towards the commanded target by at most
`max_step_rad` per control period, so that no command, however far, makes a servo lunge at full
torque. The PyBullet stand-in applies the same limit to its simulated servos (realant_sim), so what a
policy learns there meets the same limit it will meet on the robot.
"""
import math

import numpy as np


class GoalRamp:
    """Servo goals that follow a target at no more than `max_step` rad per `period` s.

    Each move is limited to max_step × (time since the previous move / period),
    at most one max_step: a command arriving after a full period moves a whole
    step at once, a burst of commands cannot add steps together.
    """

    def __init__(self, max_step: float, period: float):
        self.max_step, self.period = max_step, period
        self.goal = None          # rad; None: unknown (torque off or no feedback yet)
        self.last_move = -math.inf

    def start_at(self, position):
        self.goal = np.array(position, dtype=np.float64)
        self.last_move = -math.inf

    def move_towards(self, target, now: float) -> np.ndarray:
        allowed = self.max_step * min(1.0, (now - self.last_move) / self.period)
        self.goal = self.goal + np.clip(np.asarray(target) - self.goal, -allowed, allowed)
        self.last_move = now
        return self.goal

    def reached(self, target) -> bool:
        return self.goal is not None and bool(np.all(np.abs(np.asarray(target) - self.goal) < 1e-9))
