"""libfreenect2's flying-pixel filters: the max-edge test on the phasors and the edge-aware filter.

A pixel that straddles a depth edge sees two surfaces and reports a phase in
between ("flying pixels"). :func:`filter_flying_pixels` removes most of them
with the two 3 x 3 tests of ``cpu_depth_packet_processor.cpp``
(``filterPixelStage1`` and ``filterPixelStage2``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge.tof._kernels import ZERO_OR_INF, blank, flag, ray_norm_or_none
from glassgauge.tof.frames import INVALID_FLYING, INVALID_NONFINITE, INVALID_RANGE, INVALID_SATURATED, ToFFrame
from glassgauge.tof.profile import ToFProfile

__all__ = ["filter_flying_pixels"]


#: 3 x 3 kernels of the window sums: the whole window and the 8 neighbours.
_BOX3 = np.ones((3, 3), dtype=np.float32)
_RING3 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.float32)


def _neighbour_sum(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """Sum over the 3 x 3 window of each interior pixel, shape ``(H - 2, W - 2)``."""
    return cast(NDArray[np.float32], cv2.filter2D(x, -1, _BOX3, borderType=cv2.BORDER_REPLICATE))[1:-1, 1:-1]


def _ring_sum(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """Sum over the 8 neighbours of each interior pixel, shape ``(H - 2, W - 2)``."""
    return cast(NDArray[np.float32], cv2.filter2D(x, -1, _RING3, borderType=cv2.BORDER_REPLICATE))[1:-1, 1:-1]


def _neighbour_extreme(x: NDArray[np.float32], op: np.ufunc) -> NDArray[np.float32]:
    """``op`` (``np.fmin`` or ``np.fmax``) over the 3 x 3 window of each interior pixel."""
    rows = op(op(x[:, :-2], x[:, 1:-1]), x[:, 2:])
    return cast(NDArray[np.float32], op(op(rows[:-2], rows[1:-1]), rows[2:]))


def _max_edge_ok(frame: ToFFrame, usable: NDArray[np.bool_], profile: ToFProfile) -> NDArray[np.bool_]:
    """libfreenect2's max-edge test on the interior, shape ``(H - 2, W - 2)``."""
    thr = np.float32(profile.flying_min_amplitude)
    ok = np.ones((frame.valid.shape[0] - 2, frame.valid.shape[1] - 2), dtype=bool)
    all_usable = bool(usable.all())
    for f_idx in range(frame.amplitude.shape[0]):
        amp = frame.amplitude[f_idx]
        phase = frame.phase_rad[f_idx]
        if not all_usable:
            amp = amp * usable
            phase = phase.copy()
            np.copyto(phase, np.float32(0.0), where=~usable)
        re, im = np.cos(phase), np.sin(phase)
        re_c, im_c = re[1:-1, 1:-1], im[1:-1, 1:-1]
        # Neighbours below the threshold are skipped, unless the pixel itself is below it
        # (only the candidate pixels matter).
        weak = (amp[1:-1, 1:-1] < thr) & frame.valid[1:-1, 1:-1]
        masks = [(amp >= thr) & (amp > 0)]
        if weak.any():
            masks.append(amp > 0)
        edges = []
        for mask in masks:
            m = mask.astype(np.float32)
            dot = re_c * _ring_sum(m * re)
            dot += im_c * _ring_sum(m * im)
            # sum_n (1 - cos(phi - phi_n)) / 2 over the counted neighbours.
            e = _ring_sum(m)
            e -= dot
            e *= np.float32(0.5)
            edges.append(e)
        if len(edges) > 1:
            edges[0] += weak * (edges[1] - edges[0])
        ok &= edges[0] < np.float32(profile.flying_max_edge)
    return ok


def filter_flying_pixels(
    frame: ToFFrame, profile: ToFProfile, *, ray_norm: ArrayLike | None = None
) -> ToFFrame:
    """Invalidate flying pixels at depth edges, as libfreenect2's filters do.

    Applies to pixels that passed the per-pixel tests of :func:`decode_raw`,
    except on the image border (first and last row and column), with the 3 x 3
    neighbourhood ``n`` of each (``cpu_depth_packet_processor.cpp``,
    ``filterPixelStage1`` and ``filterPixelStage2``):

    1. max-edge test (``profile.flying_pixel_filter``): per frequency
       ``e_f = sum_n (1 - cos(phi_f - phi_nf)) / 2`` over the neighbours with
       ``a_nf >= flying_min_amplitude`` (all neighbours with a phase where the
       pixel's own ``a_f`` is below it); fails where ``e_f >= flying_max_edge``
       at any frequency. Saturated and non-finite pixels have no phase (their
       phasor is 0, as in libfreenect2).
    2. edge-aware filter (``profile.edge_filter``): with ``s = sum_f a_f`` (0
       where saturated), the relative IR spread
       ``rho = std_9(s) / max(mean_9(s), edge_ir_floor)`` over the 3 x 3 window,
       ``z`` the depth and ``z_lo``, ``z_hi`` the least and greatest ``z`` of the
       pixel and its neighbours that pass test 1 and the per-pixel tests (the
       range aside): an edge where ``rho >= edge_ir_rel_std``,
       ``z - z_lo > edge_close_delta_mm``, ``z_hi - z > edge_far_delta_mm``,
       ``max(z - z_lo, z_hi - z) > edge_max_delta_mm`` and their mean
       ``> edge_avg_delta_mm``.

    A pixel that fails either gets ``INVALID_FLYING``. Not modelled: the
    smoothing of the phasors by the same bilateral filter.

    Parameters
    ----------
    frame : ToFFrame
        A decoded frame (:func:`decode_raw`).
    profile : ToFProfile
        Sensor parameters (the ``flying_*`` and ``edge_*`` fields).
    ray_norm : array_like, shape (H, W), optional
        ``|(x_u, y_u, 1)|`` per pixel: the depth thresholds then apply to the
        z-depth ``d / ray_norm`` as in libfreenect2; without it, to the distance.

    Returns
    -------
    ToFFrame
        ``frame`` with ``INVALID_FLYING`` set, ``valid`` cleared and
        ``distance_mm`` NaN at the flying pixels (``frame`` itself when none).
    """
    check.instance(profile, "profile", ToFProfile)
    check.instance(frame, "frame", ToFFrame)
    height, width = frame.valid.shape
    norm = ray_norm_or_none(ray_norm, (height, width))
    if height < 3 or width < 3 or not (profile.flying_pixel_filter or profile.edge_filter):
        return frame
    # Work on the bounding box of the candidate pixels and its 1-pixel margin.
    rows = np.flatnonzero(frame.valid[1:-1, 1:-1].any(axis=1))
    if rows.size == 0:
        return frame
    cols = np.flatnonzero(frame.valid[1:-1, 1:-1].any(axis=0))
    box = (slice(rows[0], rows[-1] + 3), slice(cols[0], cols[-1] + 3))
    full_frame, frame = frame, _crop(frame, box)
    if norm is not None:
        norm = norm[box]
    centre = frame.valid[1:-1, 1:-1]
    usable = (frame.reason & (INVALID_SATURATED | INVALID_NONFINITE)) == 0
    edge_ok = np.ones(centre.shape, dtype=bool)
    if profile.flying_pixel_filter:
        edge_ok = _max_edge_ok(frame, usable, profile)
    flying = ~edge_ok
    if profile.edge_filter:
        s = frame.amplitude.sum(axis=0)
        if not usable.all():
            s *= usable
        s_sum = _neighbour_sum(s)
        s_sq = _neighbour_sum(s * s)
        # Population std of the 9 values, as libfreenect2: sqrt(9 sum s^2 - (sum s)^2) / 9.
        spread = np.maximum(np.float32(9.0) * s_sq - s_sum * s_sum, np.float32(0.0))
        np.sqrt(spread, out=spread)
        spread /= np.maximum(s_sum, np.float32(9.0 * profile.edge_ir_floor))
        z = frame.unwrapped_mm if norm is None else frame.unwrapped_mm / norm
        z_ok = (frame.reason & ~np.uint8(INVALID_RANGE)) == 0
        z_ok[1:-1, 1:-1] &= edge_ok
        z_ok &= z > 0
        z_c = z[1:-1, 1:-1]
        # +inf where a neighbour does not count; fmin/fmax skip the NaN of non-finite data.
        excluded = np.take(ZERO_OR_INF, (~z_ok).view(np.uint8))
        z_lo = np.fmin(_neighbour_extreme(z + excluded, np.fmin), z_c)
        z_hi = np.fmax(_neighbour_extreme(z - excluded, np.fmax), z_c)
        d_lo = z_c - z_lo
        d_hi = z_hi - z_c
        edge = spread >= np.float32(profile.edge_ir_rel_std)
        edge &= d_lo > np.float32(profile.edge_close_delta_mm)
        edge &= d_hi > np.float32(profile.edge_far_delta_mm)
        edge &= np.maximum(d_lo, d_hi) > np.float32(profile.edge_max_delta_mm)
        edge &= (d_lo + d_hi) * np.float32(0.5) > np.float32(profile.edge_avg_delta_mm)
        flying |= edge
    flying &= centre
    if not flying.any():
        return full_frame
    full = np.zeros((height, width), dtype=bool)
    full[box][1:-1, 1:-1] = flying
    valid = full_frame.valid & ~full
    return replace(
        full_frame,
        distance_mm=blank(full_frame.distance_mm, valid),
        valid=valid,
        reason=full_frame.reason | flag(full, INVALID_FLYING),
    )


def _crop(frame: ToFFrame, box: tuple[slice, slice]) -> ToFFrame:
    """The fields of ``frame`` that the flying-pixel tests read, cut to ``box``."""
    per_freq = (slice(None), *box)
    return replace(
        frame,
        amplitude=frame.amplitude[per_freq],
        phase_rad=frame.phase_rad[per_freq],
        valid=frame.valid[box],
        reason=frame.reason[box],
        unwrapped_mm=frame.unwrapped_mm[box],
    )
