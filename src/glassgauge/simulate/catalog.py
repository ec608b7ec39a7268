"""The built-in simulation scenes, their variants, and loading a scene by name or JSON file.

Nine base scenes (:data:`SCENE_NAMES`): plates, wedges (3 and 1 degree),
lenses (weak, strong, meniscus), a cylinder and a stepped plate, each held in
its mount; every one also exists as ``<name>_nomount`` (against the bare
board) and ``<name>_markers`` (no mount, matte markers on the front surface).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.cylinder import CylinderObject
from glassgauge.simulate.lens import LensObject
from glassgauge.simulate.plates import PlateObject, StepObject, WedgeObject
from glassgauge.simulate.pose import Pose
from glassgauge.simulate.scene_spec import Scene

__all__ = ["SCENE_NAMES", "VARIANT_SUFFIXES", "builtin_scene", "load_scene"]


def _plate30() -> Scene:
    return Scene(
        name="plate30",
        description="30 mm N-BK7 plate, 200 x 200 mm, at 650 mm, tilted 5 deg about x, in a frame",
        object=PlateObject(200.0, 200.0, 30.0, pose=Pose((0.0, 0.0, 650.0), (5.0, 0.0, 0.0))),
    )


def _plate25() -> Scene:
    return Scene(
        name="plate25",
        description="25 mm N-BK7 plate, 200 x 200 mm, at 650 mm, tilted 5 deg about x and 3 deg about y",
        object=PlateObject(200.0, 200.0, 25.0, pose=Pose((0.0, 0.0, 650.0), (5.0, 3.0, 0.0))),
    )


def _wedge() -> Scene:
    return Scene(
        name="wedge",
        description="3 deg N-BK7 wedge, 25 mm at the centre, 160 x 160 mm, at 650 mm, tilted 6 deg about x",
        object=WedgeObject(160.0, 160.0, 25.0, 3.0, pose=Pose((0.0, 0.0, 650.0), (6.0, 0.0, 0.0))),
    )


def _curved() -> Scene:
    return Scene(
        name="curved",
        description="plano-convex N-BK7 lens, R = 1200 mm, 30 mm at the centre, 180 mm diameter, at 650 mm",
        object=LensObject(180.0, 30.0, 1200.0, None, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


def _cylinder() -> Scene:
    return Scene(
        name="cylinder",
        description="solid N-BK7 cylinder, 80 mm diameter, 200 mm tall, standing on a plinth at 650 mm",
        object=CylinderObject(80.0, 200.0, pose=Pose((0.0, 0.0, 650.0), (0.0, 0.0, 0.0))),
    )


def _step() -> Scene:
    return Scene(
        name="step",
        description="stepped N-BK7 plate 30/25/20 mm, 240 x 200 mm, at 650 mm, tilted 5 deg about x",
        object=StepObject(240.0, 200.0, (30.0, 25.0, 20.0), pose=Pose((0.0, 0.0, 650.0), (5.0, 0.0, 0.0))),
    )


def _wedge1() -> Scene:
    return Scene(
        name="wedge1",
        description="1 deg N-BK7 wedge, 20 mm at the centre, 160 x 160 mm, at 650 mm, tilted 6 deg about x",
        object=WedgeObject(160.0, 160.0, 20.0, 1.0, pose=Pose((0.0, 0.0, 650.0), (6.0, 0.0, 0.0))),
    )


def _lens150() -> Scene:
    # f = R / (n - 1) = 150 / 0.51 = 294 mm; edge thickness 14.6 mm.
    return Scene(
        name="lens150",
        description=(
            "strong plano-convex N-BK7 lens, R = 150 mm (f about 294 mm), 25 mm at the centre, "
            "110 mm diameter, at 650 mm, tilted 4 deg about x"
        ),
        object=LensObject(110.0, 25.0, 150.0, None, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


def _meniscus() -> Scene:
    # Both centres of curvature behind the lens, the front more curved: a positive meniscus.
    return Scene(
        name="meniscus",
        description=(
            "N-BK7 meniscus, front R = 300 mm, back R = 500 mm, 20 mm at the centre, "
            "150 mm diameter, at 650 mm, tilted 4 deg about x"
        ),
        object=LensObject(150.0, 20.0, 300.0, 500.0, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


_BUILTINS = {
    "plate30": _plate30,
    "plate25": _plate25,
    "wedge": _wedge,
    "curved": _curved,
    "cylinder": _cylinder,
    "step": _step,
    "wedge1": _wedge1,
    "lens150": _lens150,
    "meniscus": _meniscus,
}

#: Variants of every built-in scene: ``<name>_nomount`` (no mount, the object
#: seen against the bare board) and ``<name>_markers`` (no mount, the default
#: matte markers on the front surface).
VARIANT_SUFFIXES: tuple[str, ...] = ("_nomount", "_markers")

#: Names of the built-in scenes and their variants; ``plate30`` is the default.
SCENE_NAMES: tuple[str, ...] = tuple(_BUILTINS) + tuple(
    base + suffix for suffix in VARIANT_SUFFIXES for base in _BUILTINS
)


def builtin_scene(name: str = "plate30") -> Scene:
    """A built-in scene by name (:data:`SCENE_NAMES`)."""
    if name in _BUILTINS:
        return _BUILTINS[name]()
    for suffix, note in (
        ("_nomount", "no mount, seen against the bare board"),
        ("_markers", "no mount, 8 mm matte square markers on the front surface"),
    ):
        base = name[: -len(suffix)] if name.endswith(suffix) else None
        if base in _BUILTINS:
            scene = _BUILTINS[base]().with_options(mount="none", markers=suffix == "_markers")
            return replace(scene, name=name, description=f"{scene.description}; {note}")
    raise GlassgaugeError(f"scene: expected one of {list(SCENE_NAMES)} or a .json file, got {name!r}")


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene by name, or a scene JSON file (:meth:`Scene.to_json`)."""
    text = str(name_or_path)
    if text in SCENE_NAMES:
        return builtin_scene(text)
    path = Path(name_or_path)
    if path.suffix.lower() != ".json":
        raise GlassgaugeError(f"scene: expected one of {list(SCENE_NAMES)} or a .json file, got {text!r}")
    try:
        content = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise GlassgaugeError(f"{path}: cannot read the scene file ({exc.strerror})") from exc
    try:
        return Scene.from_json(content)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"{path}: {exc}") from exc
