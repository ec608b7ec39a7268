"""Panels larger than one view: tiles moved by a stage, stitched into one map in panel coordinates.

:func:`measure_mosaic` is the entry point: it takes a ``mosaic.json`` (or
its folder, or a :class:`MosaicSpec`), measures every tile, refines the
stage offsets where the overlaps determine them and stitches the panel;
:func:`write_mosaic_outputs` writes its files and report. The parts:
:mod:`glassgauge.mosaic.spec` reads the description,
:mod:`glassgauge.mosaic.refine` refines the offsets (the panel's edges,
:mod:`glassgauge.mosaic.edges`, are its lateral cue),
:mod:`glassgauge.mosaic.stitch` places tile maps on the panel grid,
:mod:`glassgauge.mosaic.overlaps` tests and combines them with each part of
their uncertainty (:mod:`glassgauge.mosaic.terms`) correlated as it is,
:mod:`glassgauge.mosaic.summary` states the result and
:mod:`glassgauge.mosaic.outputs` writes it (docs/mosaic.md).
"""

from glassgauge.mosaic.measure import MosaicResult, measure_mosaic
from glassgauge.mosaic.outputs import write_mosaic_outputs
from glassgauge.mosaic.refine import OffsetRefinement, RefineParams, TileCorrection, refine_offsets
from glassgauge.mosaic.spec import (
    MosaicSpec,
    MosaicTile,
    find_mosaic,
    load_mosaic,
    tile_grid_offsets,
    write_mosaic_spec,
)
from glassgauge.mosaic.stitch import PanelFrame, PanelGrid, PanelMap, TileMap, stitch_tiles
from glassgauge.mosaic.summary import summarize_panel

__all__ = [
    "MosaicResult",
    "MosaicSpec",
    "MosaicTile",
    "OffsetRefinement",
    "PanelFrame",
    "PanelGrid",
    "PanelMap",
    "RefineParams",
    "TileCorrection",
    "TileMap",
    "find_mosaic",
    "load_mosaic",
    "measure_mosaic",
    "refine_offsets",
    "stitch_tiles",
    "summarize_panel",
    "tile_grid_offsets",
    "write_mosaic_outputs",
    "write_mosaic_spec",
]
