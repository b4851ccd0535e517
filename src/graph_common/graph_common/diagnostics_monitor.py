"""diagnostics_monitor: what the graph's nodes say on /diagnostics, as a table in the terminal.

    diagnostics_monitor                      # live: one line per status, refreshed every second
    diagnostics_monitor --verbose            # with every status's key/value pairs
    diagnostics_monitor --filter servo       # only statuses whose name contains 'servo'
    diagnostics_monitor --once 3             # listen 3 s, print the table (with values) once, exit

The embedded default has neither `ros2 topic echo` nor rqt_robot_monitor; this is the part of them an
operator needs at the robot: the latest status of each name (`<node name>: <what>`, graph_common/
diagnostics.py), its level, message and age. A status not heard from for `--stale` seconds is shown
as STALE, as rqt_robot_monitor does. `--once` exits 1 if nothing arrives (wrong ROS_DOMAIN_ID?).
"""
import argparse
import sys
import time

from graph_common.cli import own_args, run_tool

LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
LEVEL_COLOURS = {'OK': '32', 'WARN': '33', 'ERROR': '31', 'STALE': '90'}   # ANSI: green, yellow, red, grey


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='diagnostics_monitor', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--once', type=float, default=None, metavar='S',
                        help='listen S seconds, print the table once (with values) and exit')
    parser.add_argument('--verbose', action='store_true', help="show each status's key/value pairs")
    parser.add_argument('--filter', default='', metavar='TEXT', help='only statuses whose name contains TEXT')
    parser.add_argument('--stale', type=float, default=5.0, metavar='S',
                        help='a status older than S seconds is shown as STALE')
    args = parser.parse_args(argv)
    if args.once is not None and not args.once > 0:
        parser.error(f'--once must be positive, got {args.once}')
    if not args.stale > 0:
        parser.error(f'--stale must be positive, got {args.stale}')
    return args


def level_of(status) -> int:
    """DiagnosticStatus.level is a ROS `byte`: bytes of length 1 in Python."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


class StatusBoard:
    """The latest status of each name, with the wall time it arrived."""

    def __init__(self, name_filter=''):
        self.name_filter = name_filter
        self.latest = {}            # name -> (arrival time, DiagnosticStatus)
        self.arrays = 0             # messages received, matching the filter or not

    def on_array(self, array, now=None):
        now = time.monotonic() if now is None else now
        self.arrays += 1
        for status in array.status:
            if self.name_filter in status.name:
                self.latest[status.name] = (now, status)

    def table(self, stale_s: float, verbose: bool, colour: bool = False, now=None) -> str:
        now = time.monotonic() if now is None else now
        rows = []
        for name in sorted(self.latest):
            arrived, status = self.latest[name]
            age = now - arrived
            level = LEVEL_NAMES.get(level_of(status), '?')
            if age > stale_s:
                level = f'STALE (was {level})'
            rows.append((level, name, status.message, f'{age:.1f}', status.values))
        if not rows:
            return 'no /diagnostics yet'
        width = max(len(row[1]) for row in rows)
        level_width = max(5, max(len(row[0]) for row in rows))
        lines = []
        for level, name, message, age, values in rows:
            shown = f'{level:<{level_width}}'
            if colour:
                shown = f'\x1b[{LEVEL_COLOURS.get(level.split()[0], "0")}m{shown}\x1b[0m'
            lines.append(f'{shown}  {name:<{width}}  {message}  ({age} s ago)')
            if verbose:
                lines += [f'       {kv.key}: {kv.value}' for kv in values]
        return '\n'.join(lines)


def main(argv=None):
    argv = sys.argv if argv is None else ['diagnostics_monitor', *argv]
    args = parse_args(own_args(argv))
    return run_tool('diagnostics_monitor', argv, lambda node: monitor(node, args))


def monitor(node, args) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    board = StatusBoard(args.filter)
    # Best effort matches every publisher, reliable or not.
    node.create_subscription(DiagnosticArray, '/diagnostics', board.on_array,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    if args.once is not None:
        deadline = time.monotonic() + args.once
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        if not board.latest:
            print(f'error: no /diagnostics in {args.once:g} s (is the graph running, on this ROS_DOMAIN_ID?)'
                  if not board.arrays else
                  f"error: {board.arrays} /diagnostics messages in {args.once:g} s, none named '*{args.filter}*'",
                  file=sys.stderr)
            return 1
        print(board.table(args.stale, verbose=True))
        return 0
    colour = sys.stdout.isatty()
    next_draw = 0.0
    while True:
        rclpy.spin_once(node, timeout_sec=0.1)
        if time.monotonic() >= next_draw:
            screen = board.table(args.stale, args.verbose, colour)
            # Clear the terminal and draw from the top, as `watch` does; a pipe just gets each table.
            print(('\x1b[2J\x1b[H' if colour else '') + screen + ('' if colour else '\n'), flush=True)
            next_draw = time.monotonic() + 1.0

if __name__ == '__main__':
    sys.exit(main())
