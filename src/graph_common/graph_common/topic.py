"""topic: list, echo, measure and publish topics, for a graph without ros2cli (not in the wheels).

    topic list [-t]                               # the graph's topics [with their types]
    topic echo /realant/pose                      # each message as YAML, '---' between them
    topic echo /realant/joint_states --once       # one message
    topic echo /realant/pose --field pose.position --count 5
    topic hz /realant/camera/image_raw            # the rate messages arrive at, every second
    topic hz /realant/pose --duration 10          # ... for 10 s, then the average, and exit
    topic pub /realant/servo_mode std_msgs/msg/String "data: standup" --once
    topic pub /realant/joint_commands std_msgs/msg/Float64MultiArray "data: [0, 1.1, 0, 1.1, 0, 1.1, 0, 1.1]" --rate 20

The part of `ros2 topic list|echo|hz` an operator needs at the robot. The type comes from the graph
(the publishers'), the subscription's QoS is adapted to what they offer as the episode logger does
(graph_common/qos_matching.py): best-effort sensor streams and latched topics arrive too. `hz` takes
the serialized bytes without decoding them, so it measures a camera stream, not Python. Long arrays
(an image's pixels) are cut to their first values in `echo`; `--full` prints everything. Topic
names are resolved against the node's namespace (`--ros-args -r __ns:=/realant` makes `pose` mean
`/realant/pose`). `pub` takes the message as YAML (a mapping of its fields; the rest keep their
defaults) and publishes it at `--rate` (1 Hz) until Ctrl-C, `--times N` (after waiting up to `--wait`
for a subscriber), or `--once`: once a subscriber has matched, then exit when it has acknowledged the
message (exit code 1 if nobody listens).
"""
import argparse
import json
import math
import re
import statistics
import sys
import time
from collections import deque

from graph_common.cli import own_args, run_tool

ARRAY_PREVIEW = 16           # numbers shown of a longer array (an image's pixels)
MESSAGE_LIST_PREVIEW = 64    # messages shown of a longer list (a DiagnosticArray's statuses are fewer)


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
    publish = commands.add_parser('pub', help='publish a message given as YAML')
    publish.add_argument('topic')
    publish.add_argument('type', help="the message type, 'pkg/msg/Type'")
    publish.add_argument('values', nargs='?', default='{}', help="the fields as YAML, e.g. \"{data: 1.5}\"")
    publish.add_argument('--once', action='store_true', help='wait for a subscriber, publish once, exit')
    publish.add_argument('--times', type=int, default=0, metavar='N', help='publish N times, then exit')
    publish.add_argument('--rate', type=float, default=1.0, metavar='HZ', help='how often (default 1 Hz)')
    publish.add_argument('--latched', action='store_true', help='transient local (late subscribers get it)')
    for sub in (listing, echo, rate, publish):
        sub.add_argument('--wait', type=float, default=5.0, metavar='S',
                         help='how long to wait for discovery (the topic to appear)')
    args = parser.parse_args(argv)
    if getattr(args, 'count', 0) < 0 or getattr(args, 'window', 2) < 2 or getattr(args, 'duration', 0) < 0:
        parser.error('--count and --duration cannot be negative, --window must be at least 2')
    if args.command == 'pub' and (args.times < 0 or not args.rate > 0):
        parser.error('--times cannot be negative and --rate must be positive')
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
        if not math.isfinite(value):
            return '.inf' if value > 0 else '-.inf'
        text = repr(value)          # YAML 1.1 reads '1e-05' as text: it wants '1.0e-05'
        return text.replace('e', '.0e', 1) if 'e' in text and '.' not in text else text
    if isinstance(value, (list, tuple)) or hasattr(value, '__len__') and hasattr(value, '__getitem__'):
        of_messages = len(value) and hasattr(value[0], 'get_fields_and_field_types')
        preview = MESSAGE_LIST_PREVIEW if of_messages else ARRAY_PREVIEW
        items = list(value) if full or len(value) <= preview else list(value[:preview])
        if of_messages:
            pad = '  ' * (indent + 1)
            cut = [] if len(items) == len(value) else [f'{pad}# ... {len(value) - len(items)} more; --full prints them']
            return '\n'.join([''] + [f'{pad}-\n{to_yaml(item, full, indent + 2)}' for item in items] + cut)
        shown = ', '.join(_scalar_or_array(item.item() if hasattr(item, 'item') else item, full, indent)
                          for item in items)
        more = '' if len(items) == len(value) else f', ... ({len(value)} values; --full prints them)'
        return f'[{shown}{more}]'
    if hasattr(value, 'item'):
        return _scalar_or_array(value.item(), full, indent)
    return str(value).lower() if isinstance(value, bool) else str(value)


FLOAT_TYPES = ('float', 'double', 'float32', 'float64')
INTEGER_RANGES = {'int8': (-2**7, 2**7 - 1), 'uint8': (0, 2**8 - 1), 'char': (0, 2**8 - 1),
                  'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
                  'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
                  'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1)}


class FieldError(ValueError):
    """A value that does not fit its message field; the message names the field."""


def parse_field_type(field_type: str):
    """rclpy's spelling of a field type -> (element type, 'one' | 'array' | 'sequence', size or bound):
    'double' -> ('double', 'one', None); 'double[9]' -> ('double', 'array', 9);
    'sequence<int32, 4>' -> ('int32', 'sequence', 4); 'string<=8' -> ('string', 'one', None)."""
    match = re.fullmatch(r'sequence<(.+?)(?:,\s*(\d+))?>', field_type)
    if match:
        element, kind, size = match.group(1), 'sequence', int(match.group(2)) if match.group(2) else None
    else:
        match = re.fullmatch(r'(.+)\[(\d+)\]', field_type)
        element, kind, size = (match.group(1), 'array', int(match.group(2))) if match else (field_type, 'one', None)
    return element.split('<=')[0], kind, size


def _element(element: str, value, name: str):
    """One value converted for its element type, checked here: the generated setters check nothing
    unless ROS_PYTHON_CHECK_FIELDS is set (and a Bool given 1 would go out as false)."""
    from graph_common.msg_definitions import message_class
    if '/' in element:
        return from_yaml(message_class(element), value, name)
    if element == 'boolean':
        if not isinstance(value, bool):
            raise FieldError(f"field '{name}' (boolean) takes true or false, not {value!r}")
        return value
    if element in FLOAT_TYPES:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FieldError(f"field '{name}' ({element}) takes a number, not {value!r}")
        return float(value)
    if element in INTEGER_RANGES or element == 'octet':
        low, high = INTEGER_RANGES.get(element, (0, 255))
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise FieldError(f"field '{name}' ({element}) takes an integer in [{low}, {high}], not {value!r}")
        return bytes([value]) if element == 'octet' else value
    if element in ('string', 'wstring'):
        if not isinstance(value, str):
            raise FieldError(f"field '{name}' (string) takes text, not {value!r} (quote it: \"{value}\")")
        return value
    raise FieldError(f"field '{name}' has a type this tool cannot fill: {element}")


def from_yaml(msg_class, values, path=''):
    """A message of `msg_class` with the fields in `values` (a mapping, nested for nested messages, a
    list for arrays and sequences); FieldError naming the field that does not fit."""
    message = msg_class()
    if values is None:
        return message
    if not isinstance(values, dict):
        raise FieldError(f"{path or 'the message'} is a {msg_class.__name__}: give it as a mapping, not {values!r}")
    fields = message.get_fields_and_field_types()
    for key, value in values.items():
        name = f'{path}.{key}' if path else key
        if key not in fields:
            raise FieldError(f"{msg_class.__name__} has no field '{name}' (its fields: {', '.join(fields)})")
        element, kind, size = parse_field_type(fields[key])
        if kind == 'one':
            converted = _element(element, value, name)
        else:
            if not isinstance(value, list):
                raise FieldError(f"field '{name}' ({fields[key]}) takes a list, not {value!r}")
            if kind == 'array' and len(value) != size or kind == 'sequence' and size is not None and len(value) > size:
                raise FieldError(f"field '{name}' ({fields[key]}) takes {'exactly' if kind == 'array' else 'at most'} "
                                 f'{size} values, got {len(value)}')
            converted = [_element(element, item, f'{name}[{i}]') for i, item in enumerate(value)]
        try:
            setattr(message, key, converted)
        except (AssertionError, TypeError, ValueError, OverflowError) as error:
            raise FieldError(f"field '{name}' ({fields[key]}) cannot take {value!r}: {error}") from error
    return message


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
    command = {'list': list_topics, 'echo': echo, 'hz': measure_rate, 'pub': publish}[args.command]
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
    return name, message_class(type_name), adapted_qos(offered)


def measure_rate(node, args) -> int:
    import rclpy
    try:
        name, msg_class, qos = _subscribable(node, args)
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
        name, msg_class, qos = _subscribable(node, args)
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


def publish(node, args) -> int:
    import rclpy
    import yaml
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from graph_common.msg_definitions import message_class
    try:
        msg_class = message_class(args.type)
        message = from_yaml(msg_class, yaml.safe_load(args.values))
    except yaml.YAMLError as error:
        print(f'error: the values are not YAML: {error}', file=sys.stderr)
        return 1
    except (ValueError, ImportError, AttributeError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    qos = QoSProfile(depth=1 if args.latched else 10, durability=(
        DurabilityPolicy.TRANSIENT_LOCAL if args.latched else DurabilityPolicy.VOLATILE))
    publisher = node.create_publisher(msg_class, args.topic, qos)
    if args.once:
        deadline = time.monotonic() + args.wait
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if publisher.get_subscription_count() == 0:
            subscribers = node.get_subscriptions_info_by_topic(publisher.topic_name)
            if subscribers:         # there, but not matched: they want another QoS
                wanted = sorted({f'{i.qos_profile.reliability.short_key}, {i.qos_profile.durability.short_key}'
                                 for i in subscribers})
                print(f'error: {len(subscribers)} subscriber(s) on {publisher.topic_name}, none matches this '
                      f"publisher's QoS (they ask for {'; '.join(wanted)}; a latched topic needs --latched)",
                      file=sys.stderr)
            else:
                print(f'error: nothing subscribes to {publisher.topic_name} after {args.wait:g} s',
                      file=sys.stderr)
            return 1
        publisher.publish(message)
        if not publisher.wait_for_all_acked(Duration(nanoseconds=int(args.wait * 1e9))):
            print(f'error: published on {publisher.topic_name} but not acknowledged within {args.wait:g} s',
                  file=sys.stderr)
            return 1
        print(f'published once on {publisher.topic_name}')
        return 0
    if args.times:      # a counted burst waits for a subscriber first, as `ros2 topic pub --times` does
        deadline = time.monotonic() + args.wait
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    sent, next_time = 0, time.monotonic()
    while not args.times or sent < args.times:
        publisher.publish(message)
        sent += 1
        print(f'publishing #{sent} on {publisher.topic_name}', flush=True)
        next_time += 1.0 / args.rate
        while time.monotonic() < next_time:
            rclpy.spin_once(node, timeout_sec=max(0.0, min(0.05, next_time - time.monotonic())))
    publisher.wait_for_all_acked(Duration(seconds=2))
    return 0

if __name__ == '__main__':
    sys.exit(main())
