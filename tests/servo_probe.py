"""The other end of servo_driver's topics, for the tests that run the driver as a process."""
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String

from conftest import spin_until


class Probe:
    """The other end of the driver's topics: commands out, joint states and diagnostics in."""

    def __init__(self, context):
        import rclpy
        self.node = rclpy.create_node('servo_probe', context=context)
        self.joint_states, self.diagnostics = [], []
        self.node.create_subscription(JointState, 'joint_states', self.joint_states.append, QoSProfile(depth=200))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 50)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.commands = self.node.create_publisher(Float64MultiArray, 'joint_commands', QoSProfile(depth=10))
        self.estop = self.node.create_publisher(Bool, 'estop', latched)
        self.mode = self.node.create_publisher(String, 'servo_mode', QoSProfile(depth=10))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout):
        return spin_until(self.executor, predicate, timeout)

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() > deadline, seconds + 1.0)

    def wait_for_driver(self, timeout=20.0):
        assert self.spin_until(lambda: self.joint_states and self.commands.get_subscription_count() > 0
                               and self.mode.get_subscription_count() > 0
                               and self.estop.get_subscription_count() > 0, timeout), \
            'servo_driver published no joint_states (see its log)'

    def command(self, values):
        self.commands.publish(Float64MultiArray(data=[float(v) for v in values]))

    def status(self, fragment):
        """The latest diagnostic status whose name contains `fragment`, as (level, message, values)."""
        for array in reversed(self.diagnostics):
            for status in array.status:
                if fragment in status.name:
                    return status.level, status.message, {kv.key: kv.value for kv in status.values}
        return None

    def wait_status(self, fragment, predicate, timeout=5.0):
        self.diagnostics.clear()
        ok = self.spin_until(lambda: self.status(fragment) is not None and predicate(*self.status(fragment)),
                             timeout)
        assert ok, f'diagnostics {fragment!r} never matched; last: {self.status(fragment)}'
        return self.status(fragment)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def start_driver(node_processes, backend, port, *params):
    ros_args = ['-p', f'backend:={backend}', '-p', f'port:={port}', '-p', 'diagnostics_period_s:=0.2', *params]
    return node_processes.start('realant_bringup', 'servo_driver', *ros_args)


def log_of(process):
    return Path(process.log_path).read_text()
