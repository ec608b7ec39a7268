"""Exact ground truth of a simulated capture set."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from glassgauge import validation as check
from glassgauge.capture._checks import NAME_RE, check_json
from glassgauge.validation import ParameterError

__all__ = ["GroundTruth"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What a simulator knows exactly; NaN where a quantity is not defined.

    Parameters
    ----------
    front_mm, back_mm : array_like, shape (H, W, 3)
        Where each pixel's ray meets the front surface (A1) and leaves the
        back surface (A2), camera frame, mm.
    front_normal, back_normal : array_like, shape (H, W, 3)
        Unit surface normals at A1 and A2.
    thickness_mm : array_like, shape (H, W)
        Distance between the surfaces at A1 along the front normal
        (docs/physics.md section 6), mm.
    board_points_mm : array_like, shape (K, H, W, 3)
        Board point seen by each pixel through the object at each of the K
        board positions (B1, B2, ...), camera frame, mm.
    path_mm : array_like, shape (K, H, W)
        Exact one-way ToF optical path with the object present (group index
        in glass) at each position, mm.
    masks : dict of str to (H, W) bool arrays
        Named masks, e.g. ``"object"`` (pixels whose ray crosses the object).
        Names follow the rule of :class:`BoardPosition` names.
    extra : dict
        JSON-serialisable extras (scene description, true indices, ...).

    All arrays are stored as float64.
    """

    front_mm: F64
    back_mm: F64
    front_normal: F64
    back_normal: F64
    thickness_mm: F64
    board_points_mm: F64
    path_mm: F64
    masks: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    #: Array fields and their rank, in manifest order.
    ARRAYS = (
        ("front_mm", 3),
        ("back_mm", 3),
        ("front_normal", 3),
        ("back_normal", 3),
        ("thickness_mm", 2),
        ("board_points_mm", 4),
        ("path_mm", 3),
    )

    def __post_init__(self) -> None:
        for name, ndim in self.ARRAYS:
            arr = check.array(getattr(self, name), f"ground_truth.{name}", dtype=np.float64, ndim=ndim, nonempty=True)
            object.__setattr__(self, name, arr)
        hw = self.thickness_mm.shape
        expected = {
            "front_mm": (*hw, 3),
            "back_mm": (*hw, 3),
            "front_normal": (*hw, 3),
            "back_normal": (*hw, 3),
            "board_points_mm": (self.board_points_mm.shape[0], *hw, 3),
            "path_mm": (self.board_points_mm.shape[0], *hw),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ParameterError(f"ground_truth.{name}", f"expected shape {shape}, got {got}")
        if not isinstance(self.masks, Mapping):
            raise ParameterError("ground_truth.masks", "expected a dict of name -> (H, W) bool array")
        masks: dict[str, NDArray[np.bool_]] = {}
        for key, mask in self.masks.items():
            if not isinstance(key, str) or not NAME_RE.match(key):
                raise ParameterError(
                    "ground_truth.masks",
                    f"expected mask names of letters, digits or '_.-', got {key!r}",
                )
            m = np.asarray(mask)
            if m.dtype != np.bool_ or m.shape != hw:
                raise ParameterError(
                    f"ground_truth.masks.{key}",
                    f"expected a bool array of shape {hw}, got {m.dtype} {m.shape}",
                )
            masks[key] = m
        object.__setattr__(self, "masks", masks)
        object.__setattr__(self, "extra", check_json(self.extra, "ground_truth.extra"))

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        h, w = self.thickness_mm.shape
        return (int(h), int(w))

    @property
    def n_positions(self) -> int:
        """Number of board positions ``K``."""
        return int(self.board_points_mm.shape[0])
