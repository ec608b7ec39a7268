"""``glassgauge measure CAPTURE_DIR --out DIR``: measure a capture set, or a mosaic of them.

``CAPTURE_DIR`` may also name a mosaic description (``mosaic.json``, or a
folder holding one and no capture manifest): then every tile is measured
with the same options and stitched into one panel map, as ``glassgauge
mosaic measure`` does, with the same exit codes (docs/mosaic.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from glassgauge.capture import check_capture_depth, read_capture, swapped_conditions_hint
from glassgauge.cli._common import (
    StagePrinter,
    add_budget_option,
    add_measure_options,
    check_known_thickness,
    check_out_dir,
    max_pixels_from_args,
    params_from_args,
    write_and_report,
)
from glassgauge.cli.mosaic import add_refine_option, run_mosaic_measurement
from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import find_mosaic
from glassgauge.pipeline import measure


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``measure`` subcommand."""
    parser = subparsers.add_parser(
        "measure",
        help="measure the thickness map of a capture set (simulated or real)",
        description=(
            "Measure a capture directory (docs/capture-format.md) and write thickness.tiff, "
            "uncertainty.tiff (float32 mm, NaN = not measured), front.ply, back.ply, "
            "summary.json and report.html into --out. All lengths are in mm. Exit codes below."
        ),
    )
    parser.add_argument(
        "capture_dir", type=Path,
        help="capture directory with manifest.json, or a mosaic description (mosaic.json or its folder)",
    )
    add_measure_options(parser)
    add_budget_option(parser)
    add_refine_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge measure``."""
    mosaic = find_mosaic(args.capture_dir)
    if mosaic is not None:
        return run_mosaic_measurement(args, mosaic)
    params = params_from_args(args)
    max_pixels = max_pixels_from_args(args)
    with check_out_dir(args.out, args.overwrite) as reserved:
        printer = StagePrinter(args.quiet)
        capture = read_capture(args.capture_dir, max_pixels=max_pixels)
        check_known_thickness(args, capture)
        check_capture_depth(capture, args.capture_dir)
        try:
            measurement = measure(
                capture, params, source=str(args.capture_dir), on_stage=printer, progress=not args.quiet
            )
        except GlassgaugeError as exc:
            hint = swapped_conditions_hint(capture, args.capture_dir)
            if hint is None:
                raise
            raise GlassgaugeError(f"{hint} (the measurement failed with: {exc})") from exc
        del capture
        return write_and_report(measurement, reserved, args.overwrite, printer)
