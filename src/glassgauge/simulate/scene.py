"""Simulation scenes: everything a simulated capture session depends on, as data.

A :class:`Scene` is a frozen dataclass with a plain-JSON form
(:meth:`Scene.to_dict`, :meth:`Scene.from_dict`, :func:`load_scene`): sensor,
object and its pose, material, mount, board patterns and positions,
radiometry, noise settings, number of depth frames and seed. All positions are
in the camera frame (camera at the origin, emitter co-located), mm.

One file per job, all names re-exported here: the parts in
:mod:`~glassgauge.simulate.specs`, the scene itself and its JSON round trip in
:mod:`~glassgauge.simulate.scene_spec`, the built-in scenes and
:func:`load_scene` in :mod:`~glassgauge.simulate.catalog`.

The radiometric defaults (documented assumptions, not measurements) and what
is off by default are listed in :mod:`~glassgauge.simulate.specs`.
"""

from glassgauge.simulate.catalog import SCENE_NAMES, VARIANT_SUFFIXES, builtin_scene, load_scene
from glassgauge.simulate.scene_spec import Scene
from glassgauge.simulate.specs import (
    BoardPlacement,
    MaterialSpec,
    NoiseSpec,
    Radiometry,
    SensorSpec,
    scale_intrinsics,
)

__all__ = [
    "SCENE_NAMES",
    "VARIANT_SUFFIXES",
    "BoardPlacement",
    "MaterialSpec",
    "NoiseSpec",
    "Radiometry",
    "Scene",
    "SensorSpec",
    "builtin_scene",
    "load_scene",
    "scale_intrinsics",
]
