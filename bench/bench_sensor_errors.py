"""Benchmark of the sensor systematic errors: each alone and all together, without and with correction.

Scenes: ``plate30`` (30 mm N-BK7, 5 deg), ``pmma12`` (12 mm PMMA, tilted 8 deg
about x and 4 deg about y) and ``wedge`` (3 deg N-BK7 wedge). Errors
(``glassgauge.simulate.sensor_errors``, the ``realistic`` preset's values):
``drift`` (3 mm warm-up, tau 240 s, recordings 300 s apart, 0.5 mm tilt),
``amplitude`` (3 mm black to white), ``wiggle`` (2 mm, period 625 mm),
``multipath`` (gain 0.3: about a 1 % second return), ``realistic`` (all),
``realistic_retro`` (all, retroreflective board).

"off": ``CorrectionParams(drift=False, stage=False, amplitude=False, multipath=False,
reference_residual=False)``
(the measured errors still enter the uncertainty); "on": the defaults, plus
the depth curve of a simulated stage sweep (``calibrate-depth``) where the
scene has wiggling. Every reference also records ``frames`` depth frames under
the black board (capture format 2) for the amplitude correction. Full decode
chain, default solver and patcher.

Usage::

    python bench/bench_sensor_errors.py --downsample 2 --frames 10
    python bench/bench_sensor_errors.py --scenes plate30 --errors none realistic
    python bench/bench_sensor_errors.py --curve /tmp/curve.json   # the sweep's curve kept (or reused)

Writes ``bench/out/sensor_errors.json`` and ``bench/out/sensor_errors.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from glassgauge.camera import pixel_rays
from glassgauge.metrics import coverage, thickness_error_stats
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct.corrections import CorrectionParams
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.depth_curve import fit_depth_curve, read_depth_curve, write_depth_curve
from glassgauge.simulate import MaterialSpec, PlateObject, Pose, Scene, builtin_scene, simulate_capture
from glassgauge.simulate.sensor_errors import PRESETS, SensorErrors, sweep_scene

OUT = Path(__file__).resolve().parent / "out"

ERRORS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "none": ({}, {}),
    "drift": (
        {k: PRESETS["realistic"]["errors"][k] for k in ("drift_mm", "drift_time_constant_s", "drift_tilt_mm")},
        {},
    ),
    "amplitude": ({"amplitude_offset_mm": PRESETS["realistic"]["errors"]["amplitude_offset_mm"]}, {}),
    "wiggle": ({}, {k: PRESETS["realistic"]["noise"][k] for k in ("wiggle_amplitude_mm", "wiggle_period_mm")}),
    "multipath": ({}, {"multipath_gain": PRESETS["realistic"]["noise"]["multipath_gain"]}),
    "realistic": (PRESETS["realistic"]["errors"], PRESETS["realistic"]["noise"]),
    "realistic_retro": (
        {**PRESETS["realistic"]["errors"], "retroreflective_board": True},
        PRESETS["realistic"]["noise"],
    ),
}


def pmma12() -> Scene:
    return Scene(
        name="pmma12",
        description="12 mm PMMA plate, 200 x 200 mm, at 650 mm, tilted 8 deg about x and 4 deg about y",
        object=PlateObject(200.0, 200.0, 12.0, pose=Pose((0.0, 0.0, 650.0), (8.0, 4.0, 0.0))),
        material=MaterialSpec(name="PMMA", n=1.485, n_group=1.50),
    )


def scene_for(name: str, error: str, downsample: int, frames: int) -> Scene:
    base = pmma12() if name == "pmma12" else builtin_scene(name)
    base = base.with_options(downsample=downsample, n_frames=frames)
    errs, noise = ERRORS[error]
    # Protocol: the references also record depth under the black board (amplitude-offset correction).
    errors = SensorErrors(**errs, dark_depth_frames=frames)
    return replace(base, sensor_errors=errors, noise=replace(base.noise, **noise))


def depth_curve(downsample: int, frames: int, seed: int, stop_mm: float = 850.0) -> Any:
    """The wiggling curve of a simulated stage sweep (650 mm on, 25 mm steps up to ``stop_mm``) of the same camera.

    The default reaches 1500 mm of path: the board-glass second return at the
    far position (about ``D_K + t_K``, 1340-1370 mm for plate30 and pmma12)
    needs the curve there (reconstruct/multipath.py); until 2026-12-17 the
    sweep stopped at 625 mm (paths up to 1307 mm).
    """
    base = builtin_scene("plate30").with_options(downsample=downsample, n_frames=frames)
    noise = {k: PRESETS["realistic"]["noise"][k] for k in ("wiggle_amplitude_mm", "wiggle_period_mm")}
    # Depth alone is used: a board of two coarse stripes keeps the sweep's IR images few.
    base = replace(
        base,
        noise=replace(base.noise, **noise),
        board=BoardPatternSpec(bits_x=2, bits_y=2, phase_steps=0, inverse=False),
    )
    cap = simulate_capture(sweep_scene(base, np.arange(0.0, stop_mm, 25.0), start_mm=650.0), seed=seed)
    paths = [depth_stack_to_path(p.reference.depth_mm, cap.sensor)[0] for p in cap.positions]
    return fit_depth_curve(
        paths, [float(p.stage_mm) for p in cap.positions], pixel_rays(cap.sensor.intrinsics), source="bench sweep"
    )


def evaluate(cap: Any, m: Any) -> dict[str, Any]:
    truth = cap.ground_truth
    region = np.asarray(truth.masks["object"], bool) & m.valid
    st = thickness_error_stats(m.thickness_mm, truth.thickness_mm, region)
    return {
        "rmse_mm": st["rmse_mm"],
        "bias_mm": st["bias_mm"],
        "coverage95": coverage(m.thickness_mm, truth.thickness_mm, m.uncertainty_mm, 0.95, mask=region),
        "n_px": st["n_pixels"],
        "u_median_mm": float(np.nanmedian(m.uncertainty_mm[region])) if region.any() else float("nan"),
        "budget": m.uncertainty_budget,
        "exit_mode": m.message,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["plate30", "pmma12", "wedge"])
    ap.add_argument("--errors", nargs="+", default=list(ERRORS))
    ap.add_argument("--downsample", type=int, default=2)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tag", default="")
    ap.add_argument("--sweep-stop-mm", type=float, default=850.0, help="last stage reading of the sweep (exclusive)")
    ap.add_argument("--curve", type=Path, help="depth-curve file: read if it exists, else the sweep's written there")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    curve = None
    if any(e in ("wiggle", "realistic", "realistic_retro") for e in args.errors):
        t0 = time.perf_counter()
        if args.curve is not None and args.curve.exists():
            curve = read_depth_curve(args.curve)
        else:
            curve = depth_curve(args.downsample, args.frames, args.seed + 100, args.sweep_stop_mm)
            if args.curve is not None:
                write_depth_curve(curve, args.curve)
        print(f"sweep curve {curve.range_mm} sigma {curve.sigma_mm:.3f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    rows = []
    for scene_name in args.scenes:
        for error in args.errors:
            t0 = time.perf_counter()
            cap = simulate_capture(scene_for(scene_name, error, args.downsample, args.frames), seed=args.seed)
            t_sim = time.perf_counter() - t0
            wiggly = ERRORS[error][1].get("wiggle_amplitude_mm", 0.0) > 0
            settings = {
                "off": CorrectionParams(
                    drift=False, stage=False, amplitude=False, multipath=False, reference_residual=False
                ),
                "on": CorrectionParams(depth_curve=curve if wiggly else None),
            }
            for label, corr in settings.items():
                t1 = time.perf_counter()
                m = measure(cap, MeasureParams(corrections=corr))
                row = {"scene": scene_name, "error": error, "correction": label, **evaluate(cap, m)}
                row["measure_s"] = time.perf_counter() - t1
                row["simulate_s"] = t_sim
                rows.append(row)
                print(
                    f"{scene_name:8s} {error:16s} {label:3s} rmse {row['rmse_mm']:.3f} bias {row['bias_mm']:+.3f} "
                    f"cov {row['coverage95']:.3f} u {row['u_median_mm']:.3f} n {row['n_px']}",
                    flush=True,
                )
    (OUT / f"sensor_errors{args.tag}.json").write_text(json.dumps(rows, indent=1, default=float))
    lines = [
        "| scene | error | RMSE off / on (mm) | bias off / on (mm) | coverage off / on | median u on | removed (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    base = {r["scene"]: r for r in rows if r["error"] == "none" and r["correction"] == "on"}
    for i in range(0, len(rows), 2):
        off, on = rows[i], rows[i + 1]
        ref = base.get(off["scene"])
        removed = ""
        if ref is not None and off["error"] != "none":
            effect_off = abs(off["bias_mm"] - ref["bias_mm"])
            effect_on = abs(on["bias_mm"] - ref["bias_mm"])
            removed = f"{100 * (1 - effect_on / effect_off):.0f}" if effect_off > 1e-9 else ""
        lines.append(
            f"| {off['scene']} | {off['error']} | {off['rmse_mm']:.3f} / {on['rmse_mm']:.3f} | "
            f"{off['bias_mm']:+.3f} / {on['bias_mm']:+.3f} | {off['coverage95']:.2f} / {on['coverage95']:.2f} | "
            f"{on['u_median_mm']:.3f} | {removed} |"
        )
    (OUT / f"sensor_errors{args.tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
