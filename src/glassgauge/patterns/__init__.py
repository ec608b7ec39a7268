"""Reference-board patterns: specification, generation, decoding, calibration.

- :func:`board_reflectance` defines what the board shows (:mod:`.render`);
- :func:`render_pattern` and :func:`write_pattern_files` make images and a
  printable sheet of it (:mod:`.files`);
- :func:`decode_board` turns an IR stack into board coordinates per pixel
  (:mod:`.decode`);
- :func:`calibrate_board` finds a board position's plane and in-plane frame
  from its reference capture, and :func:`board_points` maps decoded
  coordinates to camera-frame points B1, B2 (:mod:`.board`).
"""

from glassgauge.patterns.board import (
    BoardCalibration,
    board_points,
    calibrate_board,
    fit_plane_robust,
)
from glassgauge.patterns.decode import BoardDecode, DecodeParams, IRLevels, decode_board, ir_levels
from glassgauge.patterns.files import write_pattern_files
from glassgauge.patterns.gray import binary_to_gray, boundary_bit, gray_bit, gray_to_binary
from glassgauge.patterns.render import (
    OUTSIDE_VALUE,
    PatternName,
    board_reflectance,
    parse_pattern_name,
    render_pattern,
)
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = [
    "OUTSIDE_VALUE",
    "BoardCalibration",
    "BoardDecode",
    "BoardPatternSpec",
    "DecodeParams",
    "IRLevels",
    "PatternName",
    "binary_to_gray",
    "board_points",
    "board_reflectance",
    "boundary_bit",
    "calibrate_board",
    "decode_board",
    "fit_plane_robust",
    "gray_bit",
    "gray_to_binary",
    "ir_levels",
    "parse_pattern_name",
    "render_pattern",
    "write_pattern_files",
]
