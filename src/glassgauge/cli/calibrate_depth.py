"""``glassgauge calibrate-depth SWEEP_DIR --out curve.json``: wiggling correction from a board sweep."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from glassgauge.camera import pixel_rays
from glassgauge.capture import read_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.depth_curve import fit_depth_curve, write_depth_curve


def register(subparsers: Any) -> None:
    """Add the ``calibrate-depth`` subcommand."""
    parser = subparsers.add_parser(
        "calibrate-depth",
        help="fit a per-distance depth-correction curve from a stage sweep of the bare board",
        description=(
            "Read a capture directory (docs/capture-format.md) whose board positions are the steps of a "
            "translation-stage sweep of the bare, flat board (no object; every position needs stage_mm; "
            "the reference recordings are used) and write the one-way path error w(d) per measured "
            "distance as a curve file (JSON). A capture references it as metadata.depth_correction "
            "(a path relative to the capture directory), or `glassgauge measure --depth-curve` applies "
            "it: every depth frame is corrected as d - w(d). See docs/sensor-errors.md. Lengths in mm."
        ),
    )
    parser.add_argument("sweep_dir", type=Path, help="capture directory of the sweep")
    parser.add_argument("--out", required=True, type=Path, help="curve file to write (.json)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing curve file")
    parser.add_argument("--bin-mm", type=float, default=5.0, help="width of the distance bins, mm (default 5)")
    parser.add_argument("--quiet", action="store_true", help="no summary line")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge calibrate-depth``."""
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise GlassgaugeError(f"--out: expected a .json file name, got {out}")
    if out.exists() and not args.overwrite:
        raise GlassgaugeError(f"--out: {out} exists; choose a new file or pass --overwrite")
    if not (args.bin_mm > 0):
        raise GlassgaugeError(f"--bin-mm: expected a positive width, got {args.bin_mm}")
    capture = read_capture(args.sweep_dir)
    stages = capture.stage_mm
    missing = [p.name for p, s in zip(capture.positions, stages, strict=True) if s is None]
    if missing:
        raise GlassgaugeError(f"{args.sweep_dir}: positions {missing} have no stage_mm; a sweep needs every reading")
    paths = [depth_stack_to_path(p.reference.depth_mm, capture.sensor)[0] for p in capture.positions]
    curve = fit_depth_curve(
        paths,
        [float(s) for s in stages if s is not None],
        pixel_rays(capture.sensor.intrinsics),
        bin_mm=float(args.bin_mm),
        source=f"glassgauge calibrate-depth {args.sweep_dir}",
    )
    write_depth_curve(curve, out, overwrite=args.overwrite)
    if not args.quiet:
        lo, hi = curve.range_mm
        span = float(curve.error_mm.max() - curve.error_mm.min())
        print(f"wrote {out}: {lo:.0f}-{hi:.0f} mm, peak-to-peak {span:.2f} mm, sigma {curve.sigma_mm:.3f} mm")
    return 0
