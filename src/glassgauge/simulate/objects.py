"""Transparent objects and their opaque mounts, as analytic surfaces.

Each object is described in its own local frame: origin at the vertex of the
front surface (the point of the front surface on the local z axis), local
``z`` along the object's axis pointing away from the camera (into the glass),
``x`` and ``y`` in the front plane. :class:`Pose` places the local frame in the
camera frame, ``X_cam = R X_local + position_mm``.

One file per job: :mod:`~glassgauge.simulate.pose` (the placement),
:mod:`~glassgauge.simulate.body` (outline, glass body, mount panels, the shared
base), one file per object family (:mod:`~glassgauge.simulate.plates`: plate,
wedge, stepped plate; :mod:`~glassgauge.simulate.lens`;
:mod:`~glassgauge.simulate.cylinder`) and :mod:`~glassgauge.simulate.mount`
(mount and markers). This module names the families, reads an object from its
JSON form and re-exports every name.
"""

from __future__ import annotations

from collections.abc import Callable

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate._fields import from_json_object, tuple_if_list
from glassgauge.simulate.body import GlassBody, MountPanel, ObjectBase, Outline
from glassgauge.simulate.cylinder import CylinderObject
from glassgauge.simulate.lens import LensObject
from glassgauge.simulate.mount import MarkerSpec, MountSpec
from glassgauge.simulate.plates import PlateObject, StepObject, WedgeObject
from glassgauge.simulate.pose import Pose

__all__ = [
    "OBJECT_KINDS",
    "CylinderObject",
    "GlassBody",
    "GlassObject",
    "LensObject",
    "MarkerSpec",
    "MountPanel",
    "MountSpec",
    "ObjectBase",
    "Outline",
    "PlateObject",
    "Pose",
    "StepObject",
    "WedgeObject",
    "object_from_dict",
]


GlassObject = PlateObject | WedgeObject | LensObject | CylinderObject | StepObject

OBJECT_KINDS: dict[str, type[GlassObject]] = {
    c.kind: c for c in (PlateObject, WedgeObject, LensObject, CylinderObject, StepObject)
}


def object_from_dict(data: dict[str, object]) -> GlassObject:
    """Build an object specification from its :meth:`to_dict` form."""
    kind = data.get("kind") if isinstance(data, dict) else data
    if not isinstance(data, dict) or not isinstance(kind, str) or kind not in OBJECT_KINDS:
        raise GlassgaugeError(f"object.kind: expected one of {sorted(OBJECT_KINDS)}, got {kind!r}")
    cls = OBJECT_KINDS[kind]
    body = {k: v for k, v in data.items() if k != "kind"}
    parsers: dict[str, Callable[..., object]] = {name: tuple_if_list for name in cls.__dataclass_fields__}
    parsers["pose"] = Pose.from_dict
    return from_json_object(cls, body, f"object ({kind})", parsers)
