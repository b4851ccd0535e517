"""The camera node as a real process over real DDS, fed by video files written here.

A V4L2 camera is not available on a test machine, but the node reads video
files through the same capture loop, so these tests exercise the real
publishing, stamping, calibration handling, error paths and reconnection.
"""
import os
import signal

import cv2
import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from conftest import spin_until
from graph_common.camera_info_yaml import camera_info_to_dict, save_camera_info
from graph_common.image_conversion import image_to_numpy

WIDTH, HEIGHT = 320, 240
K = [300.0, 0.0, 161.5, 0.0, 302.0, 118.25, 0.0, 0.0, 1.0]
D = [0.1, -0.05, 0.001, 0.002, 0.0]
P = [298.0, 0.0, 160.0, 0.0, 0.0, 299.0, 119.0, 0.0, 0.0, 0.0, 1.0, 0.0]


def video_frames(count):
    """Frames that differ from each other: a flat colour plus the frame number drawn large."""
    frames = []
    for index in range(count):
        frame = np.full((HEIGHT, WIDTH, 3), (40, 90 + 10 * index, 160), np.uint8)
        cv2.putText(frame, str(index), (60, 170), cv2.FONT_HERSHEY_SIMPLEX, 4, (255, 255, 255), 8)
        frames.append(frame)
    return frames


def write_video(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), 30, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()


def calibration(width=WIDTH, height=HEIGHT):
    info = CameraInfo(width=width, height=height, distortion_model='plumb_bob', d=D, k=K,
                      r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], p=P)
    return info


class Probe:
    """A test node that records what the camera node publishes."""

    def __init__(self, context):
        import rclpy
        self.node = rclpy.create_node('camera_probe', context=context)
        self.images, self.infos, self.diagnostics = [], [], []
        self.node.create_subscription(Image, 'camera/image_raw', self.images.append, qos_profile_sensor_data)
        self.node.create_subscription(CameraInfo, 'camera/camera_info', self.infos.append, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def on_diagnostics(self, msg):
        self.diagnostics.extend(s for s in msg.status if 'camera' in s.name)

    def spin_until(self, predicate, timeout):
        return spin_until(self.executor, predicate, timeout)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    probe = Probe(rclpy_context)
    yield probe
    probe.close()


def wait_exit(proc, timeout=30.0):
    try:
        return proc.wait(timeout)
    except Exception:
        pytest.fail(f'the camera node did not exit within {timeout} s:\n{proc.log_path.read_text()}')


def test_missing_device_exits_with_error_naming_it(node_processes):
    proc = node_processes.start('graph_common', 'camera', '-p', 'device:=/dev/video_missing_42')
    assert wait_exit(proc) != 0
    log = proc.log_path.read_text()
    assert "camera device '/dev/video_missing_42' does not exist" in log, log
    assert 'Traceback' not in log


def test_video_file_publishes_images_with_matching_camera_info(tmp_path, node_processes, probe):
    frames = video_frames(12)
    video = tmp_path / 'recording.avi'
    write_video(video, frames)
    calibration_file = tmp_path / 'camera.yaml'
    save_camera_info(calibration_file, calibration(), camera_name='test_camera')

    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}',
                                '-p', f'camera_info_url:=file://{calibration_file}', '-p', 'fps:=30')
    started = probe.node.get_clock().now().nanoseconds
    assert probe.spin_until(lambda: len(probe.images) >= 10 and len(probe.infos) >= 10 and probe.diagnostics,
                            timeout=30), proc.log_path.read_text()
    assert proc.poll() is None

    for image in probe.images:
        assert (image.width, image.height, image.encoding) == (WIDTH, HEIGHT, 'bgr8')
        assert image.header.frame_id == 'camera_optical_frame'
        stamp = image.header.stamp.sec * 10**9 + image.header.stamp.nanosec
        assert started - 30 * 10**9 < stamp < probe.node.get_clock().now().nanoseconds
    for info in probe.infos:
        assert (info.width, info.height, info.distortion_model) == (WIDTH, HEIGHT, 'plumb_bob')
        assert list(info.k) == pytest.approx(K) and list(info.d) == pytest.approx(D)
        assert list(info.p) == pytest.approx(P)
        assert info.header.frame_id == 'camera_optical_frame'

    # Image and CameraInfo of one frame carry the same stamp; frames are stamped in order.
    image_stamps = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in probe.images]
    info_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in probe.infos}
    assert len(set(image_stamps) & info_stamps) >= 5
    assert image_stamps == sorted(image_stamps) and len(set(image_stamps)) == len(image_stamps)

    # The pixels are the video's (MJPEG is lossy, so compare loosely to the closest frame).
    received = image_to_numpy(probe.images[-1]).astype(np.float32)
    errors = [np.abs(received - frame.astype(np.float32)).mean() for frame in frames]
    assert min(errors) < 4.0, errors
    assert sorted(errors)[1] > 2 * min(errors), 'the frame should match one video frame, not all'

    status = probe.diagnostics[-1]
    values = {kv.key: kv.value for kv in status.values}
    assert status.hardware_id == str(video)
    assert values['calibrated'] == 'true' and values['resolution'] == f'{WIDTH}x{HEIGHT}'
    assert int(values['frames published']) >= 1
    # Diagnostics report the actual rate: the file plays at fps (30 Hz); loosely, on a busy 2-core machine.
    def actual_fps():
        return float({kv.key: kv.value for kv in probe.diagnostics[-1].values}['actual fps'])
    assert probe.spin_until(lambda: actual_fps() > 15, timeout=5), actual_fps()

    # Ctrl-C stops the node cleanly, even while its capture thread is publishing.
    os.killpg(proc.pid, signal.SIGINT)
    assert wait_exit(proc, timeout=10) == 0
    assert 'Traceback' not in proc.log_path.read_text(), proc.log_path.read_text()


def test_jpeg_quality_adds_a_compressed_stream_with_the_same_stamps(tmp_path, node_processes, probe):
    frames = video_frames(6)
    video = tmp_path / 'recording.avi'
    write_video(video, frames)
    compressed = []
    probe.node.create_subscription(CompressedImage, 'camera/image_raw/compressed', compressed.append,
                                   qos_profile_sensor_data)
    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}', '-p', 'fps:=30',
                                '-p', 'jpeg_quality:=90')
    assert probe.spin_until(lambda: len(compressed) >= 5 and len(probe.images) >= 5, timeout=30), \
        proc.log_path.read_text()
    assert compressed[0].format == 'bgr8; jpeg compressed bgr8' and compressed[0].header.frame_id == 'camera_optical_frame'
    raw_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in probe.images}
    assert len(raw_stamps & {(m.header.stamp.sec, m.header.stamp.nanosec) for m in compressed}) >= 3
    decoded = cv2.imdecode(np.frombuffer(bytes(compressed[-1].data), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (HEIGHT, WIDTH, 3)
    errors = [np.abs(decoded.astype(np.float32) - frame.astype(np.float32)).mean() for frame in frames]
    assert min(errors) < 5.0, errors
    assert len(compressed[-1].data) < WIDTH * HEIGHT * 3 / 5       # what it is for


def test_uncalibrated_camera_publishes_zero_k_and_warns(tmp_path, node_processes, probe):
    video = tmp_path / 'recording.avi'
    write_video(video, video_frames(5))
    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}', '-p', 'fps:=30',
                                '-p', 'frame_id:=car_camera_optical_frame', '-p', 'encoding:=mono8')
    assert probe.spin_until(lambda: probe.infos and probe.images, timeout=30), proc.log_path.read_text()
    info, image = probe.infos[-1], probe.images[-1]
    assert list(info.k) == [0.0] * 9 and (info.width, info.height) == (WIDTH, HEIGHT)
    assert image.encoding == 'mono8' and image.header.frame_id == 'car_camera_optical_frame'
    assert image_to_numpy(image).shape == (HEIGHT, WIDTH)
    log = proc.log_path.read_text()
    assert log.count('camera is uncalibrated') == 1, log


def test_zero_focal_length_calibration_is_rejected_naming_the_field(tmp_path, node_processes):
    video = tmp_path / 'recording.avi'
    write_video(video, video_frames(3))
    data = camera_info_to_dict(calibration(), 'bad_camera')
    data['camera_matrix']['data'][0] = 0.0
    calibration_file = tmp_path / 'bad.yaml'
    calibration_file.write_text(yaml.safe_dump(data, sort_keys=False))

    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}',
                                '-p', f'camera_info_url:={calibration_file}')
    assert wait_exit(proc) != 0
    log = proc.log_path.read_text()
    assert 'camera_matrix' in log and 'fx=0' in log and str(calibration_file) in log, log


def test_calibration_for_another_resolution_is_rejected(tmp_path, node_processes):
    video = tmp_path / 'recording.avi'
    write_video(video, video_frames(3))
    calibration_file = tmp_path / 'camera_640x480.yaml'
    save_camera_info(calibration_file, calibration(640, 480))
    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}',
                                '-p', f'camera_info_url:={calibration_file}')
    assert wait_exit(proc) != 0
    log = proc.log_path.read_text()
    assert '640×480' in log and f'{WIDTH}×{HEIGHT}' in log, log


def test_lost_source_is_reported_and_reopened(tmp_path, node_processes, probe):
    """A source that disappears mid-run: ERROR in diagnostics, back-off reopening, streaming again once back."""
    video = tmp_path / 'recording.avi'
    write_video(video, video_frames(6))
    proc = node_processes.start('graph_common', 'camera', '-p', f'device:={video}', '-p', 'fps:=30')
    assert probe.spin_until(lambda: len(probe.images) >= 3, timeout=30), proc.log_path.read_text()

    # Replace the file with one OpenCV cannot read; the node hits it when the loop reopens the file.
    good = tmp_path / 'good.avi'
    os.rename(video, good)
    (tmp_path / 'garbage.avi').write_bytes(b'this is not a video' * 100)
    os.rename(tmp_path / 'garbage.avi', video)

    def error_reported():
        return any(s.level == DiagnosticStatus.ERROR for s in probe.diagnostics)
    assert probe.spin_until(error_reported, timeout=15), proc.log_path.read_text()
    assert proc.poll() is None, 'the node must keep running while the device is lost'
    error = next(s for s in probe.diagnostics if s.level == DiagnosticStatus.ERROR)
    assert str(video) in error.message

    os.replace(good, video)
    count_at_restore = len(probe.images)
    assert probe.spin_until(lambda: len(probe.images) >= count_at_restore + 5, timeout=20), proc.log_path.read_text()

    def reconnect_reported():
        latest = probe.diagnostics[-1]
        values = {kv.key: kv.value for kv in latest.values}
        return latest.level != DiagnosticStatus.ERROR and values['reconnects'] != '0'
    assert probe.spin_until(reconnect_reported, timeout=5)
    log = proc.log_path.read_text()
    assert 'reopen attempt' in log and 'is back after' in log, log
    assert proc.poll() is None
