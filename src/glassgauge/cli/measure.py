"""``glassgauge measure CAPTURE_DIR --out DIR``: measure a capture set."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from glassgauge.cli._common import (
    StagePrinter,
    add_measure_options,
    check_out_dir,
    params_from_args,
    write_and_report,
)


def register(subparsers: Any) -> None:
    """Add the ``measure`` subcommand."""
    parser = subparsers.add_parser(
        "measure",
        help="measure the thickness map of a capture set (simulated or real)",
        description=(
            "Measure a capture directory (docs/capture-format.md) and write thickness.tiff, "
            "uncertainty.tiff (float32 mm, NaN = not measured), front.ply, back.ply, "
            "summary.json and report.html into --out. All lengths are in mm. Exit code 0: "
            "measured (and within tolerance); 1: out of tolerance; 2: bad input."
        ),
    )
    parser.add_argument("capture_dir", type=Path, help="capture directory with manifest.json")
    add_measure_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge measure``."""
    from glassgauge.pipeline import measure_directory

    check_out_dir(args.out, args.overwrite)
    params = params_from_args(args)
    printer = StagePrinter(args.quiet)
    measurement = measure_directory(
        args.capture_dir, params, on_stage=printer, progress=not args.quiet
    )
    return write_and_report(measurement, args.out, args.overwrite, printer)
