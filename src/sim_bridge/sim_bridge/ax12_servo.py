"""A Dynamixel AX-12A position servo, as the simulator's joint actuator.

What the model keeps from the real servo (AX-12A e-Manual):
- positions are integers 0-1023 over 300°, so goals and readings are
  quantised to 0.29°; 512 is the middle of the range;
- torque is proportional to the position error up to the compliance slope
  (32 units by default), then saturates at the torque limit (a fraction of
  the 1.5 N·m stall torque);
- inside the compliance margin (the deadband, 1 unit by default) the motor
  does not drive at all;
- the DC motor's torque falls linearly with speed, to zero at the no-load
  speed of 59 rpm, so a loaded joint moves slower than an unloaded one;
- the gearbox adds viscous friction.

All eight servos are handled together as numpy vectors.
"""
from dataclasses import dataclass

import numpy as np

from realant_bringup.ax12 import CENTER_UNITS, NO_LOAD_SPEED_RAD_S, STALL_TORQUE_NM, UNITS_PER_RAD

__all__ = ['AX12Parameters', 'AX12ServoBank', 'CENTER_UNITS', 'UNITS_PER_RAD', 'angle_to_units', 'quantize',
           'units_to_angle']


@dataclass
class AX12Parameters:
    stall_torque: float = STALL_TORQUE_NM                      # N·m at 12 V
    no_load_speed: float = NO_LOAD_SPEED_RAD_S                  # rad/s
    torque_limit: float = 1.0                                   # fraction of stall torque (register 34)
    deadband_units: float = 1.0                                 # compliance margin
    compliance_slope_units: float = 32.0                        # error at which the torque saturates
    gear_damping: float = 0.03                                  # N·m·s/rad


def angle_to_units(angle, zero_angle):
    """Joint angles as the servo's integer position units, 0-1023, 512 at `zero_angle`."""
    return np.clip(np.round((np.asarray(angle) - zero_angle) * UNITS_PER_RAD) + CENTER_UNITS, 0, 1023)


def units_to_angle(units, zero_angle):
    return zero_angle + (np.asarray(units) - CENTER_UNITS) / UNITS_PER_RAD


def quantize(angle, zero_angle):
    """Round joint angles to what the servo can represent."""
    return units_to_angle(angle_to_units(angle, zero_angle), zero_angle)


class AX12ServoBank:
    """Torques of a bank of AX-12A servos given goals and the joints' state."""

    def __init__(self, zero_angles: np.ndarray, params: AX12Parameters = AX12Parameters()):
        self.zero_angles = np.asarray(zero_angles, dtype=np.float64)
        self.params = params
        self.goal = self.zero_angles.copy()
        self.enabled = True     # torque on; off, a servo only drags through its gears

    def set_goal(self, goal_angles: np.ndarray):
        self.goal = quantize(np.asarray(goal_angles, dtype=np.float64), self.zero_angles)

    def torque(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        prm = self.params
        max_torque = prm.stall_torque * prm.torque_limit
        error = self.goal - quantize(position, self.zero_angles)
        deadband = prm.deadband_units / UNITS_PER_RAD
        slope = prm.compliance_slope_units / UNITS_PER_RAD
        drive = np.where(np.abs(error) <= deadband, 0.0, max_torque * np.clip(error / slope, -1.0, 1.0))
        if not self.enabled:
            drive = np.zeros_like(drive)
        # Motor torque-speed line: driving along the motion loses torque with speed;
        # braking against it does not.
        along = np.sign(drive) == np.sign(velocity)
        available = np.where(along, max_torque * np.clip(1.0 - np.abs(velocity) / prm.no_load_speed, 0.0, 1.0),
                             max_torque)
        drive = np.clip(drive, -available, available)
        return drive - prm.gear_damping * velocity
