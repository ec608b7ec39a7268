"""Measure a mosaic: every tile through the pipeline, then one stitched panel map.

This module orchestrates only: :func:`glassgauge.pipeline.measure` measures
each tile, :func:`glassgauge.mosaic.refine.refine_offsets` refines the stage
offsets where the overlaps determine them,
:func:`glassgauge.mosaic.stitch.stitch_tiles` places the tiles on the panel
and :func:`glassgauge.mosaic.summary.summarize_panel` states the result.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from glassgauge.camera import Intrinsics
from glassgauge.capture import DEFAULT_MAX_PIXELS, read_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.mosaic.refine import OffsetRefinement, RefineParams, refine_offsets
from glassgauge.mosaic.spec import MosaicSpec, find_mosaic, load_mosaic
from glassgauge.mosaic.stitch import PanelMap, TileMap, robust_front, stitch_tiles
from glassgauge.mosaic.terms import tile_parts
from glassgauge.pipeline import MeasureParams, measure

__all__ = ["MosaicResult", "measure_mosaic", "stitch_mosaic", "tile_map"]


@dataclass(frozen=True, eq=False)
class MosaicResult:
    """A measured mosaic: the panel map, each tile's measurement and the refinement of the offsets.

    ``refinement`` is None when the stage readings were used as given.
    ``footprint_mm`` is the median pixel footprint on the panel and
    ``independent_mm`` the spacing at which map errors are close to
    independent (the solver window's footprint); ``placement_std_mm`` each
    tile's lateral placement uncertainty along ``a`` and ``b`` (the stage's
    stated accuracy where the data did not refine it).
    """

    spec: MosaicSpec
    panel: PanelMap
    tiles: tuple[Measurement, ...]
    params: MeasureParams
    refinement: OffsetRefinement | None = None
    footprint_mm: float = float("nan")
    independent_mm: float = float("nan")
    intrinsics: tuple[Intrinsics, ...] = ()
    placement_std_mm: tuple[tuple[float, float], ...] = ()


def tile_map(
    m: Measurement, spec: MosaicSpec, index: int, intrinsics: Intrinsics, *, stage_std_mm: float = 0.0
) -> TileMap:
    """The stitcher's view of tile ``index``'s measurement, placed by its stage reading (``stage_std_mm`` each axis)."""
    tile = spec.tiles[index]
    parts = tile_parts(m)
    return TileMap(
        thickness_mm=m.thickness_mm,
        uncertainty_mm=m.uncertainty_mm,
        front_mm=robust_front(m.front_mm, m.valid),
        valid=m.valid,
        intrinsics=intrinsics,
        displacement_mm=spec.displacement_mm(tile),
        truth_mm=m.ground_truth_thickness_mm,
        name=tile.capture.name,
        tile_mm=parts.tile_mm,
        station_mm=parts.station_mm,
        mean_only_mm=parts.mean_only_mm,
        lateral_std_mm=(stage_std_mm, stage_std_mm),
    )


def _as_spec(mosaic: MosaicSpec | str | os.PathLike[str]) -> MosaicSpec:
    if isinstance(mosaic, MosaicSpec):
        return mosaic
    path = find_mosaic(mosaic)
    if path is None:
        raise GlassgaugeError(
            f"{mosaic}: expected a mosaic description (mosaic.json, or a folder holding one and no manifest.json)"
        )
    return load_mosaic(path)


def measure_mosaic(
    mosaic: MosaicSpec | str | os.PathLike[str],
    params: MeasureParams | None = None,
    *,
    refine: bool = True,
    refine_params: RefineParams | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    on_tile: Callable[[int, str], None] | None = None,
) -> MosaicResult:
    """Measure every tile of a mosaic, refine the offsets and stitch the panel.

    Parameters
    ----------
    mosaic : MosaicSpec or path
        The tiles and their stage readings: a :class:`MosaicSpec`, a
        ``mosaic.json`` or a folder holding one (docs/mosaic.md).
    params : MeasureParams, optional
        Settings of every tile's measurement.
    refine : bool
        Refine the stage offsets from the overlaps where the data determine
        them (:mod:`glassgauge.mosaic.refine`); False uses the readings as given.
    refine_params : RefineParams, optional
        Thresholds of the refinement.
    max_pixels : int
        Reading budget of each tile's capture (``glassgauge.capture.read_capture``).
    on_tile : callable, optional
        Called with ``(index, capture name)`` as each tile starts.

    Returns
    -------
    MosaicResult
    """
    spec = _as_spec(mosaic)
    params = MeasureParams() if params is None else params
    measurements = []
    intrinsics = []
    for k, tile in enumerate(spec.tiles):
        if on_tile is not None:
            on_tile(k, tile.capture.name)
        capture = read_capture(tile.capture, max_pixels=max_pixels)
        m = measure(capture, params, source=str(tile.capture))
        if not m.position_determined:
            raise GlassgaugeError(
                f"{tile.capture}: the distance of the front surface is not determined (a plate's data do not "
                "fix it), so the tile cannot be placed on the panel; record a measured front distance "
                "(metadata.front_distance_mm), a mount or front-surface markers (docs/mosaic.md)"
            )
        measurements.append(m)
        intrinsics.append(capture.sensor.intrinsics)
        del capture
    return stitch_mosaic(spec, measurements, intrinsics, params, refine=refine, refine_params=refine_params)


def stitch_mosaic(
    spec: MosaicSpec,
    measurements: Sequence[Measurement],
    intrinsics: Sequence[Intrinsics],
    params: MeasureParams,
    *,
    refine: bool = True,
    refine_params: RefineParams | None = None,
) -> MosaicResult:
    """Refine the offsets and stitch tiles that are already measured (the second half of :func:`measure_mosaic`).

    ``measurements[k]`` and ``intrinsics[k]`` belong to ``spec.tiles[k]``;
    the same measurements can be stitched with other stage readings.
    """
    if not len(measurements) == len(intrinsics) == len(spec.tiles):
        raise GlassgaugeError(
            f"stitch mosaic: expected one measurement and camera per tile ({len(spec.tiles)}), "
            f"got {len(measurements)} and {len(intrinsics)}"
        )
    stage_std = (RefineParams() if refine_params is None else refine_params).stage_std_mm
    maps = [
        tile_map(m, spec, k, cam, stage_std_mm=stage_std)
        for k, (m, cam) in enumerate(zip(measurements, intrinsics, strict=True))
    ]
    empty = [t.name for t in maps if t.valid.sum() < 3]
    if empty:
        raise GlassgaugeError(f"mosaic: tiles {empty} measured fewer than 3 pixels; nothing to place on the panel")
    footprint = float(np.median([t.footprint_mm for t in maps]))
    # Errors of neighbouring pixels share the solver's averaging window.
    independent_mm = params.solver.window * footprint
    axis = spec.stage_axes_camera[0]
    refinement = None
    if refine:
        maps, refinement = refine_offsets(
            maps, axis, spacing_mm=spec.grid_mm, independent_mm=independent_mm, params=refine_params
        )
    panel = stitch_tiles(maps, axis, spacing_mm=spec.grid_mm, independent_mm=independent_mm)
    return MosaicResult(
        spec, panel, tuple(measurements), params, refinement, footprint, independent_mm, tuple(intrinsics),
        tuple(t.lateral_std_mm for t in maps),
    )
