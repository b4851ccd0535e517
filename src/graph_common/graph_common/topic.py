"""topic: list, echo and measure topics, for a graph without ros2cli (not in the wheels).

    topic list [-t]                               # the graph's topics [with their types]
    topic echo /realant/pose                      # each message as YAML, '---' between them
    topic echo /realant/joint_states --once       # one message
    topic echo /realant/pose --field pose.position --count 5
    topic hz /realant/camera/image_raw            # the rate messages arrive at, every second
    topic hz /realant/pose --duration 10          # ... for 10 s, then the average, and exit

The part of `ros2 topic list|echo|hz` an operator needs at the robot. The type comes from the graph
(the publishers'), the subscription's QoS is adapted to what they offer as the episode logger does
(graph_common/qos_matching.py): best-effort sensor streams and latched topics arrive too. `hz` takes
the serialized bytes without decoding them, so it measures a camera stream, not Python. Long arrays
(an image's pixels) are cut to their first values in `echo`; `--full` prints everything. Topic
names are resolved against the node's namespace (`--ros-args -r __ns:=/realant` makes `pose` mean
`/realant/pose`).
"""
import argparse
import json
import math
import statistics
import sys
import time
from collections import deque

from graph_common.cli import own_args, run_tool

ARRAY_PREVIEW = 8


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='topic', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest='command', required=True)
    listing = commands.add_parser('list', help="the graph's topics")
    listing.add_argument('-t', '--show-types', action='store_true', help='with their types')
    echo = commands.add_parser('echo', help='print messages as YAML')
    echo.add_argument('topic')
    echo.add_argument('--once', action='store_true', help='one message, then exit')
    echo.add_argument('--count', type=int, default=0, metavar='N', help='N messages, then exit')
    echo.add_argument('--field', default='', help="print only this field (dotted: 'pose.position')")
    echo.add_argument('--full', action='store_true', help='print arrays whole (an image: every pixel)')
    rate = commands.add_parser('hz', help='the rate messages arrive at')
    rate.add_argument('topic')
    rate.add_argument('--window', type=int, default=100, metavar='N', help='intervals averaged over')
    rate.add_argument('--duration', type=float, default=0.0, metavar='S', help='measure S seconds, then exit')
    for sub in (listing, echo, rate):
        sub.add_argument('--wait', type=float, default=5.0, metavar='S',
                         help='how long to wait for discovery (the topic to appear)')
    args = parser.parse_args(argv)
    if getattr(args, 'count', 0) < 0 or getattr(args, 'window', 2) < 2 or getattr(args, 'duration', 0) < 0:
        parser.error('--count and --duration cannot be negative, --window must be at least 2')
    return args


def to_yaml(value, full=False, indent=0) -> str:
    """A ROS message (or field) as YAML-like text, the layout `ros2 topic echo` prints."""
    pad = '  ' * indent
    if hasattr(value, 'get_fields_and_field_types'):
        lines = []
        for name in value.get_fields_and_field_types():
            field = getattr(value, name)
            if hasattr(field, 'get_fields_and_field_types'):
                lines.append(f'{pad}{name}:\n{to_yaml(field, full, indent + 1)}')
            else:
                text = _scalar_or_array(field, full, indent)
                lines.append(f'{pad}{name}:{text}' if text.startswith('\n') else f'{pad}{name}: {text}')
        return '\n'.join(lines)
    return f'{pad}{_scalar_or_array(value, full, indent)}'


def _scalar_or_array(value, full, indent) -> str:
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return str(value[0])                         # a ROS byte/char
    if isinstance(value, str):   # quoted where YAML would read it as something else ('true', '1.5', 'a: b')
        plain = value and value.strip() == value and not any(c in value for c in ':#{}[],&*?|<>=!%@`\'"\n')
        return value if plain and _reads_back(value) else json.dumps(value)
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        return repr(value) if math.isfinite(value) else ('.inf' if value > 0 else '-.inf')
    if isinstance(value, (list, tuple)) or hasattr(value, '__len__') and hasattr(value, '__getitem__'):
        items = list(value) if full or len(value) <= ARRAY_PREVIEW else list(value[:ARRAY_PREVIEW])
        if items and hasattr(items[0], 'get_fields_and_field_types'):
            pad = '  ' * (indent + 1)
            return '\n'.join([''] + [f'{pad}-\n{to_yaml(item, full, indent + 2)}' for item in items])
        shown = ', '.join(_scalar_or_array(item.item() if hasattr(item, 'item') else item, full, indent)
                          for item in items)
        more = '' if len(items) == len(value) else f', ... ({len(value)} values; --full prints them)'
        return f'[{shown}{more}]'
    if hasattr(value, 'item'):
        return _scalar_or_array(value.item(), full, indent)
    return str(value).lower() if isinstance(value, bool) else str(value)


def _reads_back(text: str) -> bool:
    import yaml
    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def field_of(message, dotted: str):
    value = message
    for part in filter(None, dotted.split('.')):
        if not hasattr(value, 'get_fields_and_field_types') or part not in value.get_fields_and_field_types():
            raise ValueError(f"no field '{part}' in '{dotted}'")
        value = getattr(value, part)
    return value


class RateMeter:
    """Arrival intervals over the last `window` messages."""

    def __init__(self, window: int):
        self.arrivals = deque(maxlen=window + 1)
        self.total = 0

    def add(self, now: float):
        self.arrivals.append(now)
        self.total += 1

    def report(self) -> str:
        if len(self.arrivals) < 2:
            return 'no messages yet' if not self.total else 'one message so far'
        intervals = [b - a for a, b in zip(self.arrivals, list(self.arrivals)[1:])]
        mean = statistics.fmean(intervals)
        return (f'average rate: {1.0 / mean:.3f} Hz\n'
                f'  min: {min(intervals):.4f} s  max: {max(intervals):.4f} s  std dev: '
                f'{statistics.pstdev(intervals):.5f} s  window: {len(intervals)}')


def _discover(node, topic, wait_s):
    """(resolved name, type name, publishers' QoS profiles), waiting up to wait_s for a publisher."""
    import rclpy
    name = node.resolve_topic_name(topic)
    deadline = time.monotonic() + wait_s
    while True:
        types = dict(node.get_topic_names_and_types()).get(name, [])
        publishers = node.get_publishers_info_by_topic(name)
        if types and publishers:
            break
        if time.monotonic() >= deadline:
            raise LookupError(f'nothing publishes {name} (waited {wait_s:g} s; is the graph running, in this '
                              f'ROS_DOMAIN_ID and namespace?)')
        rclpy.spin_once(node, timeout_sec=0.1)
    if len(types) > 1:
        raise LookupError(f'{name} has several types ({", ".join(types)}); cannot choose')
    return name, types[0], [p.qos_profile for p in publishers]


def main(argv=None):
    argv = sys.argv if argv is None else ['topic', *argv]
    args = parse_args(own_args(argv))
    command = {'list': list_topics, 'echo': echo, 'hz': measure_rate}[args.command]
    return run_tool('topic_tool', argv, lambda node: command(node, args))


def list_topics(node, args) -> int:
    import rclpy
    # Discovery takes a moment: wait until other nodes appear, then a second more for their topics
    # (or --wait seconds when none do).
    deadline, others_since = time.monotonic() + args.wait, None
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        if others_since is None and len(node.get_node_names_and_namespaces()) > 1:
            others_since = time.monotonic()
        if others_since is not None and time.monotonic() - others_since > 1.0:
            break
    for name, types in sorted(node.get_topic_names_and_types()):
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def _subscribable(node, args):
    """(resolved name, message class, QoS matching the publishers); LookupError etc. say why not."""
    from graph_common.msg_definitions import message_class
    from graph_common.qos_matching import adapted_qos
    name, type_name, offered = _discover(node, args.topic, args.wait)
    return name, type_name, message_class(type_name), adapted_qos(offered)


def measure_rate(node, args) -> int:
    import rclpy
    try:
        name, _, msg_class, qos = _subscribable(node, args)
    except (LookupError, ValueError, ImportError, AttributeError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    meter = RateMeter(args.window)
    node.create_subscription(msg_class, name, lambda _: meter.add(time.monotonic()), qos, raw=True)
    started = time.monotonic()
    next_report = started + 1.0
    while not args.duration or time.monotonic() - started < args.duration:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() >= next_report:
            print(meter.report(), flush=True)
            next_report += 1.0
    print(meter.report(), flush=True)
    return 0 if meter.total >= 2 else 1


def echo(node, args) -> int:
    import rclpy
    try:
        name, _, msg_class, qos = _subscribable(node, args)
        field_of(msg_class(), args.field)                # a wrong --field fails before anything arrives
    except (LookupError, ValueError, ImportError, AttributeError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    wanted = 1 if args.once else args.count
    printed = []

    def on_message(message):
        print(to_yaml(field_of(message, args.field), args.full) + '\n---', flush=True)
        printed.append(1)

    node.create_subscription(msg_class, name, on_message, qos)
    while not wanted or len(printed) < wanted:
        rclpy.spin_once(node, timeout_sec=0.1)
    return 0

if __name__ == '__main__':
    sys.exit(main())
