"""``glassgauge patch``: fill the holes of one depth image."""

from __future__ import annotations

import argparse
import os
import re
import time
import uuid
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge import patching
from glassgauge.cli import Subparsers
from glassgauge.errors import GlassgaugeError
from glassgauge.outdir import fsync_path, os_error_message
from glassgauge.patching import CNN_METHODS, DEFAULT_METHOD, METHODS, DipParams, detect_holes, patch_depth

# The command's clock starts when the CLI loads its subcommands, before torch is imported.
_STARTED_AT = time.perf_counter()

#: Wall-time budget of ``glassgauge patch`` with a CNN method, s: start-up, the fit and the output together.
CNN_TIME_BUDGET_S = 60.0
#: Default ``--fit-scale`` of the CNN methods: on 2 CPU cores a full-resolution step of the paper's network
#: takes about 0.7 s (fp32), so the fit would stop long before converging within the budget.
CNN_FIT_SCALE = 4
#: Time kept for writing the output after the fit, s.
_WRITE_MARGIN_S = 2.0


def register(subparsers: Subparsers) -> None:
    """Add the ``patch`` subcommand to ``subparsers``."""
    p = subparsers.add_parser(
        "patch",
        description=(
            "Detect the holes of a depth image (0, NaN, out of range, optionally flying pixels) "
            "and fill them. Input: float32 TIFF in mm, or a 16-bit PNG/TIFF with --depth-scale-mm. "
            "Output: float32 TIFF in mm; valid pixels are written unchanged."
        ),
    )
    p.add_argument("depth", type=Path, metavar="DEPTH", help="depth image (TIFF or 16-bit PNG)")
    p.add_argument("--out", type=Path, required=True, metavar="OUT", help="output float32 TIFF (mm)")
    p.add_argument(
        "--method",
        choices=sorted(METHODS),
        default=DEFAULT_METHOD,
        help="hole filler (default %(default)s)",
    )
    p.add_argument(
        "--guide",
        type=Path,
        default=None,
        metavar="IR.tiff",
        help="IR amplitude image of the same size (joint_bilateral and cnn_guided need it; fgs uses it)",
    )
    p.add_argument(
        "--depth-scale-mm",
        type=float,
        default=None,
        metavar="S",
        help="mm per count of an integer depth image (e.g. 1.0 for Kinect PNGs)",
    )
    p.add_argument(
        "--range-mm",
        type=float,
        nargs=2,
        default=(500.0, 4500.0),
        metavar=("LO", "HI"),
        help="valid depth range in mm (default 500 4500)",
    )
    p.add_argument(
        "--flying-threshold-mm",
        type=float,
        default=None,
        metavar="TAU",
        help="also mark flying pixels deviating more than TAU mm from their neighbours",
    )
    p.add_argument("--dilate-px", type=int, default=0, help="grow the holes by this many pixels")
    p.add_argument("--steps", type=int, default=None, help="CNN: Adam steps (default 3000)")
    p.add_argument("--seed", type=int, default=0, help="CNN: random seed (default %(default)s)")
    p.add_argument("--device", default="auto", help="CNN: auto, cpu or cuda (default %(default)s)")
    p.add_argument(
        "--fit-scale",
        type=int,
        default=None,
        help=f"CNN: fit on a grid this many times coarser (default {CNN_FIT_SCALE}; 1 = full resolution)",
    )
    p.add_argument(
        "--time-budget-s",
        type=float,
        default=CNN_TIME_BUDGET_S,
        help="CNN: wall time of the whole command, s; the fit stops at its best so far when it is spent "
        "(default %(default)s)",
    )
    p.add_argument(
        "--fp32",
        action="store_true",
        help="CNN: fp32 everywhere (default: bf16 autocast only where the CPU or GPU has native bf16)",
    )
    p.add_argument("--progress", action="store_true", help="CNN: show a progress bar with the loss")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT that glassgauge patch wrote")
    p.set_defaults(func=run)


#: Largest image ``patch`` reads, pixels (a 16 MP depth map; the CNN methods need far less).
MAX_PIXELS = 16_000_000
#: TIFF ``Software`` tag of the files ``patch`` writes: ``--overwrite`` replaces only those.
SOFTWARE_TAG = "glassgauge patch"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _as_plane(img: NDArray[np.generic], path: Path) -> NDArray[np.generic]:
    """``(H, W)`` from ``(H, W)``, ``(1, H, W)`` or ``(H, W, 1)``; a 1 x W image stays 2-d."""
    while img.ndim > 2 and img.shape[0] == 1:
        img = img[0]
    while img.ndim > 2 and img.shape[-1] == 1:
        img = img[..., 0]
    if img.ndim != 2:
        raise GlassgaugeError(f"{path}: expected a single-channel (H, W) image, got shape {img.shape}")
    return img


def _check_size(shape: tuple[int, ...], path: Path) -> None:
    n = int(np.prod(shape, dtype=np.float64)) if shape else 0
    if n == 0:
        raise GlassgaugeError(f"{path}: expected a non-empty image, got shape {shape}")
    if n > MAX_PIXELS:
        raise GlassgaugeError(
            f"{path}: the header declares {shape} = {n / 1e6:.0f} megapixels, more than {MAX_PIXELS / 1e6:.0f}; "
            "refusing to decode it"
        )


def _read_tiff(path: Path) -> NDArray[np.generic]:
    try:
        with tifffile.TiffFile(path) as tif:
            if not tif.series:
                raise GlassgaugeError(f"{path}: expected a TIFF with an image, found none")
            series = tif.series[0]
            _check_size(tuple(int(v) for v in series.shape), path)
            return np.asarray(series.asarray())
    except GlassgaugeError:
        raise
    except Exception as exc:
        raise GlassgaugeError(f"{path}: not a readable TIFF ({type(exc).__name__}: {exc})") from exc


def _read_png(path: Path) -> NDArray[np.generic]:
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
    except OSError as exc:
        raise GlassgaugeError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise GlassgaugeError(f"{path}: not a PNG file (bad signature or header); expected TIFF or 16-bit PNG")
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    _check_size((height, width), path)
    try:
        read = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except Exception as exc:
        raise GlassgaugeError(f"{path}: not a decodable PNG ({type(exc).__name__}: {exc})") from exc
    if read is None:
        raise GlassgaugeError(f"{path}: not a decodable PNG (truncated or damaged)")
    return np.asarray(read)


def read_depth(path: Path, depth_scale_mm: float | None) -> NDArray[np.float32]:
    """Read a depth image as float32 mm ``(H, W)``.

    Float images are taken as mm; unsigned or signed integer images need
    ``depth_scale_mm`` (mm per count). The header is checked (size at most
    :data:`MAX_PIXELS`) before the pixels are decoded.
    """
    if not path.is_file():
        raise GlassgaugeError(f"{path}: depth image not found")
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        img = _read_tiff(path)
    elif suffix == ".png":
        img = _read_png(path)
    else:
        raise GlassgaugeError(f"{path}: expected a .tif/.tiff or .png depth image, got {suffix or 'no suffix'!r}")
    img = _as_plane(img, path)
    if img.dtype == np.bool_ or not (np.issubdtype(img.dtype, np.floating) or np.issubdtype(img.dtype, np.integer)):
        raise GlassgaugeError(
            f"{path}: expected a real-valued depth image (float in mm, or integer counts), got dtype {img.dtype}"
        )
    if np.issubdtype(img.dtype, np.floating):
        if depth_scale_mm is not None:
            return (img.astype(np.float64) * depth_scale_mm).astype(np.float32)
        return img.astype(np.float32)
    if depth_scale_mm is None:
        raise GlassgaugeError(f"{path}: integer image ({img.dtype}); pass --depth-scale-mm with the mm per count")
    if not (np.isfinite(depth_scale_mm) and depth_scale_mm > 0):
        raise GlassgaugeError(f"--depth-scale-mm: expected a positive number, got {depth_scale_mm!r}")
    return (img.astype(np.float64) * depth_scale_mm).astype(np.float32)


def _ours(path: Path) -> bool:
    """Whether ``path`` is a TIFF that ``glassgauge patch`` wrote."""
    try:
        with tifffile.TiffFile(path) as tif:
            return bool(tif.pages) and tif.pages[0].software == SOFTWARE_TAG  # type: ignore[union-attr]
    except Exception:
        return False


def _check_out(out: Path, depth: Path, overwrite: bool) -> None:
    """Refuse an output path we may not write, before any work is done."""
    if out.suffix.lower() not in (".tif", ".tiff"):
        raise GlassgaugeError(f"--out: expected a .tiff path, got {out}")
    if out.is_dir():
        raise GlassgaugeError(f"--out: {out} is a directory; expected the path of a .tiff file")
    if out.exists() or out.is_symlink():
        if out.resolve() == depth.resolve():
            raise GlassgaugeError(f"--out: {out} is the input image; choose another path")
        if not overwrite:
            raise GlassgaugeError(f"--out: {out} exists; pass --overwrite to replace it")
        if out.is_symlink() or not out.is_file() or not _ours(out):
            raise GlassgaugeError(
                f"--out: {out} exists and is not a TIFF written by glassgauge patch; refusing to replace it"
            )
    probe = out.absolute().parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise GlassgaugeError(f"--out: {probe} is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise GlassgaugeError(f"--out: cannot write into {probe} (permission denied or read-only)")


def _write_atomic(out: Path, data: NDArray[np.float32]) -> None:
    """Write a hidden temporary next to ``out``, flush it, rename it over ``out``."""
    parent = out.absolute().parent
    # Temporaries of killed runs: our name pattern and our Software tag only.
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.[0-9a-f]{{12}}\.tmp$")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        for entry in parent.iterdir():
            if pattern.match(entry.name) and entry.is_file() and not entry.is_symlink() and _ours(entry):
                entry.unlink()
        tmp = parent / f".{out.name}.{uuid.uuid4().hex[:12]}.tmp"
        try:
            with open(tmp, "xb") as fh:
                tifffile.imwrite(fh, data, software=SOFTWARE_TAG, photometric="minisblack")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, out)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        fsync_path(parent)
    except OSError as exc:
        raise GlassgaugeError(f"--out: {out}: could not write ({os_error_message(exc)})") from exc


def run(args: argparse.Namespace) -> int:
    """Patch one depth image; returns the exit code."""
    out: Path = args.out
    _check_out(out, args.depth, args.overwrite)
    depth = read_depth(args.depth, args.depth_scale_mm)
    guide = None
    if args.guide is not None:
        if not args.guide.is_file():
            raise GlassgaugeError(f"--guide: {args.guide} not found")
        guide = _as_plane(np.asarray(_read_tiff(args.guide), dtype=np.float32), args.guide)
    holes = detect_holes(
        depth,
        range_mm=tuple(args.range_mm),
        flying_threshold_mm=args.flying_threshold_mm,
        dilate_px=args.dilate_px,
    )
    params: DipParams | None = None
    if args.method in CNN_METHODS:
        params = _cnn_params(args)
    else:
        _no_cnn_options(args)
    filled = patch_depth(depth, holes, method=args.method, guide=guide, params=params)
    _write_atomic(out, np.ascontiguousarray(filled, dtype=np.float32))
    print(
        f"patched {int(holes.sum())} of {holes.size} pixels ({100.0 * holes.mean():.1f} %) "
        f"with {args.method}; wrote {out}"
    )
    return 0


def _no_cnn_options(args: argparse.Namespace) -> None:
    """Refuse the CNN options for a classical method."""
    if args.steps is not None:
        raise GlassgaugeError(f"--steps: only the CNN methods take steps, not {args.method!r}")
    if args.fit_scale is not None or args.fp32:
        raise GlassgaugeError(f"--fit-scale/--fp32: only the CNN methods take them, not {args.method!r}")


def _cnn_params(args: argparse.Namespace) -> DipParams:
    """The CNN's settings from the options; its time budget is what is left of ``--time-budget-s``."""
    budget = args.time_budget_s
    if not (np.isfinite(budget) and budget > 0):
        raise GlassgaugeError(f"--time-budget-s: expected a positive number of seconds, got {budget!r}")
    # Loads torch (seconds) before the clock is read, so that the fit gets what really is left.
    patching.patch_dip  # noqa: B018
    left = budget - (time.perf_counter() - _STARTED_AT) - _WRITE_MARGIN_S
    params = DipParams(
        seed=args.seed,
        device=args.device,
        progress=args.progress,
        fit_scale=CNN_FIT_SCALE if args.fit_scale is None else args.fit_scale,
        # None: bf16 only where it is native (patching.dip.bf16_is_native); emulated bf16 is 10 x slower.
        autocast_bf16=False if args.fp32 else None,
        time_budget_s=max(left, 1.0),
    )
    return params if args.steps is None else replace(params, steps=args.steps)

