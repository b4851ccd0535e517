"""Writing recorded ROS 2 messages into one MCAP file per episode, off the executor's thread.

This is the file side of the episode logger (graph_common/episode_logger_node.py
is the ROS side). It knows nothing about DDS: it receives serialized CDR bytes
with their topic, times and, for episode status messages, what the status
said, and it turns them into MCAP files laid out exactly as rosbag2's MCAP
storage plugin writes them:

- header profile `ros2`, library string naming this project;
- one schema per message type, name `pkg/msg/Type`, encoding `ros2msg`, data
  the full definition text (graph_common.msg_definitions);
- one channel per topic, message encoding `cdr`, metadata
  `offered_qos_profiles` (the publishers' QoS as rosbag2's YAML) and
  `topic_type_hash`; registered at the topic's first message in the file,
  and every other known topic when the file is finished, so each file lists
  all topics, the silent ones too;
- messages with logTime = receive time and publishTime = the sender's time;
- zstd-compressed chunks with CRCs, message/chunk/metadata indexes, a summary.

Episodes: messages go into the open file `episode_<NNNN>.mcap` (opened by the
first message received after the previous episode ended). When a status
with terminated or truncated arrives, the recorder writes that message, keeps
the file open `end_linger_s` (0.5 s) for messages received before the status
but handed over after it, then writes a metadata record named `episode` (run
configuration, episode index, task, algorithm, seed, return, ...) and finishes
and closes the file, so a crash loses at most the episode in progress (and
the half second after an episode's end): an MCAP file that never reached
finish() has no summary and the normal reader refuses it. On close() the open
file is finished too and renamed `episode_<NNNN>_partial.mcap`, with
partial=true in its metadata.

Files are named by the reward monitor's episode index when it is known: the
first status message in a file that names an episode not yet finished renames
the open file to that index (renaming an open file is safe on POSIX; the
writer keeps its descriptor). Existing files in the run folder are never
overwritten: a logger restarted into the same run folder continues after the
highest index there.

Threading: the executor thread calls submit_message() and returns at once;
a writer thread does the serialization, compression and disk writes. The
queue between them is bounded in messages and bytes; a message that does not
fit is dropped and counted (stats()), never blocking the executor. Episode
status messages and topic announcements are never dropped: they are small
and the episode boundaries depend on them.
"""
import collections
import os
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import yaml
from mcap.writer import CompressionType, Writer

try:
    from importlib.metadata import version as _package_version
    _MCAP_VERSION = _package_version('mcap')
except Exception:  # the version is only used in the library string
    _MCAP_VERSION = 'unknown'

LIBRARY = f'rlrobot episode_logger 0.1.0 (graph_common); mcap-python/{_MCAP_VERSION}'
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
EPISODE_METADATA_NAME = 'episode'

_EPISODE_FILE = re.compile(r'^episode_(\d+)(?:_partial(?:_\d+)?)?\.mcap$')

# rmw's "infinite" duration, as Fast DDS reports it: INT64_MAX nanoseconds.
_INFINITE_NS = 2**63 - 1


def _duration_yaml(duration) -> dict:
    """{'sec': ..., 'nsec': ...} of an rclpy Duration, the way rosbag2 writes rmw_time_t."""
    nanoseconds = duration.nanoseconds if hasattr(duration, 'nanoseconds') else int(duration)
    return {'sec': nanoseconds // 1_000_000_000, 'nsec': nanoseconds % 1_000_000_000}


def _policy_key(policy) -> str:
    """rmw's string for a QoS policy enum (what rosbag2 >= Jazzy writes, metadata version 9)."""
    return getattr(policy, 'short_key', None) or str(policy).lower()


def qos_profile_yaml_dict(qos) -> dict:
    """One rclpy QoSProfile as the mapping rosbag2 serializes (same keys, same order)."""
    return {
        'history': _policy_key(qos.history),
        'depth': int(qos.depth),
        'reliability': _policy_key(qos.reliability),
        'durability': _policy_key(qos.durability),
        'deadline': _duration_yaml(qos.deadline),
        'lifespan': _duration_yaml(qos.lifespan),
        'liveliness': _policy_key(qos.liveliness),
        'liveliness_lease_duration': _duration_yaml(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def offered_qos_profiles_yaml(profiles) -> str:
    """The `offered_qos_profiles` channel metadata: a YAML list, one entry per publisher."""
    if not profiles:
        return ''
    text = yaml.safe_dump([qos_profile_yaml_dict(q) for q in profiles], sort_keys=False,
                          default_flow_style=False)
    return text.rstrip('\n')


@dataclass(frozen=True)
class TopicRecord:
    """What a file needs to describe a topic: its channel and its schema."""

    topic: str
    type_name: str          # 'pkg/msg/Type'
    schema_text: str        # full ros2msg definition
    offered_qos_profiles: str = ''
    type_hash: str = ''


@dataclass
class EpisodeEvent:
    """What an episode status message said (parsed on the executor thread)."""

    episode: Optional[int]
    phase: str
    terminated: bool
    truncated: bool
    values: dict = field(default_factory=dict)   # all KeyValues, as strings

    @property
    def ends_episode(self) -> bool:
        return self.terminated or self.truncated


class EpisodeFile:
    """One MCAP file being written: schemas and channels registered as topics appear."""

    def __init__(self, path: Path, chunk_size: int):
        self.path = path
        self.stream = open(path, 'wb')
        self.writer = Writer(self.stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=LIBRARY)
        self.schema_ids = {}    # type name -> schema id
        self.channel_ids = {}   # topic -> channel id
        self.message_count = 0
        self.first_log_time = None
        self.last_log_time = None

    def ensure_channel(self, record: TopicRecord) -> int:
        channel_id = self.channel_ids.get(record.topic)
        if channel_id is not None:
            return channel_id
        schema_id = self.schema_ids.get(record.type_name)
        if schema_id is None:
            schema_id = self.writer.register_schema(
                name=record.type_name, encoding=SCHEMA_ENCODING, data=record.schema_text.encode())
            self.schema_ids[record.type_name] = schema_id
        channel_id = self.writer.register_channel(
            topic=record.topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={'offered_qos_profiles': record.offered_qos_profiles,
                      'topic_type_hash': record.type_hash})
        self.channel_ids[record.topic] = channel_id
        return channel_id

    def write(self, record: TopicRecord, data: bytes, log_time: int, publish_time: int, sequence: int):
        channel_id = self.ensure_channel(record)
        self.writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                publish_time=publish_time, sequence=sequence & 0xFFFFFFFF)
        self.message_count += 1
        if self.first_log_time is None:
            self.first_log_time = log_time
        self.last_log_time = log_time

    def finish(self, metadata: dict) -> int:
        """Write the episode metadata record, the summary and footer; close; return the file size."""
        self.writer.add_metadata(EPISODE_METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self.writer.finish()
        size = self.stream.tell()
        self.stream.close()
        return size

    def abandon(self):
        try:
            self.stream.close()
        except OSError:
            pass


@dataclass
class _Item:
    kind: str                     # 'message', 'topic' or 'close'
    topic: str = ''
    data: bytes = b''
    log_time: int = 0
    publish_time: int = 0
    sequence: int = 0
    received_ns: int = 0          # when the middleware received it (wall clock): which file it belongs to
    record: Optional[TopicRecord] = None
    event: Optional[EpisodeEvent] = None


@dataclass
class _EndingFile:
    """An episode file whose end status has been written, kept open a moment for what came before it."""
    file: 'EpisodeFile'
    index: int
    event: EpisodeEvent
    end_received_ns: int          # the end status's receive time: messages received up to it belong here
    finish_at: float              # monotonic time at which it is finished


class EpisodeRecorder:
    """Owns the writer thread, the bounded queue and the episode files of one run folder.

    An episode file ends with its episode's end status, by the time each message was *received*:
    the executor hands the recorder messages of different topics in its own order (the status
    subscription's first in each round), so a camera frame or the last command received just before
    the end status can come to the recorder after it. The finished episode's file stays open for
    `end_linger_s` for those; messages received after the status go to the next file.
    """

    def __init__(self, run_dir, run_id: str, run_config: str = '', *, extra_metadata: Optional[dict] = None,
                 max_queue_messages: int = 2000, max_queue_bytes: int = 256 * 1024 * 1024,
                 chunk_size: int = 4 * 1024 * 1024, end_linger_s: float = 0.5,
                 log_info: Callable[[str], None] = print, log_error: Callable[[str], None] = print):
        self.run_dir = Path(run_dir)
        self.run_id = run_id
        self.run_config = run_config
        self.extra_metadata = {str(k): str(v) for k, v in (extra_metadata or {}).items()}
        self.max_queue_messages = max_queue_messages
        self.max_queue_bytes = max_queue_bytes
        self.chunk_size = chunk_size
        self.end_linger_s = end_linger_s
        self.log_info = log_info
        self.log_error = log_error

        self._queue = collections.deque()
        self._queue_bytes = 0
        self._condition = threading.Condition()
        self._thread = threading.Thread(target=self._run, name='episode_writer', daemon=True)
        self._closed = False

        # counters, read by stats(); `dropped` is counted by both threads, under the condition's lock
        self.dropped = 0
        self.written_messages = 0
        self.written_bytes = 0
        self.file_bytes = 0
        self.episodes_finished = 0
        self.write_errors = 0
        self.finished_files = []

        # writer-thread state
        self._topics = {}
        self._file: Optional[EpisodeFile] = None
        self._file_index: Optional[int] = None
        self._file_episode: Optional[int] = None   # the monitor's episode id adopted by the open file
        self._last_finished_episode: Optional[int] = None
        self._ending: Optional[_EndingFile] = None
        self._next_index = 0

    # ---- executor side -------------------------------------------------------------------

    def start(self):
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._next_index = self._first_free_index()
        self._thread.start()

    def add_topic(self, record: TopicRecord):
        """Announce (or update) a topic: its channel is registered with the record current at its first message."""
        self._put(_Item('topic', topic=record.topic, record=record), always=True)

    def submit_message(self, topic: str, data: bytes, log_time: int, publish_time: int,
                       sequence: int = 0, event: Optional[EpisodeEvent] = None,
                       received_ns: Optional[int] = None) -> bool:
        """Queue one serialized message; False (and counted as dropped) when the queue is full.

        received_ns: when it was received (wall clock ns; default now), which decides its file.
        An episode's end status is always queued; its other statuses count against the limits.
        """
        return self._put(_Item('message', topic=topic, data=data, log_time=log_time,
                               publish_time=publish_time, sequence=sequence, event=event,
                               received_ns=received_ns if received_ns is not None else time.time_ns()),
                         always=event is not None and event.ends_episode)

    def close(self, timeout: float = 30.0):
        """Write what is queued, finish the open file as partial, stop the writer thread."""
        if self._closed:
            return
        self._put(_Item('close'), always=True)
        self._closed = True
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self._thread.is_alive():
            self.log_error(f'episode writer did not finish within {timeout:.0f} s; '
                           f'{len(self._queue)} messages not written')

    def writer_alive(self) -> bool:
        return self._thread.is_alive()

    def stats(self) -> dict:
        current = self._file      # (read once: the writer thread may close it meanwhile)
        with self._condition:
            depth, queued_bytes = len(self._queue), self._queue_bytes
        return {
            'written_messages': self.written_messages,
            'written_bytes': self.written_bytes,
            'file_bytes': self.file_bytes,
            'dropped': self.dropped,
            'queue_depth': depth,
            'queue_bytes': queued_bytes,
            'episodes_finished': self.episodes_finished,
            'write_errors': self.write_errors,
            'current_file': str(current.path) if current is not None else '',
        }

    def _put(self, item: _Item, always: bool) -> bool:
        size = len(item.data)
        with self._condition:
            if self._closed:
                return False
            if not always and (len(self._queue) >= self.max_queue_messages
                               or self._queue_bytes + size > self.max_queue_bytes):
                self.dropped += 1
                return False
            self._queue.append(item)
            self._queue_bytes += size
            self._condition.notify()
        return True

    # ---- writer thread -------------------------------------------------------------------

    def _count_dropped(self):
        with self._condition:
            self.dropped += 1

    def _run(self):
        while True:
            with self._condition:
                while not self._queue:
                    if self._ending is not None and time.monotonic() >= self._ending.finish_at:
                        break
                    self._condition.wait(None if self._ending is None
                                         else max(0.0, self._ending.finish_at - time.monotonic()))
                item = self._queue.popleft() if self._queue else None
                if item is not None:
                    self._queue_bytes -= len(item.data)
            if self._ending is not None and (item is None or item.kind == 'close'
                                             or time.monotonic() >= self._ending.finish_at):
                self._finish_ending()
            if item is None:
                continue
            if item.kind == 'close':
                self._finish_file(partial=True, event=None)
                return
            try:
                if item.kind == 'topic':
                    self._topics[item.topic] = item.record
                elif item.kind == 'message':
                    self._write_message(item)
            except Exception as error:  # disk full, permissions, ...: report, keep the node alive
                self.write_errors += 1
                self._count_dropped()
                self.log_error(f'writing {item.topic} to {self._file.path if self._file else self.run_dir} '
                               f'failed: {error!r}; this episode file is abandoned')
                if self._file is not None:
                    self._file.abandon()
                    self._file = None

    def _write_message(self, item: _Item):
        record = self._topics.get(item.topic)
        if record is None:
            self._count_dropped()
            self.log_error(f'message on {item.topic} before its topic was announced; dropped')
            return
        if self._ending is not None and item.received_ns <= self._ending.end_received_ns:
            # Received before the end status that came to us earlier: the ended episode's.
            try:
                self._ending.file.write(record, item.data, item.log_time, item.publish_time, item.sequence)
            except Exception as error:   # (as in _run: report, abandon that file, keep going)
                self.write_errors += 1
                self._count_dropped()
                self.log_error(f'writing {item.topic} to {self._ending.file.path} failed: {error!r}; '
                               f'this episode file is abandoned')
                self._ending.file.abandon()
                self._ending = None
                return
            self.written_messages += 1
            self.written_bytes += len(item.data)
            return
        if self._file is None:
            self._open_file()
        event = item.event
        if event is not None and self._file_episode is None and event.episode is not None \
                and (self._last_finished_episode is None or event.episode > self._last_finished_episode):
            self._adopt_episode(event.episode)
        self._file.write(record, item.data, item.log_time, item.publish_time, item.sequence)
        self.written_messages += 1
        self.written_bytes += len(item.data)
        # A repeated final status of the episode just finished must not cut the next one short.
        if event is not None and event.ends_episode and not (
                event.episode is not None and event.episode == self._last_finished_episode):
            self._end_file(event, item.received_ns)

    def _end_file(self, event: EpisodeEvent, received_ns: int):
        """The open file's episode ended: keep it open `end_linger_s` for what was received before."""
        self._finish_ending()
        self._last_finished_episode = event.episode
        self._ending = _EndingFile(self._file, self._file_index, event, received_ns,
                                   time.monotonic() + self.end_linger_s)
        self._file = None
        self._next_index = self._file_index + 1
        if self.end_linger_s <= 0:
            self._finish_ending()

    def _finish_ending(self):
        if self._ending is None:
            return
        ending, self._ending = self._ending, None
        self._finish(ending.file, ending.index, None, partial=False, event=ending.event)

    def _path(self, index: int, partial: bool = False) -> Path:
        return self.run_dir / f'episode_{index:04d}{"_partial" if partial else ""}.mcap'

    def _index_taken(self, index: int) -> bool:
        return self._path(index).exists() or self._path(index, partial=True).exists()

    def _free_partial_path(self, index: int) -> Path:
        """episode_<NNNN>_partial.mcap, or _partial_<K> when an earlier stop left one already."""
        path, attempt = self._path(index, partial=True), 1
        while path.exists():
            attempt += 1
            path = self.run_dir / f'episode_{index:04d}_partial_{attempt}.mcap'
        return path

    def _first_free_index(self) -> int:
        indices = [int(m.group(1)) for m in (_EPISODE_FILE.match(p.name) for p in self.run_dir.iterdir()) if m]
        return max(indices) + 1 if indices else 0

    def _open_file(self):
        while self._index_taken(self._next_index):
            self._next_index += 1
        self._file_index = self._next_index
        self._file_episode = None
        # Channels are registered at their first message, when the publishers' QoS is surely known,
        # and the silent ones when the file is finished.
        self._file = EpisodeFile(self._path(self._file_index), self.chunk_size)

    def _adopt_episode(self, episode: int):
        """Name the open file after the monitor's episode index, unless that episode is already recorded.

        A partial file of the same index (an episode cut short by an earlier stop) does not block it.
        """
        self._file_episode = episode
        if episode == self._file_index or episode < 0 or self._path(episode).exists():
            return
        target = self._path(episode)
        os.rename(self._file.path, target)
        self._file.path = target
        self._file_index = episode

    def _finish_file(self, partial: bool, event: Optional[EpisodeEvent]):
        """Finish the open file now."""
        if self._file is None:
            return
        episode_file, self._file = self._file, None
        self._finish(episode_file, self._file_index, self._file_episode, partial, event)

    def _finish(self, episode_file: 'EpisodeFile', file_index: int, file_episode: Optional[int],
                partial: bool, event: Optional[EpisodeEvent]):
        metadata = {
            'run_id': self.run_id,
            'run_config': self.run_config,
            'file_index': file_index,
            'partial': 'true' if partial else 'false',
            'message_count': episode_file.message_count,
            'start_time_ns': episode_file.first_log_time or 0,
            'end_time_ns': episode_file.last_log_time or 0,
            'recorded_at': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            **self.extra_metadata,
        }
        if event is not None:
            values = dict(event.values)
            metadata.update({key: values.get(key, '') for key in
                             ('step', 'task', 'algorithm', 'seed', 'return', 'reason')})
            metadata.update({
                'episode': event.episode if event.episode is not None else '',
                'phase': event.phase,
                'terminated': 'true' if event.terminated else 'false',
                'truncated': 'true' if event.truncated else 'false',
            })
            self._last_finished_episode = event.episode
        else:
            metadata['episode'] = file_episode if file_episode is not None else ''
        try:
            for record in self._topics.values():
                episode_file.ensure_channel(record)   # every known topic is listed, silent ones too
            size = episode_file.finish(metadata)
            final_path = episode_file.path
            if partial:
                final_path = self._free_partial_path(file_index)
                os.rename(episode_file.path, final_path)
        except Exception as error:
            self.write_errors += 1
            self.log_error(f'finishing {episode_file.path} failed: {error!r}')
            episode_file.abandon()
            return
        self.file_bytes += size
        self.finished_files.append(final_path)
        if not partial:
            self.episodes_finished += 1
        self._next_index = max(self._next_index, file_index + 1)
        self.log_info(f'{"partial episode" if partial else "episode"} file finished: {final_path} '
                      f'({episode_file.message_count} messages, {size / 1e6:.1f} MB)')
