"""Time and peak memory of simulating a capture set (issue 3 target: 20 s, 2 GB, 2 cores).

Usage::

    .venv/bin/python bench/bench_simulate.py                  # default: plate30, 512 x 424, 30 frames
    .venv/bin/python bench/bench_simulate.py --downsample 4 --frames 3   # quick check

Writes ``bench/out/bench_simulate.json`` and ``.md``. Peak memory is the
process's maximum resident set size (``resource.getrusage``), which includes
the interpreter and libraries (measured before the run and reported too).
``cpu_s`` is ``time.process_time()`` (all threads of the process), the
measure to compare on a shared machine; ``wall_s`` depends on the load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from glassgauge.camera import ray_norm_factor
from glassgauge.simulate import builtin_scene, simulate_capture


def _rss_mb() -> float:
    # ru_maxrss is in KiB on Linux.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default="plate30")
    parser.add_argument("--downsample", type=int, default=1)
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()

    scene = builtin_scene(args.scene).with_options(downsample=args.downsample, n_frames=args.frames)
    rss_before = _rss_mb()
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    capture = simulate_capture(scene, seed=args.seed)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    h, w = capture.shape
    gt = capture.ground_truth
    assert gt is not None  # the simulator always writes ground truth
    obj = gt.masks["object"]
    holes = {
        name: int((gt.masks[name] & obj).sum())
        for name in (
            "hole",
            "hole_saturated",
            "hole_unwrap",
            "hole_low_amplitude",
            "hole_range",
            "hole_flying",
            "mixed",
            "specular",
        )
        if name in gt.masks
    }
    norm = ray_norm_factor(capture.sensor.intrinsics)
    noise = {}
    for pos in capture.positions:
        for cond_name, cond in pos.conditions.items():
            d = cond.depth_mm.astype(np.float64) * norm
            ok = (d > 0).all(axis=0) & ~gt.masks["mixed"] & ~gt.masks["specular"]
            ok &= obj if cond_name == "object" else gt.masks[f"board_{pos.name}"] & ~obj & ~gt.masks["mount"]
            if cond.n_frames > 1 and ok.any():
                noise[f"{pos.name}/{cond_name}"] = round(float(np.median(d.std(axis=0, ddof=1)[ok])), 3)
    n_ir = sum(p.reference.n_patterns + p.object.n_patterns for p in capture.positions)
    n_depth = sum(p.reference.n_frames + p.object.n_frames for p in capture.positions)
    result = {
        "scene": scene.name,
        "size": f"{w} x {h}",
        "positions": len(capture.positions),
        "depth_frames": n_depth,
        "ir_images": n_ir,
        "supersample": scene.sensor.supersample,
        "object_px": int(obj.sum()),
        "holes_in_object_px": holes,
        "depth_std_per_frame_median_mm": noise,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "peak_rss_mb": round(_rss_mb(), 1),
        "rss_before_mb": round(rss_before, 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_simulate.json").write_text(json.dumps(result, indent=2) + "\n")
    flat = {k: v for k, v in result.items() if not isinstance(v, dict)}
    md = [
        "| " + " | ".join(flat) + " |",
        "|" + "---|" * len(flat),
        "| " + " | ".join(map(str, flat.values())) + " |",
    ]
    for key in ("holes_in_object_px", "depth_std_per_frame_median_mm"):
        md += ["", f"{key}:", "", "| " + " | ".join(result[key]) + " |", "|" + "---|" * len(result[key])]
        md.append("| " + " | ".join(map(str, result[key].values())) + " |")
    (args.out / "bench_simulate.md").write_text("\n".join(md) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
