"""Benchmark of board decoding: position error in stripes, outliers, time.

Two sources of IR stacks:

- ``synthetic``: :func:`glassgauge.patterns.synth.view_board`, the board seen
  directly by the Kinect v2 profile (blur 0.7 px, noise 2 % + 5), at the two
  board distances of the built-in scenes;
- ``simulator``: :func:`glassgauge.simulate.simulate_capture` of a built-in
  scene (default ``plate30``), reference condition (board alone) and object
  condition (through the plate) at every board position. Truth: the board
  coordinates of the pixel-centre ray, from the placement's frame (reference)
  or ``ground_truth.board_points_mm`` (object).

For each stack and for Gray code alone and with fringes it reports the RMS
error in units of the finest stripe ``w`` per axis, the fraction of valid
pixels off by more than ``w``, the valid fraction of the pixels that see the
board, the ratio of predicted ``sigma`` to the actual RMS error, and the
decode time (median of ``--repeat`` runs, wall clock and process CPU time).
Targets (issue 4): Gray RMS <= w/sqrt(12) = 0.289 w, phase RMS <= 0.1 w,
outliers < 0.1 %, a full 512 x 424 decode in <= 0.5 s.

Results go to ``bench/out/bench_decode_<source>.json`` and ``.md``.

Usage::

    python bench/bench_decode.py                  # synthetic, full size
    python bench/bench_decode.py --source simulator --scene plate30
    python bench/bench_decode.py --scale 0.5      # reduced size, quick
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from glassgauge.camera import KINECT_V2, Intrinsics, pixel_rays, zdepth_to_path
from glassgauge.patterns import BoardPatternSpec, board_points, calibrate_board
from glassgauge.patterns.board import BoardCalibration
from glassgauge.patterns.decode import DecodeParams, decode_board
from glassgauge.patterns.synth import board_pose, intersect_board, view_board

OUT = Path(__file__).resolve().parent / "out"


def crop_intrinsics(intr: Intrinsics, scale: float) -> Intrinsics:
    """The central ``scale`` part of the image at the same pixel pitch (same stripe sampling)."""
    if scale >= 1.0:
        return intr
    w, h = max(8, round(intr.width * scale)), max(8, round(intr.height * scale))
    return replace(
        intr,
        width=w,
        height=h,
        cx=intr.cx - (intr.width - w) / 2,
        cy=intr.cy - (intr.height - h) / 2,
    )


def evaluate(name, ir, spec, x_true, y_true, seen, repeat):
    rows = []
    for mode, params in (("gray", DecodeParams(use_phase=False)), ("phase", DecodeParams())):
        if mode == "phase" and not spec.phase_steps:
            continue
        times, cpu = [], []
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            dec = decode_board(ir, spec, params)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        v = dec.valid & np.isfinite(x_true) & np.isfinite(y_true)
        row = {
            "stack": name,
            "mode": mode,
            "shape": list(ir.shape),
            "time_s": float(np.median(times)),
            "cpu_s": float(np.median(cpu)),
        }
        row["valid_fraction_of_board"] = float(v.sum() / max(1, seen.sum()))
        row["valid_off_board"] = int((dec.valid & ~seen).sum())
        for axis, est, true, w, sig in (
            ("x", dec.x_mm, x_true, spec.stripe_width_x_mm, dec.sigma_x_mm),
            ("y", dec.y_mm, y_true, spec.stripe_width_y_mm, dec.sigma_y_mm),
        ):
            e = (est - true)[v] / w
            rms = float(np.sqrt(np.mean(e**2)))
            inl = np.abs(e) <= 1.0
            row[f"rms_{axis}_w"] = rms
            row[f"rms_inliers_{axis}_w"] = float(np.sqrt(np.mean(e[inl] ** 2)))
            row[f"bias_{axis}_w"] = float(np.mean(e[inl]))
            row[f"outliers_{axis}_pct"] = float(100 * np.mean(~inl))
            row[f"sigma_over_rms_{axis}"] = float(np.median(sig[v]) / w / max(row[f"rms_inliers_{axis}_w"], 1e-12))
        rows.append(row)
        print(
            f"{name:>22s} {mode:>5s}: rms x {row['rms_x_w']:.4f} w, y {row['rms_y_w']:.4f} w; "
            f"outliers x {row['outliers_x_pct']:.3f} %, y {row['outliers_y_pct']:.3f} %; "
            f"valid {100 * row['valid_fraction_of_board']:.1f} % of board; "
            f"sigma/rms {row['sigma_over_rms_x']:.2f}, {row['sigma_over_rms_y']:.2f}; "
            f"{row['time_s']:.3f} s wall, {row['cpu_s']:.3f} s cpu",
            flush=True,
        )
    return rows


def synthetic(args):
    spec = BoardPatternSpec()
    intr = crop_intrinsics(KINECT_V2, args.scale)
    rows = []
    rng = np.random.default_rng(args.seed)
    for dist in (850.0, 1000.0):
        pose = board_pose(spec, dist, tilt_x_deg=5.0, tilt_y_deg=-10.0)
        ir, x, y = view_board(spec, intr, pose, rng=rng)
        seen = (x >= 0) & (x < spec.width_mm) & (y >= 0) & (y < spec.height_mm)
        rows += evaluate(f"synthetic {dist:.0f} mm", ir, spec, x, y, seen, args.repeat)
    return rows, []


def simulator(args):
    from glassgauge.simulate import builtin_scene, simulate_capture

    scene = builtin_scene(args.scene)
    if args.scale < 1.0:
        cam = crop_intrinsics(scene.sensor.intrinsics, args.scale)
        scene = replace(scene, sensor=replace(scene.sensor, intrinsics=cam))
    t0 = time.perf_counter()
    cap = simulate_capture(scene, seed=args.seed)
    print(f"simulated {args.scene} in {time.perf_counter() - t0:.1f} s", flush=True)
    spec = cap.board
    rays = pixel_rays(cap.sensor.intrinsics)
    rows, calib = [], []
    for i, (pos, placement) in enumerate(zip(cap.positions, scene.positions, strict=True)):
        origin, ex, ey, _ = placement.frame(spec)
        frame = BoardCalibration(origin_mm=origin, ex=ex, ey=ey)
        x, y, _ = intersect_board(rays, frame)
        seen = (x >= 0) & (x < spec.width_mm) & (y >= 0) & (y < spec.height_mm)
        rows += evaluate(f"{args.scene} {pos.name} reference", pos.reference.ir, spec, x, y, seen, args.repeat)
        bx, by = frame.board_coords(cap.ground_truth.board_points_mm[i])
        seen_obj = np.isfinite(bx) & (bx >= 0) & (bx < spec.width_mm) & (by >= 0) & (by < spec.height_mm)
        rows += evaluate(f"{args.scene} {pos.name} object", pos.object.ir, spec, bx, by, seen_obj, args.repeat)
        for mode, params in (("gray", DecodeParams(use_phase=False)), ("phase", DecodeParams())):
            calib.append(
                calibration_row(
                    f"{args.scene} {pos.name}",
                    mode,
                    pos,
                    params,
                    cap,
                    rays,
                    frame,
                    cap.ground_truth.board_points_mm[i],
                )
            )
    return rows, calib


def calibration_row(name, mode, pos, params, cap, rays, truth, board_truth_mm):
    """Calibrate from the reference capture; compare the pose and the object's B points."""
    spec, intr = cap.board, cap.sensor.intrinsics
    z = pos.reference.depth_mm.astype(np.float64)
    z[~(z > 0)] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no depth in any frame
        path = zdepth_to_path(np.nanmean(z, axis=0), intr)
    t0 = time.perf_counter()
    cal = calibrate_board(path, rays, decode_board(pos.reference.ir, spec, params))
    t_cal = time.perf_counter() - t0
    pts = board_points(cal, decode_board(pos.object.ir, spec, params))
    err = np.linalg.norm(pts - board_truth_mm, axis=-1)
    err = err[np.isfinite(err)]
    centre = (spec.width_mm / 2, spec.height_mm / 2)
    row = {
        "position": name,
        "mode": mode,
        "normal_err_deg": float(np.degrees(np.arccos(min(1.0, float(cal.normal @ truth.normal))))),
        "plane_offset_err_mm": cal.plane_offset_mm - truth.plane_offset_mm,
        "centre_err_mm": float(np.linalg.norm(cal.points(*centre) - truth.points(*centre))),
        "plane_rms_mm": cal.plane_rms_mm,
        "map_rms_mm": cal.map_rms_mm,
        "b_err_rms_mm": float(np.sqrt(np.mean(err**2))),
        "b_err_median_mm": float(np.median(err)),
        "b_err_p99_mm": float(np.percentile(err, 99)),
        "calibrate_s": t_cal,
    }
    print(
        f"{name:>22s} {mode:>5s} calibration: normal {row['normal_err_deg']:.4f} deg, "
        f"plane offset {row['plane_offset_err_mm']:+.3f} mm, centre {row['centre_err_mm']:.3f} mm, "
        f"plane rms {cal.plane_rms_mm:.3f} mm, map rms {cal.map_rms_mm:.3f} mm; object B points: "
        f"rms {row['b_err_rms_mm']:.3f}, median {row['b_err_median_mm']:.3f}, "
        f"p99 {row['b_err_p99_mm']:.3f} mm",
        flush=True,
    )
    return row


def markdown_table(rows, keys):
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = (f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys)
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", choices=("synthetic", "simulator"), default="synthetic")
    parser.add_argument("--scene", default="plate30")
    parser.add_argument("--scale", type=float, default=1.0, help="central crop of the image, same pixel pitch")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows, calib = synthetic(args) if args.source == "synthetic" else simulator(args)
    OUT.mkdir(parents=True, exist_ok=True)
    stem = OUT / f"bench_decode_{args.source}"
    stem.with_suffix(".json").write_text(
        json.dumps({"args": vars(args), "rows": rows, "calibration": calib}, indent=2) + "\n"
    )
    keys = [
        "stack",
        "mode",
        "rms_x_w",
        "rms_y_w",
        "outliers_x_pct",
        "outliers_y_pct",
        "valid_fraction_of_board",
        "sigma_over_rms_x",
        "sigma_over_rms_y",
        "time_s",
        "cpu_s",
    ]
    lines = markdown_table(rows, keys)
    if calib:
        lines += ["", *markdown_table(calib, list(calib[0]))]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {stem}.json and .md")


if __name__ == "__main__":
    main()
