"""The `joint_commands` message: 8 joint targets in radians, robot_spec.JOINT_NAMES order.

std_msgs/Float64MultiArray, the ros2_control forward-controller convention. Written by the learner
(through the observation spec), the reward monitor during resets and the scripted gait.
"""
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def joint_command_message(targets) -> Float64MultiArray:
    msg = Float64MultiArray(data=[float(v) for v in targets])
    msg.layout.dim = [MultiArrayDimension(label='joints', size=len(msg.data), stride=len(msg.data))]
    return msg
