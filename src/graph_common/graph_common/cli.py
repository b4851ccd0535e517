"""The command-line tools' common frame (estop, topic, diagnostics_monitor, mcap_play).

The ROS 2 wheels have no ros2cli, so the project brings the few commands an operator needs as small
tools with argparse options and a node. They share how they start and end: their own options are
what is left of argv without the `--ros-args ...` part (which rclpy reads: namespace, remappings),
Ctrl-C is Python's KeyboardInterrupt rather than rclpy's shutdown (so a tool can restore the terminal
and say where it stopped), and a closed pipe (`topic echo ... | head`) ends the tool quietly.
"""
import os
import sys


def own_args(argv) -> list:
    """argv (with the program name first) without the `--ros-args ...` sections and the program name."""
    from rclpy.utilities import remove_ros_args
    return remove_ros_args(list(argv))[1:]


def run_tool(node_name: str, argv, body, interrupted_exit_code: int = 0) -> int:
    """rclpy up on `argv`, a node named `node_name`, `body(node)`'s exit code; always cleaned up."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(node_name)
    try:
        return body(node)
    except KeyboardInterrupt:
        return interrupted_exit_code
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at exit
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
