"""``glassgauge simulate``: write a simulated capture set with exact ground truth."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

from glassgauge.capture import FORMAT_NAME, MANIFEST_NAME, write_capture
from glassgauge.cli import Subparsers
from glassgauge.errors import GlassgaugeError
from glassgauge.outdir import OutputDir
from glassgauge.simulate import SCENE_NAMES, Scene, load_scene, simulate_capture
from glassgauge.simulate.sensor_errors import apply_preset

#: Largest sensor binning factor (8: 64 x 53 pixels).
MAX_DOWNSAMPLE = 8


def register(subparsers: Subparsers) -> None:
    """Add the ``simulate`` subcommand."""
    parser = subparsers.add_parser(
        "simulate",
        description=(
            "Ray-trace a scene (a built-in name or a scene JSON file) through the glass, "
            "simulate the ToF sensor's raw samples, depth and IR images for every board "
            "position with and without the object, and write the capture set "
            "(docs/capture-format.md) with ground truth into --out. Lengths in mm. "
            f"Built-in scenes: {', '.join(SCENE_NAMES)}."
        ),
    )
    parser.add_argument(
        "--scene",
        default="plate30",
        help="built-in scene name or scene .json file (default: %(default)s)",
    )
    parser.add_argument("--out", required=True, type=Path, help="capture directory to create")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing capture directory that glassgauge wrote (and nothing else)",
    )
    parser.add_argument("--seed", type=int, default=None, help="noise seed (default: the scene's)")
    parser.add_argument("--frames", type=int, default=None, help="depth frames per condition (default: the scene's)")
    parser.add_argument(
        "--downsample",
        type=int,
        default=None,
        choices=range(1, MAX_DOWNSAMPLE + 1),
        metavar="K",
        help=(
            "bin the sensor by this integer factor 1-8 for small, fast captures (4: 128 x 106); "
            "above 2 the board's Gray code loses ceil(log2(K / 2)) bits so that its stripes stay "
            "resolved and `glassgauge measure` decodes the capture"
        ),
    )
    parser.add_argument("--no-noise", action="store_true", help="noise-free frames")
    parser.add_argument(
        "--sensor-errors",
        choices=("ideal", "realistic"),
        default=None,
        help="systematic sensor errors (docs/sensor-errors.md; default: the scene's, ideal for built-ins)",
    )
    parser.add_argument(
        "--retroreflective", action="store_true", help="retroreflective board (suppresses board-glass multipath)"
    )
    parser.add_argument("--save-scene", type=Path, default=None, help="also write the scene as JSON here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def written_capture_files(directory: Path) -> list[str] | None:
    """The files of a capture glassgauge wrote into ``directory``, or None.

    A capture is ours when its ``manifest.json`` is a glassgauge capture
    manifest (``format``, ``created_by``) whose ``checksums`` list the files
    it wrote; :class:`OutputDir` then refuses it if anything else is there.
    """
    manifest = directory / MANIFEST_NAME
    try:
        if manifest.is_symlink() or not manifest.is_file() or manifest.stat().st_size > 64 << 20:
            return None
        data = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        return None
    created_by, checksums = data.get("created_by"), data.get("checksums")
    if not isinstance(created_by, str) or not created_by.startswith("glassgauge"):
        return None
    if not isinstance(checksums, dict) or not all(isinstance(k, str) for k in checksums):
        return None
    return [MANIFEST_NAME, *checksums]


def _coarser_board(scene: Scene, downsample: int) -> Scene:
    """The scene with a Gray code whose finest stripes a K-times binned sensor still resolves."""
    drop = math.ceil(math.log2(downsample / 2)) if downsample > 2 else 0
    if drop == 0:
        return scene
    board = scene.board
    return replace(
        scene, board=replace(board, bits_x=max(1, board.bits_x - drop), bits_y=max(1, board.bits_y - drop))
    )


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge simulate``."""
    out = Path(args.out)
    for name in ("seed", "frames", "downsample"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "seed" else 1):
            raise GlassgaugeError(
                f"--{name}: expected a {'non-negative' if name == 'seed' else 'positive'} integer, got {value}"
            )
    scene = load_scene(args.scene).with_options(
        downsample=args.downsample, n_frames=args.frames, noise=False if args.no_noise else None
    )
    if args.sensor_errors is not None or args.retroreflective:
        extra = {"retroreflective_board": True} if args.retroreflective else {}
        scene = apply_preset(scene, args.sensor_errors or "ideal", **extra)
    if args.downsample is not None:
        scene = _coarser_board(scene, args.downsample)
    # Checked and locked before the (long) simulation; only a capture we wrote is replaced.
    with OutputDir(out, overwrite=args.overwrite, kind="capture", legacy=written_capture_files) as reserved:
        exists = reserved.existing_files() is not None
        if args.save_scene is not None:
            args.save_scene.write_text(scene.to_json() + "\n", encoding="utf-8")
        capture = simulate_capture(scene, seed=args.seed, progress=not args.quiet)
        write_capture(capture, out, overwrite=exists)
    if not args.quiet:
        h, w = capture.shape
        print(f"wrote {out} ({scene.name}, {w} x {h}, {len(capture.positions)} positions, {scene.n_frames} frames)")
    return 0
