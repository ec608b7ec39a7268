"""Predicted (``glassgauge.plan``) against simulated thickness RMSE (issue 15).

Two parts, each a set of plate scenes built like the planning sweeps of
``bench_paper.py`` (plate30: 200 x 200 mm at 650 mm, 5 deg tilt, boards at
850 / 1000 mm, 30 frames):

``sweep``
    the planning sweep's cases at sensor binning 2 (thickness, tilt, frames,
    board spacing); each is simulated, measured with the default pipeline and
    compared with :func:`glassgauge.plan.predict` for the same station.
``decode``
    the far board at 1050 and 1100 mm (binning 2): whether the decoder
    accepts the stacks, predicted and simulated;
``limit``
    the physical limit per thickness (1-100 mm) for the standard capture at
    full resolution (30 frames, boards 850 / 1000 mm), next to what the
    current code reaches in simulation.

The prediction is made from the scene's parameters only (camera, plate,
board, frames, the solver's window); nothing of the simulation enters it.

Usage::

    .venv/bin/python bench/bench_plan.py --out bench/out/plan
    .venv/bin/python bench/bench_plan.py --only sweep --out bench/out/plan_sweep

Writes ``results.json`` and ``results.md`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_paper import make_config, prepare_scene, run_point, sweep_scene
from glassgauge.plan import CameraModel, ObjectSpec, StationSpec, camera_model, predict
from glassgauge.reconstruct.result import SolverParams
from glassgauge.simulate import builtin_scene
from glassgauge.simulate.objects import PlateObject
from glassgauge.simulate.scene import Scene

SWEEP_CASES: tuple[tuple[str, float], ...] = (
    ("thickness_mm", 2.0), ("thickness_mm", 5.0), ("thickness_mm", 10.0), ("thickness_mm", 30.0),
    ("thickness_mm", 50.0), ("thickness_mm", 80.0),
    ("tilt_deg", 0.0), ("tilt_deg", 20.0), ("tilt_deg", 30.0),
    ("frames", 1.0), ("frames", 5.0), ("frames", 10.0),
    ("spacing_mm", 50.0),
)
#: Far-board cases of the decode limit (far board at 1050 and 1100 mm, binning 2).
DECODE_CASES: tuple[tuple[str, float], ...] = (("spacing_mm", 200.0), ("spacing_mm", 250.0))
LIMIT_THICKNESSES_MM: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 80.0, 100.0)


def plan_parts(scene: Scene) -> tuple[CameraModel, ObjectSpec, StationSpec]:
    """The plan's camera, plate and station for a plate scene."""
    obj = scene.object
    if not isinstance(obj, PlateObject):
        raise ValueError(f"expected a plate scene, got {type(obj).__name__}")
    rx, ry, rz = obj.pose.rotation_deg
    if ry or rz:
        raise ValueError("plan_parts: only tilts about the camera's x axis are modelled")
    cam = replace(
        camera_model("kinect_v2", scene.sensor.downsample),
        intrinsics=scene.sensor.intrinsics,
        amplitude_at_1m=scene.radiometry.amplitude_at_1m,
        lens_blur_sigma_px=scene.sensor.lens_blur_sigma_px,
    )
    plate = ObjectSpec(
        width_mm=obj.width_mm, height_mm=obj.height_mm, thickness_mm=obj.thickness_mm,
        distance_mm=float(obj.pose.origin[2]), tilt_deg=float(rx),
        n=scene.material.n, n_group=scene.material.n_group,
    )
    board = scene.board
    station = StationSpec(
        near_mm=scene.positions[0].distance_mm, far_mm=scene.positions[1].distance_mm,
        board_width_mm=board.width_mm, board_height_mm=board.height_mm,
        bits_x=board.bits_x, bits_y=board.bits_y, phase_steps=board.phase_steps,
        phase_period_stripes=board.phase_period_stripes, n_frames=scene.n_frames,
        window_px=SolverParams().window, board_white=scene.radiometry.board_white,
        board_black=scene.radiometry.board_black, edge_margin_px=SolverParams().edge_margin_px,
    )
    return cam, plate, station


def run_case(scene: Scene, seed: int) -> dict[str, Any]:
    """Predict, then simulate and measure one scene; the record of both."""
    cam, plate, station = plan_parts(scene)
    t0 = time.process_time()
    pred = predict(cam, plate, station)
    rec: dict[str, Any] = {"predicted": pred.to_dict(), "predict_cpu_s": time.process_time() - t0}
    cfg = make_config(False, seed=seed, sweep_downsample=scene.sensor.downsample)
    t0 = time.process_time()
    point = run_point(scene, cfg, ("default",))
    rec["simulate_measure_cpu_s"] = time.process_time() - t0
    r = point.record
    rec["status"] = r.get("status")
    rec["reason"] = r.get("reason")
    for key in ("rmse_mm", "bias_mm", "measured_fraction", "coverage95", "board_fraction", "n_pixels"):
        rec[key] = r.get(key)
    m, region = point.measurement, point.region
    if m is not None and region is not None:
        kept = region & m.measured & np.isfinite(m.uncertainty_mm)
        # What the measurement states: the median uncertainty and its budget's terms.
        rec["stated_uncertainty_mm"] = float(np.median(m.uncertainty_mm[kept])) if kept.any() else None
        rec["budget"] = dict(m.uncertainty_budget)
        truth = point.capture.ground_truth if point.capture is not None else None
        if truth is not None:
            # The patcher's holes (the emitter's glare on the front face) are outside the noise model.
            rest = kept & ~np.asarray(m.holes, dtype=bool)
            err = (m.thickness_mm - truth.thickness_mm)[rest]
            err = err[np.isfinite(err)]
            rec["rmse_outside_holes_mm"] = float(np.sqrt(np.mean(err**2))) if err.size else None
            rec["hole_fraction"] = float((kept & np.asarray(m.holes, dtype=bool)).sum() / max(int(region.sum()), 1))
    sim = rec["rmse_mm"]
    if rec["status"] == "ok" and sim is not None and math.isfinite(sim) and sim > 0:
        rec["ratio"] = pred.rmse_noise_mm / sim
    return rec


def _f(x: Any, d: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{d}f}" if isinstance(x, float) else str(x)


def sweep_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| case | value | predicted RMSE mm | simulated RMSE mm | bias mm | predicted / simulated | "
        "simulated RMSE outside holes mm | measured holes | "
        "predicted measured fraction | simulated measured fraction | stated u mm (median) | coverage95 | "
        "decodes: predicted / simulated |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = r["predicted"]
        sim_ok = "yes" if r["status"] == "ok" else "no"
        lines.append(
            f"| {r['case']} | {r['value']:g} | {_f(p['rmse_noise_mm'])} | {_f(r['rmse_mm'])} | {_f(r['bias_mm'])} | "
            f"{_f(r.get('ratio'), 2)} | {_f(r.get('rmse_outside_holes_mm'))} | {_f(r.get('hole_fraction'), 3)} | "
            f"{_f(p['measured_fraction'], 3)} | {_f(r['measured_fraction'], 3)} | "
            f"{_f(r.get('stated_uncertainty_mm'))} | {_f(r['coverage95'], 3)} | "
            f"{'yes' if p['decodes'] else 'no'} / {sim_ok} |"
        )
    return lines


def limit_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| thickness mm | predicted RMSE mm | relative % | predicted coverage | lost: exit / margin | "
        "region test detect prob. | predicted measured fraction | simulated RMSE mm | bias mm | "
        "simulated measured fraction | outside holes mm | stated u mm | coverage95 | status |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = r["predicted"]
        t = p["thickness_mm"]
        lines.append(
            f"| {t:g} | {_f(p['rmse_noise_mm'])} | {_f(100 * p['rmse_noise_mm'] / t, 2)} | {_f(p['coverage'], 3)} | "
            f"{_f(p['lost_exit'], 3)} / {_f(p['lost_margin'], 3)} | {_f(p['detect_fraction'], 3)} | "
            f"{_f(p['measured_fraction'], 3)} | {_f(r['rmse_mm'])} | {_f(r['bias_mm'])} | "
            f"{_f(r['measured_fraction'], 3)} | {_f(r.get('rmse_outside_holes_mm'))} | "
            f"{_f(r.get('stated_uncertainty_mm'))} | {_f(r['coverage95'], 3)} | {r['status']} |"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/plan"))
    ap.add_argument("--only", default="sweep,decode,limit,predicted",
                    help="comma list of sweep, decode, limit, predicted")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limit-downsample", type=int, default=1, help="sensor binning of the limit table")
    ap.add_argument("--limit-thicknesses", default=",".join(f"{t:g}" for t in LIMIT_THICKNESSES_MM),
                    help="comma list of the limit table's thicknesses, mm")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"seed": args.seed}
    md: list[str] = []
    base = builtin_scene("plate30")
    cfg = make_config(False, seed=args.seed)
    sweep_base = prepare_scene(base, cfg, downsample=2)
    for part, cases in (("sweep", SWEEP_CASES), ("decode", DECODE_CASES)):
        if part not in parts:
            continue
        rows = []
        for name, value in cases:
            rec = run_case(sweep_scene(sweep_base, name, value), args.seed)
            rec.update(case=name, value=value)
            rows.append(rec)
            print(f"{name}={value:g}: predicted {rec['predicted']['rmse_noise_mm']:.4f} simulated {rec['rmse_mm']} "
                  f"decodes {rec['predicted']['decodes']} / {rec['status']}", file=sys.stderr, flush=True)
        ratios = [r["ratio"] for r in rows if "ratio" in r]
        agree = sum(1 for r in rows if r["predicted"]["decodes"] == (r["status"] == "ok"))
        results[part] = {"rows": rows, "ratios": ratios}
        within = sum(1 for q in ratios if abs(q - 1) <= 0.3)
        md += [f"## Predicted vs simulated, {part} cases (binning 2, seed {args.seed})", ""]
        md += sweep_table(rows)
        md += ["", f"RMSE within 30 %: {within} of {len(ratios)} measured cases (ratio = predicted / simulated); "
               f"decodability predicted right on {agree} of {len(rows)}.", ""]
    if "limit" in parts:
        limit_base = prepare_scene(base, cfg, downsample=args.limit_downsample)
        rows = []
        for t in [float(v) for v in args.limit_thicknesses.split(",") if v.strip()]:
            rec = run_case(sweep_scene(limit_base, "thickness_mm", t), args.seed)
            rows.append(rec)
            print(f"limit {t:g} mm: predicted {rec['predicted']['rmse_noise_mm']:.4f} simulated {rec['rmse_mm']}",
                  file=sys.stderr, flush=True)
        results["limit"] = {"rows": rows, "downsample": args.limit_downsample}
        md += [
            f"## Physical limit per thickness (30 frames, boards 850 / 1000 mm, binning {args.limit_downsample})",
            "",
        ]
        md += limit_table(rows)
        md += [""]
    if "predicted" in parts:
        # The model alone (no simulation) for both standard board pairs, full resolution and binning 2.
        rows = []
        for binning in (1, 2):
            for near, far in ((850.0, 1000.0), (1000.0, 1300.0)):
                scene = prepare_scene(base, cfg, downsample=binning)
                scene = replace(scene, positions=(replace(scene.positions[0], distance_mm=near),
                                                  replace(scene.positions[1], distance_mm=far)))
                for t in LIMIT_THICKNESSES_MM:
                    cam, plate, station = plan_parts(sweep_scene(scene, "thickness_mm", t))
                    p = predict(cam, plate, station).to_dict()
                    rows.append({"binning": binning, "near_mm": near, "far_mm": far, **p})
        results["predicted"] = rows
        md += [
            "## Predicted limit, 30 frames (model only)",
            "",
            "| binning | boards mm | thickness mm | RMSE mm | coverage | measured fraction | decodes |",
            "|---|---|---|---|---|---|---|",
        ]
        md += [
            f"| {r['binning']} | {r['near_mm']:.0f} / {r['far_mm']:.0f} | {r['thickness_mm']:g} | "
            f"{_f(r['rmse_noise_mm'])} | {_f(r['coverage'], 3)} | {_f(r['measured_fraction'], 3)} | {r['decodes']} |"
            for r in rows
        ]
        md += [""]
    (args.out / "results.json").write_text(json.dumps(results, indent=2, default=float), encoding="utf-8")
    (args.out / "results.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
