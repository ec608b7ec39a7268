"""Hole fill in the light-path domain, with a hold-out uncertainty of the fill.

The ToF length ``D`` of a pixel seen through glass changes with the board's
distance, but its excess over the board-point projection,

    E = D - B1 . V1                                     (docs/physics.md section 4)

and the board points ``B_k`` themselves vary smoothly over a locally
plane-parallel object. So a depth hole on the object is filled in ``E`` (and,
where decoding failed too, in the lateral offset of each ``B_k``) with a
``glassgauge.patching`` method, and ``D = B1 . V1 + E`` is rebuilt.

The policy, in order (:func:`fill_targets`, :func:`fill_light_paths`):

1. **Which holes.** Depth holes inside the convex hull of the object's
   measured pixels; a hole on the object's outline or beyond it is left
   unmeasured (nothing on its far side to interpolate from).
2. **What is filled.** ``E`` where the depth is missing; the lateral offset
   ``O = B - (B . V1) V1`` of every board point whose decoding failed, put
   back on that board's fitted plane.
3. **Its uncertainty.** A filled pixel carries no measurement of its own: its
   path sigma is the fill error the same method makes on hold-out copies of
   its hole placed on measured pixels (:func:`fill_sigma`), never below the
   median sigma of a measured pixel.
4. **A fixed hold-out budget.** The copies of all holes are hidden together,
   one fill per copy round, so the hold-out costs ``2 * copies + 1`` fills of
   the object's crop whatever the number of holes (9 with the defaults;
   before, up to ``9`` per hole, 144 on a capture with 16 holes). Only the
   ``max_components`` largest holes get copies of their own; the smaller ones
   take the error-versus-distance curve pooled over those copies.

Where the fill is trusted is the caller's decision (the pipeline's re-solve
policy, :func:`choose_fill`, applied by :func:`glassgauge.pipeline.measure`):
on objects that are not plane-parallel, and for holes across a thickness step
(:func:`holes_across_regions`), it is not. The hold-out itself is in
``glassgauge.reconstruct.fill_holdout``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from skimage.morphology import convex_hull_image

from glassgauge.errors import GlassgaugeError
from glassgauge.patching import METHODS, DipParams, fill
from glassgauge.reconstruct.fill_holdout import fill_sigma
from glassgauge.reconstruct.filters import edge_regions
from glassgauge.reconstruct.paths import LightPaths, compute_light_paths
from glassgauge.reconstruct.result import Reconstruction

__all__ = [
    "UNTRUSTED_FILL_NOTE",
    "FillDecision",
    "FillParams",
    "FilledPaths",
    "choose_fill",
    "fill_light_paths",
    "fill_sigma",
    "fill_targets",
    "holes_across_regions",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]
#: Pixels around the object kept in the fill's crop.
CROP_MARGIN_PX = 8
#: The re-solve policy's message where the exit direction is measured (:func:`choose_fill`, rule 1).
UNTRUSTED_FILL_NOTE = (
    "holes left unmeasured: the exit direction is measured (not plane-parallel), where filling is not trusted"
)


@dataclass(frozen=True)
class FillParams:
    """How holes on the object are filled in the light-path domain.

    Parameters
    ----------
    method : str
        A key of ``glassgauge.patching.METHODS``.
    window_px : int
        Width of the solver's averaging window (``SolverParams.window``): a
        fill error is common to the whole window, so the filled pixels' path
        variance is the fill variance times the window's pixel count.
    copies : int
        Hold-out copies per hole (each a translated, turned copy on measured pixels).
    max_components : int
        Holes (largest first) that get copies of their own; the others take
        the pooled error curve. Bounds the hold-out's placement cost.
    dip : DipParams or None
        Parameters of the CNN methods.
    """

    method: str = "fgs"
    window_px: int = 9
    copies: int = 4
    max_components: int = 8
    dip: DipParams | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise GlassgaugeError(f"FillParams.method: expected one of {sorted(METHODS)}, got {self.method!r}")
        for name, low in (("window_px", 1), ("copies", 1), ("max_components", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise GlassgaugeError(f"FillParams.{name}: expected an integer >= {low}, got {value!r}")

    @property
    def holdout_fills(self) -> int:
        """Fills the hold-out runs at most: one per copy round and per copy-border round, one for the borders."""
        return 2 * self.copies + 1


@dataclass(frozen=True)
class FilledPaths:
    """Light paths with the object's holes filled.

    Attributes
    ----------
    paths : LightPaths
        The light paths; filled pixels valid, with their hold-out sigma.
    filled : ndarray of bool, shape (H, W)
        Pixels that were holes and now carry a fill.
    fills : int
        Calls of the filler (the fill itself and the hold-out).
    """

    paths: LightPaths
    filled: Mask
    fills: int = 0


def fill_targets(measured: Mask, holes: Mask) -> Mask:
    """Holes the fill may fill: inside the convex hull of the measured pixels, not measured.

    Parameters
    ----------
    measured : ndarray of bool, shape (H, W)
        Pixels with a complete light path through the object.
    holes : ndarray of bool, shape (H, W)
        Depth holes (invalid depth and specular contamination).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    measured = np.asarray(measured, dtype=bool)
    holes = np.asarray(holes, dtype=bool)
    if measured.shape != holes.shape or measured.ndim != 2:
        raise GlassgaugeError(f"holes: expected shape {measured.shape} like the light paths, got {holes.shape}")
    if not measured.any():
        return np.zeros_like(measured)
    # A specular spot can touch the object's rim: the hull, not the outline, bounds what is filled.
    return np.asarray(convex_hull_image(measured), dtype=bool) & ~measured & holes


def fill_light_paths(
    paths: LightPaths,
    holes: Mask,
    params: FillParams | None = None,
    *,
    guide: F64 | None = None,
) -> FilledPaths:
    """Fill the object's depth holes in the excess path and the board points.

    Parameters
    ----------
    paths : LightPaths
        Light paths from the unpatched depth (holes NaN).
    holes : ndarray of bool, shape (H, W)
        Depth holes; those of :func:`fill_targets` are filled.
    params : FillParams, optional
        Method, window and hold-out budget.
    guide : ndarray, shape (H, W), optional
        IR image for guided methods.

    Returns
    -------
    FilledPaths
    """
    p = FillParams() if params is None else params
    measured = np.asarray(paths.valid, dtype=bool)
    target = fill_targets(measured, holes)
    if not target.any():
        return FilledPaths(paths, target)
    rows, cols = np.nonzero(target | measured)
    r0, r1 = max(rows.min() - CROP_MARGIN_PX, 0), min(rows.max() + CROP_MARGIN_PX + 1, target.shape[0])
    c0, c1 = max(cols.min() - CROP_MARGIN_PX, 0), min(cols.max() + CROP_MARGIN_PX + 1, target.shape[1])
    win = (slice(r0, r1), slice(c0, c1))
    # Only the object's own pixels feed the fill: everything else in the crop is unknown too.
    unknown = ~measured[win]
    crop_guide = None if guide is None else guide[win]
    calls = [0]

    def fill_crop(crop: F64, hide: Mask) -> F64:
        source = np.where(hide, np.nan, crop)
        if not np.isfinite(source).any():
            # Nothing measured to fill from (e.g. a board position that decoded nowhere): stays unmeasured.
            return np.full(crop.shape, np.nan)
        calls[0] += 1
        filled = fill(source, hide, method=p.method, guide=crop_guide, params=p.dip)
        return np.asarray(filled, dtype=np.float64)

    def fill_map(values: F64) -> F64:
        out = np.array(values, dtype=np.float64)
        out[win] = np.where(target[win], fill_crop(out[win], unknown), out[win])
        return out

    rays = np.asarray(paths.rays)
    board = np.array(paths.board_mm, dtype=np.float64)
    for k in range(board.shape[0]):
        missing = target & ~np.isfinite(board[k]).all(axis=-1)
        if missing.any():
            board[k] = _fill_board_points(board[k], rays, missing, fill_map)
    along = np.einsum("...i,...i->...", paths.board_mm[0], rays)
    excess = fill_map(np.where(measured, paths.path_mm - along, np.nan))
    path = np.where(target, np.einsum("...i,...i->...", board[0], rays) + excess, paths.path_mm)
    sigma_path = np.array(paths.sigma_path_mm, dtype=np.float64)
    good = measured & np.isfinite(sigma_path)
    floor = float(np.median(sigma_path[good])) if good.any() else np.inf
    sigma_path[target] = floor
    if np.isfinite(floor):
        sigma_fill = fill_sigma(
            excess[win],
            np.where(good, sigma_path, 0.0)[win],
            measured[win],
            target[win],
            fill_crop,
            p.window_px,
            copies=p.copies,
            max_components=p.max_components,
            fallback=2.0 * floor,
        )
        # Never below a measured pixel's median sigma.
        sigma_path[win] = np.where(target[win], np.maximum(sigma_fill, floor), sigma_path[win])
    sigma_board = np.array(paths.sigma_board_mm, dtype=np.float64)
    for k in range(sigma_board.shape[0]):
        ok = measured & np.isfinite(sigma_board[k])
        sigma_board[k][target] = 2.0 * float(np.median(sigma_board[k][ok])) if ok.any() else np.inf
    patched = compute_light_paths(
        rays,
        board,
        path,
        sigma_path_mm=sigma_path,
        sigma_board_mm=sigma_board,
        valid=measured | target,
        mount=paths.mount,
        sigma_board_floor_mm=paths.sigma_board_floor_mm,
        markers=paths.markers,
    )
    return FilledPaths(patched, target & np.asarray(patched.valid, dtype=bool), calls[0])


def _fill_board_points(board_mm: F64, rays: F64, missing: Mask, fill_map: Callable[[F64], F64]) -> F64:
    """Board points where decoding failed, from the smooth lateral offset and the board plane.

    Every board point of one position lies on that board's plane
    ``N . B = c`` (fitted by least squares to the decoded points). The lateral
    offset ``O = B - (B . V1) V1`` of the exit ray is smooth over the object,
    so its x and y are filled (``O . V1 = 0`` gives its z); then ``B = O + lam V1`` with
    ``lam = (c - N . O) / (N . V1)``, the intersection with the plane.
    """
    finite = np.isfinite(board_mm).all(axis=-1)
    pts = board_mm[finite]
    centre = pts.mean(axis=0)
    normal = np.linalg.svd(pts - centre, full_matrices=False)[2][-1]
    along = np.einsum("...i,...i->...", board_mm, rays)
    offset = board_mm - along[..., None] * rays
    for axis in range(2):
        offset[..., axis] = fill_map(np.where(finite, offset[..., axis], np.nan))
    # O is perpendicular to V1 (V1_z > 0 for every camera ray): its z follows from x and y, one fill fewer.
    offset[..., 2] = -(offset[..., 0] * rays[..., 0] + offset[..., 1] * rays[..., 1]) / rays[..., 2]
    lam = (normal @ centre - offset @ normal) / (rays @ normal)
    out = np.array(board_mm, dtype=np.float64)
    out[missing] = (offset + lam[..., None] * rays)[missing]
    return out


def holes_across_regions(
    filled: Mask, thickness_mm: F64, valid: Mask, jump_mm: float, ring_px: int = 3
) -> Mask:
    """Filled hole components whose measured border lies in more than one edge-separated region.

    The regions are those of the solver (:func:`glassgauge.reconstruct.filters.edge_regions`
    on the thickness of the measured, unfilled pixels, split where it jumps
    by more than ``jump_mm``): a hole bordered by two of them spans a step's
    wall, whose position inside the hole no fill can know.

    Parameters
    ----------
    filled : ndarray of bool, shape (H, W)
        Filled pixels.
    thickness_mm : ndarray, shape (H, W)
        Thickness of a solve with the fill.
    valid : ndarray of bool, shape (H, W)
        Where that thickness is a measurement.
    jump_mm : float
        Thickness step that separates regions (``SolverParams.edge_jump_mm``).
    ring_px : int
        Width of the border looked at around each hole.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    regions = edge_regions(np.where(valid & ~filled, thickness_mm, np.nan), valid & ~filled, jump=jump_mm)
    comps, _ = ndimage.label(filled)
    out = np.zeros(filled.shape, dtype=bool)
    border_ok = valid & ~filled & (regions > 0)
    for k, sl in enumerate(ndimage.find_objects(comps), start=1):
        grown = tuple(slice(max(s.start - ring_px, 0), s.stop + ring_px) for s in sl)
        comp = comps[grown] == k
        ring = ndimage.binary_dilation(comp, iterations=ring_px) & border_ok[grown]
        if len(np.unique(regions[grown][ring])) > 1:
            out[grown] |= comp
    return out


@dataclass(frozen=True)
class FillDecision:
    """What the re-solve policy (:func:`choose_fill`) decided about a solve with filled holes.

    Attributes
    ----------
    action : {"keep", "unfill", "refill"}
        ``keep`` the solve; solve the ``unfill``-ed light paths instead; or
        ``refill`` without the holes of ``exclude`` and solve again.
    exclude : ndarray of bool, shape (H, W)
        Filled pixels that stay unmeasured.
    note : str
        The reason, for the measurement's message ("" for ``keep``).
    """

    action: Literal["keep", "unfill", "refill"]
    exclude: Mask
    note: str = ""


def choose_fill(rec: Reconstruction, filled: Mask, edge_jump_mm: float) -> FillDecision:
    """The re-solve policy: is a solve with filled holes kept?

    1. When the solver measured the exit direction (the object is not
       plane-parallel: a wedge, a lens), the fill is not trusted: it assumes a
       locally plane-parallel object, and on wedges and lenses it was measured
       far off (docs/pipeline.md). All filled holes stay unmeasured.
    2. Else, holes whose measured border lies in two thickness regions
       (:func:`holes_across_regions`) cross a step's
       wall, whose place inside the hole nothing in the data says: they stay
       unmeasured, the others are filled again.
    3. Else the solve stands.

    Parameters
    ----------
    rec : Reconstruction
        The solve with the fill.
    filled : ndarray of bool, shape (H, W)
        The filled pixels.
    edge_jump_mm : float
        The solver's region-separating thickness step (``SolverParams.edge_jump_mm``).

    Returns
    -------
    FillDecision
    """
    none = np.zeros(filled.shape, dtype=bool)
    if not filled.any():
        return FillDecision("keep", none)
    if rec.extra.get("exit_mode") == "measured":
        return FillDecision("unfill", filled.copy(), UNTRUSTED_FILL_NOTE)
    straddling = holes_across_regions(
        filled, np.asarray(rec.thickness_mm), np.asarray(rec.valid, dtype=bool), edge_jump_mm
    )
    if straddling.any():
        note = f"{int(straddling.sum())} hole pixels left unmeasured: their holes cross a step"
        return FillDecision("refill", straddling, note)
    return FillDecision("keep", none)
