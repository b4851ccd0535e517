"""mcap_play: plays recorded MCAP files back onto the graph, the embedded default's `ros2 bag play`.

    mcap_play runs/<run-id>/episode_0003.mcap          # one episode
    mcap_play runs/<run-id> --rate 4 --clock           # a whole run, 4× as fast, with /clock
    mcap_play FILE --topics /realant/pose /realant/joint_states --loop
    mcap_play FILE --remap /realant/pose:=/replay/pose

rosbag2 is not in the ROS 2 PyPI wheels. This does what a user of the project needs of
`ros2 bag play -s mcap`, for the episode logger's files and for any rosbag2 MCAP file:

- each channel becomes a publisher of its schema's type (`pkg/msg/Type`; a type that is not installed,
  or a channel that is not ros2msg/CDR, is skipped with a warning), with the QoS its recorded
  publishers offered (`offered_qos_profiles`), adapted as the logger adapts it (graph_common/
  qos_matching.py): so latched topics (`estop`, `learner/next_episode`) reach late subscribers again;
- the messages go out as the serialized CDR bytes recorded, never decoded, in log-time order (the
  receive time) at the recorded pace, `--rate` times as fast;
- `--clock [HZ]` publishes /clock with the recording's time, so nodes under use_sim_time follow the
  replay; the recorded /clock is then not played (one time source);
- several files (a folder stands for its *.mcap files in name order: a run's episodes) play back to
  back; `--start-offset` counts from the start of the first; `--loop` starts over at the end;
- a file that was never finished (a recorder that crashed mid-episode) is played up to where it was
  cut, with a warning; one that is not MCAP, or fails its CRCs, is an error naming it.

It waits `--delay` seconds after creating its publishers, so that the graph discovers them before the
first message. Ctrl-C stops it.
"""
import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from tqdm import tqdm

from graph_common.msg_definitions import message_class
from graph_common.qos_matching import adapted_qos, qos_profiles_from_yaml

CLOCK_TOPIC = '/clock'
DEFAULT_CLOCK_HZ = 100.0


class RecordingError(ValueError):
    """A file that cannot be played; the message names it."""


@dataclass
class Channel:
    topic: str
    type_name: str             # 'pkg/msg/Type'
    offered_qos_profiles: str  # the channel's metadata, as recorded
    playable: str = ''         # why it cannot be played, if it cannot ('' when it can)


@dataclass
class Recording:
    """One MCAP file: its channels, time span and messages (topic, log time in ns, CDR bytes)."""

    path: Path
    channels: dict                      # channel id -> Channel
    start_ns: int
    end_ns: int
    topic_counts: dict                  # topic -> number of messages
    finished: bool = True
    cut_reason: str = ''                # for an unfinished file: where reading stopped
    _messages: list = field(default=None, repr=False)   # an unfinished file's messages, read at open

    @property
    def message_count(self) -> int:
        return sum(self.topic_counts.values())

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    def messages(self, topics):
        """(topic, log_time, data) of the given topics, in log-time order."""
        if self._messages is not None:
            yield from (m for m in self._messages if m[0] in topics)
            return
        with open(self.path, 'rb') as stream:
            reader = make_reader(stream, validate_crcs=True)
            try:
                for _, channel, message in reader.iter_messages(topics=list(topics), log_time_order=True):
                    yield channel.topic, message.log_time, message.data
            except Exception as error:      # McapError, the CRC check's ValueError, zstd's own errors
                raise RecordingError(f'{self.path} is damaged: {type(error).__name__}: {error}') from error


def _channel(record) -> Channel:
    return Channel(record.topic, '', record.metadata.get('offered_qos_profiles', ''))


def _describe(channel: Channel, schema, message_encoding: str) -> Channel:
    if schema is None or schema.encoding != 'ros2msg' or message_encoding != 'cdr':
        channel.playable = (f'not a ROS 2 channel (schema {schema.encoding if schema else "none"}, '
                            f'messages {message_encoding})')
        return channel
    channel.type_name = schema.name
    return channel


def open_recording(path: Path) -> Recording:
    """Read a file's summary (or, for a file that was never finished, all it holds up to the cut)."""
    try:
        with open(path, 'rb') as stream:
            try:
                reader = make_reader(stream, validate_crcs=True)
            except McapError as error:
                raise RecordingError(f'{path} is not an MCAP file ({error})') from error
            try:
                summary = reader.get_summary()
            except (McapError, ValueError):
                summary = None          # no footer: the recorder never finished this file
            if summary is None or summary.statistics is None:
                return _read_unfinished(path)
            channels = {cid: _describe(_channel(ch), summary.schemas.get(ch.schema_id), ch.message_encoding)
                        for cid, ch in summary.channels.items()}
            stats = summary.statistics
            counts = {}
            for cid, count in stats.channel_message_counts.items():
                if cid in channels:
                    counts[channels[cid].topic] = counts.get(channels[cid].topic, 0) + count
            return Recording(path, channels, stats.message_start_time, stats.message_end_time, counts)
    except OSError as error:
        raise RecordingError(f'cannot read {path}: {error.strerror}') from error


def _read_unfinished(path: Path) -> Recording:
    schemas, channels, messages = {}, {}, []
    cut_reason = ''
    with open(path, 'rb') as stream:
        records = StreamReader(stream, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except EndOfFile:            # where the recorder stopped writing, inside a record or after one
                break
            except Exception as error:   # a damaged record: CRC or zstd errors
                cut_reason = f'; reading stopped at a damaged record ({type(error).__name__}: {error})'
                break
            kind = type(record).__name__
            if kind == 'Schema':
                schemas[record.id] = record
            elif kind == 'Channel':
                channels[record.id] = _describe(_channel(record), schemas.get(record.schema_id),
                                                record.message_encoding)
            elif kind == 'Message' and record.channel_id in channels:
                messages.append((channels[record.channel_id].topic, record.log_time, record.data))
    messages.sort(key=lambda m: m[1])
    start = messages[0][1] if messages else 0
    end = messages[-1][1] if messages else 0
    counts = {}
    for topic, _, _ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    return Recording(path, channels, start, end, counts, finished=False, cut_reason=cut_reason,
                     _messages=messages)


def playlist(paths) -> list:
    """Files to play, in order: each file as given, each folder's *.mcap files by name."""
    files = []
    for path in map(Path, paths):
        if path.is_dir():
            found = sorted(path.glob('*.mcap'))
            if not found:
                raise RecordingError(f'{path} holds no .mcap files')
            files += found
        elif path.exists():
            files.append(path)
        else:
            raise RecordingError(f'{path} does not exist')
    return files


def topics_to_play(recordings, only=None, exclude=(), own_clock=False, warn=print) -> dict:
    """{topic: (type name, [offered QoSProfile, ...])} over all files, after the filters."""
    topics = {}
    for recording in recordings:
        for channel in recording.channels.values():
            if only and channel.topic not in only or channel.topic in exclude:
                continue
            if own_clock and channel.topic == CLOCK_TOPIC:
                continue
            if channel.playable:
                warn(f'skipping {channel.topic} in {recording.path.name}: {channel.playable}')
                continue
            try:
                offered = qos_profiles_from_yaml(channel.offered_qos_profiles)
            except ValueError as error:
                warn(f'{channel.topic}: {error}; publishing with the default QoS')
                offered = []
            type_name, known = topics.setdefault(channel.topic, (channel.type_name, []))
            if type_name != channel.type_name:
                raise RecordingError(f'{channel.topic} is {type_name} in one file and {channel.type_name} in '
                                     f'{recording.path}; play them separately')
            known += offered
    return topics


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='mcap_play', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('paths', nargs='+', help='MCAP files, or folders of them (a run: runs/<run-id>)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed, times the recorded pace')
    parser.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None, metavar='HZ',
                        help=f'publish /clock with the recording\'s time at HZ (default {DEFAULT_CLOCK_HZ:g})')
    parser.add_argument('--topics', nargs='+', default=None, help='play only these topics')
    parser.add_argument('--exclude-topics', nargs='+', default=[], help='do not play these topics')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                        help='start this many seconds into the recording')
    parser.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    parser.add_argument('--delay', type=float, default=1.0, metavar='S',
                        help='wait this long after creating the publishers (discovery) before playing')
    parser.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO', help='topic remappings')
    parser.add_argument('--quiet', action='store_true', help='no progress display')
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error(f'--rate must be positive, got {args.rate}')
    if args.clock is not None and not args.clock > 0:
        parser.error(f'--clock must be a positive rate in Hz, got {args.clock}')
    if args.start_offset < 0 or args.delay < 0:
        parser.error('--start-offset and --delay cannot be negative')
    for rule in args.remap:
        if ':=' not in rule:
            parser.error(f"--remap {rule}: a remapping is FROM:=TO")
    return args


class Player:
    """Publishes the recordings' messages at their recorded pace (and /clock with their time)."""

    def __init__(self, node, recordings, topics: dict, args):
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock

        self.node, self.recordings, self.args = node, recordings, args
        self.publishers = {}
        for topic, (type_name, offered) in topics.items():
            try:
                msg_class = message_class(type_name)
            except (ValueError, ImportError, AttributeError) as error:
                print(f'skipping {topic}: its type {type_name} is not installed here ({error})', file=sys.stderr)
                continue
            self.publishers[topic] = node.create_publisher(msg_class, topic, adapted_qos(offered))
        self.clock_publisher = None
        if args.clock is not None:
            self.clock_class = Clock
            self.clock_publisher = node.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=10))
        self.published = 0

    def play_once(self, progress) -> None:
        """One pass over the playlist. The timeline runs through the files back to back: position p
        (ns of recording from the first file's start) is due at wall time `start + p / rate`."""
        offset_ns = int(self.args.start_offset * 1e9)
        wall_start = time.monotonic()
        clock_period = 1.0 / self.args.clock if self.clock_publisher else None
        next_clock = wall_start
        position_base = 0                   # the playlist position of this file's first message
        for recording in self.recordings:
            for topic, log_time, data in recording.messages(self.publishers.keys()):
                position = position_base + (log_time - recording.start_ns)
                if position < offset_ns:
                    continue
                due = wall_start + (position - offset_ns) / 1e9 / self.args.rate
                while True:
                    now = time.monotonic()
                    if clock_period is not None and now >= next_clock:
                        # The recording's time at this instant: where the timeline is, in this file.
                        position_now = offset_ns + int((now - wall_start) * self.args.rate * 1e9)
                        self._publish_clock(recording.start_ns + max(0, position_now - position_base))
                        next_clock += clock_period * (int((now - next_clock) / clock_period) + 1)
                    if now >= due:
                        break
                    time.sleep(min(due - now, next_clock - now) if clock_period else due - now)
                self.publishers[topic].publish(data)
                self.published += 1
                progress.update(1)
            position_base += recording.duration_ns

    def _publish_clock(self, stamp_ns: int):
        message = self.clock_class()
        message.clock.sec, message.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.clock_publisher.publish(message)


def split_ros_args(argv):
    """(this tool's arguments, the `--ros-args ... [--]` sections for rclpy). Not rclpy's remove_ros_args:
    that also takes every 'a:=b' outside those sections, and here they are --remap's values."""
    own, ros, in_ros_args = [], [], False
    for arg in argv:
        if arg == '--ros-args':
            in_ros_args = True
        if in_ros_args:
            ros.append(arg)
            in_ros_args = arg != '--'       # '--' closes the section
        else:
            own.append(arg)
    return own, ros


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    own_args, ros_args = split_ros_args(argv)
    args = parse_args(own_args)

    def warn(text):
        print(f'warning: {text}', file=sys.stderr)

    try:
        recordings = [open_recording(path) for path in playlist(args.paths)]
        for recording in recordings:
            if not recording.finished:
                warn(f'{recording.path} was never finished (its recorder stopped before closing it'
                     f'{recording.cut_reason}): playing the {recording.message_count} messages before the cut')
        topics = topics_to_play(recordings, set(args.topics or ()), set(args.exclude_topics),
                                own_clock=args.clock is not None, warn=warn)
    except RecordingError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    if not topics:
        print('error: nothing to play (no playable topic left after the filters)', file=sys.stderr)
        return 1

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    remaps = [item for rule in args.remap for item in ('-r', rule)]
    rclpy.init(args=['mcap_play', *ros_args, '--ros-args', *remaps], signal_handler_options=SignalHandlerOptions.NO)   # Ctrl-C: KeyboardInterrupt
    node = rclpy.create_node('mcap_play')
    exit_code = 0
    try:
        player = Player(node, recordings, topics, args)
        total = sum(count for r in recordings for topic, count in r.topic_counts.items()
                    if topic in player.publishers)
        seconds = sum(r.duration_ns for r in recordings) / 1e9
        print(f'playing {len(recordings)} file(s), {len(player.publishers)} topics, {seconds:.1f} s recorded, '
              f'at {args.rate:g}×' + (f', /clock at {args.clock:g} Hz' if args.clock else ''), file=sys.stderr)
        time.sleep(args.delay)
        while True:
            with tqdm(total=total, unit='msg', disable=args.quiet, file=sys.stderr) as progress:
                player.play_once(progress)
            if not args.loop:
                break
        print(f'done: {player.published} messages published', file=sys.stderr)
    except RecordingError as error:
        print(f'error: {error}', file=sys.stderr)
        exit_code = 1
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return exit_code


if __name__ == '__main__':
    sys.exit(main())
