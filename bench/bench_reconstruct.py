"""Benchmark of the reconstruction on the simulator's scenes.

For each scene: thickness RMSE and mean bias over the object (eroded by
``--erode`` pixels, holes excluded; for ``step`` also a 3-pixel band at the
steps), front-surface position error, coverage of the 95 % interval, and the
time of the default and paper solvers side by side. ``plate30`` also gets the
refractive-index estimate from a known-thickness region.

Two sources of board points: ``truth`` uses the simulator's exact board points
with the simulated (noisy, averaged) depth, which isolates the reconstruction;
``decode`` runs the whole chain (patterns decoding, board calibration), which
needs full resolution for the 3 mm Gray stripes. Simulated captures are cached
under ``bench/out/captures``.

Usage::

    python bench/bench_reconstruct.py --downsample 2 --scenes plate30 wedge
    python bench/bench_reconstruct.py --downsample 1 --board decode --paper

Writes ``bench/out/reconstruct.json`` and ``bench/out/reconstruct.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from glassgauge.camera import pixel_rays
from glassgauge.capture import Material, read_capture, write_capture
from glassgauge.reconstruct import (
    SolverParams,
    compute_light_paths,
    depth_stack_to_path,
    light_paths_from_capture,
    reconstruct,
)
from glassgauge.simulate import builtin_scene, simulate_capture

OUT = Path(__file__).resolve().parent / "out"


def load_capture(name: str, downsample: int, n_frames: int, noise: bool, seed: int):
    path = OUT / "captures" / f"{name}_ds{downsample}_f{n_frames}_{'noise' if noise else 'clean'}_s{seed}"
    if (path / "manifest.json").exists():
        return read_capture(path)
    scene = builtin_scene(name).with_options(downsample=downsample, n_frames=n_frames, noise=noise)
    cap = simulate_capture(scene, seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_capture(cap, path, overwrite=True)
    return read_capture(path)


def evaluation_mask(cap, erode: int) -> np.ndarray:
    gt = cap.ground_truth
    m = gt.masks
    obj = m["object"] & m.get("transmitted", m["object"])
    obj = ndimage.binary_erosion(obj, iterations=erode) if erode else obj
    return obj & ~m.get("hole", np.zeros_like(obj)) & np.isfinite(gt.thickness_mm)


def step_band(truth: np.ndarray, width: int = 3) -> np.ndarray:
    t = np.where(np.isfinite(truth), truth, np.nanmedian(truth))
    gy, gx = np.gradient(t)
    jump = np.hypot(gx, gy) > 0.5
    return ndimage.binary_dilation(jump, iterations=width)


def light_paths(cap, source: str):
    gt = cap.ground_truth
    if source == "decode":
        return light_paths_from_capture(cap)
    rays = pixel_rays(cap.sensor.intrinsics)
    d, sd, _ = depth_stack_to_path(cap.positions[0].object.depth_mm, cap.sensor)
    obj = gt.masks["object"] & gt.masks.get("transmitted", gt.masks["object"])
    return compute_light_paths(
        rays, gt.board_points_mm, d,
        sigma_path_mm=np.where(np.isfinite(sd), sd, np.inf), sigma_board_mm=0.0,
        valid=obj & np.isfinite(sd), mount=gt.masks.get("mount"),
    )


def evaluate(rec, cap, mask) -> dict[str, float]:
    gt = cap.ground_truth
    err = rec.thickness_mm - gt.thickness_mm
    sel = mask & np.isfinite(err)
    front = np.linalg.norm(rec.front_mm - gt.front_mm, axis=-1)
    inside = np.abs(err) <= 1.96 * rec.uncertainty_mm
    return {
        "rmse_mm": float(np.sqrt(np.mean(err[sel] ** 2))),
        "bias_mm": float(np.mean(err[sel])),
        "p95_abs_mm": float(np.percentile(np.abs(err[sel]), 95)),
        "measured_fraction": float(sel.sum() / max(mask.sum(), 1)),
        "coverage95": float(inside[sel].mean()),
        "median_sigma_mm": float(np.median(rec.uncertainty_mm[sel])),
        "front_error_median_mm": float(np.nanmedian(front[sel])),
        "position_determined": bool(rec.position_determined),
        "position_source": rec.position_source,
        "position_std_mm": float(rec.position_std_mm),
        "converged": bool(rec.converged),
        "iterations": int(rec.iterations),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["plate30", "plate25", "wedge", "curved", "step"])
    ap.add_argument("--downsample", type=int, default=2)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--board", choices=["truth", "decode"], default="truth")
    ap.add_argument("--erode", type=int, default=2)
    ap.add_argument("--window", type=int, default=9)
    ap.add_argument("--paper", action="store_true", help="also run the paper solver")
    ap.add_argument("--paper-iterations", type=int, default=300)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tag", default="", help="suffix of the output file names")
    ap.add_argument("--cue", choices=["auto", "mount", "data", "none"], default="auto", help="position cue")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    results = {}
    for name in args.scenes:
        t0 = time.perf_counter()
        cap = load_capture(name, args.downsample, args.frames, True, args.seed)
        t_sim = time.perf_counter() - t0
        mask = evaluation_mask(cap, args.erode)
        if name == "step":
            mask &= ~step_band(cap.ground_truth.thickness_mm)
        t0 = time.perf_counter()
        lp = light_paths(cap, args.board)
        row: dict[str, object] = {
            "capture_s": t_sim, "light_paths_s": time.perf_counter() - t0, "pixels": int(mask.sum())
        }
        params = SolverParams(window=args.window, position_cue=args.cue)
        t0 = time.perf_counter()
        rec = reconstruct(lp, cap.material, params)
        row["default_s"] = time.perf_counter() - t0
        row["default"] = evaluate(rec, cap, mask)
        row["default"]["message"] = rec.message  # type: ignore[index]
        if args.paper:
            t0 = time.perf_counter()
            paper = SolverParams(solver="paper", paper_iterations=args.paper_iterations)
            rp = reconstruct(lp, cap.material, paper)
            row["paper_s"] = time.perf_counter() - t0
            row["paper"] = evaluate(rp, cap, mask)
            row["paper"]["message"] = rp.message  # type: ignore[index]
        if name == "plate30":
            region = ndimage.binary_erosion(mask, iterations=4)
            t0 = time.perf_counter()
            est = reconstruct(
                lp, Material(None, None), params,
                known_thickness_mm=float(np.nanmedian(cap.ground_truth.thickness_mm[region])),
                known_region=region,
            )
            row["index"] = {
                "n_group": est.n_group, "n_group_std": est.n_std, "n": est.n,
                "true_n_group": cap.material.n_group, "true_n": cap.material.n,
                "error_n_group": est.n_group - float(cap.material.n_group),
                "seconds": time.perf_counter() - t0,
            }
        results[name] = row
        print(name, json.dumps(row, default=float, indent=1))
    OUT.mkdir(parents=True, exist_ok=True)
    meta = vars(args)
    payload = json.dumps({"args": meta, "results": results}, indent=2, default=float)
    (OUT / f"reconstruct{args.tag}.json").write_text(payload)
    lines = [
        f"# Reconstruction benchmark (downsample {args.downsample}, {args.frames} frames, board {args.board}, "
        f"window {args.window}, cue {args.cue})",
        "",
        "| scene | px | RMSE mm | bias mm | coverage95 | front err mm | position | default s | paper RMSE | paper s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in results.items():
        d = row["default"]
        p = row.get("paper", {})
        lines.append(
            f"| {name} | {row['pixels']} | {d['rmse_mm']:.4f} | {d['bias_mm']:+.4f} | {d['coverage95']:.3f} | "
            f"{d['front_error_median_mm']:.3f} | {d['position_source']} | {row['default_s']:.2f} | "
            f"{p.get('rmse_mm', float('nan')):.4f} | {row.get('paper_s', float('nan')):.2f} |"
        )
    if "plate30" in results and "index" in results["plate30"]:
        ix = results["plate30"]["index"]
        lines += ["", f"plate30 index from a known region: n_g = {ix['n_group']:.5f} +- {ix['n_group_std']:.5f} "
                  f"(true {ix['true_n_group']}), error {ix['error_n_group']:+.5f}"]
    (OUT / f"reconstruct{args.tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
