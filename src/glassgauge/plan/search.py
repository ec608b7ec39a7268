"""The cheapest station that meets a required accuracy, and the tile layout of a large panel.

Candidates are every combination of the board sizes, bit counts, fringe
periods and steps and board distances of :class:`SearchSpace`; a station is
feasible when, for every thickness of the range, the predicted RMSE
(:func:`glassgauge.plan.predict`, index term included) is at most the
required accuracy, both boards decode, and at least ``min_coverage`` of the
tile's glass is predicted to be measured (``Prediction.measured_fraction``). Only the depth term depends on the frame
count ``N`` (``var_T = d_1^2 / N + b^2 + i^2``), so the least ``N`` of the
space that meets the accuracy is solved for, not searched; the candidates are
screened at the largest ``N`` (the glass test improves with ``N`` too) and the
solved ``N`` is raised until the predicted measured fraction holds. The cost is the
board area first (what must be bought), then the board spacing, the
patterns, the distance, and the frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from itertools import product

import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.plan.geometry import plate_geometry
from glassgauge.plan.model import Prediction, predict
from glassgauge.plan.specs import CameraModel, ObjectSpec, StationSpec

__all__ = ["Plan", "SearchSpace", "TileLayout", "plan_station", "tile_layout", "view_extent_mm"]

#: Clearance between the plate's back face and the near board, mm.
BOARD_CLEARANCE_MM = 50.0


@dataclass(frozen=True)
class TileLayout:
    """Tiles of a panel measured in several captures (panel moved on a stage).

    Attributes
    ----------
    tile_width_mm, tile_height_mm : float
        Extent of the plate that one view measures (both boards seen), mm.
    step_x_mm, step_y_mm : float
        Stage step between tiles, ``tile (1 - overlap)`` or less, mm.
    nx, ny : int
        Tiles along x and y; ``count = nx ny``.
    overlap : float
        Least overlap between neighbouring tiles, fraction of a tile.
    """

    tile_width_mm: float
    tile_height_mm: float
    step_x_mm: float
    step_y_mm: float
    nx: int
    ny: int
    overlap: float

    @property
    def count(self) -> int:
        """Number of tiles."""
        return self.nx * self.ny


def view_extent_mm(camera: CameraModel, obj: ObjectSpec, station: StationSpec) -> tuple[float, float]:
    """Width and height of the region of an unbounded plate that one view measures, mm.

    The plate is made larger than the view; the measured pixels' front points
    are taken to plate coordinates, and the extent is that of the measured
    set along the plate's centre lines (x through the centre row, y through
    the centre column).
    """
    big = replace(obj, width_mm=20.0 * obj.distance_mm, height_mm=20.0 * obj.distance_mm)
    geo = plate_geometry(camera, big, station)
    tilt = math.radians(obj.tilt_deg)
    nrm = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    ey = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    centre = np.array([0.0, 0.0, obj.distance_mm])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (centre @ nrm) / (geo.rays @ nrm)
    a1 = s[..., None] * geo.rays - centre
    x, y = a1[..., 0], a1 @ ey
    ok = geo.usable
    if not ok.any():
        return 0.0, 0.0
    # Width along the row of measured pixels nearest to plate y = 0, height along the column nearest x = 0.
    yy = np.where(ok, np.abs(y), np.inf)
    row = int(np.unravel_index(np.argmin(yy), yy.shape)[0])
    xx = np.where(ok, np.abs(x), np.inf)
    col = int(np.unravel_index(np.argmin(xx), xx.shape)[1])
    xs, ys = x[row][ok[row]], y[:, col][ok[:, col]]
    return float(xs.max() - xs.min()), float(ys.max() - ys.min())


def tile_layout(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, *, overlap: float = 0.2
) -> TileLayout:
    """Tiles that cover ``obj.width_mm x obj.height_mm`` with at least ``overlap`` between neighbours.

    Per axis with tile extent ``L`` and panel size ``S``: ``n = 1`` when
    ``S <= L``, else ``n = ceil((S - L) / (L (1 - overlap))) + 1`` and the step
    ``(S - L) / (n - 1)``.
    """
    if not 0.0 <= overlap < 0.9:
        raise GlassgaugeError(f"overlap: expected a fraction in [0, 0.9), got {overlap!r}")
    tw, th = view_extent_mm(camera, obj, station)
    if tw <= 0 or th <= 0:
        raise GlassgaugeError("tile layout: no pixel of the view sees both boards through the glass")

    def axis(size: float, tile: float) -> tuple[int, float]:
        if size <= tile:
            return 1, 0.0
        n = math.ceil((size - tile) / (tile * (1.0 - overlap)) - 1e-9) + 1
        return n, (size - tile) / (n - 1)

    nx, sx = axis(obj.width_mm, tw)
    ny, sy = axis(obj.height_mm, th)
    return TileLayout(tw, th, sx, sy, nx, ny, overlap)


@dataclass(frozen=True)
class SearchSpace:
    """Station parameters :func:`plan_station` tries.

    ``spacings_mm`` are far-minus-near distances; the near board sits
    ``BOARD_CLEARANCE_MM`` behind the thickest plate's back face plus each of
    ``near_offsets_mm``.
    """

    board_sizes_mm: tuple[tuple[float, float], ...] = ((640.0, 480.0), (800.0, 600.0), (1000.0, 750.0), (1280.0, 960.0))
    bits: tuple[int, ...] = (7, 8)
    phase_periods: tuple[int, ...] = (4,)
    phase_steps: tuple[int, ...] = (4, 8)
    frames: tuple[int, ...] = (10, 30, 60, 100, 300)
    spacings_mm: tuple[float, ...] = (150.0, 300.0)
    near_offsets_mm: tuple[float, ...] = (150.0, 350.0)


@dataclass(frozen=True)
class Plan:
    """Outcome of :func:`plan_station`.

    Attributes
    ----------
    station : StationSpec or None
        The cheapest feasible station (None: none meets the accuracy).
    predictions : list of Prediction
        Per thickness of the range, at ``station`` (or at the best infeasible
        candidate when none meets it).
    tiles : TileLayout or None
        Tile layout of the panel at ``station``.
    feasible : bool
    reason : str
        Why no station meets the accuracy (empty when one does).
    candidates : int
        Stations evaluated.
    """

    station: StationSpec | None
    predictions: list[Prediction] = field(default_factory=list)
    tiles: TileLayout | None = None
    feasible: bool = False
    reason: str = ""
    candidates: int = 0


def _tile_object(camera: CameraModel, obj: ObjectSpec, station: StationSpec) -> ObjectSpec:
    """The part of the panel one view sees: the panel itself or a tile of it."""
    tw, th = view_extent_mm(camera, obj, station)
    return replace(obj, width_mm=min(obj.width_mm, max(tw, 1.0)), height_mm=min(obj.height_mm, max(th, 1.0)))


def plan_station(
    camera: CameraModel,
    obj: ObjectSpec,
    thicknesses_mm: Sequence[float],
    accuracy_mm: float,
    *,
    space: SearchSpace | None = None,
    min_coverage: float = 0.5,
    window_px: int = 9,
    overlap: float = 0.2,
) -> Plan:
    """Search ``space`` for the cheapest station meeting ``accuracy_mm`` at every thickness.

    Parameters
    ----------
    camera : CameraModel
    obj : ObjectSpec
        The panel (its size, distance, tilt, indices); ``thickness_mm`` is
        replaced by each of ``thicknesses_mm``.
    thicknesses_mm : sequence of float
        Thicknesses to meet the accuracy at (e.g. the ends and middle of a range).
    accuracy_mm : float
        Required RMSE, mm.
    space : SearchSpace, optional
    min_coverage : float
        Least predicted measured fraction of a tile's glass.
    window_px : int
        Solver window.
    overlap : float
        Least overlap of neighbouring tiles (:func:`tile_layout`).

    Returns
    -------
    Plan
    """
    if not (isinstance(accuracy_mm, int | float) and accuracy_mm > 0 and math.isfinite(accuracy_mm)):
        raise GlassgaugeError(f"accuracy_mm: expected a positive RMSE in mm, got {accuracy_mm!r}")
    if not thicknesses_mm:
        raise GlassgaugeError("thicknesses_mm: expected at least one thickness")
    space = SearchSpace() if space is None else space
    t_max = max(thicknesses_mm)
    # Farthest back-face point of the panel's view along z, bounded by the tilt.
    back_z = obj.distance_mm + t_max / math.cos(math.radians(obj.tilt_deg))
    candidates = []
    for (bw, bh), bits, period, steps, spacing, near_off in product(
        space.board_sizes_mm, space.bits, space.phase_periods, space.phase_steps,
        space.spacings_mm, space.near_offsets_mm,
    ):
        near = back_z + BOARD_CLEARANCE_MM + near_off
        st = StationSpec(
            near_mm=near, far_mm=near + spacing, board_width_mm=bw, board_height_mm=bh,
            bits_x=bits, bits_y=bits, phase_steps=steps, phase_period_stripes=period,
            n_frames=max(space.frames), window_px=window_px,
        )
        if st.far_mm <= camera.max_range_mm:
            candidates.append(st)
    # Cheapest first: board area, then spacing (a shorter stage), fewer patterns, a closer station.
    candidates.sort(
        key=lambda s: (s.board_width_mm * s.board_height_mm, s.far_mm - s.near_mm, s.phase_steps, s.near_mm)
    )
    best: tuple[float, StationSpec] | None = None
    evaluated = 0
    for st in candidates:
        tile_obj = _tile_object(camera, obj, st)
        evaluated += 1
        # Decoding hardly depends on the thickness: test the thinnest before computing the rest.
        order = sorted(thicknesses_mm)
        first = predict(camera, replace(tile_obj, thickness_mm=float(order[0])), st)
        if not (first.decodes and first.measured_fraction >= min_coverage):
            continue
        preds = [first] + [predict(camera, replace(tile_obj, thickness_mm=float(t)), st) for t in order[1:]]
        if not all(p.decodes and p.measured_fraction >= min_coverage for p in preds):
            continue
        # Only the depth term depends on the frame count: var = d1^2 / N + b^2 + i^2.
        fixed = max(p.board_term_mm**2 + p.index_term_mm**2 for p in preds)
        need = max(p.depth_term_1frame_mm**2 for p in preds)
        room = accuracy_mm**2 - fixed
        # The glass test also sees the frame-averaged noise: the least N that meets both.
        for frames in (f for f in space.frames if room > 0 and need / f <= room):
            st_f = replace(st, n_frames=frames)
            final = _final(camera, tile_obj, st_f, thicknesses_mm)
            if all(p.measured_fraction >= min_coverage for p in final):
                tiles = tile_layout(camera, obj, st_f, overlap=overlap)
                return Plan(st_f, final, tiles, True, "", evaluated)
        worst = math.sqrt(fixed + need / space.frames[-1])
        if best is None or worst < best[0]:
            best = (worst, replace(st, n_frames=space.frames[-1]))
        if max(p.index_term_mm for p in preds) >= accuracy_mm:
            break  # the index tolerance does not depend on the station
    if best is None:
        return Plan(None, [], None, False, "no candidate station decodes both boards and covers the glass", evaluated)
    worst, st_b = best
    tile_obj = _tile_object(camera, obj, st_b)
    preds = _final(camera, tile_obj, st_b, thicknesses_mm)
    index = max(p.index_term_mm for p in preds)
    reason = f"best candidate reaches {worst:.3f} mm RMSE > required {accuracy_mm:.3f} mm"
    if index >= accuracy_mm:
        reason += f" (the index tolerance alone gives {index:.3f} mm: calibrate n on a known thickness)"
    return Plan(st_b, preds, tile_layout(camera, obj, st_b, overlap=overlap), False, reason, evaluated)


def _final(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, thicknesses_mm: Sequence[float]
) -> list[Prediction]:
    return [predict(camera, replace(obj, thickness_mm=float(t)), station) for t in thicknesses_mm]
