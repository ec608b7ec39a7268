"""The mean paths of a capture's recordings and per-recording path shifts, for the sensor corrections.

Every sensor correction after a depth curve is a per-pixel path offset of a
whole recording (drift, amplitude offset, a board plane's offset), so the
mean path of a shifted recording is its mean plus the shift:
:class:`RecordingPaths` averages each frame stack once, accumulates the
shifts, and changes the frames once, at the end.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from glassgauge.camera import pixel_rays
from glassgauge.capture import BoardPosition, CaptureSet, Condition, depth_to_path_mm
from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.depth import prepare_depth

__all__ = ["RecordingPaths", "fit_difference_plane", "shift_condition", "white_image"]

Mask = NDArray[np.bool_]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


class RecordingPaths:
    """The capture's mean paths, computed once, and the path shifts the corrections accumulate.

    Every correction after the depth curve is a per-pixel path offset of a
    whole recording, so the mean path of a shifted recording is its mean plus
    the shift: the frame stacks are averaged once and changed once, at the end.
    """

    def __init__(self, capture: CaptureSet) -> None:
        self.capture = capture
        self.sensor = capture.sensor
        intr = self.sensor.intrinsics
        self.rays = pixel_rays(intr)
        # The unit ray is (x_u, y_u, 1) / |(x_u, y_u, 1)|: one undistortion gives all three maps.
        norm = 1.0 / self.rays[..., 2]
        self.to_depth = norm if self.sensor.depth_convention == "z" else np.ones(intr.shape)
        self.x_u, self.y_u = self.rays[..., 0] * norm, self.rays[..., 1] * norm
        self._linear = self.sensor.baseline_corrected or self.sensor.emitter_baseline_mm == 0.0
        self.positions: list[BoardPosition] = list(capture.positions)
        self._mean: dict[tuple[int, str], F64] = {}
        self.shift: dict[tuple[int, str], F64] = {}

    def mean(self, k: int, condition: str) -> F64:
        """Mean path of position ``k``'s ``reference``, ``object`` or ``dark`` (reference, black board), shifted."""
        key = (k, condition)
        if key not in self._mean:
            cond = getattr(self.positions[k], "reference" if condition == "dark" else condition)
            stack = cond.depth_dark_mm if condition == "dark" else cond.depth_mm
            if stack is None:
                raise GlassgaugeError(f"internal: position {k} has no dark-pattern depth")
            # Without an emitter offset the path is z times a per-pixel factor: average first, scale once.
            if self._linear:
                self._mean[key] = prepare_depth(stack)[0] * self.to_depth
            else:
                self._mean[key] = prepare_depth(depth_to_path_mm(stack, self.sensor))[0]
        base = self._mean[key]
        name = "reference" if condition == "dark" else condition
        return base + self.shift[(k, name)] if (k, name) in self.shift else base

    def add_shift(self, k: int, condition: str, delta_mm: F64) -> None:
        """Add ``delta_mm`` (H, W) to every path of a recording (its dark-pattern frames too)."""
        key = (k, condition)
        self.shift[key] = self.shift.get(key, np.zeros(self.to_depth.shape)) + delta_mm

    def white(self, k: int, condition: str) -> F64 | None:
        """White-board IR image of position ``k``'s ``reference`` or ``object`` (None without a white frame)."""
        return white_image(self.capture, self.positions[k], condition)

    def corrected(self) -> CaptureSet:
        """The capture with every accumulated shift applied to its frames."""
        out = []
        for k, pos in enumerate(self.positions):
            ref, obj = pos.reference, pos.object
            if (k, "reference") in self.shift:
                ref = shift_condition(ref, self.shift[(k, "reference")], self.to_depth)
            if (k, "object") in self.shift:
                obj = shift_condition(obj, self.shift[(k, "object")], self.to_depth)
            out.append(replace(pos, reference=ref, object=obj))
        return replace(self.capture, positions=out)



def white_image(capture: CaptureSet, pos: BoardPosition, condition: str) -> F64 | None:
    """White-board IR image of one recording of a position, or None if the board has no white frame."""
    names = capture.board.pattern_names()
    if "white" not in names:
        return None
    return np.asarray(getattr(pos, condition).ir[names.index("white")], dtype=np.float64)


def _shift_stack(depth: F32, delta_path_mm: F64, to_depth: F64) -> F32:
    depth = np.asarray(depth)
    # In the stack's own dtype; NaN fails "> 0" and an infinite depth stays infinite: no finiteness pass.
    with np.errstate(invalid="ignore"):
        return np.where(depth > 0, depth + (delta_path_mm / to_depth).astype(depth.dtype), depth)


def shift_condition(cond: Condition, delta_path_mm: F64, to_depth: F64, dark_delta_mm: F64 | None = None) -> Condition:
    """A copy of a condition with ``delta_path_mm`` (H, W) or (N, H, W) added to every valid depth frame.

    The dark-pattern frames of the same recording get ``dark_delta_mm``, or
    the same ``(H, W)`` shift when it is per pixel only.
    """
    dark = cond.depth_dark_mm
    if dark is not None:
        dd = dark_delta_mm if dark_delta_mm is not None else (delta_path_mm if np.ndim(delta_path_mm) == 2 else None)
        if dd is None:
            raise GlassgaugeError("internal: a per-frame shift needs its own shift of the dark-pattern frames")
        dark = _shift_stack(dark, dd, to_depth)
    return replace(cond, depth_mm=_shift_stack(cond.depth_mm, delta_path_mm, to_depth), depth_dark_mm=dark)


def fit_difference_plane(
    diff_mm: F64, mask: Mask, x_u: F64, y_u: F64, *, n_iter: int = 6, clip: float = 3.5
) -> tuple[F64, F64, Mask, int]:
    """Robust plane ``diff = c0 + c1 x_u + c2 y_u`` over ``mask``.

    Starts from the median and iterates least squares, each time keeping the
    pixels within ``clip`` robust sigmas (1.4826 MAD) of the plane.

    Returns
    -------
    coef : ndarray, shape (3,)
        ``(c0, c1, c2)``, mm.
    cov : ndarray, shape (3, 3)
        Covariance of ``coef`` (residual variance times ``(A^T A)^-1``).
    inliers : ndarray of bool, shape (H, W)
        Pixels of the final fit.
    count : int
        Number of inliers.
    """
    sel = mask & np.isfinite(diff_mm)
    if sel.sum() < 3:
        raise GlassgaugeError("fit_difference_plane: fewer than 3 usable pixels")
    inl = sel.copy()
    coef = np.array([float(np.median(diff_mm[sel])), 0.0, 0.0])
    for _ in range(n_iter):
        model = coef[0] + coef[1] * x_u + coef[2] * y_u
        r = diff_mm - model
        scale = 1.4826 * float(np.median(np.abs(r[sel] - np.median(r[sel])))) + 1e-6
        inl = sel & (np.abs(r) <= clip * scale)
        if inl.sum() < 3:
            break
        a = np.stack([np.ones(int(inl.sum())), x_u[inl], y_u[inl]], axis=1)
        coef = np.linalg.lstsq(a, diff_mm[inl], rcond=None)[0]
    a = np.stack([np.ones(int(inl.sum())), x_u[inl], y_u[inl]], axis=1)
    res = diff_mm[inl] - a @ coef
    dof = max(int(inl.sum()) - 3, 1)
    cov = float(res @ res) / dof * np.linalg.pinv(a.T @ a)
    return np.asarray(coef, dtype=np.float64), np.asarray(cov, dtype=np.float64), inl, int(inl.sum())
