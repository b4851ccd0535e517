"""What RealAnt is, as far as software needs to know.

Joint names and order, joint limits and the control rate. Drivers, the
simulator, the scripted gait and the observation spec all read this one
description.

Joint angle conventions (radians, REP 103):
- hip_i: rotation of leg i about the torso's z axis; 0 = leg pointing
  radially outwards, positive counter-clockwise seen from above.
- ankle_i: rotation of the lower leg about the horizontal axis across the
  leg; 0 = lower leg horizontal, positive = foot pushed down. The robot
  stands on its feet for ankle angles of roughly 30°-100°.
"""
import math

import numpy as np

CONTROL_RATE_HZ = 20.0
CONTROL_PERIOD_S = 1.0 / CONTROL_RATE_HZ

NUM_LEGS = 4
JOINT_NAMES = tuple(f'{kind}_{leg}' for leg in range(1, NUM_LEGS + 1) for kind in ('hip', 'ankle'))
NUM_JOINTS = len(JOINT_NAMES)

HIP_LIMITS_RAD = (math.radians(-40.0), math.radians(40.0))
ANKLE_LIMITS_RAD = (math.radians(30.0), math.radians(100.0))

JOINT_LOWER = np.array([HIP_LIMITS_RAD[0] if n.startswith('hip') else ANKLE_LIMITS_RAD[0] for n in JOINT_NAMES])
JOINT_UPPER = np.array([HIP_LIMITS_RAD[1] if n.startswith('hip') else ANKLE_LIMITS_RAD[1] for n in JOINT_NAMES])

# The neutral pose: servos at the middle of their range (all units 512).
NEUTRAL_POSE = np.array([0.0 if n.startswith('hip') else math.radians(65.0) for n in JOINT_NAMES])

# Leg i's hip sits at this azimuth around the torso (front-left first, counter-clockwise):
# legs at ±45° and ±135° from the torso's x axis, which is "forward".
LEG_AZIMUTH_RAD = tuple(math.radians(a) for a in (45.0, 135.0, -135.0, -45.0))


def validate_joint_vector(values, what: str = 'joint command') -> np.ndarray:
    """Return `values` as a float array of NUM_JOINTS, or raise ValueError naming the problem."""
    array = np.asarray(values, dtype=np.float64).ravel()
    if array.shape[0] != NUM_JOINTS:
        raise ValueError(f'{what}: expected {NUM_JOINTS} values ({", ".join(JOINT_NAMES)}), got {array.shape[0]}')
    bad = ~np.isfinite(array)
    if bad.any():
        names = [JOINT_NAMES[i] for i in np.flatnonzero(bad)]
        raise ValueError(f'{what}: non-finite value for {", ".join(names)}')
    return array
