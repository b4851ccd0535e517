"""Chessboard calibration of the RealAnt camera, written as a camera_info YAML.

    calibrate_camera --images DIR --output camera.yaml
    calibrate_camera --device /dev/video0 --output camera.yaml [--views 20] [--save-images DIR]

Print a chessboard (default: 6×4 *inner* corners, i.e. 7×5 squares of 4 cm;
`--pattern` and `--square` change it), glue it on something flat, and
either photograph it from many poses into a folder or hold it in front of
the live camera. Pose accuracy from `aruco_pose` depends directly on these
intrinsics, so the board must be flat and the square size measured.

Each image goes through cv2.findChessboardCorners, then cornerSubPix to
refine corners to a fraction of a pixel; cv2.calibrateCamera then fits the
pinhole model with plumb_bob distortion (k1, k2, p1, p2; k3 only with
`--k-coefficients 3`, as in ROS's camera_calibration, because k3 tends to
overfit small data sets). The RMS reprojection error is reported: well
under 1 px is a good calibration; the worst views are listed so that blurry
images can be removed.

Live mode needs no GUI. A view is kept only when the board pose differs
enough from every view kept so far, in the four measures ROS's
camera_calibration uses (x and y position in the image, apparent size,
skew), and the terminal shows a progress bar with the coverage of each.
Collection ends when at least `--views` views are kept and every measure is
covered, or at twice `--views` regardless, or on Ctrl-C (then calibrating
with what was collected, if enough). The camera is opened exactly as the
camera node opens it, so use the same width/height/fourcc as its parameters
(a calibration is only valid for one resolution). `--device` also accepts a
video file.
"""
import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from sensor_msgs.msg import CameraInfo
from tqdm import tqdm

from graph_common.camera_info_yaml import save_camera_info
from graph_common.camera_node import CameraError, open_capture

DEFAULT_PATTERN = (6, 4)        # inner corners per row, per column
DEFAULT_SQUARE_M = 0.04
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff')
MIN_VIEWS = 6
# A new live view must differ from every kept view by this much (sum of |Δ| of the four measures).
MIN_VIEW_DISTANCE = 0.2
# Spread of each measure (x, y, size, skew) that counts as full coverage.
COVERAGE_RANGES = (0.7, 0.7, 0.4, 0.5)
COVERAGE_NAMES = ('X', 'Y', 'Size', 'Skew')
COVERAGE_HINTS = ('move the board to the left and right edges', 'move the board to the top and bottom edges',
                  'bring the board closer (fill more of the image)', 'tilt the board more')


@dataclass
class Calibration:
    camera_matrix: np.ndarray        # 3×3
    distortion: np.ndarray           # 5 plumb_bob coefficients
    rms_error_px: float
    per_view_errors_px: np.ndarray
    image_size: tuple                # (width, height)


def chessboard_object_points(pattern_size, square_size) -> np.ndarray:
    """Inner-corner positions on the board plane (z = 0), in metres, in findChessboardCorners' order."""
    cols, rows = pattern_size
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_size
    return grid


def find_chessboard(gray, pattern_size):
    """Sub-pixel inner corners (N×1×2 float32) of the chessboard in a grey image, or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, pattern_size, flags=flags)
    if not found:
        return None
    # Search window of about a third of the smallest square seen, so refinement
    # never jumps to a neighbouring corner on small or far boards.
    cols = pattern_size[0]
    points = corners.reshape(-1, 2)
    spacing = min(np.linalg.norm(np.diff(points[:cols], axis=0), axis=1).min(),
                  np.linalg.norm(points[cols] - points[0]))
    half_window = int(max(2, min(11, spacing / 3)))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
    return cv2.cornerSubPix(gray, corners, (half_window, half_window), (-1, -1), criteria)


def view_measures(corners, pattern_size, image_size) -> np.ndarray:
    """x, y, size, skew of a detected board, each in [0, 1] (the measures of ROS's camera_calibration)."""
    width, height = image_size
    points = corners.reshape(-1, 2).astype(np.float64)
    cols = pattern_size[0]
    up_left, up_right, down_right, down_left = points[0], points[cols - 1], points[-1], points[-cols]
    # Area of the quadrilateral spanned by the outer corners (half the cross product of its diagonals).
    diagonal_a, diagonal_b = down_right - up_left, down_left - up_right
    area = abs(diagonal_a[0] * diagonal_b[1] - diagonal_a[1] * diagonal_b[0]) / 2.0
    border = math.sqrt(area)
    x = min(1.0, max(0.0, (points[:, 0].mean() - border / 2) / (width - border)))
    y = min(1.0, max(0.0, (points[:, 1].mean() - border / 2) / (height - border)))
    size = math.sqrt(area / (width * height))
    # Skew: how far the top-right corner angle is from 90°.
    a, b = up_left - up_right, down_right - up_right
    angle = math.acos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))
    skew = min(1.0, 2.0 * abs(math.pi / 2 - angle))
    return np.array([x, y, size, skew])


class Coverage:
    """Keeps a live view only if it is new enough; tracks how much of each measure's range is covered."""

    def __init__(self):
        self.measures = []

    def is_new(self, measures) -> bool:
        if not self.measures:
            return True
        return min(np.abs(np.asarray(self.measures) - measures).sum(axis=1)) > MIN_VIEW_DISTANCE

    def add(self, measures):
        self.measures.append(np.asarray(measures))

    def progress(self) -> np.ndarray:
        """Fraction (0..1) of the wanted range covered, per measure. Size and skew count from 0:
        small and frontal views are easy, large and tilted ones are what is needed."""
        if not self.measures:
            return np.zeros(4)
        measures = np.asarray(self.measures)
        low = measures.min(axis=0)
        low[2:] = 0.0
        return np.minimum(1.0, (measures.max(axis=0) - low) / np.asarray(COVERAGE_RANGES))

    def describe(self) -> str:
        return ' '.join(f'{name} {100 * p:3.0f}%' for name, p in zip(COVERAGE_NAMES, self.progress()))


def calibrate(image_points, image_size, pattern_size=DEFAULT_PATTERN, square_size=DEFAULT_SQUARE_M,
              radial_coefficients=2) -> Calibration:
    """Fit intrinsics and plumb_bob distortion to the detected corners of several views."""
    if len(image_points) < MIN_VIEWS:
        raise ValueError(f'{len(image_points)} views with a detected chessboard; need at least {MIN_VIEWS}')
    if radial_coefficients not in (2, 3):
        raise ValueError(f'radial_coefficients must be 2 or 3, got {radial_coefficients}')
    object_points = [chessboard_object_points(pattern_size, square_size)] * len(image_points)
    flags = cv2.CALIB_FIX_K3 if radial_coefficients == 2 else 0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    rms, camera_matrix, distortion, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, image_size, None, None, flags=flags, criteria=criteria)
    return Calibration(camera_matrix=camera_matrix, distortion=distortion.ravel()[:5], rms_error_px=float(rms),
                       per_view_errors_px=per_view.ravel(), image_size=tuple(image_size))


def camera_info_from_calibration(calibration: Calibration) -> CameraInfo:
    """A monocular CameraInfo: R = I, P from the new camera matrix of the undistorted image
    (cv2.getOptimalNewCameraMatrix with alpha 0, as ROS's camera_calibration does)."""
    width, height = calibration.image_size
    new_matrix, _ = cv2.getOptimalNewCameraMatrix(calibration.camera_matrix, calibration.distortion,
                                                  (width, height), 0.0)
    projection = np.zeros((3, 4))
    projection[:, :3] = new_matrix
    info = CameraInfo()
    info.width, info.height = int(width), int(height)
    info.distortion_model = 'plumb_bob'
    info.d = [float(v) for v in calibration.distortion]
    info.k = [float(v) for v in calibration.camera_matrix.ravel()]
    info.r = [float(v) for v in np.eye(3).ravel()]
    info.p = [float(v) for v in projection.ravel()]
    return info


def corners_from_folder(folder: Path, pattern_size):
    """(corner sets, image size, names used) from every image in a folder; all images must share one size."""
    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise ValueError(f'no images ({", ".join(IMAGE_SUFFIXES)}) in {folder}')
    image_points, names, image_size = [], [], None
    for path in tqdm(paths, desc='finding chessboards', unit='image'):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            tqdm.write(f'skipped {path.name}: not an image OpenCV can read')
            continue
        size = (gray.shape[1], gray.shape[0])
        if image_size is None:
            image_size = size
        elif size != image_size:
            raise ValueError(f'{path} is {size[0]}×{size[1]} but the other images are '
                             f'{image_size[0]}×{image_size[1]}: a calibration is for one resolution')
        corners = find_chessboard(gray, pattern_size)
        if corners is None:
            tqdm.write(f'skipped {path.name}: no {pattern_size[0]}×{pattern_size[1]} chessboard found')
            continue
        image_points.append(corners)
        names.append(path.name)
    return image_points, image_size, names


def corners_from_camera(capture, pattern_size, views, save_dir=None):
    """Collect views from a live camera (or video) until coverage is good; (corner sets, size, names)."""
    coverage = Coverage()
    image_points, names, image_size = [], [], None
    frames_seen = 0
    progress = tqdm(total=views, desc='views kept', unit='view')
    try:
        while len(image_points) < 2 * views:
            ok, frame = capture.read()
            if not ok:
                tqdm.write('the camera stopped delivering frames; calibrating with the views kept so far')
                break
            frames_seen += 1
            gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            image_size = (gray.shape[1], gray.shape[0])
            corners = find_chessboard(gray, pattern_size)
            if corners is not None:
                measures = view_measures(corners, pattern_size, image_size)
                if coverage.is_new(measures):
                    coverage.add(measures)
                    image_points.append(corners)
                    name = f'view_{len(image_points):03d}.png'
                    names.append(name)
                    if save_dir is not None:
                        cv2.imwrite(str(Path(save_dir) / name), frame)
                    if progress.n < views:
                        progress.update(1)
            progress.set_postfix_str(f'{coverage.describe()} | board {"seen" if corners is not None else "not seen"}'
                                     f' | frame {frames_seen}')
            if len(image_points) >= views and coverage.progress().min() >= 1.0:
                break
    except KeyboardInterrupt:
        tqdm.write('interrupted: calibrating with the views kept so far')
    finally:
        progress.close()
    for name, covered, hint in zip(COVERAGE_NAMES, coverage.progress(), COVERAGE_HINTS):
        if covered < 1.0:
            print(f'warning: {name} coverage is {100 * covered:.0f}% ({hint} next time)')
    return image_points, image_size, names


def parse_pattern(text):
    try:
        cols, rows = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f"pattern '{text}' must look like 6x4 (inner corners per row x per column)")
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"pattern '{text}' needs at least 2x2 inner corners")
    return cols, rows


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='calibrate_camera', description=__doc__.split('\n\n')[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--images', type=Path, help='folder of chessboard images')
    source.add_argument('--device', help='live camera (e.g. /dev/video0) or a video file')
    parser.add_argument('--output', type=Path, required=True, help='camera_info YAML to write')
    parser.add_argument('--pattern', type=parse_pattern, default=DEFAULT_PATTERN,
                        help='inner corners per row x per column (default 6x4)')
    parser.add_argument('--square', type=float, default=DEFAULT_SQUARE_M,
                        help='chessboard square size in metres (default 0.04)')
    parser.add_argument('--camera-name', default='camera', help='camera_name written to the YAML')
    parser.add_argument('--k-coefficients', type=int, choices=(2, 3), default=2,
                        help='radial distortion coefficients to fit (default 2; 3 also fits k3)')
    live = parser.add_argument_group('live camera (--device)')
    live.add_argument('--views', type=int, default=20, help='views to collect (default 20)')
    live.add_argument('--width', type=int, default=1280, help='frame width to request (default 1280)')
    live.add_argument('--height', type=int, default=720, help='frame height to request (default 720)')
    live.add_argument('--fps', type=float, default=30.0, help='frame rate to request (default 30)')
    live.add_argument('--fourcc', default='MJPG', help='V4L2 pixel format (default MJPG)')
    live.add_argument('--save-images', type=Path, help='also save the kept views here (to recalibrate later)')
    args = parser.parse_args(argv)
    if not args.square > 0:
        parser.error(f'--square must be positive, got {args.square:g}')
    if args.views < MIN_VIEWS:
        parser.error(f'--views must be at least {MIN_VIEWS}')
    return args


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.images is not None:
            if not args.images.is_dir():
                raise ValueError(f'--images {args.images} is not a folder')
            image_points, image_size, names = corners_from_folder(args.images, args.pattern)
        else:
            capture = open_capture(args.device, args.width, args.height, args.fps, args.fourcc)
            if args.save_images is not None:
                args.save_images.mkdir(parents=True, exist_ok=True)
            print(f'hold the {args.pattern[0]}x{args.pattern[1]} chessboard in front of {args.device}; '
                  f'move and tilt it through the whole image (Ctrl-C to stop early)')
            try:
                image_points, image_size, names = corners_from_camera(capture, args.pattern, args.views,
                                                                      args.save_images)
            finally:
                capture.release()
        print(f'calibrating from {len(image_points)} views ...')
        calibration = calibrate(image_points, image_size, args.pattern, args.square, args.k_coefficients)
    except (ValueError, CameraError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 1

    k = calibration.camera_matrix
    print(f'RMS reprojection error: {calibration.rms_error_px:.3f} px over {len(image_points)} views '
          f'({calibration.image_size[0]}×{calibration.image_size[1]})')
    print(f'fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f}  '
          f'distortion {np.array2string(calibration.distortion, precision=4)}')
    worst = np.argsort(calibration.per_view_errors_px)[::-1][:3]
    print('worst views: ' + ', '.join(f'{names[i]} {calibration.per_view_errors_px[i]:.3f} px' for i in worst))
    if calibration.rms_error_px > 1.0:
        print('warning: RMS error above 1 px: check the board is flat, the images sharp, --square and --pattern')
    args.output.parent.mkdir(parents=True, exist_ok=True)
    save_camera_info(args.output, camera_info_from_calibration(calibration), args.camera_name)
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
