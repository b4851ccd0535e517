"""The episode logger records the graph into one rosbag2-style MCAP file per episode.

The end-to-end test runs the logger as its own process (as `ros2 run` would),
publishes camera images (best effort), joint states, poses, a latched estop
and a topic that appears only later, plus the reward monitor's episode status
for three episodes, over real Fast DDS. It then reads the files back with the
`mcap` reader (CRCs validated) and decodes them with mcap_ros2, the way any
MCAP tool would: nothing here reuses the logger's own code to check it.
"""
import json
import os
import signal
import time

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool

from graph_common.mcap_episode_writer import EpisodeEvent, EpisodeRecorder, TopicRecord
from graph_common.msg_definitions import SEPARATOR, full_definition, reconstruct_msg_text

NAMESPACE = '/realant'
RUN_ID = 'test-run'
RUN_CONFIG = '{"task": "walk", "algorithm": "redq", "seed": 7}'
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
STEPS = 15
WIDTH, HEIGHT = 32, 24


def episode_status(episode, step, phase, episode_return, terminated=False, truncated=False, stamp=None):
    status = DiagnosticStatus(name='episode', message=phase, level=DiagnosticStatus.OK)
    values = {'episode': str(episode), 'step': str(step), 'reward': '0.5', 'return': repr(episode_return),
              'terminated': str(terminated).lower(), 'truncated': str(truncated).lower(),
              'reason': 'fell' if terminated else ('time limit' if truncated else ''),
              'task': 'walk', 'algorithm': 'redq', 'seed': '7'}
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    array = DiagnosticArray(status=[status])
    if stamp is not None:
        array.header.stamp = stamp
    return array


def image(episode, step, stamp):
    msg = Image(height=HEIGHT, width=WIDTH, encoding='rgb8', step=WIDTH * 3)
    msg.header.stamp = stamp
    msg.header.frame_id = f'{episode}:{step}'
    msg.data = bytes((episode * 31 + step + i) % 256 for i in range(WIDTH * HEIGHT * 3))
    return msg


def read_file(path):
    """Everything in an MCAP file, read with CRC validation and decoded with mcap_ros2."""
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        messages = [(channel.topic, message, decoded)
                    for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False)]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return header, summary, messages, metadata


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout:.0f} s waiting for {what() if callable(what) else what}')


def logger_subscribed(node, topic):
    return any(info.node_name == 'episode_logger' for info in node.get_subscriptions_info_by_topic(topic))


def file_is_finished(path):
    if not path.exists():
        return False
    try:
        read_file(path)
        return True
    except Exception:
        return False


def test_logger_writes_one_finished_rosbag2_mcap_per_episode(node_processes, rclpy_context, tmp_path):
    # A latched estop published before the logger starts: a transient-local subscription must get it.
    node = rclpy.create_node('test_publisher', namespace=NAMESPACE, context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    estop_publisher = node.create_publisher(Bool, 'estop', LATCHED)
    estop_publisher.publish(Bool(data=True))
    image_publisher = node.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
    joint_publisher = node.create_publisher(JointState, 'joint_states', RELIABLE)
    pose_publisher = node.create_publisher(PoseStamped, 'pose', RELIABLE)
    status_publisher = node.create_publisher(DiagnosticArray, 'episode_status', RELIABLE)

    output_dir = tmp_path / 'runs'
    params_file = tmp_path / 'logger.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'output_dir': str(output_dir), 'run_id': RUN_ID, 'run_config': RUN_CONFIG,
        'discovery_period': 0.2, 'exclude_topics': ['/rosout']}}}))
    logger = node_processes.start('graph_common', 'episode_logger', params_file=params_file, namespace=NAMESPACE)
    run_dir = output_dir / RUN_ID

    topics = [f'{NAMESPACE}/{t}' for t in ('estop', 'camera/image_raw', 'joint_states', 'pose')]
    wait_for(lambda: all(logger_subscribed(node, t) for t in topics) and status_publisher.get_subscription_count(),
             20, lambda: f'the logger to subscribe to {topics} (log: {logger.log_path.read_text()})')

    published = {}       # (episode, topic) -> list of what was published
    twist_publisher = None
    extra_joint_publishers = []

    def run_episode(episode, end, episode_return):
        nonlocal twist_publisher
        if episode == 2:
            # A topic that appears mid-run is picked up by periodic discovery.
            twist_publisher = node.create_publisher(TwistStamped, 'twist', RELIABLE)
            wait_for(lambda: logger_subscribed(node, f'{NAMESPACE}/twist'), 10, 'the logger to find twist')
            # A second joint_states publisher (latched, silent): the files from now on list its QoS too.
            extra_joint_publishers.append(node.create_publisher(JointState, 'joint_states', LATCHED))
            time.sleep(1.0)
        for step in range(STEPS):
            stamp = node.get_clock().now().to_msg()
            img = image(episode, step, stamp)
            image_publisher.publish(img)
            joints = JointState(name=['hip_1', 'ankle_1'], position=[0.1 * step, -0.1 * episode],
                                velocity=[1.0, 2.0], effort=[0.0, 0.5])
            joints.header.stamp = stamp
            joint_publisher.publish(joints)
            pose = PoseStamped()
            pose.header.stamp, pose.header.frame_id = stamp, 'arena'
            pose.pose.position.x, pose.pose.position.y = float(episode), 0.01 * step
            pose_publisher.publish(pose)
            published.setdefault((episode, 'image'), []).append(img)
            published.setdefault((episode, 'joints'), []).append(list(joints.position))
            published.setdefault((episode, 'pose'), []).append((pose.pose.position.x, pose.pose.position.y))
            if twist_publisher is not None:
                twist = TwistStamped()
                twist.header.stamp = stamp
                twist.twist.angular.z = 0.25 * step
                twist_publisher.publish(twist)
                published.setdefault((episode, 'twist'), []).append(twist.twist.angular.z)
            status_publisher.publish(episode_status(episode, step, 'running', 0.5 * (step + 1), stamp=stamp))
            time.sleep(0.02)
        # Different topics are different DDS streams: give the data time to arrive before the
        # boundary, so which file each message lands in is deterministic here.
        time.sleep(0.4)
        if end is not None:
            status_publisher.publish(episode_status(
                episode, STEPS, end, episode_return, terminated=end == 'terminated', truncated=end == 'truncated'))

    # The reward monitor counts episodes from 1 here: the files are named after its index.
    run_episode(1, 'terminated', 12.5)
    first = run_dir / 'episode_0001.mcap'
    wait_for(lambda: file_is_finished(first), 10, lambda: f'{first} to be finished (log: {logger.log_path.read_text()})')
    assert logger.poll() is None, 'the file must be finished while the logger keeps running'
    time.sleep(0.4)
    run_episode(2, 'truncated', -3.25)
    # Bad input: a status whose flag is not 'true'/'false' is logged, recorded, and ends nothing.
    malformed = episode_status(3, 0, 'terminated', 0.0)
    next(kv for kv in malformed.status[0].values if kv.key == 'terminated').value = 'maybe'
    status_publisher.publish(malformed)
    run_episode(3, None, None)

    os.killpg(logger.pid, signal.SIGINT)
    assert logger.wait(20) == 0, logger.log_path.read_text()
    log = logger.log_path.read_text()

    files = sorted(p.name for p in run_dir.iterdir())
    assert files == ['episode_0001.mcap', 'episode_0002.mcap', 'episode_0003_partial.mcap'], (files, log)

    results = {}
    for episode, name in ((1, 'episode_0001.mcap'), (2, 'episode_0002.mcap'), (3, 'episode_0003_partial.mcap')):
        header, summary, messages, metadata = read_file(run_dir / name)
        results[episode] = (summary, messages, metadata)

        # As rosbag2 writes MCAP: profile, schemas, channels.
        assert header.profile == 'ros2'
        assert 'rlrobot' in header.library
        schemas = {s.name: s for s in summary.schemas.values()}
        for type_name in ('sensor_msgs/msg/Image', 'sensor_msgs/msg/JointState', 'geometry_msgs/msg/PoseStamped',
                          'diagnostic_msgs/msg/DiagnosticArray', 'std_msgs/msg/Bool'):
            assert schemas[type_name].encoding == 'ros2msg'
        image_schema = schemas['sensor_msgs/msg/Image'].data.decode()
        assert image_schema.startswith(open(f'{os.environ["VIRTUAL_ENV"]}/share/sensor_msgs/msg/Image.msg').read())
        assert f'\n{SEPARATOR}\nMSG: std_msgs/Header\n' in image_schema
        assert f'\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n' in image_schema
        assert image_schema.count('MSG: builtin_interfaces/Time') == 1
        pose_schema = schemas['geometry_msgs/msg/PoseStamped'].data.decode()
        for dependency in ('geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion'):
            assert f'{SEPARATOR}\nMSG: {dependency}\n' in pose_schema
        channels = {c.topic: c for c in summary.channels.values()}
        assert all(c.message_encoding == 'cdr' for c in channels.values())
        qos = {topic: yaml.safe_load(c.metadata['offered_qos_profiles']) for topic, c in channels.items()}
        assert qos[f'{NAMESPACE}/camera/image_raw'][0]['reliability'] == 'best_effort'
        assert qos[f'{NAMESPACE}/joint_states'][0]['reliability'] == 'reliable'
        assert sorted(q['durability'] for q in qos[f'{NAMESPACE}/joint_states']) == \
            (['volatile'] if episode == 1 else ['transient_local', 'volatile'])
        assert qos[f'{NAMESPACE}/estop'][0]['durability'] == 'transient_local'
        assert qos[f'{NAMESPACE}/episode_status'][0]['reliability'] == 'reliable'
        assert set(qos[f'{NAMESPACE}/pose'][0]) >= {'history', 'depth', 'deadline', 'lifespan', 'liveliness',
                                                    'liveliness_lease_duration', 'avoid_ros_namespace_conventions'}
        assert channels[f'{NAMESPACE}/pose'].metadata['topic_type_hash'].startswith('RIHS01_')

        by_topic = {}
        for topic, message, decoded in messages:
            by_topic.setdefault(topic, []).append((message, decoded))
        # Every topic published in the episode is in its file, with the values published.
        images = [(m, d) for m, d in by_topic[f'{NAMESPACE}/camera/image_raw']]
        sent = {img.header.frame_id: img for img in published[(episode, 'image')]}
        for message, decoded in images:
            original = sent[decoded.header.frame_id]
            assert (decoded.width, decoded.height, decoded.encoding) == (WIDTH, HEIGHT, 'rgb8')
            assert bytes(decoded.data) == bytes(original.data)
            assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == \
                (original.header.stamp.sec, original.header.stamp.nanosec)
            # publishTime is the sender's timestamp, logTime the receive time just after it.
            assert message.publish_time <= message.log_time < message.publish_time + 5_000_000_000
        assert len(images) >= 0.8 * STEPS, f'episode {episode}: only {len(images)} of {STEPS} best-effort images'
        assert [list(d.position) for _, d in by_topic[f'{NAMESPACE}/joint_states']] == published[(episode, 'joints')]
        assert [(d.pose.position.x, d.pose.position.y) for _, d in by_topic[f'{NAMESPACE}/pose']] == \
            published[(episode, 'pose')]
        statuses = [d.status[0] for _, d in by_topic[f'{NAMESPACE}/episode_status']]
        running = [s for s in statuses if s.message == 'running']
        assert [{kv.key: kv.value for kv in s.values}['step'] for s in running] == [str(i) for i in range(STEPS)]
        assert {{kv.key: kv.value for kv in s.values}['episode'] for s in statuses} == {str(episode)}
        if episode >= 2:
            assert [d.twist.angular.z for _, d in by_topic[f'{NAMESPACE}/twist']] == published[(episode, 'twist')]
        assert f'{NAMESPACE}/rosout' not in by_topic  # exclude_topics works

        record = metadata['episode']
        assert record['run_id'] == RUN_ID
        assert record['run_config'] == RUN_CONFIG
        assert json.loads(record['parameter_files']) == {str(params_file): params_file.read_text()}
        assert record['episode'] == str(episode)

    # The latched estop sent before the logger started is in the first file.
    first_messages = results[1][1]
    assert [d.data for topic, _, d in first_messages if topic == f'{NAMESPACE}/estop'] == [True]

    # The episode ends with the terminal status as its last status, then the metadata record.
    for episode, end, episode_return in ((1, 'terminated', 12.5), (2, 'truncated', -3.25)):
        _, messages, metadata = results[episode]
        last_status = [d for topic, _, d in messages if topic == f'{NAMESPACE}/episode_status'][-1].status[0]
        assert last_status.message == end
        record = metadata['episode']
        assert float(record['return']) == episode_return
        assert (record['terminated'], record['truncated']) == \
            (('true', 'false') if end == 'terminated' else ('false', 'true'))
        assert (record['task'], record['algorithm'], record['seed']) == ('walk', 'redq', '7')
        assert record['partial'] == 'false'
    assert results[3][2]['episode']['partial'] == 'true'
    assert "malformed episode status on /realant/episode_status: episode status KeyValue 'terminated' is 'maybe'" in log
    assert [d.status[0].message for t, _, d in results[3][1] if t == f'{NAMESPACE}/episode_status'][0] == 'terminated'

    # The logger reports itself in /diagnostics (and records that too).
    reports = [{kv.key: kv.value for kv in status.values}
               for episode in results for topic, _, d in results[episode][1] if topic == '/diagnostics'
               for status in d.status if status.name == 'episode_logger: recording']
    assert reports, 'no /diagnostics report from the logger was recorded'
    assert {'messages per s', 'MB per s', 'queue depth', 'dropped'} <= set(reports[-1])
    assert reports[-1]['dropped'] == '0'
    assert max(float(r['messages per s']) for r in reports) > 0

    executor.shutdown()
    node.destroy_node()


def test_full_definition_matches_the_rosbag2_layout_and_decodes():
    text = full_definition('sensor_msgs/msg/JointState')
    parts = text.split(f'\n{SEPARATOR}\nMSG: ')
    assert [p.split('\n', 1)[0] for p in parts[1:]] == ['std_msgs/Header', 'builtin_interfaces/Time']
    # The introspection fallback (for a type without a .msg file) decodes real CDR bytes the same way.
    fallback = reconstruct_msg_text('sensor_msgs', 'CameraInfo')
    assert 'float64[9] k' in fallback and 'sensor_msgs/RegionOfInterest roi' in fallback
    from mcap_ros2._dynamic import generate_dynamic
    from sensor_msgs.msg import CameraInfo
    info = CameraInfo(width=640, height=480, distortion_model='plumb_bob', d=[0.1, 0.2, 0.0, 0.0, 0.0])
    info.k[0], info.roi.width = 500.0, 7
    schema = fallback + f'\n{SEPARATOR}\nMSG: sensor_msgs/RegionOfInterest\n' + full_definition(
        'sensor_msgs/msg/RegionOfInterest') + f'\n{SEPARATOR}\nMSG: std_msgs/Header\n' + full_definition(
        'std_msgs/msg/Header')
    decoded = generate_dynamic('sensor_msgs/msg/CameraInfo', schema)['sensor_msgs/msg/CameraInfo'](
        serialize_message(info))
    assert (decoded.width, decoded.distortion_model, decoded.k[0], decoded.roi.width) == (640, 'plumb_bob', 500.0, 7)
    assert list(decoded.d) == pytest.approx([0.1, 0.2, 0.0, 0.0, 0.0])


def test_recorder_drops_and_counts_when_full_but_keeps_episode_boundaries(tmp_path):
    (tmp_path / 'episode_0004.mcap').write_bytes(b'from an earlier logger')   # never overwritten
    recorder = EpisodeRecorder(tmp_path, 'r', max_queue_messages=0, log_info=lambda _: None)
    recorder.start()
    recorder.add_topic(TopicRecord('/b', 'std_msgs/msg/Bool', full_definition('std_msgs/msg/Bool')))
    recorder.add_topic(TopicRecord('/s', 'diagnostic_msgs/msg/DiagnosticArray',
                                   full_definition('diagnostic_msgs/msg/DiagnosticArray')))
    assert not recorder.submit_message('/b', serialize_message(Bool(data=True)), 1, 1)
    end = EpisodeEvent(episode=None, phase='terminated', terminated=True, truncated=False, values={'return': '1.0'})
    assert recorder.submit_message('/s', serialize_message(episode_status(0, 1, 'terminated', 1.0, True)), 2, 2,
                                   event=end)
    recorder.close()
    assert recorder.stats()['dropped'] == 1
    _, _, messages, metadata = read_file(tmp_path / 'episode_0005.mcap')
    assert [topic for topic, _, _ in messages] == ['/s']
    assert metadata['episode']['return'] == '1.0'
    assert (tmp_path / 'episode_0004.mcap').read_bytes() == b'from an earlier logger'


def test_a_message_received_before_the_end_status_lands_in_that_episode_even_when_handed_over_after(tmp_path):
    """The executor takes the status subscription first in each round: the last frame received before
    the end status can reach the recorder after it, and must still land in the ended episode's file."""
    recorder = EpisodeRecorder(tmp_path, 'r', end_linger_s=0.3, log_info=lambda _: None)
    recorder.start()
    recorder.add_topic(TopicRecord('/b', 'std_msgs/msg/Bool', full_definition('std_msgs/msg/Bool')))
    recorder.add_topic(TopicRecord('/s', 'diagnostic_msgs/msg/DiagnosticArray',
                                   full_definition('diagnostic_msgs/msg/DiagnosticArray')))
    bool_message = serialize_message(Bool(data=True))
    end = EpisodeEvent(episode=0, phase='truncated', terminated=False, truncated=True, values={'return': '2.0'})
    status = serialize_message(episode_status(0, 1, 'truncated', 2.0, False))
    assert recorder.submit_message('/b', bool_message, 10, 10, received_ns=1_000)
    assert recorder.submit_message('/s', status, 30, 30, event=end, received_ns=3_000)
    assert recorder.submit_message('/b', bool_message, 20, 20, received_ns=2_000)   # before the status
    assert recorder.submit_message('/b', bool_message, 40, 40, received_ns=4_000)   # after it: the next file
    time.sleep(0.6)
    assert (tmp_path / 'episode_0000.mcap').exists()
    assert recorder.submit_message('/b', bool_message, 50, 50, received_ns=2_500)   # too late: the next file
    recorder.close()
    _, _, messages, metadata = read_file(tmp_path / 'episode_0000.mcap')
    assert sorted((m.log_time, topic) for topic, m, _ in messages) == [(10, '/b'), (20, '/b'), (30, '/s')]
    assert metadata['episode']['return'] == '2.0' and metadata['episode']['partial'] == 'false'
    _, _, messages, _ = read_file(tmp_path / 'episode_0001_partial.mcap')
    assert [m.log_time for _, m, _ in messages] == [40, 50]

