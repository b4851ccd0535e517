"""make_boards: the printed sheets re-detect as the right boards, at the right physical size."""
import subprocess

import cv2
import numpy as np
import pikepdf
import pytest
from PIL import Image

from realant_bringup.boards import BOARDS

DPI = 200.0
PIXELS_PER_METRE = DPI / 0.0254


@pytest.fixture(scope='module')
def sheets(tmp_path_factory):
    """Run the command as a user does, once for all tests in this module."""
    out = tmp_path_factory.mktemp('boards')
    result = subprocess.run(['ros2run', 'realant_bringup', 'make_boards', '--output-dir', str(out),
                             '--dpi', str(DPI), '--format', 'both', '--board', 'all'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return out


def detect(board, gray):
    detector = cv2.aruco.ArucoDetector(board.aruco_dictionary(), cv2.aruco.DetectorParameters())
    corners, ids, _ = detector.detectMarkers(gray)
    assert ids is not None, f'no markers detected on the {board.name} sheet'
    return {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


@pytest.mark.parametrize('name', sorted(BOARDS))
def test_png_redetects_with_right_ids_and_size(sheets, name):
    board = BOARDS[name]
    image = Image.open(sheets / f'{name}_board.png')
    # pHYs stores whole pixels per metre, hence the small tolerance.
    assert image.info['dpi'] == pytest.approx((DPI, DPI), abs=0.01)
    gray = np.asarray(image.convert('L'))
    markers = detect(board, gray)
    assert sorted(markers) == board.ids.tolist()

    expected_side_px = board.marker_length * PIXELS_PER_METRE
    for marker_id, corners in markers.items():
        sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
        # Detected corners sit on the outer edge of the black border, within a pixel.
        assert sides == pytest.approx(np.full(4, expected_side_px), abs=1.5), (marker_id, sides)

    # Marker pitch (length + separation) along x and y, from the detected centres.
    centres = {i: c.mean(axis=0) for i, c in markers.items()}
    pitch_px = (board.marker_length + board.marker_separation) * PIXELS_PER_METRE
    first = board.ids[0]
    right = board.ids[1]
    below = board.ids[board.markers_x]
    assert centres[right] - centres[first] == pytest.approx([pitch_px, 0.0], abs=1.5)
    assert centres[below] - centres[first] == pytest.approx([0.0, pitch_px], abs=1.5)


@pytest.mark.parametrize('name', sorted(BOARDS))
def test_pdf_page_is_the_sheet_at_true_size(sheets, name):
    png = Image.open(sheets / f'{name}_board.png')
    pdf = pikepdf.open(sheets / f'{name}_board.pdf')
    assert len(pdf.pages) == 1
    page = pdf.pages[0]
    x0, y0, x1, y1 = (float(v) for v in page.MediaBox)
    points_per_pixel = 72.0 / DPI
    assert (x1 - x0, y1 - y0) == pytest.approx((png.width * points_per_pixel, png.height * points_per_pixel),
                                               abs=0.01)
    # The embedded image is the PNG, pixel for pixel (lossless, no resampling).
    (image_name, raw_image), = page.get_images().items()
    embedded = np.asarray(pikepdf.PdfImage(raw_image).as_pil_image().convert('L'))
    np.testing.assert_array_equal(embedded, np.asarray(png.convert('L')))


def test_label_names_board_dictionary_ids_and_sizes(sheets):
    """The label text says what a user checks with a ruler, and it is drawn under the board."""
    from realant_bringup.make_boards import label_lines

    board = BOARDS['torso']
    text = ' '.join(label_lines(board, DPI, scale_bar_cm=8))
    for expected in ('DICT_ARUCO_ORIGINAL', '305, 306, 307, 308', 'marker 36.0 mm', 'gap 8.0 mm',
                     'bar is 80 mm', '200 dpi'):
        assert expected in text
    gray = np.asarray(Image.open(sheets / 'torso_board.png').convert('L'))
    markers = detect(board, gray)
    lowest_marker_row = int(max(c[:, 1].max() for c in markers.values()))
    below_cut_line = gray[lowest_marker_row + int(0.012 * PIXELS_PER_METRE):]
    assert (below_cut_line < 128).sum() > 1000


def test_single_board_single_format(tmp_path):
    result = subprocess.run(['ros2run', 'realant_bringup', 'make_boards', '--output-dir', str(tmp_path),
                             '--format', 'png', '--board', 'floor', '--dpi', '100'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['floor_board.png']
    image = Image.open(tmp_path / 'floor_board.png')
    markers = detect(BOARDS['floor'], np.asarray(image.convert('L')))
    assert sorted(markers) == BOARDS['floor'].ids.tolist()


def test_rejects_nonpositive_dpi(tmp_path):
    result = subprocess.run(['ros2run', 'realant_bringup', 'make_boards', '--output-dir', str(tmp_path),
                             '--dpi', '0'], capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert '--dpi' in result.stderr
