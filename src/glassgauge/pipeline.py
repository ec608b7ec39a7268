"""The whole measurement as one call: capture set in, :class:`Measurement` out.

Stages (each timed into ``Measurement.timings_s``)::

    depth      average the object depth frames of board position 1, z -> path
    patching   detect holes and fill them (``glassgauge.patching``)
    light_paths decode every IR stack, calibrate both board positions, build
               V1, B1, B2, V2, D per pixel (``glassgauge.reconstruct``)
    reconstruct front and back surfaces, thickness, uncertainty

:func:`measure` is the Python API behind ``glassgauge measure`` and
``glassgauge demo``; :func:`run_demo` simulates a built-in scene first.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from glassgauge import __version__
from glassgauge.capture import CaptureSet, Material, read_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement

__all__ = ["MeasureParams", "measure", "measure_directory", "run_demo"]

F64 = NDArray[np.float64]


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
    solver : {"default", "paper"}
        Reconstruction solver (docs/solver.md).
    patcher : str
        Hole-patching method, a key of ``glassgauge.patching.METHODS``, or
        ``"none"`` to reconstruct from the unpatched map.
    n, n_group : float or None
        Phase and group refractive index; None takes the capture's material,
        and when that has none either the index is estimated from
        ``known_thickness_mm`` over ``known_region``.
    known_thickness_mm : float or None
        Thickness of a region of known thickness (for index estimation), mm.
    known_region : tuple of 4 ints or None
        ``(row0, col0, row1, col1)`` pixel box of that region (half-open).
    nominal_mm, tolerance_mm : float or None
        Nominal thickness and allowed deviation, mm; a tolerance needs a
        nominal thickness or ground truth.
    position_cue : {"auto", "mount", "distance", "none"}
        What fixes the plate's distance (physics.md section 4).
    front_distance_mm : float or None
        Median front-surface range for ``position_cue="distance"``, mm.
    seed : int
        Seed of the stochastic stages (the CNN patcher).
    cnn_steps : int or None
        Adam steps of the CNN patchers (None: their default).
    """

    solver: str = "default"
    patcher: str = "default"
    n: float | None = None
    n_group: float | None = None
    known_thickness_mm: float | None = None
    known_region: tuple[int, int, int, int] | None = None
    nominal_mm: float | None = None
    tolerance_mm: float | None = None
    position_cue: str = "auto"
    front_distance_mm: float | None = None
    seed: int = 0
    cnn_steps: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from glassgauge.patching import DEFAULT_METHOD, METHODS

        if self.solver not in ("default", "paper"):
            raise GlassgaugeError(f"solver: expected 'default' or 'paper', got {self.solver!r}")
        if self.patcher == "default":
            object.__setattr__(self, "patcher", DEFAULT_METHOD)
        if self.patcher != "none" and self.patcher not in METHODS:
            raise GlassgaugeError(
                f"patcher: expected 'none' or one of {sorted(METHODS)}, got {self.patcher!r}"
            )
        _finite_above("n", self.n, 1.0)
        _finite_above("n_group", self.n_group, 1.0)
        _finite_above("known_thickness_mm", self.known_thickness_mm, 0.0)
        _finite_above("nominal_mm", self.nominal_mm, 0.0)
        _finite_above("tolerance_mm", self.tolerance_mm, 0.0)
        _finite_above("front_distance_mm", self.front_distance_mm, 0.0)
        if self.position_cue not in ("auto", "mount", "distance", "none"):
            raise GlassgaugeError(
                "position_cue: expected 'auto', 'mount', 'distance' or 'none', "
                f"got {self.position_cue!r}"
            )
        if self.position_cue == "distance" and self.front_distance_mm is None:
            raise GlassgaugeError("front_distance_mm: needed with position_cue='distance'")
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


class _Timer:
    """Wall time per named stage, with an optional callback per stage start."""

    def __init__(self, on_stage: Callable[[str], None] | None) -> None:
        self.timings: dict[str, float] = {}
        self._on_stage = on_stage

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self._on_stage is not None:
            self._on_stage(name)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _material(capture: CaptureSet, params: MeasureParams) -> Material | None:
    n = params.n if params.n is not None else None
    n_g = params.n_group if params.n_group is not None else None
    if n is None and n_g is None and capture.material is not None:
        n, n_g = capture.material.n, capture.material.n_group
    if n is None and n_g is None:
        return None
    return Material(n=n if n is not None else n_g, n_group=n_g if n_g is not None else n)


def _hole_sigma(sigma: F64, holes: NDArray[np.bool_]) -> F64:
    """Path-length sigma inside patched holes: twice the median of the valid sigma.

    A filled pixel carries no measurement of its own; doubling the typical
    frame-average sigma is a deliberate, documented inflation (docs/pipeline.md).
    """
    out = np.array(sigma, dtype=np.float64)
    good = np.isfinite(out) & ~holes
    fill = 2.0 * float(np.median(out[good])) if good.any() else np.inf
    out[holes] = fill
    return out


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
    from glassgauge.camera import path_to_zdepth
    from glassgauge.patching import DipParams, detect_holes, patch_depth
    from glassgauge.patterns import decode_board
    from glassgauge.reconstruct import (
        SolverParams,
        depth_stack_to_path,
        light_paths_from_capture,
        reconstruct,
    )

    params = MeasureParams() if params is None else params
    if not isinstance(capture, CaptureSet):
        raise GlassgaugeError(f"capture: expected a CaptureSet, got {type(capture).__name__}")
    if len(capture.positions) < 2:
        raise GlassgaugeError(
            f"capture.positions: expected at least 2 board positions, got {len(capture.positions)}"
        )
    timer = _Timer(on_stage)
    sensor = capture.sensor
    intr = sensor.intrinsics
    first = capture.positions[0]

    with timer.stage("depth"):
        path_mm, sigma_mm, _count = depth_stack_to_path(first.object.depth_mm, sensor)
        depth_before = np.asarray(path_to_zdepth(path_mm, intr), dtype=np.float64)
    with timer.stage("patching"):
        holes = detect_holes(depth_before, range_mm=sensor.valid_range_mm)
        if params.patcher == "none" or not holes.any():
            patched_path = path_mm
        else:
            guide = _white_ir(capture)
            dip: DipParams | None = None
            if params.patcher.startswith("cnn"):
                dip = DipParams(seed=params.seed, progress=progress)
                if params.cnn_steps is not None:
                    dip = _replace(dip, steps=params.cnn_steps)
            patched_path = np.asarray(
                patch_depth(path_mm, holes, method=params.patcher, guide=guide, params=dip),
                dtype=np.float64,
            )
        sigma_used = _hole_sigma(sigma_mm, holes) if params.patcher != "none" else sigma_mm
        depth_after = np.asarray(path_to_zdepth(patched_path, intr), dtype=np.float64)
    with timer.stage("light_paths"):
        paths = light_paths_from_capture(
            capture, object_path_mm=patched_path, object_sigma_mm=sigma_used
        )
        decoded = decode_board(first.object.ir, capture.board)
    with timer.stage("reconstruct"):
        known_region = None
        if params.known_region is not None:
            r0, c0, r1, c1 = params.known_region
            known_region = np.zeros(intr.shape, dtype=bool)
            known_region[r0:r1, c0:c1] = True
        solver_params = SolverParams(
            solver=params.solver,
            position_cue=params.position_cue,
            distance_mm=params.front_distance_mm,
        )
        rec = reconstruct(
            paths,
            _material(capture, params),
            solver_params,
            known_thickness_mm=params.known_thickness_mm,
            known_region=known_region,
        )

    truth = capture.ground_truth
    gt_thickness = None if truth is None else np.asarray(truth.thickness_mm, dtype=np.float64)
    object_mask = None
    if truth is not None and "object" in truth.masks:
        object_mask = np.asarray(truth.masks["object"], dtype=bool)
    nominal = params.nominal_mm
    if nominal is None and capture.metadata.get("nominal_thickness_mm") is not None:
        nominal = float(capture.metadata["nominal_thickness_mm"])
    return Measurement(
        thickness_mm=rec.thickness_mm,
        uncertainty_mm=rec.uncertainty_mm,
        front_mm=rec.front_mm,
        back_mm=rec.back_mm,
        front_normal=rec.front_normal,
        back_normal=rec.back_normal,
        valid=np.asarray(rec.valid, dtype=bool),
        depth_before_mm=depth_before,
        depth_after_mm=depth_after,
        holes=holes,
        board_x_mm=decoded.x_mm,
        board_y_mm=decoded.y_mm,
        board_valid=np.asarray(decoded.valid, dtype=bool),
        refractive_index=rec.n,
        group_index=rec.n_group,
        n_std=rec.n_std if rec.n_std else None,
        solver=params.solver,
        patcher=params.patcher,
        converged=bool(rec.converged),
        message=str(rec.message),
        position_determined=bool(rec.position_determined),
        position_source=str(rec.position_source),
        position_std_mm=_finite_or_none(getattr(rec, "position_std_mm", None)),
        timings_s=dict(timer.timings),
        ground_truth_thickness_mm=gt_thickness,
        object_mask=object_mask,
        nominal_mm=nominal,
        tolerance_mm=params.tolerance_mm,
        source=source,
        versions={"glassgauge": __version__},
    )


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not np.isfinite(value) else float(value)


def _replace(obj: Any, **changes: Any) -> Any:
    from dataclasses import replace

    return replace(obj, **changes)


def _white_ir(capture: CaptureSet) -> F64 | None:
    """IR image of the all-white board frame at position 1 through the object."""
    names = capture.board.pattern_names()
    if "white" not in names:
        return None
    return np.asarray(capture.positions[0].object.ir[names.index("white")], dtype=np.float64)


def measure_directory(
    capture_dir: str | Path, params: MeasureParams | None = None, **kwargs: Any
) -> Measurement:
    """Read a capture directory (``docs/capture-format.md``) and measure it."""
    capture = read_capture(capture_dir)
    return measure(capture, params, source=str(capture_dir), **kwargs)


def run_demo(
    scene: str = "plate30",
    params: MeasureParams | None = None,
    *,
    seed: int = 0,
    on_stage: Callable[[str], None] | None = None,
    progress: bool = False,
) -> tuple[CaptureSet, Measurement]:
    """Simulate a built-in scene and measure it; returns both."""
    from glassgauge.simulate import builtin_scene, simulate_capture

    timer = _Timer(on_stage)
    with timer.stage("simulate"):
        capture = simulate_capture(builtin_scene(scene), seed=seed, progress=progress)
    result = measure(capture, params, source=f"scene:{scene}", on_stage=on_stage, progress=progress)
    timings = {**timer.timings, **result.timings_s}
    object.__setattr__(result, "timings_s", timings)
    return capture, result
