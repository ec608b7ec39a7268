"""``glassgauge mosaic``: panels larger than one view, measured in stage-moved tiles.

``glassgauge mosaic simulate --out DIR`` writes a simulated tile session with
its ``mosaic.json``; ``glassgauge mosaic measure MOSAIC.json --out DIR``
measures every tile and writes one stitched panel map (docs/mosaic.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glassgauge.cli._common import add_budget_option, add_measure_options, max_pixels_from_args, params_from_args
from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import find_mosaic, load_mosaic, measure_mosaic, summarize_panel, write_mosaic_outputs
from glassgauge.simulate.mosaic import panel_scene, simulate_mosaic
from glassgauge.verdict import decide_verdict


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``mosaic`` subcommand with its ``simulate`` and ``measure`` actions."""
    parser = subparsers.add_parser(
        "mosaic",
        help="measure a panel larger than one view from stage-moved tiles",
        description=(
            "Panels larger than one view: each tile is a capture set taken with the panel moved by a "
            "stage; mosaic.json lists them with the stage readings (docs/mosaic.md). Lengths in mm."
        ),
    )
    actions = parser.add_subparsers(dest="mosaic_action", metavar="ACTION", required=True)
    sim = actions.add_parser("simulate", help="write a simulated tile session and its mosaic.json")
    sim.add_argument("--out", required=True, type=Path, help="new directory for the session")
    sim.add_argument("--width-mm", type=float, default=1200.0, help="panel width, mm (default: %(default)s)")
    sim.add_argument("--height-mm", type=float, default=800.0, help="panel height, mm (default: %(default)s)")
    sim.add_argument("--thickness-mm", type=float, default=10.0, help="panel thickness, mm (default: %(default)s)")
    sim.add_argument("--material", default="soda-lime", help="library material (default: %(default)s)")
    sim.add_argument("--rows", type=int, default=2, help="tile rows (default: %(default)s)")
    sim.add_argument("--cols", type=int, default=2, help="tile columns (default: %(default)s)")
    sim.add_argument(
        "--step-mm", type=float, nargs=2, default=(600.0, 400.0), metavar=("X", "Y"),
        help="stage step between tiles, mm (default: 600 400)",
    )
    sim.add_argument("--stage-error-mm", type=float, default=0.0, help="sigma of the stage readings' error, mm")
    sim.add_argument(
        "--reading-error", type=float, nargs=3, action="append", default=[], metavar=("TILE", "DX", "DY"),
        help="add DX, DY mm to the recorded stage reading of tile number TILE (0-based, row by row); repeatable",
    )
    sim.add_argument("--downsample", type=int, default=1, help="sensor binning (2: use --board-bits 6)")
    sim.add_argument("--frames", type=int, default=30, help="depth frames per condition (default: %(default)s)")
    sim.add_argument("--board-bits", type=int, default=7, help="Gray bits per axis (default: %(default)s)")
    sim.add_argument("--seed", type=int, default=0, help="noise seed (default: %(default)s)")
    sim.set_defaults(func=_run_simulate)
    meas = actions.add_parser("measure", help="measure every tile and stitch the panel")
    meas.add_argument("mosaic", type=Path, help="mosaic.json, or the session folder holding it")
    add_measure_options(meas)
    add_budget_option(meas)
    add_refine_option(meas)
    meas.set_defaults(func=_run_measure)


def add_refine_option(parser: argparse.ArgumentParser) -> None:
    """``--no-refine-offsets``: use the stage readings as given."""
    parser.add_argument(
        "--no-refine-offsets", action="store_true",
        help="for a mosaic: use the stage readings as given instead of refining them from the overlaps",
    )


def _reading_errors(args: argparse.Namespace) -> dict[int, tuple[float, float]]:
    n_tiles = args.rows * args.cols
    errors: dict[int, tuple[float, float]] = {}
    for tile, dx, dy in args.reading_error:
        if not (float(tile).is_integer() and 0 <= tile < n_tiles):
            raise GlassgaugeError(f"--reading-error: expected a tile number 0..{n_tiles - 1}, got {tile:g}")
        errors[int(tile)] = (dx, dy)
    return errors


def _run_simulate(args: argparse.Namespace) -> int:
    for name in ("width_mm", "height_mm", "thickness_mm"):
        value = getattr(args, name)
        if not 0 < value <= 10_000:
            raise GlassgaugeError(f"--{name.replace('_', '-')}: expected a size in (0, 10000] mm, got {value}")
    scene = panel_scene(
        args.width_mm, args.height_mm, args.thickness_mm, material=args.material, board_bits=args.board_bits
    ).with_options(downsample=args.downsample, n_frames=args.frames)
    path = simulate_mosaic(
        scene, args.out, rows=args.rows, cols=args.cols, step_mm=args.step_mm,
        stage_error_mm=args.stage_error_mm, reading_errors_mm=_reading_errors(args), seed=args.seed,
    )
    print(f"mosaic session: {path}")
    return 0


def run_mosaic_measurement(args: argparse.Namespace, mosaic: Path) -> int:
    """Measure a mosaic with the options of ``glassgauge measure``; print the summary, return the exit code.

    Shared by ``glassgauge mosaic measure`` and ``glassgauge measure`` on a
    mosaic description; the exit code is :func:`glassgauge.verdict.decide_verdict`'s.
    """
    if args.overwrite:
        raise GlassgaugeError("--overwrite: not supported for a mosaic; choose a new --out")
    if args.out.exists():
        raise GlassgaugeError(f"--out {args.out}: exists; choose a new directory")
    path = find_mosaic(mosaic)
    if path is None:
        raise GlassgaugeError(f"{mosaic}: expected a mosaic description (mosaic.json, or a folder holding one)")
    spec = load_mosaic(path)
    params = params_from_args(args)

    def on_tile(k: int, name: str) -> None:
        if not args.quiet:
            print(f"[tile {k + 1}/{len(spec.tiles)}] measuring {name}", file=sys.stderr)

    result = measure_mosaic(
        spec, params, refine=not getattr(args, "no_refine_offsets", False),
        max_pixels=max_pixels_from_args(args), on_tile=on_tile,
    )
    paths = write_mosaic_outputs(result, args.out)
    summary = summarize_panel(result)
    mean, big_u = summary.get("thickness_mean_mm"), summary.get("thickness_mean_expanded_uncertainty_mm")
    area = summary.get("measured_area_mm2")
    if isinstance(mean, float) and isinstance(area, float):
        spread = f" +- {big_u:.4f} (k = 2)" if isinstance(big_u, float) else ""
        print(f"panel thickness {mean:.4f}{spread} mm over {area / 1e6:.3f} m²")
    else:
        print("no thickness measured on the panel")
    for o in panel_warnings(summary):
        print(f"WARNING: {o}")
    print(f"report: {paths['report.html']}")
    verdict = decide_verdict(summary)
    print(f"verdict: {verdict.verdict.value} ({verdict.reason})")
    return int(verdict.exit_code)


def panel_warnings(summary: dict[str, object]) -> list[str]:
    """One line per inconsistent overlap and per tile offset left at the stage reading."""
    lines = []
    overlaps = summary.get("overlaps")
    for o in overlaps if isinstance(overlaps, list) else []:
        if not o["consistent"]:
            lines.append(f"tiles {' and '.join(o['tiles'])} disagree: chi²/N {o['chi2_reduced']:.2f}, "
                         f"mean difference {o['mean_difference_mm']:+.4f} mm")
    offsets = summary.get("offsets")
    for o in offsets if isinstance(offsets, list) else []:
        if not all(o["lateral_applied"]):
            lines.append(f"tile {o['capture']}: {o['note']}")
    return lines


def _run_measure(args: argparse.Namespace) -> int:
    return run_mosaic_measurement(args, args.mosaic)
