"""``glassgauge patterns``: write the board's patterns for a display and for printing."""

from __future__ import annotations

import argparse

from glassgauge.patterns.files import write_pattern_files
from glassgauge.patterns.spec import BoardPatternSpec

_DEFAULT = BoardPatternSpec()


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``patterns`` subcommand to ``subparsers``."""
    p = subparsers.add_parser(
        "patterns",
        help="write the reference board's Gray-code and fringe patterns",
        description=(
            "Write the reference board's patterns: PNG images at a display's pixel pitch, a "
            "printable PDF (or SVG) at physical size with a scale bar, and patterns.json with the "
            "pattern metadata that a capture needs."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (must not exist)")
    p.add_argument("--board-width-mm", type=float, required=True, metavar="W", help="patterned width, mm")
    p.add_argument("--board-height-mm", type=float, required=True, metavar="H", help="patterned height, mm")
    p.add_argument(
        "--bits",
        type=int,
        default=_DEFAULT.bits_x,
        help="Gray-code bits per axis (default %(default)s)",
    )
    p.add_argument("--bits-y", type=int, default=None, help="Gray-code bits along y (default: --bits)")
    p.add_argument(
        "--phase-steps",
        type=int,
        default=_DEFAULT.phase_steps,
        help="phase-shifted fringe steps per axis, 0 for none (default %(default)s)",
    )
    p.add_argument(
        "--phase-period-stripes",
        type=int,
        default=_DEFAULT.phase_period_stripes,
        help="fringe period in finest Gray stripes (default %(default)s)",
    )
    p.add_argument("--no-inverse", action="store_true", help="omit the inverse Gray patterns")
    p.add_argument("--no-white-black", action="store_true", help="omit the all-white and all-black frames")
    p.add_argument("--dpi", type=float, default=96.0, help="display pixels per inch (default %(default)s)")
    p.add_argument("--format", choices=("pdf", "svg"), default="pdf", help="printable sheet format")
    p.add_argument("--overwrite", action="store_true", help="write into an existing output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the files; returns the exit code."""
    spec = BoardPatternSpec(
        width_mm=args.board_width_mm,
        height_mm=args.board_height_mm,
        bits_x=args.bits,
        bits_y=args.bits if args.bits_y is None else args.bits_y,
        inverse=not args.no_inverse,
        phase_steps=args.phase_steps,
        phase_period_stripes=args.phase_period_stripes,
        white_black=not args.no_white_black,
    )
    written = write_pattern_files(spec, args.out, dpi=args.dpi, print_format=args.format, overwrite=args.overwrite)
    print(
        f"wrote {len(written)} files to {args.out}: {spec.n_patterns} patterns, stripe width "
        f"{spec.stripe_width_x_mm:.4g} x {spec.stripe_width_y_mm:.4g} mm"
    )
    return 0
