"""Placement of an object's local frame in the camera frame.

An object's local frame has its origin at the vertex of the front surface,
local ``z`` along the object's axis pointing away from the camera (into the
glass), ``x`` and ``y`` in the front plane; ``X_cam = R X_local + position_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from glassgauge.simulate._fields import from_json_object, vec3

__all__ = ["Pose"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Pose:
    """Placement of an object's local frame in the camera frame.

    Parameters
    ----------
    position_mm : 3 floats
        Camera-frame position of the local origin (front vertex), mm.
    rotation_deg : 3 floats
        Extrinsic rotations about the camera's x, y and z axes, in that order,
        degrees (``scipy.spatial.transform.Rotation.from_euler("xyz")``). A
        rotation about x tilts the plate's top away from or towards the camera.
    """

    position_mm: tuple[float, float, float] = (0.0, 0.0, 650.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_mm", vec3(self.position_mm, "Pose.position_mm"))
        object.__setattr__(self, "rotation_deg", vec3(self.rotation_deg, "Pose.rotation_deg"))

    @property
    def matrix(self) -> F64:
        """Rotation ``R`` (3, 3); its columns are the local axes in the camera frame."""
        return np.asarray(Rotation.from_euler("xyz", self.rotation_deg, degrees=True).as_matrix())

    @property
    def origin(self) -> F64:
        """Local origin in the camera frame, shape (3,)."""
        return np.asarray(self.position_mm, dtype=np.float64)

    def to_local(self, points: F64) -> F64:
        """Camera-frame points ``(..., 3)`` to local, ``R^T (X - c)``."""
        return (points - self.origin) @ self.matrix

    def dirs_to_local(self, dirs: F64) -> F64:
        """Camera-frame directions ``(..., 3)`` to local, ``R^T d``."""
        return dirs @ self.matrix

    def to_camera(self, points: F64) -> F64:
        """Local points ``(..., 3)`` to the camera frame, ``R X + c``."""
        return points @ self.matrix.T + self.origin

    def dirs_to_camera(self, dirs: F64) -> F64:
        """Local directions ``(..., 3)`` to the camera frame, ``R d``."""
        return dirs @ self.matrix.T

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {"position_mm": list(self.position_mm), "rotation_deg": list(self.rotation_deg)}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Pose:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "pose")
