"""Mosaic benchmark: a 1200 x 800 x 10 mm soda-lime panel in 2 x 2 stage-moved tiles, stitched.

Usage::

    python bench/bench_mosaic.py --out bench/out/mosaic            # simulate (about 2 min per tile) and measure
    python bench/bench_mosaic.py --out bench/out/mosaic --reuse    # measure an existing session again

Prints the panel summary (RMSE, coverage of the 95 % interval, per-overlap
chi-square), the error by the number of tiles measuring a sample (the check
that stitching seams do not show in the error map) and the refinement of the
stage offsets. The same tile measurements are then stitched again with a
known error added to one tile's stage reading (``--reading-error``, default
3 mm along the stage's y axis on tile 1, across the panel's top edge that
tiles 0 and 1 both see): the refinement must recover it within its stated
standard deviation, and leave the component along the edge at the reading.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from glassgauge.mosaic import MosaicResult, MosaicTile, load_mosaic, measure_mosaic, summarize_panel
from glassgauge.mosaic.measure import stitch_mosaic
from glassgauge.mosaic.outputs import write_mosaic_outputs
from glassgauge.simulate.mosaic import panel_scene, simulate_mosaic


def _print_panel(result: MosaicResult, label: str) -> None:
    summary = summarize_panel(result)
    keys = ("thickness_mean_mm", "thickness_mean_expanded_uncertainty_mm", "thickness_mean_u_noise_mm",
            "thickness_mean_u_tile_mm", "thickness_mean_u_station_mm", "thickness_rmse_mm", "thickness_bias_mm",
            "uncertainty_coverage_95", "measured_fraction_of_glass", "rmse_single_mm", "rmse_overlap_mm",
            "overlaps_consistent", "panel_extent_mm", "lateral_determined_from_data", "lateral_thickness_effect_mm")
    print(f"== {label}")
    print(json.dumps({k: summary.get(k) for k in keys}))
    print(f"  lateral: {summary.get('lateral_note')}")
    for o in result.panel.overlaps:
        in_se = o.mean_difference_mm / o.mean_difference_noise_std_mm
        print(f"  overlap {o.tile_a}/{o.tile_b}: {o.n_points} points, chi2/N {o.chi2_reduced:.3f}, p {o.p_value:.3f}, "
              f"mean difference {o.mean_difference_mm:+.4f} +- {o.mean_difference_std_mm:.4f} mm "
              f"(noise se {o.mean_difference_noise_std_mm:.4f}: {in_se:+.1f} se), p(mean) {o.mean_p_value:.3f}")
    net = result.panel.tile_offsets
    if net is not None:
        offsets = ", ".join(f"{n} {b:+.4f} +- {s:.4f}" for n, b, s in zip(net.names, net.offset_mm, net.std_mm,
                                                                           strict=True))
        print(f"  tile offsets in the overlaps (not applied): {offsets} mm; loops chi2 {net.chi2:.2f} / {net.dof}, "
              f"p {net.p_value:.3f}")
    panel = result.panel
    if panel.truth_mm is not None:
        err = panel.thickness_mm - panel.truth_mm
        for tile, m in zip(result.spec.tiles, result.tiles, strict=True):
            truth = m.ground_truth_thickness_mm
            if truth is not None:
                e = (m.thickness_mm - truth)[m.valid & np.isfinite(truth)]
                print(f"  {tile.capture.name}: bias against the truth {e.mean():+.4f} mm over its own pixels")
        for count in range(1, int(panel.tile_count.max()) + 1):
            where = (panel.tile_count == count) & np.isfinite(err)
            if where.any():
                e = err[where]
                rmse = float(np.sqrt(np.mean(e**2)))
                print(f"  tiles {count}: {where.sum()} samples, bias {e.mean():+.4f} mm, RMSE {rmse:.4f} mm")
    ref = result.refinement
    if ref is None:
        return
    print(f"  refinement: {ref.iterations} iterations, converged {ref.converged}, edge overlaps {ref.edge_overlaps}")
    for c in ref.corrections:
        print(f"  {c.name}: lateral a {c.lateral_mm[0]:+.3f} +- {c.lateral_std_mm[0]:.3f} ({c.lateral_determined[0]}), "
              f"b {c.lateral_mm[1]:+.3f} +- {c.lateral_std_mm[1]:.3f} ({c.lateral_determined[1]}), "
              f"normal {c.normal_mm:+.4f} +- {c.normal_std_mm:.4f} mm, "
              f"tilt {c.tilt_mrad[0]:+.4f} {c.tilt_mrad[1]:+.4f} mrad")
    for j in range(len(ref.corrections)):
        for k in range(j + 1, len(ref.corrections)):
            for axis in (0, 1):
                value, std = ref.relative(j, k, axis)
                if np.isfinite(value):
                    print(f"  relative {ref.corrections[j].name} - {ref.corrections[k].name} along {'ab'[axis]}: "
                          f"{value:+.3f} +- {std:.3f} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--reuse", action="store_true", help="measure an existing session")
    ap.add_argument("--downsample", type=int, default=1)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reading-error", type=float, nargs=3, default=(1, 0.0, 3.0), metavar=("TILE", "DX", "DY"))
    args = ap.parse_args()
    session = args.out / "session"
    t0 = time.perf_counter()
    if not args.reuse:
        bits = 7 if args.downsample == 1 else 6
        scene = panel_scene(1200.0, 800.0, 10.0, board_bits=bits).with_options(
            downsample=args.downsample, n_frames=args.frames
        )
        simulate_mosaic(scene, session, rows=2, cols=2, step_mm=(600.0, 400.0), seed=args.seed)
    t1 = time.perf_counter()
    result = measure_mosaic(session / "mosaic.json")
    t2 = time.perf_counter()
    out = args.out / f"result-{time.strftime('%Y%m%d-%H%M%S')}"
    write_mosaic_outputs(result, out)
    _print_panel(result, "exact stage readings, refined")
    spec = load_mosaic(session / "mosaic.json")
    k, dx, dy = int(args.reading_error[0]), args.reading_error[1], args.reading_error[2]
    tiles = list(spec.tiles)
    tiles[k] = MosaicTile(tiles[k].capture, (tiles[k].offset_mm[0] + dx, tiles[k].offset_mm[1] + dy))
    wrong = replace(spec, tiles=tuple(tiles))
    for refine in (False, True):
        again = stitch_mosaic(wrong, result.tiles, result.intrinsics, result.params, refine=refine)
        label = f"reading of tile {k} off by ({dx:+g}, {dy:+g}) mm, {'refined' if refine else 'as given'}"
        _print_panel(again, label)
    t3 = time.perf_counter()
    print(f"simulate {t1 - t0:.1f} s, measure {t2 - t1:.1f} s, stitch again {t3 - t2:.1f} s; outputs in {out}")


if __name__ == "__main__":
    main()
