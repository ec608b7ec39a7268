"""``glassgauge patch``: fill the holes of one depth image."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.patching import DEFAULT_METHOD, METHODS, DipParams, detect_holes, patch_depth


def register(subparsers: Any) -> None:
    """Add the ``patch`` subcommand to ``subparsers``."""
    p = subparsers.add_parser(
        "patch",
        help="fill the holes of a depth image",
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
        "--fit-scale", type=int, default=1, help="CNN: fit on a grid this many times coarser (default %(default)s)"
    )
    p.add_argument("--fp32", action="store_true", help="CNN: fp32 instead of bf16 autocast + channels-last")
    p.add_argument("--progress", action="store_true", help="CNN: show a progress bar with the loss")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.set_defaults(func=run)


def read_depth(path: Path, depth_scale_mm: float | None) -> NDArray[np.float32]:
    """Read a depth image as float32 mm ``(H, W)``.

    Float images are taken as mm; integer images need ``depth_scale_mm`` (mm per count).
    """
    if not path.is_file():
        raise GlassgaugeError(f"{path}: depth image not found")
    if path.suffix.lower() in (".tif", ".tiff"):
        img = np.asarray(tifffile.imread(path))
    else:
        read = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if read is None:
            raise GlassgaugeError(f"{path}: not a readable image (expected TIFF or 16-bit PNG)")
        img = np.asarray(read)
    img = np.squeeze(img)
    if img.ndim != 2:
        raise GlassgaugeError(f"{path}: expected a single-channel (H, W) image, got shape {img.shape}")
    if np.issubdtype(img.dtype, np.floating):
        if depth_scale_mm is not None:
            return (img.astype(np.float64) * depth_scale_mm).astype(np.float32)
        return img.astype(np.float32)
    if depth_scale_mm is None:
        raise GlassgaugeError(f"{path}: integer image ({img.dtype}); pass --depth-scale-mm with the mm per count")
    if not (np.isfinite(depth_scale_mm) and depth_scale_mm > 0):
        raise GlassgaugeError(f"--depth-scale-mm: expected a positive number, got {depth_scale_mm!r}")
    return (img.astype(np.float64) * depth_scale_mm).astype(np.float32)


def run(args: argparse.Namespace) -> int:
    """Patch one depth image; returns the exit code."""
    out: Path = args.out
    if out.resolve() == args.depth.resolve():
        raise GlassgaugeError(f"--out: {out} is the input image; choose another path")
    if out.exists() and not args.overwrite:
        raise GlassgaugeError(f"--out: {out} exists; pass --overwrite to replace it")
    if out.suffix.lower() not in (".tif", ".tiff"):
        raise GlassgaugeError(f"--out: expected a .tiff path, got {out}")
    depth = read_depth(args.depth, args.depth_scale_mm)
    guide = None
    if args.guide is not None:
        if not args.guide.is_file():
            raise GlassgaugeError(f"--guide: {args.guide} not found")
        guide = np.squeeze(np.asarray(tifffile.imread(args.guide), dtype=np.float32))
    holes = detect_holes(
        depth,
        range_mm=tuple(args.range_mm),
        flying_threshold_mm=args.flying_threshold_mm,
        dilate_px=args.dilate_px,
    )
    params: DipParams | None = None
    if args.method.startswith("cnn"):
        params = DipParams(
            seed=args.seed,
            device=args.device,
            progress=args.progress,
            fit_scale=args.fit_scale,
            autocast_bf16=not args.fp32,
            channels_last=not args.fp32,
        )
        if args.steps is not None:
            params = replace(params, steps=args.steps)
    elif args.steps is not None:
        raise GlassgaugeError(f"--steps: only the CNN methods take steps, not {args.method!r}")
    elif args.fit_scale != 1 or args.fp32:
        raise GlassgaugeError(f"--fit-scale/--fp32: only the CNN methods take them, not {args.method!r}")
    filled = patch_depth(depth, holes, method=args.method, guide=guide, params=params)
    out.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(out, filled.astype(np.float32))
    print(
        f"patched {int(holes.sum())} of {holes.size} pixels ({100.0 * holes.mean():.1f} %) "
        f"with {args.method}; wrote {out}"
    )
    return 0
