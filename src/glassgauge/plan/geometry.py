"""Exact per-pixel geometry of a plate station: which pixels see both boards through the glass.

For every pixel ray ``V1`` the plate's front plane (normal ``N``, front
centre ``c``) is met at ``A1 = s V1``, ``s = (c.N) / (V1.N)``; the refracted
direction (phase index ``n``) is ``u = V1/n + (cos_t - cos_i/n) N`` with
``cos_t = sqrt(1 - (1 - cos_i^2)/n^2)``; the back face is reached at
``A2 = A1 + (T / cos_t) u`` and the exit ray, parallel to ``V1``, meets the
board plane ``z = z_k`` at ``B_k = A2 + ((z_k - A2_z) / V1_z) V1``. Then
``D = s + n_g T / cos_t + |B_1 - A2|``, ``p = B_1.V1``, ``o = B_1 - p V1`` and
``E = D - p`` are the linear quantities of the closed form
(:mod:`glassgauge.reconstruct.closed_form`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import pixel_rays
from glassgauge.plan.specs import CameraModel, ObjectSpec, StationSpec

__all__ = ["PlateGeometry", "footprint_mm", "plate_geometry"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Decoding drops pixels within this many pixels of the patterned area's edge
#: (the 5 x 5 modulation-ratio test of ``patterns.decode``).
BOARD_EDGE_PX = 2


@dataclass(frozen=True, eq=False)
class PlateGeometry:
    """Per-pixel maps of one plate station, shape (H, W) (vectors (H, W, 3)).

    Attributes
    ----------
    rays : unit pixel rays ``V1``.
    glass : pixels whose ray enters the front face.
    through : glass pixels whose refracted ray leaves through the back face.
    on_board : through pixels whose exit ray meets the patterned area of both boards, inside the decode margin.
    usable : on_board pixels whose whole area is on_board (no 8-neighbour off it) and that lie
        farther than ``edge_margin_px`` from any pixel that is not (the solver's margin).
    excess_mm, offset_mm, path_mm : ``E``, ``o``, ``D`` (NaN off the glass).
    board_range_mm : ``|B_1|`` and ``|B_2|`` stacked, shape (2, H, W).
    cos_incidence : cosine of the incidence angle on the front face.
    cos_board : cosine of the exit ray's incidence on the boards.
    transmission : two-way Fresnel power transmission of the plate (four surface passes).
    pixel_mm_at_board : pixel footprint on each board, shape (2, H, W), mm.
    """

    rays: F64
    glass: Mask
    through: Mask
    on_board: Mask
    usable: Mask
    excess_mm: F64
    offset_mm: F64
    path_mm: F64
    board_range_mm: F64
    cos_incidence: F64
    cos_board: F64
    transmission: F64
    pixel_mm_at_board: F64


def _fresnel(cos_i: F64, cos_t: F64, n: float) -> F64:
    """Unpolarised reflectance of an air-glass surface."""
    rs = ((cos_i - n * cos_t) / (cos_i + n * cos_t)) ** 2
    rp = ((cos_t - n * cos_i) / (cos_t + n * cos_i)) ** 2
    return 0.5 * (rs + rp)


def footprint_mm(points_mm: F64) -> F64:
    """Footprint of each pixel on a surface from the points its neighbours' rays meet, mm.

    ``sqrt(|dB/du| |dB/dv|)`` by central differences of the (H, W, 3) map of
    points: for a fronto-parallel board seen by a pinhole camera ``z / f``
    everywhere (the obliquity of an off-axis ray cancels its longer range),
    with the lens distortion and the plate's lateral shift where they apply.
    """
    du = np.linalg.norm(np.gradient(points_mm, axis=1), axis=-1)
    dv = np.linalg.norm(np.gradient(points_mm, axis=0), axis=-1)
    return np.asarray(np.sqrt(du * dv), dtype=np.float64)


def plate_geometry(camera: CameraModel, obj: ObjectSpec, station: StationSpec) -> PlateGeometry:
    """Trace every pixel of ``camera`` through the plate ``obj`` to the boards of ``station``.

    Parameters
    ----------
    camera, obj, station
        The plan's parts (:mod:`glassgauge.plan.specs`).

    Returns
    -------
    PlateGeometry
        See the module docstring for the equations.
    """
    intr = camera.camera
    v1 = pixel_rays(intr)
    tilt = math.radians(obj.tilt_deg)
    # Plate frame: rotation about the camera's x axis; N points away from the camera.
    ey_p = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    nrm = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    ex_p = np.array([1.0, 0.0, 0.0])
    centre = np.array([0.0, 0.0, obj.distance_mm])
    cos_i = v1 @ nrm
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (centre @ nrm) / cos_i
    a1 = s[..., None] * v1
    rel = a1 - centre
    glass = (cos_i > 0) & (np.abs(rel @ ex_p) <= obj.width_mm / 2) & (np.abs(rel @ ey_p) <= obj.height_mm / 2)
    n, ng, t = obj.n, obj.n_group, obj.thickness_mm
    cos_t = np.sqrt(np.clip(1.0 - (1.0 - cos_i**2) / n**2, 0.0, 1.0))
    u = v1 / n + (cos_t - cos_i / n)[..., None] * nrm
    length = t / cos_t
    a2 = a1 + length[..., None] * u
    rel2 = a2 - centre
    through = glass & (np.abs(rel2 @ ex_p) <= obj.width_mm / 2) & (np.abs(rel2 @ ey_p) <= obj.height_mm / 2)
    r_f = _fresnel(cos_i, cos_t, n)
    transmission = (1.0 - r_f) ** 4
    boards, ranges, foot = [], [], []
    on_board = through.copy()
    for z_k in (station.near_mm, station.far_mm):
        with np.errstate(divide="ignore", invalid="ignore"):
            t_k = np.where(through, (z_k - a2[..., 2]) / v1[..., 2], z_k / v1[..., 2])
        start = np.where(through[..., None], a2, 0.0)
        b_k = start + t_k[..., None] * v1
        r_k = np.linalg.norm(b_k, axis=-1)
        px_mm = footprint_mm(b_k)
        margin = BOARD_EDGE_PX * px_mm
        inside = (np.abs(b_k[..., 0]) <= station.board_width_mm / 2 - margin) & (
            np.abs(b_k[..., 1]) <= station.board_height_mm / 2 - margin
        )
        on_board &= inside & (t_k > 0)
        boards.append(b_k)
        ranges.append(r_k)
        foot.append(px_mm)
    b1 = boards[0]
    p = np.einsum("...i,...i->...", b1, v1)
    d = s + ng * length + np.linalg.norm(b1 - a2, axis=-1)
    excess = np.where(through, d - p, np.nan)
    offset = np.where(through[..., None], b1 - p[..., None] * v1, np.nan)
    # A pixel integrates its whole area: where an 8-neighbour's centre reads another surface, part
    # of its own area does too (a mixed return the pipeline does not use).
    usable = ndimage.binary_erosion(on_board, structure=np.ones((3, 3), bool), border_value=0)
    if station.edge_margin_px > 0:
        # Beside a mixed pixel the blur still mixes returns (the solver's margin).
        usable &= ~ndimage.binary_dilation(~usable, iterations=station.edge_margin_px)
    return PlateGeometry(
        rays=v1,
        glass=glass,
        through=through,
        on_board=on_board,
        usable=usable,
        excess_mm=excess,
        offset_mm=offset,
        path_mm=np.where(through, d, np.nan),
        board_range_mm=np.stack(ranges),
        cos_incidence=cos_i,
        cos_board=v1[..., 2],
        transmission=transmission,
        pixel_mm_at_board=np.stack(foot),
    )
