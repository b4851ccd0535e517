"""Dynamixel AX-12A facts from its e-Manual, shared by the servo driver and the simulator's servo model."""
import math

UNITS_PER_RAD = 1023.0 / math.radians(300.0)    # positions 0-1023 over 300°
CENTER_UNITS = 512                               # the middle of the range
STALL_TORQUE_NM = 1.5                            # at 12 V
NO_LOAD_SPEED_RAD_S = 59.0 * 2.0 * math.pi / 60.0   # 59 rpm at 12 V
