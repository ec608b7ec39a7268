"""Position cues: what fixes the global position mode of the front surface, and nothing else.

The per-pixel data fix the in-glass segment of every pixel but leave the
object's distance along the rays open (exactly for a plane-parallel plate,
weakly for wedges and lenses; docs/solver.md). A cue is a small strategy
object that the default solver asks two things:

- for a parallel exit, the scale ``c`` of each connected part of the
  integrated front ``s = c s_hat`` (:meth:`PositionCue.scale`);
- for a measured exit, the start of the front and its terms in the front
  energy (:meth:`PositionCue.constraints`): one constraint on the mode, or
  (mount touching a lens) pins at the pixels that touch the plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import F64, Mask, dot, towards_camera
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.front import FrontConstraints
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import PositionSource, SolverParams

__all__ = ["DataCue", "DistanceCue", "MarkerCue", "MountCue", "PositionCue", "choose_cue"]


def _component_scale(s_hat: F64, mask: Mask, log_target: F64, select: Mask | None) -> F64:
    """Scale map: each connected part of ``mask`` gets ``exp(median(log_target - log s_hat))`` over ``select``.

    Parts without a selected pixel take the median over all selected pixels.
    """
    ok = mask & np.isfinite(s_hat)
    comp, n_comp = ndimage.label(ok)
    ids = np.arange(1, n_comp + 1)
    ratio = log_target - np.log(np.where(ok, s_hat, 1.0))
    sel = ok & np.isfinite(ratio) & (np.ones_like(ok) if select is None else select)
    if not sel.any():
        sel = ok & np.isfinite(ratio)
    out = np.full(mask.shape, np.nan)
    if not n_comp or not sel.any():
        return out
    c0 = float(np.median(ratio[sel]))
    per = np.asarray(ndimage.median(ratio, labels=np.where(sel, comp, 0), index=ids), dtype=np.float64)
    has = np.asarray(ndimage.sum_labels(sel, labels=comp, index=ids)) > 0
    log_c = np.where(has, per, c0)
    out[ok] = np.exp(log_c[comp[ok] - 1])
    return out


@dataclass(frozen=True)
class PositionCue:
    """No external cue: the data alone (``external`` False).

    Attributes
    ----------
    source : str
        The ``Reconstruction.position_source`` this cue reports.
    std_mm : float
        The cue's own standard uncertainty of the mean front range, mm.
    """

    source: PositionSource = "undetermined"
    std_mm: float = float("nan")

    @property
    def external(self) -> bool:
        """Whether something besides the normal consistency fixes the mode."""
        return False

    def scale(self, s_hat: F64, mask: Mask, nominal_mm: float) -> F64:
        """Scale of the integrated front per connected part; ``nominal_mm`` without a cue."""
        return _component_scale(s_hat, mask, np.full(mask.shape, np.log(nominal_mm)), None)

    def start(self, mask: Mask) -> tuple[float | None, F64 | None]:
        """Median start range and start normal of the measured-exit front (None: scan)."""
        return None, None

    def constraints(self, s: F64 | None, mask: Mask, params: SolverParams) -> FrontConstraints:
        """Terms of the front energy; ``s`` is the current front (None before the first solve)."""
        return FrontConstraints()

    @property
    def touch_pass(self) -> bool:
        """Whether the last pass re-pins the pixels touching the cue's plane (mount)."""
        return False

    @property
    def needs_settled_front(self) -> bool:
        """Whether a measured-exit front that did not settle under this cue leaves the thickness undetermined."""
        return False


@dataclass(frozen=True)
class DataCue(PositionCue):
    """The normal consistency alone (the solver runs the energy profile along the mode)."""

    source: PositionSource = "data"


@dataclass(frozen=True)
class DistanceCue(PositionCue):
    """One measured distance: the mean front range over the object is ``distance_mm`` +- ``std_mm``."""

    source: PositionSource = "distance"
    distance_mm: float = 0.0

    @property
    def external(self) -> bool:
        return True

    def scale(self, s_hat: F64, mask: Mask, nominal_mm: float) -> F64:
        ok = mask & np.isfinite(s_hat)
        comp, n_comp = ndimage.label(ok)
        out = np.full(mask.shape, np.nan)
        if n_comp:
            mean = np.asarray(ndimage.mean(s_hat, labels=comp, index=np.arange(1, n_comp + 1)), np.float64)
            out[ok] = self.distance_mm / mean[comp[ok] - 1]
        return out

    def start(self, mask: Mask) -> tuple[float | None, F64 | None]:
        return self.distance_mm, None

    def constraints(self, s: F64 | None, mask: Mask, params: SolverParams) -> FrontConstraints:
        # Held (nearly) hard: the data's own pull on the mode is weak and biased; std_mm enters the thickness.
        return FrontConstraints(mode_mask=mask, mode_target_mm=self.distance_mm, mode_std_mm=1e-3)


def _centre_ratio(s: F64, ring: Mask, centre_rc: tuple[float, float], max_change: float = 0.005) -> float:
    """``s(centre) / mean(s)`` over one marker's ring, ``s`` fitted by a polynomial in the pixel coordinates.

    A marker hides the front surface under it; the ring's mean front range is
    not the range at the marker on a tilted or curved surface (on a lens of
    radius R the ring's mean lies about ``<rho^2> / 2R`` away: about 1 mm for a
    20 mm ring at R = 150 mm), so the front is carried to the marker's centre:
    by a quadratic where the ring surrounds the marker (no gap of directions
    over 90 degrees), else by a plane (a marker near an outline has its ring
    on one side: on ``wedge1_markers`` the ring's mean lay 2 mm behind the
    markers' range). At least 12 pixels hold the fit; a carried range more
    than ``max_change`` (relative) from the ring's mean is an extrapolation,
    not a surface, and the ring's mean is kept (ratio 1).
    """
    rows, cols = np.nonzero(ring & np.isfinite(s))
    if rows.size < 12:
        return 1.0
    v, u = (rows - centre_rc[0]).astype(np.float64), (cols - centre_rc[1]).astype(np.float64)
    angles = np.sort(np.arctan2(v, u))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * np.pi]))
    terms = [np.ones_like(u), u, v]
    if float(gaps.max()) <= 0.5 * np.pi:
        terms += [u * u, u * v, v * v]
    values = s[rows, cols]
    coef, *_ = np.linalg.lstsq(np.stack(terms, axis=1), values, rcond=None)
    ratio = float(coef[0] / np.mean(values))
    return ratio if abs(ratio - 1.0) <= max_change else 1.0


@dataclass(frozen=True)
class MarkerCue(PositionCue):
    """Front-surface markers: the front surface carried to each marker's centre is the marker's depth.

    Attributes
    ----------
    ring_id : ndarray of int, shape (H, W)
        ``k`` on the object pixels beside marker ``k`` (1-based), 0 elsewhere.
    centre_rc : tuple of (float, float)
        Each marker's centroid, pixels ``(row, col)``.
    range_mm : tuple of float
        Each marker's range: the median path of its core, mm.
    """

    source: PositionSource = "markers"
    ring_id: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    centre_rc: tuple[tuple[float, float], ...] = ()
    range_mm: tuple[float, ...] = ()

    @property
    def external(self) -> bool:
        return True

    def _targets(self, shape_s: F64, mask: Mask) -> tuple[Mask, F64]:
        """Ring pixels in ``mask`` and their target ranges, given the front's shape ``shape_s`` (any scale)."""
        target = np.full(mask.shape, np.nan)
        for k, (centre, rng) in enumerate(zip(self.centre_rc, self.range_mm, strict=True), start=1):
            ring = (self.ring_id == k) & mask & np.isfinite(shape_s)
            if not ring.any():
                continue
            # The ring's pixels keep their shape relative to the centre: target_i = range * s_i / s(centre).
            ratio = _centre_ratio(shape_s, ring, centre)
            target[ring] = rng * shape_s[ring] / (ratio * float(np.mean(shape_s[ring])))
        sel = np.isfinite(target)
        return sel, target

    def scale(self, s_hat: F64, mask: Mask, nominal_mm: float) -> F64:
        sel, target = self._targets(s_hat, mask)
        return _component_scale(s_hat, mask, np.log(np.where(sel, target, 1.0)), sel)

    def start(self, mask: Mask) -> tuple[float | None, F64 | None]:
        return (float(np.median(self.range_mm)) if self.range_mm else None), None

    def constraints(self, s: F64 | None, mask: Mask, params: SolverParams) -> FrontConstraints:
        if s is None:
            # Before any front exists: the ring's mean is the marker's range (first order).
            sel = (self.ring_id > 0) & mask
            if not sel.any():
                return FrontConstraints()
            lookup = np.asarray((np.nan, *self.range_mm), dtype=np.float64)
            target = np.where(sel, lookup[self.ring_id], np.nan)
        else:
            sel, target = self._targets(s, mask)
        if not sel.any():
            return FrontConstraints()
        # Per-pixel targets: each part beside a glare is held at its own markers (front_parts.solve_parts).
        return FrontConstraints(
            mode_mask=sel, mode_target_mm=float(np.mean(target[sel])), mode_std_mm=1e-3, mode_target_map_mm=target
        )

    @property
    def touch_pass(self) -> bool:
        # A second pass carries the ring's front to the markers' centres (curved or tilted fronts).
        return True

    @property
    def needs_settled_front(self) -> bool:
        # A curved front held at a few points: unsettled solves covered 0.68-0.74 of their error (docs/solver.md).
        return True


@dataclass(frozen=True)
class MountCue(PositionCue):
    """An opaque mount whose front face contains (plate, wedge) or touches (lens) the front surface."""

    source: PositionSource = "mount"
    normal: F64 = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    d_mm: float = 0.0
    s_target_mm: F64 = field(default_factory=lambda: np.zeros((0, 0)))
    rim: Mask = field(default_factory=lambda: np.zeros((0, 0), bool))

    @property
    def external(self) -> bool:
        return True

    def scale(self, s_hat: F64, mask: Mask, nominal_mm: float) -> F64:
        rim = self.rim & mask
        return _component_scale(s_hat, mask, np.log(self.s_target_mm), rim if rim.any() else mask)

    def start(self, mask: Mask) -> tuple[float | None, F64 | None]:
        return float(np.median(self.s_target_mm[mask])), self.normal

    def constraints(self, s: F64 | None, mask: Mask, params: SolverParams) -> FrontConstraints:
        if s is None:
            return FrontConstraints()
        rays_n = self.d_mm / np.where(np.isfinite(self.s_target_mm), self.s_target_mm, np.nan)
        # Distance behind the plane (the normal faces the camera): -(N . A1 - d), with N . V1 = d / s_target.
        behind = -(s * rays_n - self.d_mm)
        closest = float(np.nanpercentile(behind[mask], 1.0))
        # Keep each pinned pixel's offset behind the closest one: only the mode moves.
        with np.errstate(invalid="ignore", divide="ignore"):
            target = (self.d_mm - (behind - closest)) / rays_n
        return FrontConstraints(pin_mask=mask & (behind - closest < params.mount_touch_mm), pin_target_mm=target)

    @property
    def touch_pass(self) -> bool:
        return True


def _mount_cue(lp: LightPaths, mask: Mask, params: SolverParams) -> MountCue:
    if lp.mount is None:
        raise GlassgaugeError("position_cue='mount': the light paths have no mount pixels")
    v1 = lp.rays
    pts = (lp.path_mm[..., None] * v1)[lp.mount]
    pts = pts[np.isfinite(pts).all(axis=-1)]
    # Least-median start and Tukey reweighting: mount edges see the board or the glass.
    mnormal, md, wts = fit_plane_robust(pts)
    resid = pts @ mnormal - md
    rms = float(np.sqrt(np.sum(wts * resid**2) / max(float(np.sum(wts)), 1.0)))
    normal, d_mm = towards_camera(mnormal, md)
    with np.errstate(invalid="ignore", divide="ignore"):
        s_target = d_mm / dot(v1, np.broadcast_to(normal, v1.shape))
    dist = ndimage.distance_transform_edt(~lp.mount)
    rim = mask & (dist <= params.rim_px)
    std = rms / np.sqrt(max(float(np.sum(wts > 0)), 1.0))
    return MountCue(std_mm=float(std), normal=normal, d_mm=d_mm, s_target_mm=s_target, rim=rim if rim.any() else mask)


def _marker_range(
    path_mm: F64, sigma_mm: F64, rows: NDArray[np.intp], cols: NDArray[np.intp]
) -> tuple[float, float, tuple[float, float]] | None:
    """A marker's range, its standard uncertainty (mm) and the pixel ``(row, col)`` it holds at.

    ``path_mm, sigma_mm`` are the marker's unmixed paths and their
    uncertainties (:func:`glassgauge.reconstruct.opaque.unmix_marker_paths`):
    a pixel the marker covers only in part carries the uncertainty of its
    unmixing, which does not average down. The pixels within a factor 2 of
    the smallest ``sigma`` (the marker's interior) give the weighted mean
    ``sum(w D) / sum(w)``, ``w = 1 / sigma^2``, at their weighted centroid; its
    uncertainty is their typical ``sigma``, ``sqrt(n / sum(w))``, or their
    weighted scatter when larger. None: no finite pixel.
    """
    ok = np.isfinite(path_mm) & np.isfinite(sigma_mm)
    if not ok.any():
        return None
    # A noiseless path (sigma 0) gets a tiny weight floor instead of a division by zero.
    sig = np.maximum(sigma_mm, 1e-6)
    use = ok & (sig <= 2.0 * float(np.min(sig[ok])))
    w = 1.0 / sig[use] ** 2
    values = path_mm[use]
    mean = float(np.sum(w * values) / np.sum(w))
    typical = float(np.sqrt(values.size / np.sum(w)))
    scatter = float(np.sqrt(np.sum(w * (values - mean) ** 2) / np.sum(w)))
    centre = (float(np.sum(w * rows[use]) / np.sum(w)), float(np.sum(w * cols[use]) / np.sum(w)))
    return mean, max(typical, scatter), centre


def _marker_cue(lp: LightPaths, mask: Mask, params: SolverParams) -> MarkerCue:
    if lp.markers is None or not lp.markers.any():
        raise GlassgaugeError("position_cue='markers': the light paths have no front-surface marker pixels")
    labels, n_blobs = ndimage.label(lp.markers)
    ring_id = np.zeros(mask.shape, np.int64)
    centres: list[tuple[float, float]] = []
    ranges_mm: list[float] = []
    var_sum = 0.0
    for k in range(1, n_blobs + 1):
        blob = labels == k
        rows, cols = np.nonzero(blob)
        estimate = _marker_range(lp.path_mm[blob], lp.sigma_path_mm[blob], rows, cols)
        if estimate is None:
            continue
        # Past the margins the cleaning drops around the marker (mixed edge, holes), then rim_px of object.
        reach = params.rim_px + params.edge_margin_px + params.hole_margin_px + 2
        near = ndimage.binary_dilation(blob, iterations=reach) & mask & (ring_id == 0)
        if not near.any():
            continue
        ring_id[near] = len(ranges_mm) + 1
        centres.append(estimate[2])
        # The marker's face lies its thickness in front of the glass.
        ranges_mm.append(estimate[0] + params.marker_thickness_mm)
        var_sum += estimate[1] ** 2
    n_used = len(ranges_mm)
    if n_used == 0:
        raise GlassgaugeError("position_cue='markers': no marker lies beside a measured pixel of the object")
    # Unmixing errors share their sign over all markers and the floor is common: neither averages down.
    std = np.sqrt(var_sum / n_used + params.marker_floor_mm**2 + (0.5 * params.marker_thickness_mm) ** 2)
    return MarkerCue(std_mm=float(std), ring_id=ring_id, centre_rc=tuple(centres), range_mm=tuple(ranges_mm))


def choose_cue(lp: LightPaths, mask: Mask, params: SolverParams) -> PositionCue:
    """The position cue ``params.position_cue`` asks for (``auto``: mount, distance, markers, else none).

    Raises
    ------
    GlassgaugeError
        When the named cue's input is missing.
    """
    cue = params.position_cue
    has_mount = lp.mount is not None and bool(np.isfinite(lp.path_mm[lp.mount]).sum() >= 3)
    has_markers = lp.markers is not None and bool((lp.markers & np.isfinite(lp.path_mm)).any())
    if cue == "auto":
        if has_mount:
            cue = "mount"
        elif params.distance_mm is not None:
            cue = "distance"
        else:
            cue = "markers" if has_markers else "none"
    if cue == "mount":
        if not has_mount:
            raise GlassgaugeError("position_cue='mount': the light paths have no mount pixels with depth")
        return _mount_cue(lp, mask, params)
    if cue == "markers":
        return _marker_cue(lp, mask, params)
    if cue == "distance":
        if params.distance_mm is None:
            raise GlassgaugeError("position_cue='distance': SolverParams.distance_mm is required")
        return DistanceCue(std_mm=float(params.distance_std_mm), distance_mm=float(params.distance_mm))
    if cue == "data":
        return DataCue()
    return PositionCue()
