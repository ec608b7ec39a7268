"""``glassgauge calibrate-camera IMAGES... --out FILE``: intrinsics from chessboard or ChArUco views."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge.acquire.calibrate import TargetSpec, calibrate_intrinsics, write_intrinsics
from glassgauge.errors import GlassgaugeError

_IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``calibrate-camera`` subcommand."""
    parser = subparsers.add_parser(
        "calibrate-camera",
        help="camera intrinsics from chessboard or ChArUco images (OpenCV), for acquire --intrinsics",
        description=(
            "Detect a flat calibration target in 15-30 IR images (any bit depth; files or directories), "
            "solve OpenCV's camera calibration for fx, fy, cx, cy, k1, k2, p1, p2, k3 and write them as JSON "
            "that `glassgauge acquire --intrinsics` uses. Count squares, not inner corners."
        ),
    )
    parser.add_argument("images", nargs="+", type=Path, help="image files or directories of images")
    parser.add_argument("--out", required=True, type=Path, help="intrinsics JSON to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file")
    parser.add_argument("--target", choices=("chessboard", "charuco"), default="chessboard", help="target kind")
    parser.add_argument("--cols", type=int, default=10, help="squares across (default %(default)s)")
    parser.add_argument("--rows", type=int, default=7, help="squares down (default %(default)s)")
    parser.add_argument("--square-mm", type=float, default=25.0, help="square side, mm")
    parser.add_argument("--marker-mm", type=float, default=18.0, help="ChArUco marker side, mm")
    parser.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco dictionary (cv2.aruco name)")
    parser.add_argument("--fix-k3", action="store_true", help="hold k3 = 0")
    parser.add_argument("--quiet", action="store_true", help="print nothing")
    parser.set_defaults(func=run)


def _files(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out.extend(sorted(f for f in p.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES))
        elif p.is_file():
            out.append(p)
        else:
            raise GlassgaugeError(f"images: {p} is neither a file nor a directory")
    if not out:
        raise GlassgaugeError("images: no image files found")
    return out


def _read(path: Path) -> NDArray[np.generic]:
    if path.suffix.lower() in (".tif", ".tiff"):
        try:
            img = tifffile.imread(path)
        except (OSError, ValueError) as exc:
            raise GlassgaugeError(f"images: {path} is not a readable TIFF ({exc})") from exc
    else:
        read = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if read is None:
            raise GlassgaugeError(f"images: {path} is not a readable image")
        img = read
    return img


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge calibrate-camera``."""
    if args.out.exists() and not args.overwrite:
        raise GlassgaugeError(f"--out: {args.out} exists; choose a new file or pass --overwrite")
    target = TargetSpec(kind=args.target, cols=args.cols, rows=args.rows, square_mm=args.square_mm,
                        marker_mm=args.marker_mm, dictionary=args.dictionary)
    files = _files(list(args.images))
    result = calibrate_intrinsics([_read(f) for f in files], target, fix_k3=args.fix_k3)
    write_intrinsics(result, args.out, target=target, sources=[str(f) for f in files], overwrite=args.overwrite)
    if not args.quiet:
        i = result.intrinsics
        print(f"wrote {args.out}: {i.width} x {i.height}, fx {i.fx:.2f}, fy {i.fy:.2f}, cx {i.cx:.2f}, "
              f"cy {i.cy:.2f} px; reprojection rms {result.rms_px:.3f} px over {len(result.used)} of {len(files)} "
              "images")
        if result.coverage < 0.9:
            print(f"warning: the target reached only {100 * result.coverage:.0f}% of the way to the image corners; "
                  "the lens model is extrapolated there: add views with the target in the corners")
    return 0
