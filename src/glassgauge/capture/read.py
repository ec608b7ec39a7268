"""Reading a capture set from disk (format v1 and v2, ``docs/capture-format.md``).

:func:`read_capture` checks the manifest field by field, in the order that
decides how to read the rest (version, top-level keys, sensor, material,
board, positions, reading budget), then loads and checks every image. Any
failure is a :class:`~glassgauge.errors.CaptureFormatError` naming the file,
the field and what was expected; nothing is returned half-read.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from glassgauge import validation as check
from glassgauge.camera import Intrinsics
from glassgauge.capture._checks import NAME_RE, check_nominal
from glassgauge.capture._files import (
    FORMAT_NAME,
    MANIFEST_NAME,
    MAX_COUNT,
    READ_VERSIONS,
    Store,
    bad,
    check_keys,
    in_file,
    load_manifest,
    max_file_bytes,
    read_png,
    read_stack,
    read_tiff,
)
from glassgauge.capture.model import BoardPosition, CaptureSet, Condition, Material, SensorInfo
from glassgauge.capture.truth import GroundTruth
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.validation import ParameterError

__all__ = ["DEFAULT_MAX_PIXELS", "read_capture"]

#: Default reading budget of :func:`read_capture`: image values in the whole capture
#: (depth frames, IR and amplitude images and ground-truth planes together). A full
#: simulated Kinect v2 session (2 positions, 30 frames, 38 patterns, ground truth) declares
#: 67 M. Measured peak RSS of ``glassgauge measure`` on plate30: 393 MB at 4.2 M values
#: (``--downsample 4``), 499 MB at 16.7 M (``--downsample 2``), 907 MB at 66.9 M (full
#: size), about 8.5 bytes per value above 357 MB: some 1.05 GB at this budget, under 2 GB.
DEFAULT_MAX_PIXELS = 80_000_000

_TOP_REQUIRED = ("format", "version", "sensor", "board", "pattern_names", "positions")
_TOP_OPTIONAL = ("material", "ground_truth", "metadata", "created_by", "checksums")
_SENSOR_KEYS = (
    "name",
    "intrinsics",
    "depth_convention",
    "depth_unit",
    "depth_scale_mm",
    "emitter_baseline_mm",
    "baseline_corrected",
    "valid_range_mm",
)
_CRC_RE = re.compile(r"^crc32:[0-9a-f]{8}$")


def _parse_version(data: Mapping[str, object], manifest: Path) -> int:
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version not in READ_VERSIONS:
        raise bad(
            manifest,
            "version",
            f"expected one of {list(READ_VERSIONS)} (the versions this reader knows), got {version!r}",
        )
    return version


def _parse_checksums(data: object, manifest: Path) -> dict[str, str]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise bad(manifest, "checksums", "expected a JSON object of file -> 'crc32:<8 hex digits>'")
    for key, value in data.items():
        if not isinstance(value, str) or not _CRC_RE.match(value):
            raise bad(manifest, f"checksums.{key}", f"expected 'crc32:<8 hex digits>', got {value!r}")
    return dict(data)


def _parse_intrinsics(data: object, manifest: Path) -> Intrinsics:
    if not isinstance(data, dict):
        raise bad(manifest, "sensor.intrinsics", "expected a JSON object (width, height, fx, fy, cx, cy, k1..k3)")
    required, optional = ("width", "height", "fx", "fy", "cx", "cy"), ("k1", "k2", "p1", "p2", "k3")
    check_keys(data, required, optional, manifest, "sensor.intrinsics")
    with in_file(manifest):
        for key in ("cx", "cy", *optional):
            if key in data:
                check.finite_number(data[key], f"sensor.intrinsics.{key}")
        for key in ("fx", "fy"):
            check.positive_number(data[key], f"sensor.intrinsics.{key}", expected="a finite positive focal length")
        for key in ("width", "height"):
            check.integer_in_range(data[key], f"sensor.intrinsics.{key}", 1, 1 << 15, numpy=False)
    try:
        return Intrinsics.from_dict(data)
    except GlassgaugeError as exc:
        raise bad(manifest, "sensor.intrinsics", str(exc)) from exc


def _parse_sensor(data: object, manifest: Path) -> SensorInfo:
    d = check_keys(data, _SENSOR_KEYS, ("wavelength_nm", "ir_saturation"), manifest, "sensor")
    intrinsics = _parse_intrinsics(d["intrinsics"], manifest)
    if d["depth_unit"] != "mm":
        raise bad(manifest, "sensor.depth_unit", f'expected "mm", got {d["depth_unit"]!r}')
    with in_file(manifest):
        return SensorInfo.from_dict(d, intrinsics)


def _parse_material(data: object, manifest: Path) -> Material:
    d = check_keys({} if data is None else data, (), ("n", "n_group", "name"), manifest, "material")
    with in_file(manifest):
        return Material.from_dict(d)


def _parse_board(data: object, names: object, manifest: Path) -> BoardPatternSpec:
    d = check_keys(data, tuple(BoardPatternSpec.__dataclass_fields__), (), manifest, "board")
    for key in ("inverse", "white_black"):
        if not isinstance(d[key], bool):
            raise bad(manifest, f"board.{key}", f"expected true or false, got {d[key]!r}")
    # Bounded before building the spec, whose pattern list grows with these counts.
    for key in ("phase_steps", "phase_period_stripes"):
        value = d[key]
        if isinstance(value, int) and not isinstance(value, bool) and value > MAX_COUNT:
            raise bad(manifest, f"board.{key}", f"expected at most {MAX_COUNT}, got {value!r}")
    try:
        board = BoardPatternSpec.from_dict(d)
    except GlassgaugeError as exc:
        raise bad(manifest, "board", str(exc)) from exc
    if names != list(board.pattern_names()):
        raise bad(
            manifest,
            "pattern_names",
            f"expected the board's pattern order {list(board.pattern_names())}, got {names!r}",
        )
    return board


def _frame_count(spec: object, manifest: Path, field: str) -> int:
    """The ``frames`` of a depth stack entry: 1 to :data:`MAX_COUNT`."""
    frames = spec.get("frames") if isinstance(spec, dict) else None
    with in_file(manifest):
        return check.integer_in_range(
            frames, field, 1, MAX_COUNT, numpy=False, expected="a positive integer frame count"
        )


def _parse_condition(
    store: Store, data: object, field: str, sensor: SensorInfo, n_patterns: int, version: int = 1
) -> Condition:
    manifest = store.manifest
    optional = ("amplitude", "depth_dark") if version >= 2 else ("amplitude",)
    d = check_keys(data, ("depth", "ir"), optional, manifest, field)
    hw, scale = sensor.shape, sensor.depth_scale_mm
    frames = _frame_count(d["depth"], manifest, f"{field}.depth.frames")
    # Depth may hold NaN or inf (invalid pixels); IR and amplitude may not.
    depth = read_stack(store, d["depth"], f"{field}.depth", frames, hw, scale, finite=False)
    ir = read_stack(store, d["ir"], f"{field}.ir", n_patterns, hw, 1.0, finite=True)
    amp = None
    if d.get("amplitude") is not None:
        amp = read_stack(store, d["amplitude"], f"{field}.amplitude", n_patterns, hw, 1.0, finite=True)
    dark = None
    if d.get("depth_dark") is not None:
        n_dark = _frame_count(d["depth_dark"], manifest, f"{field}.depth_dark.frames")
        dark = read_stack(store, d["depth_dark"], f"{field}.depth_dark", n_dark, hw, scale, finite=False)
    with in_file(manifest, f"{field}."):
        return Condition(depth_mm=depth, ir=ir, amplitude=amp, depth_dark_mm=dark)


def _ground_truth_masks(store: Store, data: object, hw: tuple[int, int]) -> dict[str, NDArray[np.bool_]]:
    manifest = store.manifest
    if not isinstance(data, dict):
        raise bad(manifest, "ground_truth.masks", "expected a JSON object of name -> PNG file")
    masks: dict[str, NDArray[np.bool_]] = {}
    for key, rel in data.items():
        field = f"ground_truth.masks.{key}"
        if not NAME_RE.match(key):
            raise bad(manifest, field, "expected a mask name of letters, digits or '_.-'")
        path, raw = store.load(rel, field, max_file_bytes(hw[0] * (hw[1] + 1), 1))
        img = np.asarray(read_png(path, raw, field, hw, 8), dtype=np.uint8)
        if not np.isin(img, (0, 1, 255)).all():
            raise bad(path, field, "expected mask values 0 (false) and 255 (true)")
        masks[key] = img > 0
    return masks


def _parse_ground_truth(store: Store, data: object, hw: tuple[int, int], n_positions: int) -> GroundTruth:
    manifest = store.manifest
    names = tuple(name for name, _ in GroundTruth.ARRAYS)
    d = check_keys(data, names, ("masks", "extra"), manifest, "ground_truth")
    shapes = {
        "front_mm": (*hw, 3),
        "back_mm": (*hw, 3),
        "front_normal": (*hw, 3),
        "back_normal": (*hw, 3),
        "thickness_mm": hw,
        "board_points_mm": (n_positions, *hw, 3),
        "path_mm": (n_positions, *hw),
    }
    arrays: dict[str, NDArray[np.float64]] = {}
    for name in names:
        field, shape = f"ground_truth.{name}", shapes[name]
        path, raw = store.load(d[name], field, max_file_bytes(math.prod(shape), 8, shape[0]))
        arrays[name] = np.asarray(read_tiff(path, raw, field, shape, (np.float64, np.float32)), dtype=np.float64)
    masks = _ground_truth_masks(store, d.get("masks", {}), hw)
    extra = d.get("extra", {})
    if not isinstance(extra, dict):
        raise bad(manifest, "ground_truth.extra", f"expected a JSON object, got {type(extra).__name__}")
    with in_file(manifest):
        return GroundTruth(**arrays, masks=masks, extra=extra)


def _positions_list(data: object, manifest: Path) -> list[object]:
    if not isinstance(data, list) or len(data) < 2:
        got = len(data) if isinstance(data, list) else type(data).__name__
        raise bad(manifest, "positions", f"expected a list of at least 2 board positions, got {got}")
    return data


def _parse_metadata(data: object, manifest: Path) -> dict[str, object]:
    metadata = {} if data is None else data
    if not isinstance(metadata, dict):
        raise bad(manifest, "metadata", f"expected a JSON object, got {type(metadata).__name__}")
    with in_file(manifest):
        check_nominal(metadata)
    return metadata


def _declared_pixels(data: Mapping[str, object], hw: tuple[int, int], n_patterns: int) -> tuple[int, str]:
    """Image values the manifest declares (before any image is read), and how they add up.

    Malformed entries count as nothing here; the full parse rejects them later.
    """
    per_image = hw[0] * hw[1]
    images = 0
    positions = data.get("positions")
    positions = positions if isinstance(positions, list) else []
    for pos in positions:
        for cond in ("reference", "object"):
            entry = pos.get(cond) if isinstance(pos, dict) else None
            if not isinstance(entry, dict):
                continue
            depth = entry.get("depth")
            frames = depth.get("frames") if isinstance(depth, dict) else None
            if isinstance(frames, int) and not isinstance(frames, bool) and 0 < frames <= MAX_COUNT:
                images += frames
            images += n_patterns * (2 if entry.get("amplitude") is not None else 1)
    gt_images = 0
    gt = data.get("ground_truth")
    if isinstance(gt, dict):
        masks = gt.get("masks")
        # 4 vector maps of 3, thickness, 3 + 1 per position, and the masks.
        gt_images = 13 + 4 * len(positions) + (len(masks) if isinstance(masks, dict) else 0)
    total = (images + gt_images) * per_image
    how = f"{images} images and {gt_images} ground-truth planes of {hw[1]} x {hw[0]} px"
    return total, how


def _check_budget(
    data: Mapping[str, object], board: BoardPatternSpec, sensor: SensorInfo, max_pixels: float, manifest: Path
) -> None:
    total, how = _declared_pixels(data, sensor.shape, board.n_patterns)
    if total > max_pixels:
        raise bad(
            manifest,
            "positions",
            f"expected at most {max_pixels / 1e6:.0f} megapixels of images (the reading budget), "
            f"the manifest declares {total / 1e6:.0f} ({how}); raise --max-megapixels "
            "(or max_pixels) if this capture is genuine",
        )


def _parse_positions(
    store: Store, data: list[object], sensor: SensorInfo, n_patterns: int, version: int
) -> list[BoardPosition]:
    manifest = store.manifest
    positions: list[BoardPosition] = []
    for i, pos in enumerate(data):
        field = f"positions[{i}]"
        p = check_keys(pos, ("name", "stage_mm", "reference", "object"), (), manifest, field)
        name = p["name"]
        if not isinstance(name, str) or not NAME_RE.match(name) or name == "ground_truth":
            raise bad(manifest, f"{field}.name", f"expected a name of letters, digits or '_.-', got {name!r}")
        if any(q.name.lower() == name.lower() for q in positions):
            raise bad(manifest, f"{field}.name", f"expected unique position names, {name!r} repeats")
        stage = p["stage_mm"]
        with in_file(manifest):
            stage_mm = None if stage is None else check.finite_number(
                stage, f"{field}.stage_mm", expected="a finite number or null"
            )
        ref, obj = (
            _parse_condition(store, p[c], f"{field}.{c}", sensor, n_patterns, version) for c in ("reference", "object")
        )
        try:
            positions.append(BoardPosition(name, stage_mm, ref, obj))
        except ParameterError as exc:
            raise bad(manifest, f"{field}.{exc.field.rpartition('.')[2]}", exc.expected) from exc
    return positions


def read_capture(
    path: str | os.PathLike[str],
    *,
    verify_checksums: bool = True,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
) -> CaptureSet:
    """Read and fully validate a capture set (format v1).

    Parameters
    ----------
    path : str or PathLike
        The capture directory (holding ``manifest.json``).
    verify_checksums : bool
        Check every file listed in the manifest's ``checksums`` against its
        CRC-32 (about a third of the read time of a full-size set). The
        entries are validated either way.
    max_pixels : int or None
        Reading budget: the capture is refused, before any image is read,
        when the images its manifest declares hold more pixel values than
        this (:data:`DEFAULT_MAX_PIXELS`; None: no budget). Every file is also
        refused unread when it is larger than its declared shape could need,
        and every image's header (PNG IHDR, TIFF series) is checked before it
        is decoded, so memory stays bounded by the budget.

    Returns
    -------
    CaptureSet
        Every image loaded into memory: depth as float32 mm (uint16 files
        times ``sensor.depth_scale_mm``), IR and amplitude as float32, ground
        truth as float64.

    Raises
    ------
    CaptureFormatError
        For anything missing or wrong, naming the file, the field and what was
        expected; no other exception escapes for bad content, and nothing is
        returned half-read.
    GlassgaugeError
        ``max_pixels`` is neither None nor a positive number.
    """
    budget = None if max_pixels is None else check.positive_number(max_pixels, "max_pixels", allow_inf=True)
    root = Path(path)
    data = load_manifest(root)
    manifest = root / MANIFEST_NAME
    # The version decides how to read everything else, so it is checked first.
    version = _parse_version(data, manifest)
    check_keys(data, _TOP_REQUIRED, _TOP_OPTIONAL, manifest, "")
    if data["format"] != FORMAT_NAME:
        raise bad(manifest, "format", f"expected {FORMAT_NAME!r}, got {data['format']!r}")
    checksums = _parse_checksums(data.get("checksums"), manifest)
    store = Store(root, manifest, checksums if verify_checksums else {})
    sensor = _parse_sensor(data["sensor"], manifest)
    material = _parse_material(data.get("material"), manifest)
    board = _parse_board(data["board"], data["pattern_names"], manifest)
    positions_data = _positions_list(data["positions"], manifest)
    metadata = _parse_metadata(data.get("metadata"), manifest)
    if budget is not None:
        _check_budget(data, board, sensor, budget, manifest)
    positions = _parse_positions(store, positions_data, sensor, board.n_patterns, version)
    gt_data = data.get("ground_truth")
    gt = None if gt_data is None else _parse_ground_truth(store, gt_data, sensor.shape, len(positions))
    with in_file(manifest):
        return CaptureSet(sensor, material, board, positions, gt, metadata)
