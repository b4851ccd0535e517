"""Camera calibration: camera_info YAML I/O and calibrate_camera on synthetic chessboard views.

The views are rendered from a known camera: a flat chessboard texture is
mapped into the image by the homography K·[r1 r2 t]·S of a known pose
(S maps texture pixels to metres on the board plane), so the intrinsics
calibrate_camera recovers can be checked against the truth.
"""
import subprocess

import cv2
import numpy as np
import pytest
import yaml
from sensor_msgs.msg import CameraInfo

from graph_common.camera_info_yaml import camera_info_from_dict, load_camera_info, save_camera_info
from realant_bringup.calibrate_camera import Coverage, find_chessboard, view_measures

IMAGE_SIZE = (640, 480)
K_TRUE = np.array([[612.0, 0.0, 323.5], [0.0, 607.0, 236.0], [0.0, 0.0, 1.0]])
PATTERN = (6, 4)
SQUARE = 0.04
PX_PER_SQUARE = 64
BORDER_SQUARES = 1

ROS_WRITTEN_YAML = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [612.1, 0, 323.5, 0, 607.2, 236, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.05, 0.001, -0.002, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [600.5, 0, 320.1, 0, 0, 601.5, 235.2, 0, 0, 0, 1, 0]
"""


# --- camera_info YAML -------------------------------------------------------------------------------

def test_reads_the_ros_format(tmp_path):
    path = tmp_path / 'camera.yaml'
    path.write_text(ROS_WRITTEN_YAML)
    name, info = load_camera_info(f'file://{path}')
    assert name == 'narrow_stereo'
    assert (info.width, info.height, info.distortion_model) == (640, 480, 'plumb_bob')
    assert list(info.k) == [612.1, 0, 323.5, 0, 607.2, 236, 0, 0, 1]
    assert list(info.d) == [-0.12, 0.05, 0.001, -0.002, 0]
    assert list(info.r) == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    assert list(info.p) == [600.5, 0, 320.1, 0, 0, 601.5, 235.2, 0, 0, 0, 1, 0]


def test_save_load_round_trip_keeps_every_field_and_the_ros_layout(tmp_path):
    _, original = camera_info_from_dict(yaml.safe_load(ROS_WRITTEN_YAML))
    path = tmp_path / 'out.yaml'
    save_camera_info(path, original, 'realant_camera')
    name, loaded = load_camera_info(path)
    assert name == 'realant_camera'
    for field in ('width', 'height', 'distortion_model'):
        assert getattr(loaded, field) == getattr(original, field)
    for field in ('k', 'd', 'r', 'p'):
        assert list(getattr(loaded, field)) == list(getattr(original, field))
    text = path.read_text()
    assert list(yaml.safe_load(text)) == ['image_width', 'image_height', 'camera_name', 'camera_matrix',
                                          'distortion_model', 'distortion_coefficients', 'rectification_matrix',
                                          'projection_matrix']
    assert '  rows: 3\n  cols: 3\n  data: [612.1, 0.0, 323.5' in text


def _broken(edit):
    data = yaml.safe_load(ROS_WRITTEN_YAML)
    edit(data)
    return data


@pytest.mark.parametrize('edit, field', [
    (lambda d: d.pop('projection_matrix'), "missing key 'projection_matrix'"),
    (lambda d: d.pop('image_width'), "missing key 'image_width'"),
    (lambda d: d['camera_matrix'].pop('data'), 'camera_matrix.data'),
    (lambda d: d['camera_matrix']['data'].pop(), 'camera_matrix.data has 8 values'),
    (lambda d: d['projection_matrix'].update(rows=4), 'projection_matrix.rows'),
    (lambda d: d['rectification_matrix'].update(cols=4, data=[0] * 12), 'rectification_matrix.cols'),
    (lambda d: d['camera_matrix']['data'].__setitem__(0, 0), 'camera_matrix focal length'),
    (lambda d: d['camera_matrix']['data'].__setitem__(4, 0.0), 'camera_matrix focal length'),
    (lambda d: d['projection_matrix']['data'].__setitem__(5, 0), 'projection_matrix focal length'),
    (lambda d: d['camera_matrix']['data'].__setitem__(2, 'abc'), 'camera_matrix.data[2]'),
    (lambda d: d['camera_matrix']['data'].__setitem__(2, float('nan')), 'camera_matrix.data[2]'),
    (lambda d: d.update(distortion_model='fisheye_foo'), 'distortion_model'),
    (lambda d: d['distortion_coefficients'].update(cols=4, data=[0, 0, 0, 0]), 'distortion_coefficients has 4'),
    (lambda d: d.update(image_height=0), 'image_height'),
])
def test_invalid_files_raise_value_error_naming_the_field(edit, field):
    with pytest.raises(ValueError) as error:
        camera_info_from_dict(_broken(edit), source='cam.yaml')
    assert field in str(error.value) and 'cam.yaml' in str(error.value)


def test_invalid_yaml_names_the_file(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('image_width: [640\n')
    with pytest.raises(ValueError, match='broken.yaml'):
        load_camera_info(path)


def test_save_refuses_an_uncalibrated_camera_info(tmp_path):
    info = CameraInfo(width=640, height=480, distortion_model='plumb_bob', d=[0.0] * 5)
    with pytest.raises(ValueError, match='camera_matrix'):
        save_camera_info(tmp_path / 'zero.yaml', info)
    assert not (tmp_path / 'zero.yaml').exists()


# --- synthetic chessboard views ------------------------------------------------------------------

def chessboard_texture():
    """Chessboard with PATTERN inner corners and a white border, PX_PER_SQUARE pixels per square."""
    squares_x, squares_y = PATTERN[0] + 1, PATTERN[1] + 1
    texture = np.full(((squares_y + 2 * BORDER_SQUARES) * PX_PER_SQUARE,
                       (squares_x + 2 * BORDER_SQUARES) * PX_PER_SQUARE), 255, np.uint8)
    for row in range(squares_y):
        for col in range(squares_x):
            if (row + col) % 2 == 0:
                y0, x0 = (row + BORDER_SQUARES) * PX_PER_SQUARE, (col + BORDER_SQUARES) * PX_PER_SQUARE
                texture[y0:y0 + PX_PER_SQUARE, x0:x0 + PX_PER_SQUARE] = 0
    return texture


# Texture pixel (u, v) -> board plane (X, Y) in metres, the first inner corner at the origin.
# Pixel centres are at integer coordinates, so the edge between pixels k-1 and k is at k - 0.5.
_OFFSET = (BORDER_SQUARES + 1) * PX_PER_SQUARE - 0.5
TEXTURE_TO_BOARD = np.array([[SQUARE / PX_PER_SQUARE, 0.0, -_OFFSET * SQUARE / PX_PER_SQUARE],
                             [0.0, SQUARE / PX_PER_SQUARE, -_OFFSET * SQUARE / PX_PER_SQUARE],
                             [0.0, 0.0, 1.0]])


def synthetic_views(count, seed=7):
    """Images of the chessboard from `count` random poses that keep the whole board in view."""
    rng = np.random.default_rng(seed)
    texture = chessboard_texture()
    h_tex, w_tex = texture.shape
    outline = np.array([[0, 0, 1], [w_tex, 0, 1], [w_tex, h_tex, 1], [0, h_tex, 1]], float).T
    centre = np.array([(PATTERN[0] - 1) * SQUARE / 2, (PATTERN[1] - 1) * SQUARE / 2, 0.0])
    # Supersample 2× and average down, so that sampling does not bias the corners.
    to_big = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    views = []
    while len(views) < count:
        rotation, _ = cv2.Rodrigues(np.radians([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-20, 20)]))
        centre_in_camera = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.55, 0.95)])
        translation = centre_in_camera - rotation @ centre
        homography = K_TRUE @ np.column_stack([rotation[:, 0], rotation[:, 1], translation]) @ TEXTURE_TO_BOARD
        corners = homography @ outline
        corners = corners[:2] / corners[2]
        if corners.min() < 10 or (corners[0] > IMAGE_SIZE[0] - 10).any() or (corners[1] > IMAGE_SIZE[1] - 10).any():
            continue
        big = cv2.warpPerspective(texture, to_big @ homography, (2 * IMAGE_SIZE[0], 2 * IMAGE_SIZE[1]),
                                  flags=cv2.INTER_LINEAR, borderValue=128)
        image = cv2.resize(big, IMAGE_SIZE, interpolation=cv2.INTER_AREA)
        noise = rng.normal(0.0, 2.0, image.shape)
        views.append(np.clip(image + noise, 0, 255).astype(np.uint8))
    return views


@pytest.fixture(scope='module')
def views():
    return synthetic_views(14)


def check_intrinsics(calibration_file):
    _, info = load_camera_info(calibration_file)
    assert (info.width, info.height) == IMAGE_SIZE
    fx, fy, cx, cy = info.k[0], info.k[4], info.k[2], info.k[5]
    assert fx == pytest.approx(K_TRUE[0, 0], rel=0.005)
    assert fy == pytest.approx(K_TRUE[1, 1], rel=0.005)
    assert cx == pytest.approx(K_TRUE[0, 2], abs=2.0)
    assert cy == pytest.approx(K_TRUE[1, 2], abs=2.0)
    assert np.abs(info.d[:2]).max() < 0.05, 'the synthetic camera has no distortion'
    return info


def test_calibrates_known_intrinsics_from_an_image_folder(tmp_path, views):
    folder = tmp_path / 'images'
    folder.mkdir()
    for index, image in enumerate(views):
        cv2.imwrite(str(folder / f'view_{index:02d}.png'), image)
    (folder / 'blank.png').write_bytes(cv2.imencode('.png', np.full((480, 640), 200, np.uint8))[1].tobytes())
    output = tmp_path / 'camera.yaml'
    result = subprocess.run(['ros2run', 'realant_bringup', 'calibrate_camera', '--images', str(folder),
                             '--output', str(output), '--camera-name', 'synthetic'],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    rms = float(result.stdout.split('RMS reprojection error: ')[1].split()[0])
    assert rms < 0.3, result.stdout
    assert 'skipped blank.png: no 6×4 chessboard found' in result.stdout + result.stderr
    assert f'from {len(views)} views' in result.stdout
    check_intrinsics(output)
    assert load_camera_info(output)[0] == 'synthetic'


def test_calibrates_from_a_live_source_keeping_only_new_views(tmp_path, views):
    """--device with a video (each view held for three frames, as a hand holds a board still)."""
    video = tmp_path / 'session.avi'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*'FFV1'), 30, IMAGE_SIZE)
    assert writer.isOpened()
    for image in views:
        for _ in range(3):
            writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    output = tmp_path / 'camera.yaml'
    saved = tmp_path / 'kept'
    result = subprocess.run(['ros2run', 'realant_bringup', 'calibrate_camera', '--device', str(video),
                             '--output', str(output), '--views', '8', '--save-images', str(saved)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    kept = sorted(saved.iterdir())
    # Repeated frames of one pose are never kept twice.
    assert 8 <= len(kept) <= len(views), result.stdout + result.stderr
    assert f'from {len(kept)} views' in result.stdout
    assert 'views kept' in result.stderr  # the progress bar
    check_intrinsics(output)


def test_too_few_views_is_a_clear_error(tmp_path, views):
    folder = tmp_path / 'images'
    folder.mkdir()
    for index, image in enumerate(views[:3]):
        cv2.imwrite(str(folder / f'view_{index}.png'), image)
    result = subprocess.run(['ros2run', 'realant_bringup', 'calibrate_camera', '--images', str(folder),
                             '--output', str(tmp_path / 'camera.yaml')], capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert '3 views with a detected chessboard; need at least 6' in result.stderr
    assert not (tmp_path / 'camera.yaml').exists()


def test_view_measures_and_coverage(views):
    corners = find_chessboard(views[0], PATTERN)
    assert corners is not None and corners.shape == (PATTERN[0] * PATTERN[1], 1, 2)
    measures = view_measures(corners, PATTERN, IMAGE_SIZE)
    assert ((0.0 <= measures) & (measures <= 1.0)).all()
    coverage = Coverage()
    assert coverage.is_new(measures)
    coverage.add(measures)
    assert not coverage.is_new(measures + 0.01)
    assert coverage.is_new(measures + np.array([0.3, 0.0, 0.0, 0.0]))
    # A frontal board centred in the image: x, y near 0.5 and no skew.
    frontal = np.array([[[100.0 + 40 * c, 100.0 + 40 * r]] for r in range(PATTERN[1]) for c in range(PATTERN[0])])
    x, y, size, skew = view_measures(frontal, PATTERN, (2 * 100 + 40 * 5, 2 * 100 + 40 * 3))
    assert (x, y, skew) == pytest.approx((0.5, 0.5, 0.0), abs=1e-9)
