"""Writing a capture set to disk (format v1, ``docs/capture-format.md``), atomically.

Everything is written into a temporary sibling directory, flushed, and renamed
into place; the manifest goes last, so a directory without one is never a
capture. An existing directory is replaced only when it is a capture itself.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge import __version__
from glassgauge import validation as check
from glassgauge._types import JSONDict, JSONValue
from glassgauge.capture._files import FORMAT_NAME, FORMAT_VERSION, MANIFEST_NAME, UINT16_MAX, crc32
from glassgauge.capture.model import CaptureSet, Condition
from glassgauge.capture.truth import GroundTruth
from glassgauge.errors import CaptureFormatError, GlassgaugeError

__all__ = ["DEPTH_FORMATS", "write_capture"]

F32 = NDArray[np.float32]
#: How :func:`write_capture` stores depth.
DepthFormat = Literal["tiff", "png16"]
DEPTH_FORMATS: tuple[str, ...] = check.literal_options(DepthFormat)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems that refuse directory fsync
        pass
    finally:
        os.close(fd)


def _write_bytes(path: Path, payload: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())


class _Writer:
    """Writes the files of one capture under ``tmp`` and records their checksums."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.checksums: dict[str, str] = {}

    def put(self, rel: str, payload: bytes) -> str:
        _write_bytes(self.tmp.joinpath(*rel.split("/")), payload)
        self.checksums[rel] = crc32(payload)
        return rel

    def tiff(self, rel: str, arr: NDArray[np.generic]) -> str:
        # Vector maps (..., 3) as RGB samples so image viewers show one page per map.
        rgb = arr.ndim >= 3 and arr.shape[-1] == 3 and arr.dtype == np.float64
        buf = io.BytesIO()
        tifffile.imwrite(buf, arr, photometric="rgb" if rgb else "minisblack")
        return self.put(rel, buf.getvalue())

    def png(self, rel: str, img: NDArray[np.uint8] | NDArray[np.uint16]) -> str:
        ok, buf = cv2.imencode(".png", img)
        if not ok:  # pragma: no cover - cv2 encodes any 2-d uint8/uint16 array
            raise GlassgaugeError(f"{rel}: OpenCV could not encode the PNG")
        return self.put(rel, buf.tobytes())


def _depth_counts(depth_mm: F32, scale_mm: float, where: str) -> NDArray[np.uint16]:
    """Integer counts for a 16-bit PNG, refusing anything the PNG would change."""
    with np.errstate(invalid="ignore", over="ignore"):
        counts = np.round(depth_mm.astype(np.float64) / scale_mm)
        ok = np.isfinite(depth_mm) & (counts >= 0) & (counts <= UINT16_MAX)
        exact = ok & ((counts * scale_mm).astype(np.float32) == depth_mm)
    if not exact.all():
        raise GlassgaugeError(
            f"{where}: depth_format='png16' stores depth as uint16 counts of "
            f"sensor.depth_scale_mm = {scale_mm} mm with 0 for invalid; this depth has values that "
            "are not such counts (NaN, negative or fractional): write it as 'tiff' instead"
        )
    return counts.astype(np.uint16)


def _write_version(capture: CaptureSet) -> int:
    """1, or 2 when a condition has a dark-pattern depth (older readers then refuse it by its version)."""
    dark = any(c.depth_dark_mm is not None for p in capture.positions for c in (p.reference, p.object))
    return 2 if dark else FORMAT_VERSION


def _write_condition(
    out: _Writer, rel_dir: str, cond: Condition, depth_format: str, scale_mm: float, where: str
) -> JSONDict:
    entry: JSONDict = {}
    if depth_format == "tiff":
        rel = out.tiff(f"{rel_dir}/depth.tiff", cond.depth_mm)
        entry["depth"] = {"format": "tiff", "file": rel, "frames": cond.n_frames}
    else:
        counts = _depth_counts(cond.depth_mm, scale_mm, f"{where}.depth_mm")
        files: list[JSONValue] = [out.png(f"{rel_dir}/depth_{k:04d}.png", counts[k]) for k in range(cond.n_frames)]
        entry["depth"] = {"format": "png16", "files": files, "frames": cond.n_frames}
    entry["ir"] = {"format": "tiff", "file": out.tiff(f"{rel_dir}/ir.tiff", cond.ir)}
    entry["amplitude"] = None
    if cond.amplitude is not None:
        rel = out.tiff(f"{rel_dir}/amplitude.tiff", cond.amplitude)
        entry["amplitude"] = {"format": "tiff", "file": rel}
    if cond.depth_dark_mm is not None:
        rel = out.tiff(f"{rel_dir}/depth_dark.tiff", cond.depth_dark_mm)
        entry["depth_dark"] = {"format": "tiff", "file": rel, "frames": int(cond.depth_dark_mm.shape[0])}
    return entry


def _write_ground_truth(out: _Writer, gt: GroundTruth) -> JSONDict:
    entry: JSONDict = {name: out.tiff(f"ground_truth/{name}.tiff", getattr(gt, name)) for name, _ in gt.ARRAYS}
    entry["masks"] = {
        key: out.png(f"ground_truth/masks/{key}.png", np.where(mask, 255, 0).astype(np.uint8))
        for key, mask in gt.masks.items()
    }
    entry["extra"] = gt.extra
    return entry


def _manifest(capture: CaptureSet, out: _Writer, depth_format: str) -> dict[str, object]:
    positions: list[JSONValue] = []
    for i, pos in enumerate(capture.positions):
        entry: JSONDict = {"name": pos.name, "stage_mm": pos.stage_mm}
        for cname, cond in pos.conditions.items():
            entry[cname] = _write_condition(
                out,
                f"{pos.name}/{cname}",
                cond,
                depth_format,
                capture.sensor.depth_scale_mm,
                f"positions[{i}].{cname}",
            )
        positions.append(entry)
    gt = capture.ground_truth
    return {
        "format": FORMAT_NAME,
        "version": _write_version(capture),
        "created_by": f"glassgauge {__version__}",
        "sensor": capture.sensor.to_dict(),
        "material": capture.material.to_dict(),
        "board": capture.board.to_dict(),
        "pattern_names": list(capture.board.pattern_names()),
        "positions": positions,
        "ground_truth": None if gt is None else _write_ground_truth(out, gt),
        "metadata": capture.metadata,
        "checksums": dict(sorted(out.checksums.items())),
    }


def write_capture(
    capture: CaptureSet,
    path: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    depth_format: DepthFormat = "tiff",
) -> Path:
    """Write a capture set (format v1) atomically.

    Everything is written into a temporary sibling directory, flushed to disk,
    and renamed into place, so ``path`` holds either the complete new capture
    or what was there before. With ``overwrite=True`` an existing capture is
    moved aside, the new one moved in, and the old one deleted.

    Parameters
    ----------
    capture : CaptureSet
        Validated again (:meth:`CaptureSet.validate`) before anything is written.
    path : str or PathLike
        Capture directory to create; its parent is created if needed.
    overwrite : bool
        Replace an existing capture directory (one holding ``manifest.json``).
        Other existing files or directories are never replaced.
    depth_format : {"tiff", "png16"}
        ``"tiff"``: one float32 multi-page TIFF per condition (bit-exact).
        ``"png16"``: one 16-bit PNG per frame, counts of
        ``sensor.depth_scale_mm`` with 0 for invalid; refused unless every
        depth value is such a count (the Azure Kinect layout).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    GlassgaugeError
        Invalid capture or ``depth_format``; ``CaptureFormatError`` when
        ``path`` exists and may not be replaced, or when the file system
        refuses the write (permissions, disk full); nothing is left behind.
    """
    check.instance(capture, "capture", CaptureSet)
    check.choice(depth_format, "depth_format", DEPTH_FORMATS)
    capture.validate()
    target = Path(path)
    try:
        exists = target.exists() or target.is_symlink()
        is_capture = exists and target.is_dir() and not target.is_symlink() and (target / MANIFEST_NAME).is_file()
    except OSError as exc:
        raise CaptureFormatError(target, "path", f"an accessible location ({exc})") from exc
    if exists and not overwrite:
        raise CaptureFormatError(
            target,
            "path",
            "no existing file or directory here (pass overwrite=True to replace a capture)",
        )
    if exists and not is_capture:
        raise CaptureFormatError(
            target,
            "path",
            "an existing capture directory (with manifest.json) to replace; refusing to delete anything else",
        )
    try:
        return _write_atomic(capture, target, exists, depth_format)
    except OSError as exc:
        raise CaptureFormatError(target, "path", f"a writable location ({exc})") from exc


def _write_atomic(capture: CaptureSet, target: Path, exists: bool, depth_format: str) -> Path:
    """Write into a temporary sibling, then rename it to ``target`` (moving an old one aside)."""
    parent = target.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=parent))
    old: Path | None = None
    try:
        manifest = _manifest(capture, _Writer(tmp), depth_format)
        # The manifest goes last: a directory without one is never a capture.
        _write_bytes(tmp / MANIFEST_NAME, (json.dumps(manifest, indent=2, allow_nan=False) + "\n").encode())
        if exists:
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=parent))
            os.replace(target, old)
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old, target)
                old = None
                raise
        else:
            os.rename(tmp, target)
        _fsync_dir(parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return target
