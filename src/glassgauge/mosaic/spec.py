"""The mosaic description: which captures tile a panel and where the stage put each.

A panel larger than one view is measured in tiles: between captures a stage
moves the panel (or the camera) by a known displacement. The description is a
small JSON file beside the tile captures::

    {
      "format": "glassgauge-mosaic",
      "version": 1,
      "moves": "object",
      "stage_axes_camera": [[1, 0, 0], [0, 1, 0]],
      "grid_mm": 2.0,
      "tiles": [
        {"capture": "tile_r0_c0", "offset_mm": [0.0, 0.0]},
        {"capture": "tile_r0_c1", "offset_mm": [600.0, 0.0]}
      ]
    }

``offset_mm`` is the stage reading of each tile along the two stage axes,
whose directions in the camera frame are ``stage_axes_camera`` (unit vectors
from a one-off station calibration; camera x and y by default). ``moves``
says whether the stage carries the panel (``"object"``) or the camera
(``"camera"``). Capture paths are relative to the description's folder.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError

__all__ = [
    "MOSAIC_FILE",
    "MOSAIC_FORMAT",
    "MosaicSpec",
    "MosaicTile",
    "Moves",
    "find_mosaic",
    "load_mosaic",
    "tile_grid_offsets",
    "write_mosaic_spec",
]

MOSAIC_FORMAT = "glassgauge-mosaic"
Moves = Literal["object", "camera"]
_MOVES: tuple[Moves, ...] = ("object", "camera")
#: Largest plausible stage travel, mm (a 10 m panel).
_MAX_TRAVEL_MM = 10_000.0


def _err(where: str, field_name: str, expected: str, got: object) -> GlassgaugeError:
    return GlassgaugeError(f"{where}: {field_name}: expected {expected}, got {got!r}")


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class MosaicTile:
    """One tile: a capture directory and the stage reading when it was taken.

    Parameters
    ----------
    capture : Path
        Capture-set directory (``docs/capture-format.md``).
    offset_mm : 2 floats
        Stage reading along the two stage axes, mm.
    """

    capture: Path
    offset_mm: tuple[float, float]

    def __post_init__(self) -> None:
        offset = tuple(self.offset_mm)
        if len(offset) != 2 or not all(_finite(v) for v in offset):
            raise _err("MosaicTile", "offset_mm", "2 finite numbers (mm)", self.offset_mm)
        if max(abs(float(v)) for v in offset) > _MAX_TRAVEL_MM:
            raise _err("MosaicTile", "offset_mm", f"a stage reading within +-{_MAX_TRAVEL_MM:g} mm", offset)
        object.__setattr__(self, "offset_mm", (float(offset[0]), float(offset[1])))
        object.__setattr__(self, "capture", Path(self.capture))


def _unit_axes(axes: object) -> NDArray[np.float64]:
    arr = np.asarray(axes, dtype=np.float64) if isinstance(axes, list | tuple | np.ndarray) else None
    if arr is None or arr.shape != (2, 3) or not np.all(np.isfinite(arr)):
        raise _err("MosaicSpec", "stage_axes_camera", "two 3-vectors [[x, y, z], [x, y, z]]", axes)
    norms = np.linalg.norm(arr, axis=1)
    if np.any(norms < 1e-9):
        raise _err("MosaicSpec", "stage_axes_camera", "non-zero vectors", axes)
    unit = arr / norms[:, None]
    # Two stage axes closer than 30 degrees to parallel cannot span a panel.
    if abs(float(unit[0] @ unit[1])) > math.cos(math.radians(30.0)):
        raise _err("MosaicSpec", "stage_axes_camera", "two axes at least 30 degrees apart", axes)
    return unit


@dataclass(frozen=True)
class MosaicSpec:
    """A panel measured in several tiles.

    Parameters
    ----------
    tiles : sequence of MosaicTile
        At least 2 tiles.
    moves : {"object", "camera"}
        What the stage carries.
    stage_axes_camera : array_like, shape (2, 3)
        Directions of the stage axes in the camera frame (normalised here).
    grid_mm : float
        Sample spacing of the stitched panel map, mm (about the pixel
        footprint on the panel: 1.8 mm for a Kinect v2 at 650 mm).
    name : str
        Panel name for the report.
    """

    tiles: tuple[MosaicTile, ...]
    moves: Moves = "object"
    stage_axes_camera: NDArray[np.float64] = field(
        default_factory=lambda: np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    )
    grid_mm: float = 2.0
    name: str = "panel"

    def __post_init__(self) -> None:
        tiles = tuple(self.tiles)
        if len(tiles) < 2 or not all(isinstance(t, MosaicTile) for t in tiles):
            raise _err("MosaicSpec", "tiles", "at least 2 tiles", len(tiles))
        object.__setattr__(self, "tiles", tiles)
        if self.moves not in _MOVES:
            raise _err("MosaicSpec", "moves", f"one of {list(_MOVES)}", self.moves)
        object.__setattr__(self, "stage_axes_camera", _unit_axes(self.stage_axes_camera))
        if not _finite(self.grid_mm) or not 0.1 <= float(self.grid_mm) <= 50.0:
            raise _err("MosaicSpec", "grid_mm", "a spacing in [0.1, 50] mm", self.grid_mm)

    def displacement_mm(self, tile: MosaicTile) -> NDArray[np.float64]:
        """Camera-frame displacement ``d`` of the panel relative to the stage origin.

        ``d = s_1 a_1 + s_2 a_2`` for the stage reading ``s`` and the stage axes
        ``a``; when the stage carries the camera the panel moves by ``-d``.
        """
        d = tile.offset_mm[0] * self.stage_axes_camera[0] + tile.offset_mm[1] * self.stage_axes_camera[1]
        return d if self.moves == "object" else -d

    def to_dict(self, root: Path | None = None) -> dict[str, object]:
        """Plain-JSON form; capture paths relative to ``root`` when given."""

        def rel(p: Path) -> str:
            if root is not None:
                try:
                    return p.relative_to(root).as_posix()
                except ValueError:
                    pass
            return p.as_posix()

        return {
            "format": MOSAIC_FORMAT,
            "version": 1,
            "name": self.name,
            "moves": self.moves,
            "stage_axes_camera": self.stage_axes_camera.tolist(),
            "grid_mm": self.grid_mm,
            "tiles": [{"capture": rel(t.capture), "offset_mm": list(t.offset_mm)} for t in self.tiles],
        }


def _parse_tiles(raw: object, where: str, root: Path) -> list[MosaicTile]:
    if not isinstance(raw, list):
        raise _err(where, "tiles", "a list of {capture, offset_mm}", raw)
    tiles = []
    for i, item in enumerate(raw):
        if not isinstance(item, dict) or set(item) != {"capture", "offset_mm"}:
            raise _err(where, f"tiles[{i}]", "an object with exactly 'capture' and 'offset_mm'", item)
        rel = item["capture"]
        if not isinstance(rel, str) or not rel or Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise _err(where, f"tiles[{i}].capture", "a relative path inside the mosaic's folder", rel)
        offset = item["offset_mm"]
        if not isinstance(offset, list):
            raise _err(where, f"tiles[{i}].offset_mm", "a list of 2 numbers", offset)
        try:
            tiles.append(MosaicTile(root / rel, tuple(offset)))
        except GlassgaugeError as exc:
            raise GlassgaugeError(f"{where}: tiles[{i}]: {exc}") from exc
    return tiles


#: File name of the description inside a session folder.
MOSAIC_FILE = "mosaic.json"


def find_mosaic(path: str | os.PathLike[str]) -> Path | None:
    """The mosaic description that ``path`` names, or None when it names a capture.

    A file other than a capture manifest is taken as a description
    (:func:`load_mosaic` checks it); a
    folder holding ``mosaic.json`` and no capture manifest (``manifest.json``)
    is a session and its ``mosaic.json`` is returned.
    """
    target = Path(path)
    if target.is_file() and target.name != "manifest.json":
        return target
    if target.is_dir() and (target / MOSAIC_FILE).is_file() and not (target / "manifest.json").exists():
        return target / MOSAIC_FILE
    return None


def load_mosaic(path: str | Path) -> MosaicSpec:
    """Read and check a mosaic description (module docstring for the format).

    Raises
    ------
    GlassgaugeError
        Naming the file and the field, for unreadable JSON, a wrong format tag
        or version, unknown keys, and implausible values.
    """
    file = Path(path)
    where = str(file)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise GlassgaugeError(f"{where}: cannot read the mosaic description: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GlassgaugeError(f"{where}: not valid JSON: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != MOSAIC_FORMAT:
        raise _err(where, "format", repr(MOSAIC_FORMAT), data.get("format") if isinstance(data, dict) else data)
    if data.get("version") != 1:
        raise _err(where, "version", "1", data.get("version"))
    known = {"format", "version", "name", "moves", "stage_axes_camera", "grid_mm", "tiles"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise _err(where, "keys", f"only {sorted(known)}", unknown)
    tiles = _parse_tiles(data.get("tiles"), where, file.parent)
    kwargs: dict[str, Any] = {}
    for key in ("moves", "stage_axes_camera", "grid_mm", "name"):
        if key in data:
            kwargs[key] = data[key]
    try:
        return MosaicSpec(tuple(tiles), **kwargs)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"{where}: {exc}") from exc


def write_mosaic_spec(spec: MosaicSpec, path: str | Path, tiles_root: Path | None = None) -> Path:
    """Write a mosaic description as JSON (capture paths relative to its folder)."""
    file = Path(path)
    root = file.parent if tiles_root is None else tiles_root
    tmp = file.with_name(f".{file.name}.tmp")
    tmp.write_text(json.dumps(spec.to_dict(root), indent=2) + "\n", encoding="utf-8")
    tmp.replace(file)
    return file


def tile_grid_offsets(rows: int, cols: int, step_mm: Sequence[float]) -> list[tuple[float, float]]:
    """Stage readings of a ``rows x cols`` raster centred on the stage origin, mm."""
    if rows < 1 or cols < 1 or rows * cols < 2:
        raise GlassgaugeError(f"tile grid: expected at least 2 tiles, got {rows} x {cols}")
    sx, sy = float(step_mm[0]), float(step_mm[1])
    return [
        ((c - (cols - 1) / 2) * sx, (r - (rows - 1) / 2) * sy) for r in range(rows) for c in range(cols)
    ]
