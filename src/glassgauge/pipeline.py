"""The whole measurement as one call: capture set in, :class:`Measurement` out.

Stages, in data-flow order (each timed into ``Measurement.timings_s``)::

    depth        average the object depth frames of board position 1, z -> path
                 (glassgauge.reconstruct.depth_stack_to_path)
    holes        invalid depth and specular contamination
                 (glassgauge.reconstruct.find_holes over glassgauge.patching)
    light_paths  decode every IR stack, calibrate every board position, build
                 V1, B_k, V2, D per pixel (glassgauge.reconstruct.light_paths_from_capture)
    patching     fill the object's holes in the excess path and the board
                 points (glassgauge.reconstruct.fill_light_paths)
    reconstruct  front and back surfaces, thickness, uncertainty
                 (glassgauge.reconstruct.reconstruct), then the re-solve
                 policy (glassgauge.reconstruct.choose_fill) and the index
                 term (glassgauge.reconstruct.index_term)

:func:`measure` is the Python API behind ``glassgauge measure`` and
``glassgauge demo`` (:func:`glassgauge.demo.run_demo` simulates a built-in
scene first). The stages' algorithms live in ``glassgauge.reconstruct``;
``choose_indices``, ``index_term``, ``IndexChoice``, ``choose_fill``,
``FillDecision``, ``find_holes``, ``glare_mask`` and ``white_ir`` are
re-exported here for compatibility.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from glassgauge import __version__
from glassgauge._parallel import thread_map
from glassgauge.camera import path_to_zdepth
from glassgauge.capture import CaptureSet, read_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.materials import get_material
from glassgauge.measurement import Measurement
from glassgauge.patching import CNN_METHODS, METHODS, DipParams
from glassgauge.patterns import decode_board
from glassgauge.reconstruct import (
    FilledPaths,
    FillParams,
    LightPaths,
    Reconstruction,
    SolverParams,
    depth_stack_to_path,
    exit_model,
    fill_light_paths,
    light_paths_from_capture,
    reconstruct,
)
from glassgauge.reconstruct.budget import systematic_map, uncertainty_budget
from glassgauge.reconstruct.corrections import CorrectionParams, CorrectionReport, correct_capture
from glassgauge.reconstruct.depth import shared_paths
from glassgauge.reconstruct.fill import UNTRUSTED_FILL_NOTE, FillDecision, choose_fill
from glassgauge.reconstruct.holes import SPECULAR_DILATE_PX_AT_512, find_holes, glare_mask, white_ir
from glassgauge.reconstruct.index import IndexChoice, choose_indices, index_term
from glassgauge.reconstruct.multipath import correct_multipath
from glassgauge.reconstruct.multipath_profile import gap_determination
from glassgauge.reconstruct.smoothing import SmoothedData
from glassgauge.reconstruct.wiggle import WiggleEvidence

__all__ = [
    "DEFAULT_PATCHER",
    "SPECULAR_DILATE_PX_AT_512",
    "STAGES",
    "FillDecision",
    "IndexChoice",
    "MeasureParams",
    "StageTimer",
    "choose_fill",
    "choose_indices",
    "find_holes",
    "glare_mask",
    "index_term",
    "measure",
    "measure_directory",
    "recorded_distance_cue",
    "white_ir",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: The timed stages of :func:`measure`, in order.
STAGES = ("sensor_corrections", "depth", "holes", "light_paths", "patching", "reconstruct")

#: Patcher of the pipeline: best thickness inside former holes (BENCHMARKS.md, "Patching in the pipeline").
DEFAULT_PATCHER = "fgs"


def _finite_above(name: str, value: float | None, above: float) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise GlassgaugeError(f"{name}: expected a finite number, got {value!r}")
    if value <= above:
        raise GlassgaugeError(f"{name}: expected a value > {above}, got {value!r}")


@dataclass(frozen=True)
class MeasureParams:
    """Settings of one measurement, shared by the API, the CLI and the report.

    Parameters
    ----------
    solver : SolverParams
        Every setting of the reconstruction (solver, window, position cue,
        distance, ...; docs/solver.md). The fill uses its window.
    patcher : str
        Hole-patching method, a key of ``glassgauge.patching.METHODS``, or
        ``"none"`` to leave the object's holes unmeasured; ``"default"`` is
        :data:`DEFAULT_PATCHER`.
    n, n_group : float or None
        Phase and group refractive index; they override ``material``. None
        takes ``material``, else the capture's material (its numbers, else
        its library name), and when that has none either the index is
        estimated from ``known_thickness_mm`` over ``known_region``
        (docs/materials.md gives the order).
    material : str or None
        Name of a ``glassgauge.materials`` library entry (``"bk7"``,
        ``"pmma"``, ...): its indices at the sensor's wavelength, with the
        stated index tolerance in the thickness uncertainty.
    wavelength_nm : float or None
        Emitter wavelength, nm; default the capture's ``sensor.wavelength_nm``,
        else the documented one of its sensor (``glassgauge.tof``).
    known_thickness_mm : float or None
        Thickness of a region of known thickness (for index estimation), mm.
    known_region : tuple of 4 ints or None
        ``(row0, col0, row1, col1)`` pixel box of that region (half-open).
    nominal_mm, tolerance_mm : float or None
        Nominal thickness and allowed deviation, mm; a tolerance needs a
        nominal thickness or ground truth.
    seed : int
        Seed of the stochastic stages (the CNN patcher).
    cnn_steps : int or None
        Adam steps of the CNN patchers (None: their default).
    corrections : CorrectionParams or None
        Sensor-error corrections (``glassgauge.reconstruct.corrections``); None: the defaults
        (drift and stage on, the capture's depth curve if it references one).
    """

    solver: SolverParams = field(default_factory=SolverParams)
    patcher: str = "default"
    n: float | None = None
    n_group: float | None = None
    material: str | None = None
    wavelength_nm: float | None = None
    known_thickness_mm: float | None = None
    known_region: tuple[int, int, int, int] | None = None
    nominal_mm: float | None = None
    tolerance_mm: float | None = None
    seed: int = 0
    cnn_steps: int | None = None
    corrections: CorrectionParams | None = None

    def __post_init__(self) -> None:
        if self.corrections is not None and not isinstance(self.corrections, CorrectionParams):
            raise GlassgaugeError(f"corrections: expected CorrectionParams or None, got {self.corrections!r}")
        if not isinstance(self.solver, SolverParams):
            raise GlassgaugeError(
                f"solver: expected SolverParams (e.g. SolverParams(solver='paper')), got {self.solver!r}"
            )
        if self.patcher == "default":
            object.__setattr__(self, "patcher", DEFAULT_PATCHER)
        if self.patcher != "none" and self.patcher not in METHODS:
            raise GlassgaugeError(
                f"patcher: expected 'none' or one of {sorted(METHODS)}, got {self.patcher!r}"
            )
        _finite_above("n", self.n, 1.0)
        _finite_above("n_group", self.n_group, 1.0)
        if self.material is not None:
            object.__setattr__(self, "material", get_material(self.material).name)
        _finite_above("wavelength_nm", self.wavelength_nm, 0.0)
        _finite_above("known_thickness_mm", self.known_thickness_mm, 0.0)
        _finite_above("nominal_mm", self.nominal_mm, 0.0)
        _finite_above("tolerance_mm", self.tolerance_mm, 0.0)
        if (self.known_thickness_mm is None) != (self.known_region is None):
            raise GlassgaugeError(
                "known_thickness_mm and known_region: give both (index estimation) or neither"
            )
        if self.known_region is not None:
            box = tuple(self.known_region)
            if len(box) != 4 or not all(isinstance(v, int) and v >= 0 for v in box):
                raise GlassgaugeError(
                    f"known_region: expected 4 non-negative ints (row0, col0, row1, col1), got {box!r}"
                )
            if not (box[0] < box[2] and box[1] < box[3]):
                raise GlassgaugeError(f"known_region: expected row0 < row1 and col0 < col1, got {box!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise GlassgaugeError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if self.cnn_steps is not None and (
            isinstance(self.cnn_steps, bool) or not isinstance(self.cnn_steps, int) or self.cnn_steps < 1
        ):
            raise GlassgaugeError(f"cnn_steps: expected a positive integer, got {self.cnn_steps!r}")

    def fill_params(self, progress: bool = False) -> FillParams | None:
        """The fill's settings (None for ``patcher="none"``), with the solver's window."""
        if self.patcher == "none":
            return None
        dip = None
        if self.patcher in CNN_METHODS:
            dip = DipParams(seed=self.seed, progress=progress)
            if self.cnn_steps is not None:
                dip = replace(dip, steps=self.cnn_steps)
        return FillParams(method=self.patcher, window_px=self.solver.window, dip=dip)


class StageTimer:
    """Wall time per named stage, with an optional callback per stage start."""

    def __init__(self, on_stage: Callable[[str], None] | None = None) -> None:
        self.timings: dict[str, float] = {}
        self._on_stage = on_stage

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block as ``name`` (times of a repeated name add up)."""
        if self._on_stage is not None:
            self._on_stage(name)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


@shared_paths()
def measure(
    capture: CaptureSet,
    params: MeasureParams | None = None,
    *,
    source: str = "",
    on_stage: Callable[[str], None] | None = None,
    progress: bool = False,
) -> Measurement:
    """Measure the thickness map of the object in a capture set.

    Parameters
    ----------
    capture : CaptureSet
        At least two board positions, each with a reference and an object
        condition (``glassgauge.capture``).
    params : MeasureParams, optional
        Solver, patcher, indices, tolerance; default ``MeasureParams()``.
    source : str
        Where the capture came from (path or scene name), for the report.
    on_stage : callable, optional
        Called with the name of each stage as it starts (progress display).
    progress : bool
        Show the CNN patcher's progress bar.

    Returns
    -------
    Measurement
        Thickness, uncertainty, surfaces, intermediate maps and timings.
    """
    params = MeasureParams() if params is None else params
    if not isinstance(capture, CaptureSet):
        raise GlassgaugeError(f"capture: expected a CaptureSet, got {type(capture).__name__}")
    if len(capture.positions) < 2:
        raise GlassgaugeError(
            f"capture.positions: expected at least 2 board positions, got {len(capture.positions)}"
        )
    timer = StageTimer(on_stage)
    with timer.stage("sensor_corrections"):
        base = Path(source) if source and Path(source).is_dir() else None
        capture, corrections = correct_capture(capture, params.corrections, base_dir=base)
    intr = capture.sensor.intrinsics
    with timer.stage("depth"):
        path_mm, sigma_mm, _count = depth_stack_to_path(capture.positions[0].object.depth_mm, capture.sensor)
        depth_before = np.asarray(path_to_zdepth(path_mm, intr), dtype=np.float64)
    with timer.stage("holes"):
        holes = find_holes(capture, depth_before)
        path_holes = np.where(holes, np.nan, path_mm)
    with timer.stage("light_paths"):
        object_decoded = thread_map(lambda pos: decode_board(pos.object.ir, capture.board), capture.positions)
        paths = light_paths_from_capture(
            capture,
            object_path_mm=path_holes,
            object_sigma_mm=sigma_mm,
            object_decoded=object_decoded,
            reference_residual_sigma_px=_residual_sigma_px(params, intr.width),
        )
        if paths.markers is not None:
            # A bright marker looks specular to the hole test, but its depth is the position cue: never fill it.
            holes = holes & ~paths.markers
    guide_ir = white_ir(capture, "object")
    fill_params = params.fill_params(progress)
    with timer.stage("patching"):
        result = _fill(paths, holes, fill_params, guide_ir)
    choice = choose_indices(capture, params)
    with timer.stage("reconstruct"):
        rec, result, notes = _solve(
            capture, params, choice, corrections, paths, holes, result, fill_params, guide_ir
        )
        evidence = paths.extra.get("reference_wiggle")
        wiggle = evidence if isinstance(evidence, WiggleEvidence) else WiggleEvidence(math.nan, math.nan)
        rec, budget, n_group_std = _combine_uncertainty(result.paths, rec, choice, corrections, params, wiggle)
    depth_after = np.asarray(
        path_to_zdepth(np.where(result.filled, result.paths.path_mm, path_holes), intr), dtype=np.float64
    )
    decoded = object_decoded[0]
    truth = capture.ground_truth
    nominal = params.nominal_mm
    if nominal is None and capture.metadata.get("nominal_thickness_mm") is not None:
        nominal = float(capture.metadata["nominal_thickness_mm"])
    return Measurement(
        reconstruction=rec,
        depth_before_mm=depth_before,
        depth_after_mm=depth_after,
        holes=holes,
        board_x_mm=decoded.x_mm,
        board_y_mm=decoded.y_mm,
        board_valid=np.asarray(decoded.valid, dtype=bool),
        patcher=params.patcher,
        notes=notes,
        n_group_std=n_group_std,
        material_name=choice.name,
        wavelength_nm=choice.wavelength_nm,
        index_source=choice.source,
        uncertainty_budget=budget,
        sensor_corrections=corrections.to_dict(),
        timings_s=dict(timer.timings),
        ground_truth_thickness_mm=None if truth is None else np.asarray(truth.thickness_mm, dtype=np.float64),
        object_mask=None if truth is None or "object" not in truth.masks else np.asarray(truth.masks["object"], bool),
        glare=glare_mask(capture, depth_before, holes),
        nominal_mm=nominal,
        tolerance_mm=params.tolerance_mm,
        source=source,
        versions={"glassgauge": __version__},
    )


def _combine_uncertainty(
    paths: LightPaths,
    rec: Reconstruction,
    choice: IndexChoice,
    corrections: CorrectionReport,
    params: MeasureParams,
    wiggle: WiggleEvidence,
) -> tuple[Reconstruction, dict[str, float], float | None]:
    """The solve's uncertainty with the index term and the sensor systematics in quadrature, and the budget."""
    index_mm, n_std, n_group_std = index_term(paths, rec, choice, params.solver.window)
    budget, systematic_mm = _budget(paths, rec, corrections, params, wiggle)
    uncertainty = np.asarray(rec.uncertainty_mm, dtype=np.float64)
    rec = replace(
        rec,
        uncertainty_mm=np.sqrt(uncertainty**2 + index_mm**2 + np.nan_to_num(systematic_mm) ** 2),
        n_std=float(n_std) if n_std is not None else rec.n_std,
    )
    measured = np.asarray(rec.valid, dtype=bool) & np.isfinite(rec.thickness_mm)
    budget["index"] = float(np.sqrt(np.mean(index_mm[measured] ** 2))) if measured.any() else float("nan")
    if "combined" in budget:
        budget["combined"] = float(np.hypot(budget["combined"], budget["index"]))
    if corrections.multipath_model == "profile":
        rec = gap_determination(rec, float(budget.get("multipath", 0.0)), params.solver.thickness_tol_mm)
    return rec, budget, n_group_std


def _fill(paths: LightPaths, holes: Mask, fill_params: FillParams | None, guide: F64 | None) -> FilledPaths:
    """The fill stage: the light paths with the object's holes filled (unchanged without a patcher)."""
    if fill_params is None:
        return FilledPaths(paths, np.zeros(paths.shape, dtype=bool))
    return fill_light_paths(paths, holes, fill_params, guide=guide)


def recorded_distance_cue(capture: CaptureSet, solver: SolverParams) -> SolverParams:
    """The capture's measured front distance (``metadata.front_distance_mm``) as the cue when none was chosen.

    An option given on the command line or in the API (a cue other than
    ``auto``, or a distance) wins over the capture's record.
    """
    meta = capture.metadata
    distance = meta.get("front_distance_mm")
    if solver.position_cue != "auto" or solver.distance_mm is not None or distance is None:
        return solver
    std = meta.get("front_distance_std_mm", solver.distance_std_mm)
    for name, value in (("front_distance_mm", distance), ("front_distance_std_mm", std)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value <= 0:
            raise GlassgaugeError(f"metadata.{name}: expected a positive number of mm, got {value!r}")
    return replace(solver, position_cue="distance", distance_mm=float(distance), distance_std_mm=float(std))


def _solve(
    capture: CaptureSet,
    params: MeasureParams,
    choice: IndexChoice,
    corrections: CorrectionReport,
    unfilled: LightPaths,
    holes: Mask,
    result: FilledPaths,
    fill_params: FillParams | None,
    guide: F64 | None,
) -> tuple[Reconstruction, FilledPaths, tuple[str, ...]]:
    """The solve stage: reconstruct, then apply the re-solve policy (:func:`choose_fill`) once."""
    known_region = None
    if params.known_region is not None:
        r0, c0, r1, c1 = params.known_region
        known_region = np.zeros(unfilled.shape, dtype=bool)
        known_region[r0:r1, c0:c1] = True
    solver_params = recorded_distance_cue(capture, params.solver)
    if choice.source == "estimated" and choice.name is not None and choice.wavelength_nm is not None:
        # The known region fixes n_g; the named glass's dispersion ties n to it.
        n_lib, ng_lib = get_material(choice.name).indices(choice.wavelength_nm)
        solver_params = replace(solver_params, index_dispersion=ng_lib - n_lib)

    def solve(light_paths: LightPaths, smoothed: SmoothedData | None = None) -> Reconstruction:
        return reconstruct(
            light_paths,
            choice.material,
            solver_params,
            known_thickness_mm=params.known_thickness_mm,
            known_region=known_region,
            smoothed=smoothed,
        )

    notes: tuple[str, ...] = ()
    check = exit_model(result.paths, choice.material, solver_params) if result.filled.any() else None
    smoothed = None if check is None else check[1]
    if check is not None and check[0] == "measured":
        # choose_fill would drop the fill (rule 1): the solve with it, the costliest stage, is skipped.
        result, notes, smoothed = _fill(unfilled, holes, None, guide), (UNTRUSTED_FILL_NOTE,), None
    rec = solve(result.paths, smoothed)
    corr = CorrectionParams() if params.corrections is None else params.corrections
    rec, unfilled, fixed = correct_multipath(solve, capture, rec, unfilled, result.paths, corrections, corr)
    result = replace(result, paths=fixed)
    decision = choose_fill(rec, result.filled, params.solver.edge_jump_mm)
    if decision.action == "unfill":
        result = _fill(unfilled, holes, None, guide)
        rec = solve(unfilled)
    elif decision.action == "refill":
        result = _fill(unfilled, holes & ~decision.exclude, fill_params, guide)
        rec = solve(result.paths)
    return rec, result, notes + ((decision.note,) if decision.note else ())


def _residual_sigma_px(params: MeasureParams, width_px: int) -> float:
    """Smoothing of the reference's plane departure (``residual_sigma_px`` at 256 px wide), or 0 when off."""
    corr = CorrectionParams() if params.corrections is None else params.corrections
    return corr.residual_sigma_px * width_px / 256.0 if corr.reference_residual else 0.0


def _budget(
    paths: LightPaths, rec: Reconstruction, corrections: CorrectionReport, params: MeasureParams, wiggle: WiggleEvidence
) -> tuple[dict[str, float], F64]:
    """GUM budget (``reconstruct.budget``) and the per-pixel map of the sensor systematics, mm."""
    prior = 0.0 if params.corrections is None else float(params.corrections.wiggle_slope_prior)
    if not corrections.applied.get("depth_curve") and wiggle.detected:
        corrections.notes.append(
            f"the reference boards' ranges depart from their planes with a slope of {wiggle.slope:.4f} (wiggling?); "
            "no depth curve applied: it enters the uncertainty (glassgauge calibrate-depth corrects it)"
        )
        prior = max(prior, wiggle.slope)
    elif not corrections.applied.get("depth_curve") and math.isfinite(wiggle.limit):
        # A wiggle below the detection limit is not seen: the limit bounds it (rectangular, type B).
        prior = max(prior, wiggle.limit / math.sqrt(3.0))
    budget = uncertainty_budget(paths, rec, corrections, wiggle_slope_prior=prior)
    unc = np.asarray(rec.uncertainty_mm, dtype=np.float64)
    return budget, systematic_map(budget, np.isfinite(unc))


def measure_directory(
    capture_dir: str | Path,
    params: MeasureParams | None = None,
    *,
    on_stage: Callable[[str], None] | None = None,
    progress: bool = False,
) -> Measurement:
    """Read a capture directory (``docs/capture-format.md``) and :func:`measure` it."""
    capture = read_capture(capture_dir)
    return measure(capture, params, source=str(capture_dir), on_stage=on_stage, progress=progress)
