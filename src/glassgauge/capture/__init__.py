"""Capture sets: what a measurement session recorded, in memory and on disk.

A capture set holds, for every board position, two conditions (the reference
board alone and the board seen through the object), each with a stack of
depth frames and one IR image per board pattern, plus the sensor description,
the material and the board's pattern specification. A simulator adds exact
ground truth. The on-disk format v1 (a directory with ``manifest.json`` and
lossless TIFF/PNG images) is specified in ``docs/capture-format.md``;
:func:`read_capture` and :func:`write_capture` implement it.

Depth is kept as the sensor wrote it: float32 millimetres, z-depth by default
(``SensorInfo.depth_convention``), with 0 (or any non-positive or non-finite
value) meaning invalid. :func:`depth_to_path_mm` turns it into the one-way
path length ``D`` the reconstruction needs, with NaN where invalid.

One job per module:

- :mod:`~glassgauge.capture.model`: :class:`SensorInfo`, :class:`Material`,
  :class:`Condition`, :class:`BoardPosition`, :class:`CaptureSet` and their checks;
  :mod:`~glassgauge.capture.truth`: :class:`GroundTruth`;
- :mod:`~glassgauge.capture.depth`: :func:`depth_to_path_mm` and the checks of a
  capture's depth (:func:`check_capture_depth`, :func:`swapped_conditions_hint`);
- :mod:`~glassgauge.capture.read`: :func:`read_capture`, on the checked file
  readers of ``capture._files``;
- :mod:`~glassgauge.capture.write`: :func:`write_capture`, atomic.
"""

from glassgauge.capture._checks import NOMINAL_RANGE_MM
from glassgauge.capture._files import FORMAT_NAME, FORMAT_VERSION, MANIFEST_NAME, READ_VERSIONS
from glassgauge.capture.depth import check_capture_depth, depth_to_path_mm, swapped_conditions_hint
from glassgauge.capture.model import INDEX_RANGE, BoardPosition, CaptureSet, Condition, Material, SensorInfo
from glassgauge.capture.read import DEFAULT_MAX_PIXELS, read_capture
from glassgauge.capture.truth import GroundTruth
from glassgauge.capture.write import write_capture

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "INDEX_RANGE",
    "MANIFEST_NAME",
    "NOMINAL_RANGE_MM",
    "READ_VERSIONS",
    "BoardPosition",
    "CaptureSet",
    "Condition",
    "GroundTruth",
    "Material",
    "SensorInfo",
    "check_capture_depth",
    "depth_to_path_mm",
    "read_capture",
    "swapped_conditions_hint",
    "write_capture",
]
