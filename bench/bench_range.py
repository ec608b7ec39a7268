"""Thin plates and thick blocks (issue 15): accuracy and where the unmeasured glass goes.

The planning sweep's plate scenes (plate30 / plate30_nomount: 200 x 200 mm at
650 mm, 5 deg tilt, boards at 850 / 1000 mm, 30 frames) at each thickness,
simulated (seed 0) and measured with the default pipeline. Scored on

``glass``
    the glass pixels eroded by 2 px, as in the planning sweeps;
``through``
    the glass pixels whose light leaves through the back face and meets the
    board at every position (eroded by 2 px): the pixels the measurement can
    reach. The glass outside it is split into ``lost_side`` (the ray leaves
    through a side face or is totally reflected: thick blocks near their
    edge) and ``lost_board`` (it misses a board).

Of ``through``, the unmeasured pixels are split into ``holes`` (depth holes
left unfilled), ``undecoded`` (a board position does not decode there) and
``other`` (the solver's masks: margins, clipping).

Usage::

    python bench/bench_range.py --out bench/out/range [--downsample 2] [--thickness 2 100]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from glassgauge.capture import CaptureSet
from glassgauge.metrics import coverage
from glassgauge.patterns import decode_board
from glassgauge.pipeline import measure
from glassgauge.simulate import builtin_scene, simulate_capture

THICKNESSES_MM = (1.0, 2.0, 3.0, 5.0, 10.0, 50.0, 80.0, 100.0)


def regions(capture: CaptureSet, erode_px: int = 2) -> dict[str, np.ndarray]:
    """The scoring regions of the module docstring from the capture's ground truth."""
    gt = capture.ground_truth
    if gt is None:
        raise ValueError("capture without ground truth")
    m = gt.masks
    glass = m["object"] & np.isfinite(gt.thickness_mm)
    exits = glass & m["transmitted"] & ~m["tir"]
    through = exits.copy()
    for pos in capture.positions:
        through &= m[f"board_{pos.name}"]
    ev_glass = ndimage.binary_erosion(glass, iterations=erode_px)
    ev_through = ndimage.binary_erosion(through, iterations=erode_px)
    return {
        "glass": ev_glass,
        "through": ev_through,
        "lost_side": ev_glass & ~exits,
        "lost_board": ev_glass & exits & ~through,
        "lost_beside": ev_glass & through & ~ev_through,
    }


def run_case(base: str, thickness_mm: float, downsample: int, seed: int) -> dict[str, Any]:
    """Simulate and measure one plate; accuracy on both regions and the loss breakdown."""
    scene = builtin_scene(base).with_options(downsample=downsample, n_frames=30)
    scene = replace(scene, object=replace(scene.object, thickness_mm=float(thickness_mm)))
    t0 = time.perf_counter()
    capture = simulate_capture(scene, seed=seed)
    t1 = time.perf_counter()
    m = measure(capture)
    t2 = time.perf_counter()
    gt = capture.ground_truth
    reg = regions(capture)
    meas = np.asarray(m.measured, dtype=bool)
    err = np.where(meas, m.thickness_mm - gt.thickness_mm, np.nan)
    rec: dict[str, Any] = {"scene": base, "thickness_mm": thickness_mm, "simulate_s": t1 - t0, "measure_s": t2 - t1}
    for name in ("glass", "through"):
        r = reg[name]
        e = err[r & meas]
        rec[name] = {
            "pixels": int(r.sum()),
            "measured_fraction": float(meas[r].mean()) if r.any() else float("nan"),
            "rmse_mm": float(np.sqrt(np.mean(e * e))) if e.size else float("nan"),
            "bias_mm": float(np.mean(e)) if e.size else float("nan"),
            "coverage95": float(coverage(np.where(meas, m.thickness_mm, np.nan), gt.thickness_mm,
                                         m.uncertainty_mm, 0.95, mask=r)),
        }
    n_glass = max(int(reg["glass"].sum()), 1)
    rec["lost_side"] = float(reg["lost_side"].sum() / n_glass)
    rec["lost_board"] = float(reg["lost_board"].sum() / n_glass)
    rec["lost_beside"] = float(reg["lost_beside"].sum() / n_glass)
    decoded = np.logical_and.reduce([np.asarray(decode_board(p.object.ir, capture.board).valid, bool)
                                     for p in capture.positions])
    miss = reg["through"] & ~meas
    n_thr = max(int(reg["through"].sum()), 1)
    holes = miss & np.asarray(m.holes, bool)
    undecoded = miss & ~holes & ~decoded
    rec["unmeasured"] = {
        "holes": float(holes.sum() / n_thr),
        "undecoded": float(undecoded.sum() / n_thr),
        "other": float((miss & ~holes & ~undecoded).sum() / n_thr),
    }
    rec["message"] = m.message
    return rec


def table(rows: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| scene | T mm | RMSE mm (through) | bias mm | 95 % cov. | measured / through | measured / glass | "
        "through / glass | lost: side / board / beside | unmeasured of through: holes / undecoded / other |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t, g, u = r["through"], r["glass"], r["unmeasured"]
        lines.append(
            f"| {r['scene']} | {r['thickness_mm']:g} | {t['rmse_mm']:.4f} | {t['bias_mm']:+.4f} | "
            f"{t['coverage95']:.3f} | {t['measured_fraction']:.3f} | {g['measured_fraction']:.3f} | "
            f"{t['pixels'] / max(g['pixels'], 1):.3f} | "
            f"{r['lost_side']:.3f} / {r['lost_board']:.3f} / {r['lost_beside']:.3f} | "
            f"{u['holes']:.3f} / {u['undecoded']:.3f} / {u['other']:.3f} |"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/range"))
    ap.add_argument("--downsample", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--thickness", type=float, nargs="*", default=list(THICKNESSES_MM))
    ap.add_argument("--scenes", nargs="*", default=["plate30_nomount", "plate30"])
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for base in args.scenes:
        for t in args.thickness:
            rec = run_case(base, t, args.downsample, args.seed)
            rows.append(rec)
            print(table([rec])[-1], file=sys.stderr, flush=True)
            (args.out / "results.json").write_text(json.dumps(rows, indent=2), encoding="utf-8")
    md = [f"Downsample {args.downsample}, seed {args.seed}, 30 frames.", "", *table(rows)]
    (args.out / "results.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
