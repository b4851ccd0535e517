"""estop: the operator's emergency stop, for a graph without `ros2 topic pub` (not in the wheels).

    estop --ros-args -r __ns:=/realant          # at the keyboard: [space] stop, [r] release, [q] quit
    estop --on --ros-args -r __ns:=/realant     # once: switch it on, make sure a driver has it, exit
    estop --off --ros-args -r __ns:=/realant
    estop --topic disengage ...                 # the same latched switch on another topic

It publishes std_msgs/Bool on `estop` (relative to the namespace), reliable and transient local as the
topic contract has it: every driver obeys it (servo_driver switches the servos' torque off and ignores
commands while it is true), and a driver that starts while this runs still gets the last value.

At the keyboard nothing is published until a key says so, so starting the tool never releases a stop
someone else set. Each change is printed with how many nodes listen (0 means no driver has it: wrong
namespace or domain?). `--on`/`--off` wait up to `--wait` seconds for a listener and until it has
acknowledged the message; with none they fail (exit code 1) rather than pretend.

Drivers keep the last value when this tool exits; only a driver started after that misses it.
"""
import argparse
import os
import select
import sys
import time

TOPIC = 'estop'
KEYS_ON = (' ', 's')
KEYS_OFF = ('r',)
KEYS_QUIT = ('q', '\x04')          # q or Ctrl-D


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='estop', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    once = parser.add_mutually_exclusive_group()
    once.add_argument('--on', action='store_true', help='switch the stop on, once, and exit')
    once.add_argument('--off', action='store_true', help='release the stop, once, and exit')
    parser.add_argument('--topic', default=TOPIC, help=f'the latched Bool topic (default {TOPIC})')
    parser.add_argument('--wait', type=float, default=5.0, metavar='S',
                        help='--on/--off: how long to wait for a listener and its acknowledgement')
    args = parser.parse_args(argv)
    if not args.wait > 0:
        parser.error(f'--wait must be positive, got {args.wait}')
    return args


class LatchedSwitch:
    """A reliable, transient-local Bool publisher and what it last said."""

    def __init__(self, node, topic):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Bool

        self.bool_class = Bool
        self.publisher = node.create_publisher(Bool, topic, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.name = self.publisher.topic_name
        self.state = None

    def set(self, on: bool):
        self.publisher.publish(self.bool_class(data=on))
        self.state = on

    def listeners(self) -> int:
        return self.publisher.get_subscription_count()

    def describe(self) -> str:
        state = {None: 'not set by this tool', True: 'ON (stopped)', False: 'released'}[self.state]
        return f'{self.name}: {state}; {self.listeners()} node(s) listening'

    def wait_for_listener(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.listeners() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.listeners() > 0

    def wait_acknowledged(self, timeout_s: float) -> bool:
        from rclpy.duration import Duration
        return self.publisher.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


def run_once(switch: LatchedSwitch, on: bool, wait_s: float) -> int:
    if not switch.wait_for_listener(wait_s):
        print(f'error: nothing subscribes to {switch.name} after {wait_s:g} s: is the driver running, in this '
              f'namespace (--ros-args -r __ns:=...) and ROS_DOMAIN_ID?', file=sys.stderr)
        return 1
    switch.set(on)
    if not switch.wait_acknowledged(wait_s):
        print(f'error: {switch.name} was published but not acknowledged within {wait_s:g} s', file=sys.stderr)
        return 1
    print(switch.describe())
    return 0


def run_interactive(switch: LatchedSwitch, stream=sys.stdin) -> int:
    """Single keys from `stream`: a terminal in cbreak mode (no Enter needed), or a pipe."""
    fd = stream.fileno()
    saved = None
    if os.isatty(fd):
        import termios
        import tty
        saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)                     # keys without Enter; Ctrl-C still interrupts
    print('[space] stop   [r] release   [q] quit', flush=True)
    print(switch.describe(), flush=True)
    listeners = switch.listeners()
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if not ready:
                if switch.listeners() != listeners:      # a driver came or went
                    listeners = switch.listeners()
                    print(switch.describe(), flush=True)
                continue
            key = os.read(fd, 1).decode(errors='replace').lower()
            if key == '' or key in KEYS_QUIT:
                break
            if key in KEYS_ON or key in KEYS_OFF:
                switch.set(key in KEYS_ON)
                listeners = switch.listeners()
                print(switch.describe(), flush=True)
    finally:
        if saved is not None:
            import termios
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
    if switch.state:
        print('the stop stays on in the running drivers; a driver started from now on will not see it',
              flush=True)
    return 0


def main(argv=None):
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else ['estop', *argv]
    args = parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)   # Ctrl-C: KeyboardInterrupt
    node = rclpy.create_node('estop')
    try:
        switch = LatchedSwitch(node, args.topic)
        if args.on or args.off:
            return run_once(switch, args.on, args.wait)
        return run_interactive(switch)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
