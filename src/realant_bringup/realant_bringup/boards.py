"""The ArUco marker boards RealAnt's pose estimation relies on.

Two boards: one glued on the torso plate, one taped on the floor. The floor
board *defines* the `arena` frame. Both are OpenCV GridBoards; this module is
the single description of their geometry, used by the board generator (to
print them), by the simulator (to render them) and by `aruco_pose` (to
estimate poses from them), so the three cannot drift apart.

Board frame convention (used everywhere in this project): origin at the
centre of the marker grid, x to the right of the printed sheet, y towards its
top, z out of the paper (REP 103: right-handed). OpenCV's own GridBoard
coordinates have their origin at the top-left corner with y pointing down the
sheet; `board_object_points` converts.
"""
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class BoardSpec:
    """Geometry of one ArUco GridBoard (lengths in metres)."""

    name: str
    markers_x: int
    markers_y: int
    marker_length: float
    marker_separation: float
    first_id: int
    dictionary: str = 'DICT_ARUCO_ORIGINAL'

    @property
    def ids(self) -> np.ndarray:
        return np.arange(self.first_id, self.first_id + self.markers_x * self.markers_y, dtype=np.int32)

    @property
    def width(self) -> float:
        """Extent of the marker grid along the board's x axis."""
        return self.markers_x * self.marker_length + (self.markers_x - 1) * self.marker_separation

    @property
    def height(self) -> float:
        """Extent of the marker grid along the board's y axis."""
        return self.markers_y * self.marker_length + (self.markers_y - 1) * self.marker_separation

    def aruco_dictionary(self):
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def grid_board(self):
        return cv2.aruco.GridBoard((self.markers_x, self.markers_y), self.marker_length,
                                   self.marker_separation, self.aruco_dictionary(), self.ids)

    def board_object_points(self) -> dict:
        """Marker id -> 4×3 corner positions in the board frame (see module doc).

        Corner order is OpenCV's: top-left, top-right, bottom-right, bottom-left
        as seen on the printed sheet, the order `ArucoDetector` reports them in.
        """
        board = self.grid_board()
        points = {}
        for marker_id, corners in zip(board.getIds().ravel(), board.getObjPoints()):
            corners = np.asarray(corners, dtype=np.float64).reshape(4, 3)
            x = corners[:, 0] - self.width / 2.0
            y = self.height / 2.0 - corners[:, 1]
            points[int(marker_id)] = np.stack([x, y, np.zeros(4)], axis=1)
        return points

    def render(self, pixels_per_metre: float, margin: float) -> np.ndarray:
        """The board as a grey image at an exact scale, with a white margin.

        The image spans (width + 2·margin) × (height + 2·margin) metres, so a
        quad of that size textured with it reproduces the board exactly.
        """
        grid_px = (round(self.width * pixels_per_metre), round(self.height * pixels_per_metre))
        margin_px = round(margin * pixels_per_metre)
        grid = self.grid_board().generateImage(grid_px, marginSize=0, borderBits=1)
        return cv2.copyMakeBorder(grid, margin_px, margin_px, margin_px, margin_px,
                                  cv2.BORDER_CONSTANT, value=255)


# The torso board: 2×2 markers of 3.6 cm on the 11 cm torso plate.
TORSO_BOARD = BoardSpec(name='torso', markers_x=2, markers_y=2, marker_length=0.036,
                        marker_separation=0.008, first_id=305)

# The floor reference board that defines the `arena` frame.
FLOOR_BOARD = BoardSpec(name='floor', markers_x=2, markers_y=2, marker_length=0.08,
                        marker_separation=0.01, first_id=0)

BOARDS = {board.name: board for board in (TORSO_BOARD, FLOOR_BOARD)}
