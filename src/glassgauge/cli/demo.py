"""``glassgauge demo --out DIR``: simulate a built-in scene, measure it, write the report."""

from __future__ import annotations

import argparse

from glassgauge.cli import Subparsers
from glassgauge.cli._common import (
    StagePrinter,
    add_measure_options,
    check_known_thickness,
    check_out_dir,
    params_from_args,
    write_and_report,
)
from glassgauge.demo import run_demo
from glassgauge.simulate import SCENE_NAMES, builtin_scene


def register(subparsers: Subparsers) -> None:
    """Add the ``demo`` subcommand."""
    parser = subparsers.add_parser(
        "demo",
        description=(
            "Simulate a complete Kinect v2 capture session of a built-in scene (with exact "
            "ground truth), measure it as `glassgauge measure` would, and write the outputs "
            "and report.html into --out. Lengths in mm."
        ),
    )
    parser.add_argument(
        "--scene", choices=tuple(SCENE_NAMES), default="plate30",
        help="built-in scene (default: %(default)s)",
    )
    add_measure_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge demo``."""
    params = params_from_args(args)
    check_known_thickness(args, builtin_scene(args.scene))
    with check_out_dir(args.out, args.overwrite) as reserved:
        printer = StagePrinter(args.quiet)
        _, measurement = run_demo(
            args.scene, params, seed=args.seed, on_stage=printer, progress=not args.quiet
        )
        return write_and_report(measurement, reserved, args.overwrite, printer)
