"""Hole-patching benchmark: every method of ``glassgauge.patching`` on simulated
and synthetic depth maps with known ground truth.

Cases
-----
``sim_<scene>_real``
    Frame 0 of the object condition of position 1 of a simulated capture
    (``glassgauge.simulate``), cropped to the board's bounding box; holes are the
    simulator's own (saturated specular spot, low amplitude, unwrapping and
    range failures at edges, found by ``detect_holes`` and grown by 8 px at full
    resolution over the ring that specular mixing biases); truth is the exact
    optical path ``ground_truth.path_mm`` converted to z-depth.
``sim_<scene>_{blobs,bands,blocks}``
    The same map with added masks of realistic shapes (round saturation blobs
    of radius 5-15 px, bands along depth edges, large blocks); scored on the
    added hole pixels only.
``synth_<surface>_{blobs,bands,blocks}``
    Synthetic maps (tilted plane with a 15 mm plate step, smooth curved surface)
    with 1.5 mm Gaussian noise, scored against the noise-free surface.

Metrics per case and method: RMSE and MAE on the scored hole pixels (mm), the
largest change on valid pixels (must be 0) and the wall time. Writes
``results.json``, ``results.md`` and an error-map figure per case (like the
paper's Fig. 10 and 11) under ``bench/out/patching/``.

Usage::

    .venv/bin/python bench/bench_patching.py --downsample 2 --cnn-steps 400
    .venv/bin/python bench/bench_patching.py --timing-only --downsample 1   # 512 x 424 CNN timing
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from scipy import ndimage

from glassgauge.camera import ray_norm_factor
from glassgauge.patching import DipParams, detect_holes, patch_depth

PAPER_BASELINES = ("median", "gaussian", "bilateral", "joint_bilateral")
ALL_CLASSICAL = (*PAPER_BASELINES, "telea", "ns", "biharmonic", "fgs")


def _disk(shape, cy, cx, r):
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (y - cy) ** 2 + (x - cx) ** 2 < r**2


def added_mask(kind: str, depth_truth: np.ndarray, usable: np.ndarray, rng: np.random.Generator):
    """Hole masks of realistic shapes inside the ``usable`` region."""
    h, w = depth_truth.shape
    mask = np.zeros((h, w), bool)
    ys, xs = np.nonzero(usable)
    if kind == "blobs":
        for _ in range(6):
            i = rng.integers(len(ys))
            mask |= _disk((h, w), ys[i], xs[i], rng.uniform(5, 15))
    elif kind == "bands":
        gy, gx = np.gradient(depth_truth)
        edges = np.hypot(gx, gy) > 3.0
        edges &= usable
        mask = ndimage.binary_dilation(edges, iterations=3)
        if not mask.any():  # no depth edge: a band across the middle
            mask[h // 2 - 3 : h // 2 + 3, :] = True
    elif kind == "blocks":
        for _ in range(2):
            bh, bw = int(rng.integers(h // 6, h // 3)), int(rng.integers(w // 6, w // 3))
            i = rng.integers(len(ys))
            y0, x0 = np.clip(ys[i] - bh // 2, 0, h - bh), np.clip(xs[i] - bw // 2, 0, w - bw)
            mask[y0 : y0 + bh, x0 : x0 + bw] = True
    else:
        raise ValueError(kind)
    return mask & usable


def synthetic_case(surface: str, shape, rng):
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    ir = np.full(shape, 1000.0)
    if surface == "plate":
        truth = 650.0 + 0.25 * x + 0.15 * y
        plate = (y > h * 0.25) & (y < h * 0.75) & (x > w * 0.2) & (x < w * 0.7)
        truth[plate] += 15.0  # optical path through 30 mm of glass is ~15 mm longer
        ir[plate] *= 0.85  # two-way transmission of the plate
    else:
        truth = 800.0 - 60.0 * np.exp(-(((x - w / 2) / (w / 3)) ** 2 + ((y - h / 2) / (h / 3)) ** 2))
        ir *= 1.0 - 0.2 * (truth - truth.min()) / np.ptp(truth)
    depth = truth + rng.normal(0.0, 1.5, shape)
    ir = ir + rng.normal(0.0, 10.0, shape)
    return depth.astype(np.float32), truth, ir.astype(np.float32)


def simulated_map(scene_name: str, downsample: int, seed: int):
    from glassgauge.simulate import builtin_scene, simulate_capture

    scene = builtin_scene(scene_name).with_options(downsample=downsample, n_frames=1)
    cap = simulate_capture(scene, seed=seed)
    gt = cap.ground_truth
    obj = cap.positions[0].object
    depth = obj.depth_mm[0]
    names = cap.board.pattern_names()
    ir = obj.ir[names.index("white")] if "white" in names else obj.ir.mean(axis=0)
    truth = gt.path_mm[0] / ray_norm_factor(cap.sensor.intrinsics)
    board = gt.masks[f"board_{cap.positions[0].name}"]
    rows, cols = np.nonzero(board)
    rs = slice(rows.min() + 2, rows.max() - 1)
    cs = slice(cols.min() + 2, cols.max() - 1)
    # path_mm is the path to the board: where the camera sees the mount or mixes returns it is
    # not what the sensor measures, so those pixels are never scored.
    unscorable = gt.masks.get("mount", np.zeros_like(board)) | gt.masks["mixed"]
    unscorable = ndimage.binary_dilation(unscorable, iterations=1) | ~board
    scorable = np.isfinite(truth) & (truth < 4500.0) & ~unscorable
    return depth[rs, cs], truth[rs, cs], ir[rs, cs], scorable[rs, cs]


def run_method(method, depth, holes, guide, dip):
    t0 = time.perf_counter()
    if method in dip:
        registry_name, params = dip[method]
        out = patch_depth(depth, holes, method=registry_name, guide=guide, params=params)
    else:
        out = patch_depth(depth, holes, method=method, guide=guide)
    return out, time.perf_counter() - t0


def score(out, depth, holes, scored, truth):
    sel = scored & np.isfinite(truth)
    err = out[sel].astype(np.float64) - truth[sel]
    valid = ~holes
    return {
        "rmse_mm": float(np.sqrt(np.mean(err**2))),
        "mae_mm": float(np.mean(np.abs(err))),
        "n_scored": int(sel.sum()),
        "valid_change_max_mm": float(np.max(np.abs(out[valid] - depth[valid]))) if valid.any() else 0.0,
    }


def figure(name, depth, holes, scored, truth, outputs, path):
    methods = list(outputs)
    fig, ax = plt.subplots(2, len(methods) + 1, figsize=(2.2 * (len(methods) + 1), 4.4))
    vmin, vmax = np.nanpercentile(np.where(holes, np.nan, depth), [1, 99])
    ax[0, 0].imshow(np.where(holes, np.nan, depth), vmin=vmin, vmax=vmax)
    ax[0, 0].set_title("input", fontsize=8)
    ax[1, 0].imshow(holes, cmap="gray")
    ax[1, 0].set_title("holes", fontsize=8)
    for j, m in enumerate(methods, start=1):
        ax[0, j].imshow(outputs[m], vmin=vmin, vmax=vmax)
        ax[0, j].set_title(m, fontsize=8)
        im = ax[1, j].imshow(np.where(scored, np.abs(outputs[m] - truth), np.nan), vmin=0, vmax=10, cmap="magma")
    for a in ax.ravel():
        a.set_axis_off()
    fig.colorbar(im, ax=ax[1, :].tolist(), shrink=0.8, label="|error| on scored holes, mm")
    fig.suptitle(name, fontsize=9)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _per_step(depth, holes, params, steps, guide=None):
    """Seconds per Adam step of a full-frame fit (first step excluded as warm-up)."""
    from glassgauge.patching import patch_dip

    p = replace(params, steps=1, crop_margin_px=None, early_stopping=False)
    patch_dip(depth, holes, guide, params=p)
    t0 = time.perf_counter()
    patch_dip(depth, holes, guide, params=replace(p, steps=steps))
    return (time.perf_counter() - t0) / steps


def timing(args, dip, rng) -> None:
    """Time the CNN on a 512 x 424 frame: crops + early stopping vs full-frame variants."""
    from glassgauge.patching import fit_dip

    # The simulated plate30 frame at full resolution (512 x 424); all of its depth lies on the board's
    # bounding box (the rest of the frame sees nothing in range), so that is what gets patched.
    shape = (424, 512)
    sim_depth, sim_truth, sim_ir, scorable = simulated_map("plate30", 1, args.seed)
    sim_holes = detect_holes(sim_depth, dilate_px=8)
    scored = sim_holes & scorable & np.isfinite(sim_truth)
    rows: dict[str, dict] = {"frame": {"board_crop": list(sim_depth.shape), "holes": float(sim_holes.mean())}}

    def record(name, sec, out=None, cpu=None, **extra):
        rmse = None if out is None else float(np.sqrt(np.mean((out[scored] - sim_truth[scored]) ** 2)))
        rows[name] = {"seconds": sec, "cpu_seconds": cpu, "hole_rmse_mm": rmse, **extra}
        print(f"{name:48s} {sec:8.2f} s (cpu {cpu})  rmse {rmse}", flush=True)

    for m in ALL_CLASSICAL:
        out, sec = run_method(m, sim_depth, sim_holes, sim_ir, dip)
        record(m, sec, out)
    for m in [m for m in args.methods.split(",") if m in dip]:
        key, params = dip[m]
        for scale in (1, 2):
            c0 = time.process_time()
            out, sec = run_method(m, sim_depth, sim_holes, sim_ir, {m: (key, replace(params, fit_scale=scale))})
            record(f"{m} fit_scale {scale}, steps <= {params.steps}", sec, out, cpu=time.process_time() - c0)
    depth, truth, ir = synthetic_case("plate", shape, rng)
    holes = added_mask("blobs", truth, np.ones(shape, bool), rng)
    depth[holes] = np.nan
    base = dip["cnn"][1]
    n = args.per_step_steps
    for name, p in (
        ("full frame fp32", replace(base, autocast_bf16=False, channels_last=False)),
        ("full frame channels-last", replace(base, autocast_bf16=False, channels_last=True)),
        ("full frame bf16 autocast + channels-last", replace(base, autocast_bf16=True, channels_last=True)),
        ("full frame guided decoder, bf16 + channels-last", replace(base, use_guide=True, guide_decoder=True)),
    ):
        sec = _per_step(depth, holes, p, n, guide=ir)
        record(f"{name}: s/step", sec, steps_timed=n, estimated_3000_steps_s=3000 * sec)
    # Warm start: fit one crop, then the same crop of a new noise realisation from its weights.
    ys, xs = np.nonzero(holes)
    rs = slice(max(ys.min() - 32, 0), ys.min() + 160)
    cs = slice(max(xs.min() - 32, 0), xs.min() + 160)
    m = ~holes[rs, cs]
    state = None
    for label in ("cold", "warm"):
        d2, _, _ = synthetic_case("plate", shape, rng)
        tgt = np.where(m, 0.1 + 0.8 * (d2[rs, cs] - 650.0) / 200.0, 0.0)
        fixed = replace(base, steps=args.warm_steps, early_stopping=False, crop_margin_px=None)
        res = fit_dip(tgt, m, params=fixed, init_state=state)
        state = res.state_dict
        loss = float(res.loss_history[-1])
        rows[f"crop fit {label} start"] = {
            "seconds": res.seconds,
            "steps_run": res.steps_run,
            "final_loss": loss,
        }
        print(f"crop fit {label}: {res.seconds:.1f} s, {res.steps_run} steps, loss {loss:.2e}")
    (args.out / "timing.json").write_text(
        json.dumps(
            {
                "shape": list(shape),
                "hole_fraction": float(holes.mean()),
                "threads": args.threads,
                "device": "cuda" if torch.cuda.is_available() else "cpu",
                "rows": rows,
            },
            indent=2,
        )
    )


def thickness(args, dip) -> None:
    """Thickness RMSE inside former holes after reconstruction, per patching method.

    The object-condition depth of position 1 (mean of the valid frames) is patched
    inside the board's bounding box, converted to path length and handed to
    ``light_paths_from_capture(object_path_mm=...)``; ``reconstruct`` runs with its
    default solver and the thickness is compared with ``ground_truth.thickness_mm``
    on former hole pixels of the object.
    """
    from glassgauge.camera import zdepth_to_path
    from glassgauge.reconstruct import light_paths_from_capture, prepare_depth, reconstruct
    from glassgauge.simulate import builtin_scene, simulate_capture

    scene = builtin_scene(args.thickness_scene).with_options(downsample=args.downsample, n_frames=args.thickness_frames)
    cap = simulate_capture(scene, seed=args.seed)
    gt = cap.ground_truth
    intr = cap.sensor.intrinsics
    mean, _, _ = prepare_depth(cap.positions[0].object.depth_mm)
    holes = detect_holes(np.nan_to_num(mean), dilate_px=int(np.ceil(8 / args.downsample)))
    rows, cols = np.nonzero(gt.masks[f"board_{cap.positions[0].name}"])
    rs, cs = slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1)
    target = holes & gt.masks["object"] & np.isfinite(gt.thickness_mm)
    res: dict[str, dict[str, float | int | None]] = {}
    for m in ["none", *[m for m in args.methods.split(",") if m]]:
        t0 = time.perf_counter()
        kwargs = {}
        if m != "none":
            filled = np.full(mean.shape, np.nan, np.float32)
            sub_depth = np.nan_to_num(mean[rs, cs]).astype(np.float32)
            filled[rs, cs], _ = run_method(m, sub_depth, holes[rs, cs], None, dip)
            kwargs["object_path_mm"] = zdepth_to_path(filled, intr)
        rec = reconstruct(light_paths_from_capture(cap, **kwargs), cap.material)
        sel = target & np.isfinite(rec.thickness_mm)
        err = rec.thickness_mm[sel] - gt.thickness_mm[sel]
        res[m] = {
            "n_hole_pixels_measured": int(sel.sum()),
            "n_hole_pixels": int(target.sum()),
            "thickness_rmse_mm": float(np.sqrt(np.mean(err**2))) if sel.any() else None,
            "seconds": time.perf_counter() - t0,
        }
        print(m, res[m], flush=True)
    (args.out / "thickness.json").write_text(
        json.dumps(
            {
                "scene": args.thickness_scene,
                "downsample": args.downsample,
                "frames": args.thickness_frames,
                "results": res,
            },
            indent=2,
        )
    )


def write_tables(results: dict, methods: list[str], out: Path) -> str:
    """Markdown tables of hole RMSE, time per frame and the target ratios; written to out."""
    lines = ["| case | holes % | " + " | ".join(methods) + " |", "|---" * (len(methods) + 2) + "|"]
    for name, res in results.items():
        best = min(res["methods"][m]["rmse_mm"] for m in methods)
        cells = [
            (
                f"**{res['methods'][m]['rmse_mm']:.2f}**"
                if res["methods"][m]["rmse_mm"] == best
                else f"{res['methods'][m]['rmse_mm']:.2f}"
            )
            for m in methods
        ]
        lines.append(f"| {name} | {100 * res['hole_fraction']:.1f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean time per frame (s):",
        "",
        "| " + " | ".join(methods) + " |",
        "|---" * len(methods) + "|",
        "| "
        + " | ".join(f"{np.mean([r['methods'][m]['seconds'] for r in results.values()]):.3f}" for m in methods)
        + " |",
    ]
    # One number per method: geometric mean over cases of RMSE / best RMSE of the case.
    rel = {
        m: float(
            np.exp(
                np.mean(
                    [
                        np.log(r["methods"][m]["rmse_mm"] / min(r["methods"][k]["rmse_mm"] for k in methods))
                        for r in results.values()
                    ]
                )
            )
        )
        for m in methods
    }
    lines += [
        "",
        "Geometric mean over cases of RMSE / best RMSE of the case (1 = best everywhere):",
        "",
        "| " + " | ".join(methods) + " |",
        "|---" * len(methods) + "|",
        "| " + " | ".join(f"{rel[m]:.2f}" for m in methods) + " |",
    ]
    # Ratios used by the targets.
    cnns = [m for m in methods if m.startswith("cnn")]
    ratio_lines = [
        "",
        "| case | " + " | ".join(f"{m} / best paper | {m} / best all" for m in cnns) + " |",
        "|---" * (1 + 2 * len(cnns)) + "|",
    ]
    logs: dict[str, list[tuple[float, float]]] = {m: [] for m in cnns}
    for name, res in results.items():
        r = {m: res["methods"][m]["rmse_mm"] for m in res["methods"]}
        if not cnns or not all(k in r for k in (*cnns, *ALL_CLASSICAL)):
            continue
        bp = min(r[m] for m in PAPER_BASELINES)
        ba = min(r[m] for m in ALL_CLASSICAL)
        for m in cnns:
            logs[m].append((np.log(r[m] / bp), np.log(r[m] / ba)))
        ratio_lines.append(f"| {name} | " + " | ".join(f"{r[m] / bp:.2f} | {r[m] / ba:.2f}" for m in cnns) + " |")
    if any(logs.values()):
        ratio_lines.append(
            "| geometric mean | "
            + " | ".join(
                f"{np.exp(np.mean([a for a, _ in logs[m]])):.2f} | {np.exp(np.mean([b for _, b in logs[m]])):.2f}"
                for m in cnns
            )
            + " |"
        )
    seed_lines = []
    for name, res in results.items():
        for m in cnns:
            per = res["methods"].get(m, {}).get("rmse_per_seed_mm")
            if per:
                seed_lines.append(
                    f"| {name} | {m} | " + " / ".join(f"{v:.2f}" for v in per) + f" | {np.mean(per):.2f} |"
                )
    if seed_lines:
        seed_lines = ["", "| case | method | hole RMSE per seed (mm) | mean |", "|---|---|---|---|", *seed_lines]
    text = "Hole RMSE (mm)\n\n" + "\n".join(lines + ratio_lines + seed_lines) + "\n"
    (out / "results.md").write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--downsample", type=int, default=2, help="simulator downsampling (1 = 512 x 424)")
    ap.add_argument("--scenes", default="plate30,cylinder,wedge")
    ap.add_argument("--kinds", default="real,blobs,bands,blocks")
    ap.add_argument("--synthetic", default="plate,curved")
    ap.add_argument("--cnn-steps", type=int, default=1000)
    ap.add_argument("--es-patience", type=int, default=300, help="ES-WMV patience of the CNN (steps)")
    ap.add_argument("--fp32", action="store_true", help="CNN in fp32 instead of bf16 autocast + channels-last")
    ap.add_argument("--cnn-seeds", type=int, default=1, help="CNN fits per case with seeds seed..seed+k-1 (mean RMSE)")
    ap.add_argument("--methods", default=",".join((*ALL_CLASSICAL, "cnn", "cnn_ir", "cnn_guided")))
    ap.add_argument(
        "--only", default="", help="comma-separated case names to run (all cases are still built, same masks)"
    )
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synthetic-downsample", type=int, default=2, help="synthetic map size factor")
    ap.add_argument(
        "--merge", default="", help="comma-separated result dirs to merge into one table (later ones win per method)"
    )
    ap.add_argument("--thickness", action="store_true", help="only the thickness-after-patching run")
    ap.add_argument("--thickness-scene", default="plate30")
    ap.add_argument("--thickness-frames", type=int, default=3)
    ap.add_argument("--warm-steps", type=int, default=100, help="steps of the warm-start test")
    ap.add_argument("--per-step-steps", type=int, default=10, help="steps timed per variant")
    ap.add_argument("--out", type=Path, default=Path("bench/out/patching"))
    ap.add_argument("--timing-only", action="store_true", help="only time the CNN on a simulated plate30 frame")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    base = DipParams(
        steps=args.cnn_steps,
        seed=args.seed,
        use_guide=False,
        es_patience=args.es_patience,
        autocast_bf16=not args.fp32,
        channels_last=not args.fp32,
    )
    # label -> (patching.METHODS key, parameters): the paper's network, the same with the IR image as an
    # extra input channel, with the IR image also fed to every decoder level, and the hybrid on a
    # smoothed biharmonic fill.
    dip = {
        "cnn": ("cnn", base),
        "cnn_ir": ("cnn", replace(base, use_guide=True)),
        "cnn_guided": ("cnn_guided", base),
        "cnn_hybrid": ("cnn_hybrid", replace(base, base="biharmonic", base_sigma_px=2.0)),
    }
    methods = [m for m in args.methods.split(",") if m]

    if args.timing_only:
        timing(args, dip, rng)
        return
    if args.thickness:
        thickness(args, dip)
        return
    if args.merge:
        # Later directories override earlier ones method by method (e.g. a rerun of one method).
        merged: dict = {}
        for d in args.merge.split(","):
            for case, res in json.loads((Path(d) / "results.json").read_text())["results"].items():
                merged.setdefault(case, {**res, "methods": {}})["methods"].update(res["methods"])
        (args.out / "results_merged.json").write_text(json.dumps(merged, indent=2))
        print(write_tables(merged, methods, args.out))
        return

    cases = []
    for scene in [s for s in args.scenes.split(",") if s]:
        depth, truth, ir, scorable = simulated_map(scene, args.downsample, args.seed)
        # A saturated specular spot biases a ring of ~8 px (full resolution) around it by
        # 60-200 mm (measured on plate30): grow the holes over it.
        real = detect_holes(depth, dilate_px=int(np.ceil(8 / args.downsample)))
        usable = scorable & ~real
        for kind in [k for k in args.kinds.split(",") if k]:
            if kind == "real":
                cases.append((f"sim_{scene}_real", depth, real, real & scorable, truth, ir))
            else:
                add = added_mask(kind, truth, usable, rng)
                d = depth.copy()
                d[add] = 0.0
                cases.append((f"sim_{scene}_{kind}", d, real | add, add, truth, ir))
    shape = (424 // args.synthetic_downsample, 512 // args.synthetic_downsample)
    for surface in [s for s in args.synthetic.split(",") if s]:
        depth, truth, ir = synthetic_case(surface, shape, rng)
        for kind in [k for k in args.kinds.split(",") if k and k != "real"]:
            add = added_mask(kind, truth, np.ones(shape, bool), rng)
            d = depth.copy()
            d[add] = np.nan
            cases.append((f"synth_{surface}_{kind}", d, add, add, truth, ir))

    only = {c for c in args.only.split(",") if c}
    unknown = only - {c[0] for c in cases}
    if unknown:
        ap.error(f"--only: unknown cases {sorted(unknown)}")
    results = {}
    for name, d, holes, scored, truth, ir in cases:
        if only and name not in only:
            continue
        outputs, results[name] = (
            {},
            {"hole_fraction": float(holes.mean()), "shape": list(d.shape), "methods": {}},
        )
        for m in methods:
            out, sec = run_method(m, d, holes, ir, dip)
            outputs[m] = out
            results[name]["methods"][m] = {**score(out, d, holes, scored, truth), "seconds": sec}
            r = results[name]["methods"][m]
            if m in dip and args.cnn_seeds > 1:
                # The fill of a hole across a depth edge depends on the fit's trajectory: average seeds.
                per_seed = [r["rmse_mm"]]
                for k in range(1, args.cnn_seeds):
                    key, params = dip[m]
                    o_k, _ = run_method(m, d, holes, ir, {m: (key, replace(params, seed=args.seed + k))})
                    per_seed.append(score(o_k, d, holes, scored, truth)["rmse_mm"])
                r["rmse_per_seed_mm"] = per_seed
                r["rmse_mm"] = float(np.mean(per_seed))
            print(
                f"{name:24s} {m:16s} rmse {r['rmse_mm']:7.3f} mae {r['mae_mm']:7.3f} {sec:7.2f} s",
                flush=True,
            )
        figure(name, d, holes, scored, truth, outputs, args.out / f"{name}.png")
        (args.out / "results.json").write_text(
            json.dumps(
                {
                    "args": {k: str(v) for k, v in vars(args).items()},
                    "dip": {k: {"method": m, **asdict(v)} for k, (m, v) in dip.items()},
                    "results": results,
                },
                indent=2,
            )
        )

    print(write_tables(results, methods, args.out))


if __name__ == "__main__":
    main()
