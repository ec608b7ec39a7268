"""Read and write time of a capture set (format v1).

Default: the full-size set the issue names, 2 positions x 2 conditions x
(30 depth frames + one IR image per default board pattern) at 424 x 512,
with ground truth. ``--small`` runs a 4x smaller image for a quick check.
Results go to ``bench/out/bench_capture.{json,md}``.

Usage::

    .venv/bin/python bench/bench_capture.py [--small] [--repeat 3] [--dir PATH]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from glassgauge.camera import KINECT_V2, Intrinsics
from glassgauge.capture import (
    BoardPosition,
    CaptureSet,
    Condition,
    GroundTruth,
    Material,
    SensorInfo,
    read_capture,
    write_capture,
)
from glassgauge.patterns import BoardPatternSpec


def make_capture(intr: Intrinsics, frames: int, rng: np.random.Generator) -> CaptureSet:
    """Random capture of the given size with ground truth (values are irrelevant here)."""
    spec = BoardPatternSpec()
    h, w = intr.shape
    p = spec.n_patterns

    def cond() -> Condition:
        depth = rng.uniform(500.0, 1500.0, (frames, h, w)).astype(np.float32)
        ir = rng.uniform(0.0, 3000.0, (p, h, w)).astype(np.float32)
        return Condition(depth, ir)

    positions = [BoardPosition(f"pos{i}", 100.0 * i, cond(), cond()) for i in range(2)]
    gt = GroundTruth(
        front_mm=rng.normal(size=(h, w, 3)),
        back_mm=rng.normal(size=(h, w, 3)),
        front_normal=rng.normal(size=(h, w, 3)),
        back_normal=rng.normal(size=(h, w, 3)),
        thickness_mm=rng.normal(size=(h, w)),
        board_points_mm=rng.normal(size=(2, h, w, 3)),
        path_mm=rng.normal(size=(2, h, w)),
        masks={"object": rng.random((h, w)) > 0.5},
    )
    return CaptureSet(SensorInfo(intr), Material(1.5098, 1.5249), spec, positions, gt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="106 x 128 images instead of 424 x 512")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temp dir)")
    args = parser.parse_args()
    intr = KINECT_V2
    if args.small:
        intr = Intrinsics(128, 106, 91.4, 91.4, 64.3, 52.6, KINECT_V2.dist)
    cap = make_capture(intr, args.frames, np.random.default_rng(0))
    parent = Path(tempfile.mkdtemp(dir=args.dir))
    target = parent / "capture"
    writes, reads, reads_unchecked = [], [], []
    try:
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            write_capture(cap, target, overwrite=True)
            writes.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            back = read_capture(target)
            reads.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            read_capture(target, verify_checksums=False)
            reads_unchecked.append(time.perf_counter() - t0)
        size = sum(f.stat().st_size for f in target.rglob("*") if f.is_file())
        n_files = sum(1 for f in target.rglob("*") if f.is_file())
        exact = all(
            np.array_equal(a.conditions[c].depth_mm, b.conditions[c].depth_mm)
            and np.array_equal(a.conditions[c].ir, b.conditions[c].ir)
            for a, b in zip(cap.positions, back.positions, strict=True)
            for c in ("reference", "object")
        )
    finally:
        shutil.rmtree(parent, ignore_errors=True)
    result = {
        "image_hw": list(intr.shape),
        "positions": 2,
        "depth_frames": args.frames,
        "ir_patterns": cap.board.n_patterns,
        "files": n_files,
        "size_mb": size / 1e6,
        "write_s_min": min(writes),
        "write_s_median": float(np.median(writes)),
        "read_s_min": min(reads),
        "read_s_median": float(np.median(reads)),
        "read_unchecked_s_min": min(reads_unchecked),
        "read_unchecked_s_median": float(np.median(reads_unchecked)),
        "read_mb_per_s": size / 1e6 / min(reads),
        "write_mb_per_s": size / 1e6 / min(writes),
        "bit_exact": exact,
        "repeat": args.repeat,
    }
    out = Path(__file__).parent / "out"
    out.mkdir(exist_ok=True)
    (out / "bench_capture.json").write_text(json.dumps(result, indent=2) + "\n")
    rows = "\n".join(f"| {k} | {v:.3f} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in result.items())
    (out / "bench_capture.md").write_text("| quantity | value |\n|---|---|\n" + rows + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
