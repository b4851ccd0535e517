"""How much the episode logger records: rgb8 camera frames (640×480 by default) plus small topics, into MCAP.

Run:  tools/with_env python bench/logger_throughput.py [--seconds 15] [--width 640 --height 480 --rate 30]

(The real robot's camera config, realant_real_train.yaml: --width 1280 --height 720 --rate 60.)

It starts the episode logger as its own process (exactly as a user does,
through ros2run) on a private ROS domain, and this process publishes, over
Fast DDS:

- `camera/image_raw`: rgb8 frames (--width × --height), best effort (sensor-data QoS),
  the frame's sequence number in header.frame_id;
- `joint_states`, `pose`, `twist` (reliable, small), one of each per frame;
- `episode_status`: 'running' with each frame, 'terminated' at the end of
  each phase, so each phase is one finished episode file.

Phase 1 publishes at the camera rate (--rate, default 30 Hz), phase 2 as fast as
this process can. Afterwards it reads both files back (CRCs checked) and
counts, by sequence number, what was recorded. "dropped" is published minus
recorded, whatever the cause: best-effort DDS delivery or the logger's full
writer queue, which the logger reports in /diagnostics (logger_queue_dropped).

Transport: tools/with_env loads the project's Fast DDS profile
(src/graph_common/config/fastdds_profile.xml, 16 MiB shared-memory segments).
`--fastdds-defaults` runs both processes without it: the default 512 KiB
segment cannot hold one 640×480 rgb8 frame (900 KiB), frames then travel as
UDP fragments and many are lost before the logger ever sees them. The JSON
says which profile was in use.

Prints ONE JSON line on stdout (progress goes to stderr). The machine's CPUs
are shared: numbers vary with the load; the JSON says how many CPUs there were.
"""
import argparse
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from mcap.reader import make_reader
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from tqdm import tqdm

NAMESPACE = '/bench'
DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480
DEFAULT_RATE_HZ = 30.0
LOCK_DIR = Path('/tmp/rlrobot_ros_domains')   # shared with tests/conftest.py: no two users of one domain
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def acquire_domain():
    LOCK_DIR.mkdir(exist_ok=True)
    for domain_id in range(101, 0, -1):
        handle = open(LOCK_DIR / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain_id, handle
        except BlockingIOError:
            handle.close()
    raise RuntimeError('no free ROS_DOMAIN_ID')


def status_message(episode, step, phase):
    status = DiagnosticStatus(name='episode', message=phase)
    ended = phase == 'terminated'
    values = {'episode': str(episode), 'step': str(step), 'reward': '0.0', 'return': '0.0',
              'terminated': str(ended).lower(), 'truncated': 'false', 'reason': 'phase over' if ended else '',
              'task': 'bench', 'algorithm': 'none', 'seed': '0'}
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return DiagnosticArray(status=[status])


class Publisher:
    """The camera-plus-state stream, and a listener for the logger's /diagnostics."""

    def __init__(self, context, width, height):
        self.node = rclpy.create_node('bench_publisher', namespace=NAMESPACE, context=context)
        self.images = self.node.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        self.joints = self.node.create_publisher(JointState, 'joint_states', RELIABLE)
        self.pose = self.node.create_publisher(PoseStamped, 'pose', RELIABLE)
        self.twist = self.node.create_publisher(TwistStamped, 'twist', RELIABLE)
        self.status = self.node.create_publisher(DiagnosticArray, 'episode_status', RELIABLE)
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()
        # Noise frames (incompressible: the worst case for the writer), built once.
        rng = np.random.default_rng(0)
        self.frames = []
        for _ in range(8):  # 8 different frames: at 640×480 (0.9 MB) or more none repeats within a 4 MiB chunk
            frame = Image(height=height, width=width, encoding='rgb8', step=width * 3)
            frame.data = rng.integers(0, 256, width * height * 3, dtype=np.uint8).tobytes()
            self.frames.append(frame)
        self.joint_state = JointState(name=[f'{j}_{i}' for i in range(1, 5) for j in ('hip', 'ankle')],
                                      position=[0.0] * 8, velocity=[0.0] * 8, effort=[0.0] * 8)

    def on_diagnostics(self, array):
        for status in array.status:
            if status.name.endswith('episode_logger: recording'):
                self.diagnostics.append((time.monotonic(), {kv.key: kv.value for kv in status.values}))

    def wait_for_logger(self, timeout=30.0):
        topics = [f'{NAMESPACE}/{t}' for t in ('camera/image_raw', 'joint_states', 'pose', 'twist', 'episode_status')]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(any(i.node_name == 'episode_logger' for i in self.node.get_subscriptions_info_by_topic(t))
                   for t in topics):
                return
            time.sleep(0.1)
        raise RuntimeError(f'the logger did not subscribe to {topics} within {timeout:.0f} s')

    def publish_step(self, episode, sequence):
        stamp = self.node.get_clock().now().to_msg()
        frame = self.frames[sequence % len(self.frames)]
        frame.header.stamp, frame.header.frame_id = stamp, str(sequence)
        self.images.publish(frame)
        self.joint_state.header.stamp = stamp
        self.joint_state.header.frame_id = str(sequence)
        self.joints.publish(self.joint_state)
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, str(sequence)
        self.pose.publish(pose)
        twist = TwistStamped()
        twist.header.stamp, twist.header.frame_id = stamp, str(sequence)
        self.twist.publish(twist)
        self.status.publish(status_message(episode, sequence, 'running'))

    def run_phase(self, episode, seconds, rate_hz, label):
        """Publish for `seconds` at rate_hz (None: as fast as possible); return (frames, wall seconds)."""
        period = 1.0 / rate_hz if rate_hz else 0.0
        start = time.monotonic()
        sequence = 0
        with tqdm(total=round(seconds), desc=label, unit='s', file=sys.stderr, leave=False) as progress:
            while (now := time.monotonic()) - start < seconds:
                self.publish_step(episode, sequence)
                sequence += 1
                if sequence % 30 == 0:
                    progress.n = int(now - start)
                    progress.refresh()
                if period:
                    delay = start + sequence * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
        elapsed = time.monotonic() - start
        # Let the last frames arrive before the boundary, then end the episode.
        time.sleep(1.0)
        self.status.publish(status_message(episode, sequence, 'terminated'))
        return sequence, elapsed

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def count_recorded(path):
    """Per topic: sequence numbers recorded, and payload bytes, read back with CRC validation."""
    recorded, payload = {}, 0
    with open(path, 'rb') as f:
        for _, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            recorded.setdefault(channel.topic, 0)
            recorded[channel.topic] += 1
            payload += len(message.data)
    return recorded, payload


def phase_result(path, published, elapsed, rate_hz, diagnostics):
    recorded, payload = count_recorded(path)
    images = recorded.get(f'{NAMESPACE}/camera/image_raw', 0)
    small = sum(recorded.get(f'{NAMESPACE}/{t}', 0) for t in ('joint_states', 'pose', 'twist'))
    queue_depths = [int(d['queue depth']) for _, d in diagnostics]
    logger_rates = [float(d['messages per s']) for _, d in diagnostics]
    dropped_by_queue = (int(diagnostics[-1][1]['dropped']) - int(diagnostics[0][1]['dropped'])) if diagnostics else None
    total = sum(recorded.values())
    return {
        'target_hz': rate_hz,
        'achieved_publish_hz': round(published / elapsed, 1),
        'seconds': round(elapsed, 1),
        'images_published': published,
        'images_recorded': images,
        'images_dropped': published - images,
        'small_published': 3 * published,
        'small_recorded': small,
        'small_dropped': 3 * published - small,
        'messages_per_s': round(total / elapsed, 1),
        'mb_per_s_payload': round(payload / elapsed / 1e6, 2),
        'mb_per_s_file': round(path.stat().st_size / elapsed / 1e6, 2),
        'logger_queue_dropped': dropped_by_queue,
        'max_queue_depth': max(queue_depths) if queue_depths else None,
        'logger_reported_messages_per_s_max': max(logger_rates) if logger_rates else None,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=15.0, help='duration of each phase')
    parser.add_argument('--width', type=int, default=DEFAULT_WIDTH, help='camera frame width, pixels')
    parser.add_argument('--height', type=int, default=DEFAULT_HEIGHT, help='camera frame height, pixels')
    parser.add_argument('--rate', type=float, default=DEFAULT_RATE_HZ, help='camera rate of the first phase, Hz')
    parser.add_argument('--keep', action='store_true', help='keep the MCAP files (their folder is printed)')
    parser.add_argument('--fastdds-defaults', action='store_true',
                        help="run without the project's Fast DDS profile (default transports)")
    args = parser.parse_args()

    domain_id, domain_lock = acquire_domain()
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    output_dir = Path(tempfile.mkdtemp(prefix='logger_bench_'))
    log_path = output_dir / 'episode_logger.log'
    if args.fastdds_defaults:
        # Before this process creates its participant; the logger inherits the environment.
        os.environ.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    logger = subprocess.Popen(
        ['ros2run', 'graph_common', 'episode_logger', '--ros-args', '-r', f'__ns:={NAMESPACE}',
         '-p', f'output_dir:={output_dir}', '-p', 'run_id:=bench', '-p', 'discovery_period:=0.2',
         '-p', "exclude_topics:=['/rosout', '/parameter_events']"],
        stdout=open(log_path, 'w'), stderr=subprocess.STDOUT, start_new_session=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    publisher = None
    try:
        publisher = Publisher(context, args.width, args.height)
        publisher.wait_for_logger()
        time.sleep(1.0)  # let discovery settle on both sides
        results = {}
        for episode, (key, rate) in enumerate((('default_rate', args.rate), ('max_rate', None))):
            start = time.monotonic()
            published, elapsed = publisher.run_phase(episode, args.seconds, rate, key)
            path = output_dir / 'bench' / f'episode_{episode:04d}.mcap'
            deadline = time.monotonic() + 60
            while not path.exists() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(2.5)  # the finished file and the next diagnostics report
            diagnostics = [d for d in publisher.diagnostics if d[0] >= start]
            results[key] = phase_result(path, published, elapsed, rate, diagnostics)
        os.killpg(logger.pid, signal.SIGINT)
        logger.wait(30)
        results.update({
            'image': f'{args.width}x{args.height} rgb8 ({args.width * args.height * 3} B, noise)',
            'default_rate_hz': args.rate,
            'small_topics': ['joint_states', 'pose', 'twist', 'episode_status'],
            'fastdds_profile': os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE', 'none (Fast DDS defaults)'),
            'cpus': os.cpu_count(),
            'loadavg_1min': round(os.getloadavg()[0], 2),
        })
        if args.keep:
            results['files'] = str(output_dir / 'bench')
        print(json.dumps(results))
    finally:
        if logger.poll() is None:
            os.killpg(logger.pid, signal.SIGINT)
            try:
                logger.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(logger.pid, signal.SIGKILL)
        if publisher is not None:
            publisher.close()
        context.try_shutdown()
        if not args.keep:
            shutil.rmtree(output_dir, ignore_errors=True)
        domain_lock.close()


if __name__ == '__main__':
    main()
