"""On-disk format v1 of capture sets: names, limits and the checked low-level file readers.

Every reader here refuses what it cannot read safely before reading it: a
manifest larger than :data:`MAX_MANIFEST_BYTES`, a file reference outside
the capture, a file larger than its declared image could need, a PNG or
TIFF header of the wrong shape or dtype. Failures are
:class:`~glassgauge.errors.CaptureFormatError` naming the file, the field
and what was expected (``docs/capture-format.md``).
"""

from __future__ import annotations

import io
import json
import math
import warnings
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge.errors import CaptureFormatError
from glassgauge.validation import ParameterError

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "MAX_COUNT",
    "READ_VERSIONS",
    "UINT16_MAX",
    "Store",
    "bad",
    "check_keys",
    "crc32",
    "in_file",
    "load_manifest",
    "max_file_bytes",
    "read_png",
    "read_stack",
    "read_tiff",
]

F32 = NDArray[np.float32]

#: Value of the manifest's ``format`` field.
FORMAT_NAME = "glassgauge-capture"
#: The format version this module reads and writes.
FORMAT_VERSION = 1
#: Versions this module reads: 2 adds the optional dark-pattern depth (``depth_dark``) of a condition.
READ_VERSIONS = (1, 2)
#: The file that makes a directory a capture; written last.
MANIFEST_NAME = "manifest.json"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Largest count of a 16-bit image.
UINT16_MAX = 65535
#: Upper bound on frame and pattern counts, so a damaged manifest cannot demand absurd memory.
MAX_COUNT = 4096
#: Largest manifest read, bytes.
MAX_MANIFEST_BYTES = 64 << 20


def bad(path: Path, field: str, expected: str) -> CaptureFormatError:
    """The error to raise for ``field`` of the file ``path``."""
    return CaptureFormatError(path, field, expected)


def check_keys(
    data: object,
    required: Sequence[str],
    optional: Sequence[str],
    path: Path,
    field: str,
) -> dict[str, object]:
    """``data`` must be a JSON object with all ``required`` keys and nothing unknown."""
    if not isinstance(data, dict):
        raise bad(path, field, f"expected a JSON object, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    if missing:
        raise bad(path, f"{field}.{missing[0]}" if field else missing[0], "expected this field (missing)")
    unknown = sorted(set(data) - set(required) - set(optional))
    if unknown:
        raise bad(
            path,
            f"{field}.{unknown[0]}" if field else unknown[0],
            f"expected only the fields {sorted([*required, *optional])} (unknown field)",
        )
    return data


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def load_manifest(root: Path) -> dict[str, object]:
    """The parsed ``manifest.json`` of the capture directory ``root``, a JSON object."""
    path = root / MANIFEST_NAME
    if not root.is_dir():
        raise bad(root, "path", "expected a capture directory containing manifest.json")
    if not path.is_file():
        raise bad(path, "manifest", "expected this file (missing)")
    try:
        too_big = path.stat().st_size > MAX_MANIFEST_BYTES
    except OSError as exc:
        raise bad(path, "manifest", f"expected a readable file ({exc})") from exc
    if too_big:
        raise bad(path, "manifest", f"expected a manifest of at most {MAX_MANIFEST_BYTES} bytes")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise bad(path, "manifest", f"expected UTF-8 JSON without NaN/Infinity ({exc})") from exc
    if not isinstance(data, dict):
        raise bad(path, "manifest", f"expected a JSON object at the top, got {type(data).__name__}")
    return data


@dataclass(frozen=True)
class Store:
    """The capture directory being read: its manifest and the checksums it lists."""

    root: Path
    manifest: Path
    checksums: dict[str, str]

    def load(self, rel: object, field: str, max_bytes: int | None = None) -> tuple[Path, bytes]:
        """Resolve a file reference, read it whole and verify its checksum if listed.

        A file larger than ``max_bytes`` (what its declared shape could need)
        is refused before it is read.
        """
        path = resolve(self.root, rel, self.manifest, field)
        try:
            size = path.stat().st_size
            if max_bytes is not None and size > max_bytes:
                raise bad(
                    path,
                    field,
                    f"expected at most {max_bytes} bytes for the declared image shape, the file has "
                    f"{size}: a wrong or damaged file",
                )
            raw = path.read_bytes()
        except OSError as exc:
            raise bad(path, field, f"expected a readable file ({exc})") from exc
        expected = self.checksums.get(str(rel))
        if expected is not None and expected != crc32(raw):
            raise bad(
                path,
                field,
                f"expected checksum {expected} (manifest 'checksums'), got {crc32(raw)}: "
                "the file changed after it was written",
            )
        return path, raw


def max_file_bytes(n_values: int, bytes_per_value: int, n_pages: int = 1) -> int:
    """Largest plausible size of a lossless image file holding ``n_values`` values.

    Lossless compression (PNG's deflate, TIFF's zlib/LZW) expands incompressible
    data by well under 1 %; headers and per-page tags add a few kB.
    """
    raw = n_values * bytes_per_value
    return raw + raw // 50 + 4096 * n_pages + (1 << 20)


def crc32(raw: bytes) -> str:
    return f"crc32:{zlib.crc32(raw):08x}"


def resolve(root: Path, rel: object, manifest: Path, field: str) -> Path:
    """A manifest file reference: relative, inside the capture, an existing file."""
    if not isinstance(rel, str) or not rel:
        raise bad(manifest, field, f"expected a relative file path (string), got {rel!r}")
    pure = PurePosixPath(rel)
    bad_char = "\\" in rel or "\x00" in rel
    if bad_char or pure.is_absolute() or any(part in ("..", "") for part in pure.parts):
        raise bad(manifest, field, f"expected a '/'-separated path inside the capture, got {rel!r}")
    path = root.joinpath(*pure.parts)
    try:
        inside = path.resolve().is_relative_to(root.resolve())
        is_file = path.is_file()
    except (OSError, RuntimeError, ValueError) as exc:
        raise bad(path, field, f"expected a resolvable path ({exc})") from exc
    if not inside:
        raise bad(manifest, field, f"expected a file inside the capture directory, got {rel!r}")
    if not is_file:
        raise bad(path, field, "expected this file (missing)")
    return path


def read_tiff(
    path: Path, raw: bytes, field: str, shape: tuple[int, ...], dtypes: Sequence[type]
) -> NDArray[np.generic]:
    """Read one TIFF series of exactly ``shape`` and one of ``dtypes``."""
    allowed = " or ".join(np.dtype(d).name for d in dtypes)
    try:
        with warnings.catch_warnings():
            # A library warning while reading means a damaged file: fail, do not guess.
            warnings.simplefilter("error")
            with tifffile.TiffFile(io.BytesIO(raw), name=path.name) as tif:
                if len(tif.series) != 1:
                    raise bad(path, field, f"expected one image series, found {len(tif.series)}")
                series = tif.series[0]
                got = tuple(int(s) for s in series.shape)
                # A single frame may be written as a plain (H, W) page.
                if got != shape and not (shape[0] == 1 and got == shape[1:]):
                    raise bad(path, field, f"expected shape {shape}, got {got}")
                if series.dtype not in [np.dtype(d) for d in dtypes]:
                    raise bad(path, field, f"expected dtype {allowed}, got {series.dtype}")
                data = np.asarray(series.asarray())
    except CaptureFormatError:
        raise
    except Exception as exc:
        raise bad(path, field, f"expected a readable TIFF ({type(exc).__name__}: {exc})") from exc
    if data.size != math.prod(shape) or data.dtype not in [np.dtype(d) for d in dtypes]:
        raise bad(path, field, f"expected {shape} {allowed} data, got {data.shape} {data.dtype}")
    return data.reshape(shape)


def read_png(path: Path, raw: bytes, field: str, shape: tuple[int, int], bit_depth: int) -> NDArray[np.generic]:
    """Read a single-channel PNG of ``bit_depth`` bits and ``shape`` (H, W)."""
    # Check the IHDR header before decoding so a bad file is never decompressed.
    if len(raw) < 33 or raw[:8] != _PNG_SIGNATURE or raw[12:16] != b"IHDR":
        raise bad(path, field, "expected a PNG file (bad signature or header)")
    width, height = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
    depth, colour = raw[24], raw[25]
    if (height, width) != shape:
        raise bad(path, field, f"expected a PNG of (H, W) = {shape}, got {(height, width)}")
    if depth != bit_depth or colour != 0:
        raise bad(
            path,
            field,
            f"expected a {bit_depth}-bit greyscale PNG, got bit depth {depth}, colour {colour}",
        )
    try:
        img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except Exception as exc:
        raise bad(path, field, f"expected a decodable PNG ({type(exc).__name__}: {exc})") from exc
    dtype = np.uint16 if bit_depth == 16 else np.uint8
    if img is None or img.shape != shape or img.dtype != dtype:
        got = "nothing" if img is None else f"{img.shape} {img.dtype}"
        raise bad(path, field, f"expected a decodable {bit_depth}-bit PNG of {shape}, decoded {got}")
    return np.asarray(img)


def read_stack(
    store: Store,
    spec: object,
    field: str,
    count: int,
    hw: tuple[int, int],
    int_scale: float,
    *,
    finite: bool,
) -> F32:
    """Read an image stack entry ``{"format": "tiff", "file": ...}`` or
    ``{"format": "png16", "files": [...]}`` as float32 ``(count, H, W)``.

    float32 values are taken as they are (and must be finite if ``finite``);
    uint16 values are multiplied by ``int_scale``.
    """
    manifest = store.manifest
    if not isinstance(spec, dict):
        raise bad(manifest, field, f"expected a JSON object with 'format', got {type(spec).__name__}")
    fmt = spec.get("format")
    extra = ("frames",) if field.endswith((".depth", ".depth_dark")) else ()
    if fmt == "tiff":
        check_keys(spec, ("format", "file", *extra), (), manifest, field)
        path, raw = store.load(spec["file"], f"{field}.file", max_file_bytes(count * hw[0] * hw[1], 4, count))
        data = read_tiff(path, raw, field, (count, *hw), (np.float32, np.uint16))
        if finite and not np.isfinite(data).all():
            raise bad(path, field, "expected finite values (no NaN or inf)")
    elif fmt == "png16":
        check_keys(spec, ("format", "files", *extra), (), manifest, field)
        files = spec["files"]
        if not isinstance(files, list) or len(files) != count:
            got = len(files) if isinstance(files, list) else repr(files)
            raise bad(manifest, f"{field}.files", f"expected a list of {count} file paths, got {got}")
        frames = []
        for k, rel in enumerate(files):
            path, raw = store.load(rel, f"{field}.files[{k}]", max_file_bytes(hw[0] * (hw[1] + 1), 2))
            frames.append(read_png(path, raw, f"{field}.files[{k}]", hw, 16))
        data = np.stack(frames)
    else:
        raise bad(manifest, f"{field}.format", f'expected "tiff" or "png16", got {fmt!r}')
    if data.dtype == np.uint16:
        # float32 holds every uint16 exactly; the scale is applied once, in float64.
        return (data.astype(np.float64) * int_scale).astype(np.float32)
    return data.astype(np.float32, copy=False)


@contextmanager
def in_file(path: Path, prefix: str = "") -> Iterator[None]:
    """Re-raise a :class:`~glassgauge.validation.ParameterError` as a format error of ``path``.

    ``prefix`` goes before the failed field, e.g. ``"positions[0].reference."``.
    """
    try:
        yield
    except ParameterError as exc:
        raise CaptureFormatError(path, prefix + exc.field, exc.expected) from exc
