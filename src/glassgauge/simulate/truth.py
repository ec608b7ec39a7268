"""Exact ground truth of a simulated capture: surfaces, normals, thickness, board points, masks.

The centre ray of every pixel is traced once more, exactly
(:func:`glassgauge.simulate.trace_through_object`): the front and back points
A1, A2, their normals, the thickness along the front normal
(docs/physics.md section 6), the board points and noise-free ToF path at every
board position, and masks of what each pixel sees. Mixed and specular pixels
and the holes come from the object recordings (:func:`mixing`,
:class:`glassgauge.simulate.frames.HoleTally`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixels_to_rays
from glassgauge.capture import GroundTruth
from glassgauge.patterns import OUTSIDE_VALUE
from glassgauge.simulate.frames import HoleTally
from glassgauge.simulate.returns import Returns
from glassgauge.simulate.scene import Scene
from glassgauge.simulate.subrays import (
    KIND_BOARD_DIRECT,
    KIND_BOARD_GLASS,
    KIND_NAMES,
    KIND_NONE,
    SubRays,
    trace_conditions,
)
from glassgauge.simulate.trace import trace_through_object

__all__ = ["MIXED_SPREAD_MM", "MIX_RATIO", "ground_truth", "mixing"]

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

#: Share of a pixel's light above which a second kind of return counts as mixing.
MIX_RATIO = 1e-4
#: Sub-ray path spread above which a pixel counts as mixed (a depth edge), mm.
MIXED_SPREAD_MM = 50.0


def _dilate(mask: B, radius: int) -> B:
    """Pixels within the square blur support of ``mask``."""
    if radius == 0:
        return mask
    return np.asarray(ndimage.binary_dilation(mask, structure=np.ones((2 * radius + 1,) * 2, dtype=bool)))


def mixing(returns: Returns, amp: F64, reach: int) -> tuple[B, B]:
    """Mixed and specular pixels of one condition, shape (H, W).

    ``amp`` holds the amplitudes of ``returns.labels`` under the depth pattern,
    ``(R, H, W)``. Mixed: at least two kinds of diffuse return each bring more than
    ``MIX_RATIO`` of the pixel's light (after the lens blur; its phase error is
    then above ``MIX_RATIO`` rad), or one kind spans paths more than
    ``MIXED_SPREAD_MM`` apart within the pixel. Specular: any specular light.
    """
    labels = returns.labels
    total = amp.sum(axis=0)
    # Multipath is its own error, not an edge: it does not make a pixel mixed.
    diffuse = [i for i, name in enumerate(labels) if name in KIND_NAMES[:4]]
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(total > 0, amp / total, 0.0)
    n_kinds = (share[diffuse] > MIX_RATIO).sum(axis=0)
    spread = _dilate(_spread(returns.sub).reshape(returns.hw), reach)
    spec = np.zeros(returns.hw, dtype=bool)
    for i, name in enumerate(labels):
        if name.startswith("specular"):
            spec |= share[i] > MIX_RATIO
    return (n_kinds >= 2) | spread, spec


def _spread(sub: SubRays) -> B:
    """Pixels whose sub-rays see paths far apart, shape (M,)."""
    present = sub.kind != KIND_NONE
    hi = np.max(np.where(present, sub.diffuse_dist, -np.inf), axis=1)
    lo = np.min(np.where(present, sub.diffuse_dist, np.inf), axis=1)
    spread = np.where(present.any(axis=1), hi - lo, 0.0)
    return np.asarray(spread > MIXED_SPREAD_MM)




def _centre_rays(intr: Intrinsics) -> F64:
    """Unit rays through the pixel centres, shape ``(H*W, 1, 3)``."""
    return pixels_to_rays(
        np.stack(
            np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64)),
            -1,
        ).reshape(-1, 1, 2),
        intr,
    )


def _object_truth(scene: Scene, rays: F64, hw: tuple[int, int]) -> tuple[list[F64], F64, dict[str, B]]:
    """``[A1, A2, N1, N2]`` (H, W, 3), thickness (H, W) and the object's masks from the centre rays ``(H*W, 3)``."""
    h, w = hw
    obj = scene.object
    if obj is None:
        nan3 = np.full((h, w, 3), np.nan)
        masks = {name: np.zeros(hw, dtype=bool) for name in ("object", "transmitted", "tir", "edge", "mount")}
        return [nan3] * 4, np.full(hw, np.nan), masks
    panels = scene.mount.panels(obj)
    tr = trace_through_object(np.zeros(3), rays, obj, scene.material.n, mount_panels=panels, markers=scene.markers)
    surfaces = [v.reshape(h, w, 3) for v in (tr.front_mm, tr.back_mm, tr.front_normal, tr.back_normal)]
    pose = obj.pose
    a1 = pose.to_local(np.where(tr.entered[:, None], tr.front_mm, 0.0))
    n1 = pose.dirs_to_local(
        np.where(tr.entered[:, None], tr.front_normal, pose.dirs_to_camera(np.array([0.0, 0.0, 1.0])))
    )
    tau = np.where(tr.entered, obj.body().thickness_along_normal(a1, n1), np.nan)
    masks = {
        "object": tr.entered.reshape(hw),
        "transmitted": tr.transmitted.reshape(hw),
        "tir": tr.tir.reshape(hw),
        "edge": tr.edge.reshape(hw),
        "mount": tr.mount.reshape(hw),
    }
    if scene.markers.enabled:
        masks["marker"] = tr.marker.reshape(hw)
    return surfaces, tau.reshape(hw), masks


def _board_truth(scene: Scene, centre: F64, hw: tuple[int, int]) -> tuple[F64, F64, dict[str, B]]:
    """Board points ``(P, H, W, 3)``, noise-free one-way paths ``(P, H, W)`` and ``board_<position>`` masks."""
    h, w = hw
    board_points = np.full((len(scene.positions), h, w, 3), np.nan)
    path = np.full((len(scene.positions), h, w), np.nan)
    masks = {}
    subs = trace_conditions(scene, centre, scene.positions, with_object=scene.object is not None, points=True)
    for i, (placement, sub) in enumerate(zip(scene.positions, subs, strict=True)):
        board_points[i] = sub.board_point.reshape(h, w, 3)
        path[i] = np.where(sub.kind[:, 0] != KIND_NONE, sub.diffuse_dist[:, 0], np.nan).reshape(hw)
        masks[f"board_{placement.name}"] = np.isin(sub.kind[:, 0], (KIND_BOARD_GLASS, KIND_BOARD_DIRECT)).reshape(hw)
    return board_points, path, masks


def ground_truth(scene: Scene, mixed: B, specular: B, holes: HoleTally) -> GroundTruth:
    """The :class:`~glassgauge.capture.GroundTruth` of a simulated capture of ``scene``.

    Parameters
    ----------
    scene : Scene
        The simulated scene.
    mixed, specular : ndarray of bool, shape (H, W)
        :func:`mixing` of the object recordings, over all board positions.
    holes : HoleTally
        The hole causes counted over the object-condition depth frames.

    Returns
    -------
    GroundTruth
        Its masks are described in ``extra["masks"]``.
    """
    intr = scene.sensor.camera
    hw = intr.shape
    centre = _centre_rays(intr)
    (front, back, n_front, n_back), thickness, masks = _object_truth(scene, centre[:, 0, :], hw)
    board_points, path, board_masks = _board_truth(scene, centre, hw)
    masks |= board_masks
    masks["mixed"] = mixed
    masks["specular"] = specular
    masks |= holes.masks()
    return GroundTruth(
        front_mm=front,
        back_mm=back,
        front_normal=n_front,
        back_normal=n_back,
        thickness_mm=thickness,
        board_points_mm=board_points,
        path_mm=path,
        masks=masks,
        extra=_extra(scene),
    )


def _extra(scene: Scene) -> dict[str, object]:
    """``GroundTruth.extra``: the scene, the indices, the board poses and what every mask means."""
    origin_ex_ey = {}
    for placement in scene.positions:
        o, ex, ey, nz = placement.frame(scene.board)
        origin_ex_ey[placement.name] = {
            "origin_mm": o.tolist(),
            "ex": ex.tolist(),
            "ey": ey.tolist(),
            "normal": nz.tolist(),
        }
    return {
        "scene": scene.to_dict(),
        "n": scene.material.n,
        "n_group": scene.material.n_group,
        "board_poses": origin_ex_ey,
        "outside_pattern_value": OUTSIDE_VALUE,
        "masks": {
            "object": "centre ray enters the glass through its front surface",
            "transmitted": "centre ray leaves through the back surface (exit ray reaches board or background)",
            "tir": "total internal reflection at the back surface",
            "edge": "light lost at a side or step wall",
            "mount": "centre ray hits the opaque mount",
            "marker": "centre ray ends on a matte marker on the front surface (scenes with markers only)",
            "board_<position>": "centre ray ends on the board (patterned area or margin) in the object condition",
            "specular": f"specular light of the glass brings more than {MIX_RATIO} of the pixel's light",
            "mixed": (
                f"two kinds of surface each bring more than {MIX_RATIO} of the pixel's light, or "
                f"its paths span more than {MIXED_SPREAD_MM} mm (flying pixels; object condition, "
                "depth pattern)"
            ),
            "hole_<cause>": (
                "invalid for this cause (low_amplitude, saturated, unwrap, range, flying) in at least half "
                "of the object-condition depth frames"
            ),
            "hole": "any hole_<cause>",
            "hole_flying": "removed by the driver's flying-pixel and edge filters (tof.filter_flying_pixels)",
        },
        "path_mm": (
            "noise-free one-way ToF distance of the centre ray, object condition; z-depth = path / |(x_u, y_u, 1)|"
        ),
    }
