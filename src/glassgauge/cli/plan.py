"""``glassgauge plan``: the station that reaches a required accuracy, with the predicted RMSE per thickness.

Exit codes: 0 a station meets the accuracy, 1 none of the candidates does
(the best one is printed with the reason), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from glassgauge.cli import Subparsers
from glassgauge.errors import GlassgaugeError
from glassgauge.materials import get_material
from glassgauge.plan import ObjectSpec, camera_model, plan_station
from glassgauge.verdict import ExitCode


def register(subparsers: Subparsers) -> None:
    """Add the ``plan`` subcommand."""
    parser = subparsers.add_parser(
        "plan",
        description=(
            "Predict the thickness RMSE of a plate measurement from the camera's ToF noise, the board "
            "decoder's noise and the plate closed form (docs/planning.md), and search board distances and "
            "size, Gray bits, fringe period and frame count for the cheapest station that meets "
            "--accuracy-mm at every thickness of the range; a panel larger than the view gets a tile layout."
        ),
    )
    parser.add_argument("--camera", default="kinect_v2", help="camera model (default: %(default)s)")
    parser.add_argument("--binning", type=int, default=1, help="sensor binning (default: %(default)s)")
    parser.add_argument("--object-width-mm", type=float, required=True, help="panel width, mm")
    parser.add_argument("--object-height-mm", type=float, required=True, help="panel height, mm")
    parser.add_argument(
        "--thickness-mm", required=True, metavar="T or LO:HI",
        help="thickness or range, mm (a range is checked at 5 log-spaced thicknesses)",
    )
    parser.add_argument("--material", default="n-bk7", help="library material (default: %(default)s)")
    parser.add_argument("--n", type=float, help="phase index (overrides --material)")
    parser.add_argument("--n-group", type=float, help="group index (default: --n, or the material's)")
    parser.add_argument(
        "--index-known", action="store_true",
        help="leave out the index tolerance (indices calibrated, e.g. on a region of known thickness)",
    )
    parser.add_argument(
        "--distance-mm", type=float, default=650.0, help="camera to panel front, mm (default: %(default)s)"
    )
    parser.add_argument("--tilt-deg", type=float, default=5.0, help="panel tilt about x, deg (default: %(default)s)")
    parser.add_argument("--accuracy-mm", type=float, required=True, help="required thickness RMSE, mm")
    parser.add_argument(
        "--overlap", type=float, default=0.2, help="least tile overlap, fraction (default: %(default)s)"
    )
    parser.add_argument("--window-px", type=int, default=9, help="solver averaging window, px (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.set_defaults(func=run)


def parse_thickness(text: str) -> list[float]:
    """``"T"`` -> ``[T]``; ``"LO:HI"`` -> 5 log-spaced values from LO to HI."""
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise GlassgaugeError(f"--thickness-mm: expected T or LO:HI in mm, got {text!r}") from exc
    if len(values) not in (1, 2) or not all(math.isfinite(v) and 0 < v <= 500 for v in values):
        raise GlassgaugeError(f"--thickness-mm: expected T or LO:HI with 0 < T <= 500 mm, got {text!r}")
    if len(values) == 1:
        return values
    lo, hi = values
    if not lo < hi:
        raise GlassgaugeError(f"--thickness-mm: expected LO < HI, got {text!r}")
    return [round(lo * (hi / lo) ** (k / 4), 3) for k in range(5)]


def _positive(value: float | None, option: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise GlassgaugeError(f"{option}: expected a positive number, got {value!r}")


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge plan``."""
    for option in ("object_width_mm", "object_height_mm", "accuracy_mm", "distance_mm"):
        _positive(getattr(args, option), "--" + option.replace("_", "-"))
    if not abs(args.tilt_deg) < 60:
        raise GlassgaugeError(f"--tilt-deg: expected |tilt| < 60 degrees, got {args.tilt_deg!r}")
    if args.binning < 1:
        raise GlassgaugeError(f"--binning: expected a positive integer, got {args.binning!r}")
    if args.window_px < 1 or args.window_px % 2 == 0:
        raise GlassgaugeError(f"--window-px: expected a positive odd width, got {args.window_px!r}")
    if not 0 <= args.overlap < 0.9:
        raise GlassgaugeError(f"--overlap: expected a fraction in [0, 0.9), got {args.overlap!r}")
    thicknesses = parse_thickness(args.thickness_mm)
    try:
        camera = camera_model(args.camera, args.binning)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"--camera: {exc}") from exc
    try:
        spec = get_material(args.material)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"--material: {exc}") from exc
    n, n_g = spec.indices(camera.tof.wavelength_nm)
    unc = spec.index_uncertainty(camera.tof.wavelength_nm)
    n_std, ng_std = unc.n_std, unc.n_group_std
    if args.n is not None:
        n, n_g, n_std, ng_std = args.n, args.n if args.n_group is None else args.n_group, 0.0, 0.0
    elif args.n_group is not None:
        n_g, ng_std = args.n_group, 0.0
    if args.index_known:
        n_std = ng_std = 0.0
    for option, value in (("--n", n), ("--n-group", n_g)):
        if not 1.0 < value < 4.0:
            raise GlassgaugeError(f"{option}: expected a refractive index in (1, 4), got {value!r}")
    obj = ObjectSpec(
        width_mm=args.object_width_mm, height_mm=args.object_height_mm, thickness_mm=thicknesses[0],
        distance_mm=args.distance_mm, tilt_deg=args.tilt_deg, n=n, n_group=n_g, n_std=n_std, n_group_std=ng_std,
    )
    plan = plan_station(
        camera, obj, thicknesses, args.accuracy_mm, window_px=args.window_px, overlap=args.overlap
    )
    out: dict[str, Any] = {
        "feasible": plan.feasible,
        "reason": plan.reason,
        "candidates_evaluated": plan.candidates,
        "camera": {"name": camera.name, "binning": camera.binning},
        "object": {
            "width_mm": obj.width_mm, "height_mm": obj.height_mm, "thickness_mm": thicknesses,
            "distance_mm": obj.distance_mm, "tilt_deg": obj.tilt_deg, "material": spec.name,
            "n": n, "n_group": n_g, "n_std": n_std, "n_group_std": ng_std,
        },
        "accuracy_mm": args.accuracy_mm,
        "station": None if plan.station is None else {
            k: getattr(plan.station, k) for k in (
                "near_mm", "far_mm", "board_width_mm", "board_height_mm", "bits_x", "bits_y",
                "phase_steps", "phase_period_stripes", "n_frames", "window_px",
            )
        },
        "tiles": None if plan.tiles is None else {
            "nx": plan.tiles.nx, "ny": plan.tiles.ny, "count": plan.tiles.count,
            "tile_width_mm": plan.tiles.tile_width_mm, "tile_height_mm": plan.tiles.tile_height_mm,
            "step_x_mm": plan.tiles.step_x_mm, "step_y_mm": plan.tiles.step_y_mm, "overlap": plan.tiles.overlap,
        },
        "predictions": [p.to_dict() for p in plan.predictions],
    }
    code = ExitCode.OK if plan.feasible else ExitCode.OUT_OF_TOLERANCE
    if args.json:
        print(json.dumps(_finite(out), indent=2, allow_nan=False))
        return int(code)
    print(_text(out))
    return int(code)


def _finite(value: object) -> object:
    """``value`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _text(out: dict[str, Any]) -> str:
    lines = []
    o = out["object"]
    lines.append(
        f"Panel {o['width_mm']:g} x {o['height_mm']:g} mm, {o['material']} (n {o['n']:.4f}, n_g {o['n_group']:.4f}), "
        f"at {o['distance_mm']:g} mm, tilt {o['tilt_deg']:g} deg; required RMSE {out['accuracy_mm']:g} mm"
    )
    st = out["station"]
    if st is None:
        lines.append(f"NO STATION: {out['reason']}")
        return "\n".join(lines)
    head = "Station" if out["feasible"] else f"NOT MET ({out['reason']}); best candidate"
    lines.append(
        f"{head}: boards at {st['near_mm']:.0f} / {st['far_mm']:.0f} mm, {st['board_width_mm']:g} x "
        f"{st['board_height_mm']:g} mm, {st['bits_x']} Gray bits, {st['phase_steps']}-step fringes of "
        f"{st['phase_period_stripes']} stripes, {st['n_frames']} depth frames, window {st['window_px']} px"
    )
    t = out["tiles"]
    if t is not None:
        lines.append(
            f"Tiles: {t['nx']} x {t['ny']} = {t['count']} "
            f"(view {t['tile_width_mm']:.0f} x {t['tile_height_mm']:.0f} mm, "
            f"steps {t['step_x_mm']:.0f} / {t['step_y_mm']:.0f} mm, overlap >= {100 * t['overlap']:.0f} %)"
        )
    lines.append("thickness mm | RMSE mm | noise | index | coverage | measured fraction")
    for p in out["predictions"]:
        lines.append(
            f"{p['thickness_mm']:12.3f} | {p['rmse_mm']:7.4f} | {p['rmse_noise_mm']:.4f} | {p['index_term_mm']:.4f} | "
            f"{p['coverage']:8.3f} | {p['measured_fraction']:.3f}"
        )
    thin = [p for p in out["predictions"] if p["detect_fraction"] is not None and p["detect_fraction"] < 0.9]
    if thin:
        p = thin[0]
        lines.append(
            f"Note: at {p['thickness_mm']:g} mm the pipeline's region test is predicted to keep "
            f"{100 * p['detect_fraction']:.0f} % of the glass (its excess path is near the thresholds, "
            "docs/planning.md)."
        )
    glare = [p for p in out["predictions"] if p.get("glare_on_glass")]
    if glare:
        lines.append(
            "Note: the front face mirrors the camera's light source into the view (the ray along the plate's "
            "normal meets the glass): a glare hole the patcher fills, whose error is not in the RMSE above; "
            "tilting the plate until its normal points a few degrees off the glass avoids it (docs/planning.md)."
        )
    return "\n".join(lines)
