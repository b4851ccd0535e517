"""topic, the embedded default's `ros2 topic list|echo|hz`, against publishers in this process over DDS."""
import subprocess
import threading
import time

import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Bool

from graph_common.topic import to_yaml


def topic(*args, timeout=60):
    return subprocess.run(['ros2run', 'graph_common', 'topic', *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def publishers(rclpy_context):
    """/t/pose at 20 Hz (reliable), /t/image at 20 Hz (best effort), /t/latched (transient local, once)."""
    import rclpy
    node = rclpy.create_node('topic_tool_source', context=rclpy_context)
    pose_pub = node.create_publisher(PoseStamped, '/t/pose', 10)
    image_pub = node.create_publisher(Image, '/t/image', qos_profile_sensor_data)
    latched = node.create_publisher(Bool, '/t/latched', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(Bool(data=True))
    pose = PoseStamped()
    pose.header.frame_id = 'arena'
    pose.pose.position.x = 0.25
    image = Image(height=2, width=50, encoding='rgb8', step=150, data=bytes(300))

    def tick():
        pose.header.stamp = node.get_clock().now().to_msg()
        pose_pub.publish(pose)
        image_pub.publish(image)

    node.create_timer(0.05, tick)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node
    executor.shutdown()
    thread.join(5)


def test_list_echo_and_hz_see_the_graph(publishers):
    listing = topic('list', '-t')
    assert listing.returncode == 0, listing.stderr
    assert '/t/pose [geometry_msgs/msg/PoseStamped]' in listing.stdout.splitlines()
    assert '/t/image [sensor_msgs/msg/Image]' in listing.stdout.splitlines()

    echo = topic('echo', '/t/pose', '--once')
    assert echo.returncode == 0, echo.stderr
    message = yaml.safe_load(echo.stdout.split('---')[0])
    assert message['header']['frame_id'] == 'arena' and message['pose']['position']['x'] == 0.25

    field = topic('echo', 't/pose', '--field', 'pose.position', '--count', '3', '--ros-args', '-r', '__ns:=/')
    assert field.returncode == 0, field.stderr
    assert [yaml.safe_load(part) for part in field.stdout.split('---')[:3]] == [{'x': 0.25, 'y': 0.0, 'z': 0.0}] * 3

    # Best effort and latched publishers are matched too; a long array is cut.
    image = topic('echo', '/t/image', '--once')
    assert image.returncode == 0, image.stderr
    assert 'data: [' + ', '.join(['0'] * 16) + ', ... (300 values; --full prints them)]' in image.stdout
    assert yaml.safe_load(topic('echo', '/t/latched', '--once').stdout.split('---')[0]) == {'data': True}

    rate = topic('hz', '/t/image', '--duration', '4')
    assert rate.returncode == 0, rate.stderr
    average = float(rate.stdout.strip().splitlines()[-2].split()[2])
    assert 10.0 < average < 30.0, rate.stdout         # 20 Hz, on a loaded machine


def test_bad_requests_say_what_is_wrong(publishers):
    missing = topic('echo', '/t/nothing', '--wait', '1')
    assert missing.returncode == 1 and 'nothing publishes /t/nothing' in missing.stderr
    wrong = topic('echo', '/t/pose', '--field', 'pose.speed')
    assert wrong.returncode == 1 and "no field 'speed' in 'pose.speed'" in wrong.stderr


def test_yaml_of_strings_and_special_floats_reads_back():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import JointState
    array = DiagnosticArray(status=[DiagnosticStatus(name='servo_driver: hip_1', message='',
                                                     values=[KeyValue(key='estop', value='true')])])
    assert yaml.safe_load(to_yaml(array))['status'][0] == {
        'level': 0, 'name': 'servo_driver: hip_1', 'message': '', 'hardware_id': '',
        'values': [{'key': 'estop', 'value': 'true'}]}
    state = yaml.safe_load(to_yaml(JointState(name=['hip_1'], position=[float('nan')], velocity=[float('-inf')])))
    assert state['name'] == ['hip_1'] and state['velocity'] == [float('-inf')] and state['position'][0] != 0.0


def test_pub_sends_yaml_as_messages_to_a_subscriber(rclpy_context):
    import rclpy
    from std_msgs.msg import String
    node = rclpy.create_node('topic_pub_listener', context=rclpy_context)
    modes, poses = [], []
    node.create_subscription(String, '/t/servo_mode', lambda m: modes.append(m.data), 10)
    node.create_subscription(PoseStamped, '/t/target', poses.append, 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        once = topic('pub', '/t/servo_mode', 'std_msgs/msg/String', 'data: standup', '--once', '--wait', '30')
        assert once.returncode == 0, once.stderr
        deadline = time.monotonic() + 5                  # acknowledged: in the listener's queue by now
        while not modes and time.monotonic() < deadline:
            time.sleep(0.05)
        assert modes == ['standup']
        times = topic('pub', '/t/target', 'geometry_msgs/msg/PoseStamped',
                      '{header: {frame_id: arena}, pose: {position: {x: 1}}}', '--times', '30', '--rate', '20')
        assert times.returncode == 0, times.stderr
        assert len(poses) >= 10 and all(p.header.frame_id == 'arena' and p.pose.position.x == 1.0 for p in poses)
    finally:
        executor.shutdown()
        thread.join(5)
        node.destroy_node()

    nobody = topic('pub', '/t/nobody', 'std_msgs/msg/Bool', 'data: true', '--once', '--wait', '1')
    assert nobody.returncode == 1 and 'nothing subscribes to /t/nobody' in nobody.stderr
    wrong = topic('pub', '/t/target', 'geometry_msgs/msg/PoseStamped', '{pose: {position: {x: fast}}}')
    assert wrong.returncode == 1 and "field 'pose.position.x' (double) takes a number, not 'fast'" in wrong.stderr
    unknown = topic('pub', '/t/target', 'geometry_msgs/msg/Posture', '{}')
    assert unknown.returncode == 1 and 'Posture' in unknown.stderr
    # A Bool given 1 would go out as false through the unchecked setters: refused, naming the field.
    number = topic('pub', '/t/flag', 'std_msgs/msg/Bool', 'data: 1')
    assert number.returncode == 1 and "field 'data' (boolean) takes true or false, not 1" in number.stderr


def test_from_yaml_checks_every_field_type_itself():
    from sensor_msgs.msg import CameraInfo
    from graph_common.topic import FieldError, from_yaml
    info = from_yaml(CameraInfo, yaml.safe_load('{k: [1, 0, 0, 0, 1, 0, 0, 0, 1], d: [0.1], distortion_model: plumb_bob}'))
    assert list(info.k) == [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0] and list(info.d) == [0.1]
    assert list(from_yaml(Image, {'data': [1, 2, 255]}).data) == [1, 2, 255]
    for msg_class, values, says in [
            (Bool, {'data': 'true'}, "'data' (boolean) takes true or false"),
            (CameraInfo, {'k': [1.0] * 8}, "'k' (double[9]) takes exactly 9 values, got 8"),
            (Image, {'data': [300]}, "'data[0]' (uint8) takes an integer in [0, 255]"),
            (Image, {'encoding': 8}, "'encoding' (string) takes text"),
            (Image, {'height': 2.5}, "'height' (uint32) takes an integer"),
            (PoseStamped, {'pose': {'position': {'x': '1'}}}, "'pose.position.x' (double) takes a number")]:
        with pytest.raises(FieldError, match=says.replace('[', r'\[').replace(']', r'\]').replace('(', r'\(')
                           .replace(')', r'\)')):
            from_yaml(msg_class, values)
    assert yaml.safe_load(to_yaml(Image(data=[1] * 40)))['data'][:16] == [1] * 16
