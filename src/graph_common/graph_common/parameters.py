"""Small helpers for declaring ROS parameters with their documentation."""
from rcl_interfaces.msg import ParameterDescriptor


def described(text: str) -> ParameterDescriptor:
    """A ParameterDescriptor carrying `text`, shown by `ros2 param describe`."""
    return ParameterDescriptor(description=text)
