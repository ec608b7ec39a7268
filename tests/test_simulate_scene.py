"""Scenes as data: built-ins, JSON round trip, validation."""

import json

import numpy as np
import pytest

from glassgauge.camera import KINECT_V2, pixels_to_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate import SCENE_NAMES, VARIANT_SUFFIXES, Scene, builtin_scene, load_scene, scale_intrinsics


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_builtin_scenes_round_trip_json(name):
    scene = builtin_scene(name)
    assert scene.name == name
    back = Scene.from_json(scene.to_json())
    assert back == scene
    assert back.to_dict() == scene.to_dict()


def test_required_names_and_default():
    assert {"plate30", "plate25", "wedge", "curved", "cylinder", "step"} <= set(SCENE_NAMES)
    scene = builtin_scene()
    assert scene.name == "plate30" and scene.object is not None
    assert scene.object.thickness_mm == 30.0
    assert 600 <= scene.object.pose.position_mm[2] <= 700
    zs = [p.distance_mm for p in scene.positions]
    assert len(zs) == 2 and zs[1] - zs[0] == pytest.approx(150.0)
    assert scene.material.n == 1.5098 and scene.material.n_group == 1.5249


def test_load_scene_file(tmp_path):
    scene = builtin_scene("wedge").with_options(downsample=4, n_frames=3, noise=False)
    path = tmp_path / "s.json"
    path.write_text(scene.to_json())
    assert load_scene(path) == scene
    assert load_scene("wedge") == builtin_scene("wedge")
    with pytest.raises(GlassgaugeError, match="json"):
        load_scene(tmp_path / "missing.txt")
    with pytest.raises(GlassgaugeError, match="cannot read"):
        load_scene(tmp_path / "missing.json")


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("material", "n"), 0.9, "material.n"),
        (("object", "kind"), "sphere", "object.kind"),
        (("object", "thickness_mm"), 0.0, "thickness_mm"),
        (("n_frames",), 0, "n_frames"),
        (("depth_pattern",), "gx99", "depth_pattern"),
        (("radiometry", "board_white"), 1.5, "board_white"),
        (("sensor", "downsample"), 0, "downsample"),
        (("noise", "enabled"), "yes", "noise.enabled"),
        (("mount", "kind"), "clamp", "MountSpec.kind"),
        (("unknown_key",), 1, "unknown field"),
        (("positions",), 5, "scene.positions"),
        (("object", "kind"), ["plate"], "object.kind"),
        (("object", "pose"), [0.0, 0.0, 650.0], "pose: expected a JSON object"),
        (("markers",), {"xy_mm": [[0.0]]}, "MarkerSpec.xy_mm"),
    ],
)
def test_bad_scene_values_name_the_field(path, value, match):
    data = builtin_scene().to_dict()
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(GlassgaugeError, match=match):
        Scene.from_json(json.dumps(data))


def test_single_position_refused():
    data = builtin_scene().to_dict()
    data["positions"] = data["positions"][:1]
    with pytest.raises(GlassgaugeError, match="at least 2"):
        Scene.from_dict(data)


def test_scale_intrinsics_keeps_rays():
    small = scale_intrinsics(KINECT_V2, 4)
    assert small.shape == (106, 128)
    # The centre of binned pixel (u', v') is the centre of the 4 x 4 block it bins.
    uv_small = [[10.0, 20.0]]
    uv_full = [[10 * 4 + 1.5, 20 * 4 + 1.5]]
    assert pixels_to_rays(uv_small, small) == pytest.approx(pixels_to_rays(uv_full, KINECT_V2), abs=1e-12)
    assert scale_intrinsics(KINECT_V2, 1) is KINECT_V2


def test_every_scene_has_nomount_and_marker_variants():
    bases = [n for n in SCENE_NAMES if not n.endswith(VARIANT_SUFFIXES)]
    assert {"wedge1", "lens150", "meniscus"} <= set(bases)
    for base in bases:
        plain = builtin_scene(base)
        bare = builtin_scene(f"{base}_nomount")
        marked = builtin_scene(f"{base}_markers")
        assert plain.mount.kind == "frame" and not plain.markers.enabled
        assert bare.mount.kind == "none" and not bare.markers.enabled and bare.object == plain.object
        assert marked.mount.kind == "none" and len(marked.markers.xy_mm) >= 3
        # The markers sit on the glass, inside its outline.
        body = marked.object.body()
        pts = np.array([[x, y, 0.0] for x, y in marked.markers.xy_mm])
        assert body.outline.contains(pts).all()
        # Variants leave the scene JSON of the plain scene as it was (no markers key when off).
        assert "markers" not in plain.to_dict() and "markers" in marked.to_dict()


def test_new_objects_are_what_the_issue_asks():
    wedge = builtin_scene("wedge1").object
    assert wedge.wedge_deg == 1.0 and wedge.thickness_mm == 20.0
    lens = builtin_scene("lens150").object
    assert lens.front_radius_mm == 150.0 and lens.back_radius_mm is None and lens.center_thickness_mm == 25.0
    men = builtin_scene("meniscus").object
    assert 0 < men.front_radius_mm < men.back_radius_mm


def test_with_options_mount_and_markers():
    scene = builtin_scene("plate30").with_options(mount="none", markers=True)
    assert scene.mount.kind == "none" and scene.markers.enabled
    assert not scene.with_options(markers=False).markers.enabled
    with pytest.raises(GlassgaugeError, match=r"MountSpec\.kind"):
        builtin_scene("plate30").with_options(mount="clamp")
