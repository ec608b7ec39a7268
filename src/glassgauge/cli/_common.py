"""Options and helpers shared by ``glassgauge measure`` and ``glassgauge demo``."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import get_args

import numpy as np

from glassgauge.capture import DEFAULT_MAX_PIXELS, INDEX_RANGE
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.outdir import OutputDir
from glassgauge.patching import METHODS
from glassgauge.pipeline import DEFAULT_PATCHER, MeasureParams
from glassgauge.reconstruct import SolverParams
from glassgauge.reconstruct.corrections import CorrectionParams
from glassgauge.reconstruct.result import CueName, ExitName, SolverName
from glassgauge.report import summarize, write_outputs
from glassgauge.report.outputs import reserve_output
from glassgauge.verdict import Verdict, decide_verdict

STAGE_LABELS = {
    "simulate": "simulating the capture",
    "sensor_corrections": "correcting sensor drift and offsets",
    "depth": "averaging depth frames",
    "holes": "finding depth holes",
    "patching": "patching holes on the object",
    "light_paths": "decoding board patterns and light paths",
    "reconstruct": "reconstructing surfaces and thickness",
    "report": "writing outputs and report",
}


#: Option of every :class:`glassgauge.reconstruct.SolverParams` field, with its help (units named).
#: The option is the field's name with dashes, except the three older names of the distance cue.
SOLVER_OPTIONS: dict[str, tuple[str, str]] = {
    "solver": ("--solver", "reconstruction solver: the project's (default) or the paper's L-BFGS (paper)"),
    "window": ("--window", "odd averaging window of the linear quantities, pixels (1: none)"),
    "edge_jump_mm": ("--edge-jump-mm", "thickness step between pixels two apart that separates regions, mm"),
    "exit_direction": (
        "--exit-direction",
        "exit-ray model: parallel to the camera ray (plane-parallel), measured from V2, or auto (where significant)",
    ),
    "position_cue": (
        "--position-cue",
        "what fixes the object's distance (a plate's thickness never needs it; a wedge's or lens's does)",
    ),
    "distance_mm": ("--front-distance-mm", "measured mean front-surface range along the rays, mm"),
    "distance_std_mm": ("--front-distance-std-mm", "standard uncertainty of --front-distance-mm, mm"),
    "position_tol_mm": (
        "--position-tol-mm", "the data fix the position when its standard uncertainty is below this, mm"
    ),
    "thickness_tol_mm": (
        "--thickness-tol-mm",
        "not determined when the position's uncertainty moves the median thickness by more than this (1 sigma), mm",
    ),
    "profile_steps": ("--profile-steps", "positions on the energy profile along the position mode (count)"),
    "marker_floor_mm": ("--marker-floor-mm", "systematic uncertainty of a marker's depth as the front range, mm"),
    "marker_thickness_mm": ("--marker-thickness-mm", "thickness of the front-surface markers (stickers, tape), mm"),
    "rim_px": ("--rim-px", "width of the object rim next to the mount used by the mount cue, pixels"),
    "iterations": ("--iterations", "outer iterations of the default solver per level (count)"),
    "levels": ("--levels", "coarse-to-fine levels of the default solver (count, stride 2**k)"),
    "tol": ("--tol", "relative change of the front range that ends the iterations (dimensionless)"),
    "paper_lambda": ("--paper-lambda", "weight of the paper solver's neighbour term (eq. 9), mm^-2"),
    "paper_iterations": ("--paper-iterations", "L-BFGS iterations of the paper solver (count)"),
    "index_dispersion": (
        "--index-dispersion", "n_g - n assumed when only one index is estimated (dimensionless; N-BK7 at 850 nm)"
    ),
    "noise_correlation_px": ("--noise-correlation-px", "correlation length of the board-point noise, pixels"),
    "outlier_k": ("--outlier-k", "robust sigmas from the local median beyond which a pixel is an outlier (count)"),
    "outlier_size_px": ("--outlier-size-px", "odd width of the outlier test's median window, pixels"),
    "mount_touch_mm": (
        "--mount-touch-mm", "front pixels this close to the mount plane's closest approach are pinned to it, mm"
    ),
    "hole_margin_px": ("--hole-margin-px", "pixels this close to a depth hole are not measured, pixels (0: off)"),
    "edge_margin_px": (
        "--edge-margin-px", "pixels this close to another surface or a step's wall are not measured, pixels (0: off)"
    ),
    "ring_test_k": (
        "--ring-test-k",
        "drop rings around holes and other surfaces whose data are this many standard errors off (count; 0: margins)",
    ),
    "clip_sigma": (
        "--clip-sigma", "drop pixels whose excess path is this many sigmas off the local plane (count; 0: off)"
    ),
    "scatter_inflation": (
        "--scatter-inflation", "scale the depth term of the uncertainty by the reduced chi-square when above 1"
    ),
    "debias_window": (
        "--debias-window", "remove the window mean's bias from the measured exit model's gradient and curvature"
    ),
}

_CHOICES: dict[str, tuple[str, ...]] = {
    "solver": get_args(SolverName),
    "position_cue": get_args(CueName),
    "exit_direction": get_args(ExitName),
}


def add_solver_options(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`glassgauge.reconstruct.SolverParams` field (:data:`SOLVER_OPTIONS`), default its default.

    Where each setting acts is in docs/solver.md ("Every setting, from the
    command line to the code").
    """
    group = parser.add_argument_group("solver settings (glassgauge.reconstruct.SolverParams, docs/solver.md)")
    defaults = SolverParams()
    for f in dataclasses.fields(SolverParams):
        option, text = SOLVER_OPTIONS[f.name]
        default = getattr(defaults, f.name)
        kwargs: dict[str, object] = {"dest": f"solver_{f.name}", "default": default}
        if isinstance(default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif f.name in _CHOICES:
            kwargs["choices"] = _CHOICES[f.name]
        else:
            kwargs["type"] = int if isinstance(default, int) else float
            kwargs["metavar"] = "MM" if f.name.endswith("_mm") else "PX" if f.name.endswith("_px") else "N"
        suffix = "" if default is None else " (default: %(default)s)"
        group.add_argument(option, help=text + suffix, **kwargs)  # type: ignore[arg-type]


def solver_params_from_args(args: argparse.Namespace) -> SolverParams:
    """The :class:`SolverParams` of the options of :func:`add_solver_options` (validated there)."""
    values = {f.name: getattr(args, f"solver_{f.name}") for f in dataclasses.fields(SolverParams)}
    return SolverParams(**values)


def add_measure_options(parser: argparse.ArgumentParser) -> None:
    """Options that map onto :class:`glassgauge.pipeline.MeasureParams` (solver ones: :func:`add_solver_options`)."""
    parser.add_argument("--out", required=True, type=Path, help="output directory (must not exist)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing output directory that glassgauge wrote (its marker file lists every file)",
    )
    parser.add_argument(
        "--patcher", choices=("none", *sorted(METHODS)), default=DEFAULT_PATCHER,
        help="method that fills the object's depth holes (default: %(default)s)",
    )
    parser.add_argument(
        "--n", type=float,
        help=f"phase refractive index (Snell), {INDEX_RANGE[0]}-{INDEX_RANGE[1]}; default: capture's",
    )
    parser.add_argument("--n-group", type=float, help="group index (time of flight); default: --n")
    parser.add_argument(
        "--material", type=str, metavar="NAME",
        help="library material (see `glassgauge materials`): n and n_g at the sensor's wavelength, "
        "its index tolerance in the uncertainty; --n / --n-group override it",
    )
    parser.add_argument(
        "--wavelength-nm", type=float,
        help="emitter wavelength for --material, nm (default: the capture's sensor)",
    )
    parser.add_argument(
        "--known-thickness-mm", type=float,
        help=(
            "thickness of a known region, mm, to estimate the index; refused when an index is "
            "known (--n/--n-group or the capture's material), which would make it unused"
        ),
    )
    parser.add_argument(
        "--known-region", type=str, metavar="R0,C0,R1,C1",
        help="pixel box (rows R0..R1, columns C0..C1, half-open) of known thickness",
    )
    parser.add_argument("--nominal-mm", type=float, help="nominal thickness, mm")
    parser.add_argument(
        "--tolerance-mm", type=float,
        help="allowed |thickness - nominal|, mm; exit code 1 when any measured area fails",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of stochastic stages")
    parser.add_argument("--cnn-steps", type=int, help="Adam steps of the CNN patchers")
    parser.add_argument(
        "--depth-curve", type=Path, help="depth-correction curve of `glassgauge calibrate-depth` to apply"
    )
    parser.add_argument(
        "--no-sensor-corrections",
        action="store_true",
        help="do not correct drift and board-plane offsets (they still enter the uncertainty)",
    )
    parser.add_argument(
        "--stage-std-mm", type=float, metavar="MM",
        help=(
            "standard uncertainty of the stage readings, mm (default: the capture's metadata.stage_std_mm, "
            "else 0.02 mm); the board planes' separation is held to the readings within it"
        ),
    )
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    add_solver_options(parser)


def add_budget_option(parser: argparse.ArgumentParser) -> None:
    """``--max-megapixels``: the reading budget of a capture on disk."""
    parser.add_argument(
        "--max-megapixels", type=float, default=None, metavar="MP",
        help=(
            "refuse a capture whose images hold more pixels in total, before reading them "
            "(default: $GLASSGAUGE_MAX_MEGAPIXELS or %.0f)" % (DEFAULT_MAX_PIXELS / 1e6)
        ),
    )


def params_from_args(args: argparse.Namespace) -> MeasureParams:
    """Build :class:`MeasureParams` from parsed options."""
    for option, value in (("--n", args.n), ("--n-group", args.n_group)):
        if value is not None and not (np.isfinite(value) and INDEX_RANGE[0] <= value <= INDEX_RANGE[1]):
            raise GlassgaugeError(
                f"{option}: expected a refractive index in the plausible range "
                f"{INDEX_RANGE[0]}-{INDEX_RANGE[1]} (glass, plastics), got {value!r}"
            )
    if args.known_thickness_mm is not None and (args.n is not None or args.n_group is not None):
        raise GlassgaugeError(
            "--known-thickness-mm: estimates the index, but --n/--n-group give it; pass one or the other"
        )
    region = None
    if args.known_region is not None:
        try:
            region = tuple(int(v) for v in args.known_region.split(","))
        except ValueError as exc:
            raise GlassgaugeError(
                f"--known-region: expected four integers R0,C0,R1,C1, got {args.known_region!r}"
            ) from exc
    return MeasureParams(
        solver=solver_params_from_args(args),
        patcher=args.patcher,
        n=args.n,
        n_group=args.n_group,
        material=getattr(args, "material", None),
        wavelength_nm=getattr(args, "wavelength_nm", None),
        known_thickness_mm=args.known_thickness_mm,
        known_region=region,  # type: ignore[arg-type]
        nominal_mm=args.nominal_mm,
        tolerance_mm=args.tolerance_mm,
        seed=args.seed,
        cnn_steps=args.cnn_steps,
        corrections=_corrections(args),
    )


def _corrections(args: argparse.Namespace) -> CorrectionParams | None:
    off = bool(getattr(args, "no_sensor_corrections", False))
    curve = getattr(args, "depth_curve", None)
    stage_std = getattr(args, "stage_std_mm", None)
    if not off and curve is None and stage_std is None:
        return None
    return CorrectionParams(
        drift=not off, stage=not off, reference_residual=not off, depth_curve=curve, stage_sigma_mm=stage_std
    )


class StagePrinter:
    """Prints one line per pipeline stage with the time the previous one took."""

    def __init__(self, quiet: bool) -> None:
        self._quiet = quiet
        self._time = time.perf_counter
        self._t0 = self._time()
        self._current: str | None = None

    def __call__(self, stage: str) -> None:
        self._finish()
        self._current = stage
        self._t0 = self._time()
        if not self._quiet:
            print(f"[glassgauge] {STAGE_LABELS.get(stage, stage)} ...", file=sys.stderr, flush=True)

    def _finish(self) -> None:
        if self._current is not None and not self._quiet:
            dt = self._time() - self._t0
            print(f"[glassgauge]   done in {dt:.1f} s", file=sys.stderr, flush=True)
        self._current = None

    def close(self) -> None:
        self._finish()


def max_pixels_from_args(args: argparse.Namespace) -> int:
    """The reading budget: ``--max-megapixels``, else ``$GLASSGAUGE_MAX_MEGAPIXELS``, else the default."""
    value: float | None = getattr(args, "max_megapixels", None)
    option = "--max-megapixels"
    if value is None and os.environ.get("GLASSGAUGE_MAX_MEGAPIXELS"):
        option = "GLASSGAUGE_MAX_MEGAPIXELS"
        try:
            value = float(os.environ["GLASSGAUGE_MAX_MEGAPIXELS"])
        except ValueError as exc:
            raise GlassgaugeError(
                f"{option}: expected a number of megapixels, got {os.environ[option]!r}"
            ) from exc
    if value is None:
        return DEFAULT_MAX_PIXELS
    if not (np.isfinite(value) and 0 < value <= 1e5):
        raise GlassgaugeError(f"{option}: expected a number of megapixels in (0, 100000], got {value!r}")
    return int(value * 1e6)


def check_known_thickness(args: argparse.Namespace, capture: object) -> None:
    """Refuse ``--known-thickness-mm`` when the capture's material fixes the index (it would be unused)."""
    material = getattr(capture, "material", None)
    if args.known_thickness_mm is None or args.n is not None or args.n_group is not None:
        return
    if material is not None and (material.n is not None or material.n_group is not None):
        raise GlassgaugeError(
            f"--known-thickness-mm: the capture's material gives the index (n = {material.n}, "
            f"n_group = {material.n_group}), so a known thickness would be ignored; drop "
            "--known-thickness-mm/--known-region, or remove the material from the manifest to estimate it"
        )


def check_out_dir(out: Path, overwrite: bool) -> OutputDir:
    """Check and lock the output directory before any work is done.

    Returns the reservation (:class:`glassgauge.outdir.OutputDir`) that
    :func:`write_and_report` writes into; release it when done.
    """
    return reserve_output(out, overwrite=overwrite)


def write_and_report(measurement: Measurement, out: OutputDir | Path, overwrite: bool, printer: StagePrinter) -> int:
    """Write every output, print the summary line and the verdict, return the exit code.

    ``out`` is the reservation from :func:`check_out_dir` (or a path). The
    exit code is :func:`glassgauge.verdict.decide_verdict` of the summary.
    """
    printer("report")
    if isinstance(out, OutputDir):
        paths = write_outputs(measurement, out.path, reservation=out)
    else:
        paths = write_outputs(measurement, out, overwrite=overwrite)
    printer.close()
    summary = summarize(measurement)
    mean = summary.get("thickness_mean_mm")
    std = summary.get("thickness_std_mm")
    measured = isinstance(mean, int | float) and np.isfinite(mean)
    line = f"thickness {mean:.3f} mm (std {std:.3f} mm)" if measured else "no thickness measured"
    if summary.get("thickness_rmse_mm") is not None:
        line += f", RMSE vs ground truth {summary['thickness_rmse_mm']:.4f} mm"
    print(line)
    limit = summary.get("uncertainty_limited_by")
    u_px = summary.get("uncertainty_median_mm")
    if measured and isinstance(limit, dict) and isinstance(u_px, int | float):
        print(
            f"uncertainty {u_px:.3f} mm per pixel (1 sigma, median), {100 * limit['share']:.0f} % of its variance "
            f"from {limit['term']}; to reduce it: {limit['advice']}"
        )
    print(f"report: {paths['report']}")
    result = decide_verdict(summary)
    label = {Verdict.FAIL: "OUT OF TOLERANCE"}.get(result.verdict, str(result.verdict))
    print(f"{label}: {result.reason}")
    return int(result.exit_code)
