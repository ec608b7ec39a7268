"""Capture-set format v1: in-memory validation, round trips, reader errors, atomic writes."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import tifffile
from hypothesis import given, settings
from hypothesis import strategies as st

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.capture import (
    FORMAT_VERSION,
    BoardPosition,
    CaptureSet,
    Condition,
    GroundTruth,
    Material,
    SensorInfo,
    depth_to_path_mm,
    read_capture,
    write_capture,
)
from glassgauge.capture import write as capture_write
from glassgauge.errors import CaptureFormatError, GlassgaugeError
from glassgauge.patterns import BoardPatternSpec

H, W = 6, 8
INTR = Intrinsics(W, H, 6.0, 6.5, 3.4, 2.6, (0.08, -0.25, 0.001, -0.002, 0.09))
# 4 patterns: gx00, gx00i, gy00, gy00i.
SPEC = BoardPatternSpec(bits_x=1, bits_y=1, phase_steps=0, white_black=False)


def make_condition(rng: np.random.Generator, frames: int, amplitude: bool = True) -> Condition:
    depth = rng.uniform(500.0, 900.0, (frames, H, W)).astype(np.float32)
    depth[0, 0, 0] = 0.0  # invalid as a sensor writes it
    depth[-1, 1, 2] = np.nan
    ir = rng.uniform(0.0, 65535.0, (SPEC.n_patterns, H, W)).astype(np.float32)
    amp = rng.uniform(0.0, 500.0, ir.shape).astype(np.float32) if amplitude else None
    return Condition(depth, ir, amp)


def make_ground_truth(rng: np.random.Generator, k: int = 2) -> GroundTruth:
    return GroundTruth(
        front_mm=rng.normal(size=(H, W, 3)),
        back_mm=rng.normal(size=(H, W, 3)),
        front_normal=rng.normal(size=(H, W, 3)),
        back_normal=rng.normal(size=(H, W, 3)),
        thickness_mm=np.where(rng.random((H, W)) > 0.2, rng.normal(30.0, 0.1, (H, W)), np.nan),
        board_points_mm=rng.normal(size=(k, H, W, 3)),
        path_mm=rng.normal(size=(k, H, W)),
        masks={"object": rng.random((H, W)) > 0.5, "mount": np.zeros((H, W), bool)},
        extra={"scene": {"name": "plate30", "tilt_deg": 5.0}, "n_true": 1.5098},
    )


def make_capture(seed: int = 0, *, gt: bool = True, amplitude: bool = True) -> CaptureSet:
    rng = np.random.default_rng(seed)
    positions = [
        BoardPosition("pos0", 0.0, make_condition(rng, 3, amplitude), make_condition(rng, 2, amplitude)),
        BoardPosition("pos1", 80.5, make_condition(rng, 1, amplitude), make_condition(rng, 3, amplitude)),
    ]
    return CaptureSet(
        sensor=SensorInfo(INTR, name="kinect_v2", emitter_baseline_mm=45.0, ir_saturation=65535.0),
        material=Material(1.5098, 1.5249),
        board=SPEC,
        positions=positions,
        ground_truth=make_ground_truth(rng) if gt else None,
        metadata={"operator": "test", "frames_per_s": 30},
    )


def imwrite(path: Path, arr: np.ndarray, **kwargs: object) -> None:
    """Write a TIFF as a user would, one grey page per leading index."""
    tifffile.imwrite(path, arr, photometric="minisblack", **kwargs)


def bits(a: np.ndarray) -> np.ndarray:
    """The raw bytes of an array, so NaN payloads and -0.0 compare exactly."""
    return np.ascontiguousarray(a).view(np.uint8)


def assert_same(a: CaptureSet, b: CaptureSet) -> None:
    assert a.sensor == b.sensor
    assert a.material == b.material
    assert a.board == b.board
    assert a.metadata == b.metadata
    assert [p.name for p in a.positions] == [p.name for p in b.positions]
    assert a.stage_mm == b.stage_mm
    for pa, pb in zip(a.positions, b.positions, strict=True):
        for name in ("reference", "object"):
            ca, cb = pa.conditions[name], pb.conditions[name]
            for attr in ("depth_mm", "ir", "amplitude"):
                xa, xb = getattr(ca, attr), getattr(cb, attr)
                if xa is None:
                    assert xb is None
                    continue
                assert xb.dtype == np.float32 and xb.shape == xa.shape
                assert np.array_equal(bits(xa), bits(xb))
    if a.ground_truth is None:
        assert b.ground_truth is None
        return
    ga, gb = a.ground_truth, b.ground_truth
    assert gb is not None
    for name, _ in GroundTruth.ARRAYS:
        xa, xb = getattr(ga, name), getattr(gb, name)
        assert xb.dtype == np.float64 and np.array_equal(bits(xa), bits(xb))
    assert ga.masks.keys() == gb.masks.keys()
    for key in ga.masks:
        assert gb.masks[key].dtype == np.bool_ and np.array_equal(ga.masks[key], gb.masks[key])
    assert ga.extra == gb.extra


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A capture written once; tests copy it before damaging it."""
    return write_capture(make_capture(), tmp_path_factory.mktemp("template") / "cap")


def drop_checksums(root: Path) -> Path:
    """Remove the optional checksums, as in a manifest a user wrote by hand."""
    data = load_manifest(root)
    del data["checksums"]
    save_manifest(root, data)
    return root


@pytest.fixture
def cap_dir(template: Path, tmp_path: Path) -> Path:
    """A copy of the template without checksums, so tests can edit its images."""
    return drop_checksums(Path(shutil.copytree(template, tmp_path / "cap")))


@pytest.fixture
def summed_dir(template: Path, tmp_path: Path) -> Path:
    """A copy of the template as written, checksums included."""
    return Path(shutil.copytree(template, tmp_path / "cap"))


def load_manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def save_manifest(root: Path, data: dict) -> None:
    (root / "manifest.json").write_text(json.dumps(data))


def read_error(root: Path) -> CaptureFormatError:
    with pytest.raises(CaptureFormatError) as info:
        read_capture(root)
    return info.value


# --------------------------------------------------------------------------- #
# Round trips
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("gt", [True, False])
@pytest.mark.parametrize("amplitude", [True, False])
def test_round_trip_is_bit_exact(tmp_path: Path, gt: bool, amplitude: bool) -> None:
    cap = make_capture(1, gt=gt, amplitude=amplitude)
    out = write_capture(cap, tmp_path / "c")
    assert out == tmp_path / "c"
    back = read_capture(out)
    assert_same(cap, back)
    # Writing what was read gives the same manifest: nothing is lost or added.
    write_capture(back, tmp_path / "d")
    assert load_manifest(tmp_path / "c") == load_manifest(tmp_path / "d")


def test_manifest_lists_board_order_and_format(template: Path) -> None:
    data = load_manifest(template)
    assert data["format"] == "glassgauge-capture"
    assert data["version"] == FORMAT_VERSION
    assert data["pattern_names"] == list(SPEC.pattern_names())
    assert data["positions"][0]["reference"]["depth"]["frames"] == 3
    assert data["sensor"]["intrinsics"]["width"] == W


def test_png16_depth_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    cap = make_capture(2, gt=False)
    scale = 0.25
    positions = []
    for pos in cap.positions:
        conds = []
        for cond in (pos.reference, pos.object):
            counts = rng.integers(0, 65536, cond.depth_mm.shape)
            counts[..., 0, 0] = 0  # invalid pixels are 0 counts
            conds.append(Condition((counts * scale).astype(np.float32), cond.ir, None))
        positions.append(BoardPosition(pos.name, pos.stage_mm, *conds))
    sensor = SensorInfo(INTR, name="azure_kinect", depth_scale_mm=scale, emitter_baseline_mm=0.0)
    cap16 = CaptureSet(sensor, cap.material, cap.board, positions)
    write_capture(cap16, tmp_path / "c", depth_format="png16")
    spec = load_manifest(tmp_path / "c")["positions"][1]["object"]["depth"]
    assert spec["format"] == "png16" and spec["files"][2] == "pos1/object/depth_0002.png"
    png = cv2.imread(str(tmp_path / "c" / spec["files"][0]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (H, W)
    assert_same(cap16, read_capture(tmp_path / "c"))


def test_png16_writer_refuses_lossy_depth(tmp_path: Path) -> None:
    cap = make_capture(3, gt=False)  # fractional mm and a NaN: not uint16 counts
    with pytest.raises(GlassgaugeError, match="png16"):
        write_capture(cap, tmp_path / "c", depth_format="png16")
    assert list(tmp_path.iterdir()) == []


def test_reader_scales_uint16_tiff_depth(cap_dir: Path) -> None:
    """An Azure Kinect stack as one uint16 TIFF: depth_mm = counts x depth_scale_mm."""
    data = load_manifest(cap_dir)
    data["sensor"]["depth_scale_mm"] = 0.5
    save_manifest(cap_dir, data)
    counts = np.arange(3 * H * W, dtype=np.uint16).reshape(3, H, W) * 7
    imwrite(cap_dir / "pos0/reference/depth.tiff", counts)
    depth = read_capture(cap_dir).positions[0].reference.depth_mm
    assert depth.dtype == np.float32
    np.testing.assert_array_equal(depth, counts.astype(np.float64) * 0.5)


def test_reader_accepts_png16_ir_and_single_page_tiff(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    ir = np.random.default_rng(4).integers(0, 65536, (SPEC.n_patterns, H, W)).astype(np.uint16)
    files = []
    for k, name in enumerate(SPEC.pattern_names()):
        cv2.imwrite(str(cap_dir / f"pos0/object/ir_{name}.png"), ir[k])
        files.append(f"pos0/object/ir_{name}.png")
    data["positions"][0]["object"]["ir"] = {"format": "png16", "files": files}
    # A one-frame stack may be an ordinary (H, W) page.
    one = np.full((H, W), 777.0, np.float32)
    imwrite(cap_dir / "pos1/reference/depth.tiff", one, metadata=None)
    save_manifest(cap_dir, data)
    cap = read_capture(cap_dir)
    np.testing.assert_array_equal(cap.positions[0].object.ir, ir.astype(np.float32))
    np.testing.assert_array_equal(cap.positions[1].reference.depth_mm, one[None])


# --------------------------------------------------------------------------- #
# Reader errors: each names the file and the field
# --------------------------------------------------------------------------- #


def test_missing_directory_and_manifest(tmp_path: Path, cap_dir: Path) -> None:
    err = read_error(tmp_path / "nothing")
    assert err.field == "path" and err.path == tmp_path / "nothing"
    (cap_dir / "manifest.json").unlink()
    err = read_error(cap_dir)
    assert err.path == cap_dir / "manifest.json" and err.field == "manifest"


@pytest.mark.parametrize(
    ("relpath", "field"),
    [
        ("pos0/reference/ir.tiff", "positions[0].reference.ir.file"),
        ("pos1/object/depth.tiff", "positions[1].object.depth.file"),
        ("pos0/object/amplitude.tiff", "positions[0].object.amplitude.file"),
        ("ground_truth/thickness_mm.tiff", "ground_truth.thickness_mm"),
        ("ground_truth/masks/object.png", "ground_truth.masks.object"),
    ],
)
def test_missing_file(cap_dir: Path, relpath: str, field: str) -> None:
    (cap_dir / relpath).unlink()
    err = read_error(cap_dir)
    assert err.path == cap_dir / relpath
    assert err.field == field
    assert "missing" in err.expected
    assert str(cap_dir / relpath) in str(err)


@pytest.mark.parametrize(
    ("array", "expected"),
    [
        (np.zeros((3, H + 1, W), np.float32), "shape"),
        (np.zeros((3, H, W, 2), np.float32), "shape"),
        (np.zeros((3, H, W), np.float64), "dtype"),
        (np.zeros((3, H, W), np.int32), "dtype"),
    ],
)
def test_wrong_shape_or_dtype(cap_dir: Path, array: np.ndarray, expected: str) -> None:
    path = cap_dir / "pos0/reference/depth.tiff"
    imwrite(path, array)
    err = read_error(cap_dir)
    assert err.path == path and err.field == "positions[0].reference.depth"
    assert expected in err.expected


def test_frame_count_mismatch_with_manifest(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    data["positions"][0]["reference"]["depth"]["frames"] = 4  # the file holds 3
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.path == cap_dir / "pos0/reference/depth.tiff"
    assert "(4, 6, 8)" in err.expected and "(3, 6, 8)" in err.expected


def test_image_size_mismatch_with_intrinsics(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    data["sensor"]["intrinsics"]["width"] = W + 2
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == "positions[0].reference.depth" and str(W + 2) in err.expected


def test_ir_count_mismatch_with_board(cap_dir: Path) -> None:
    imwrite(cap_dir / "pos1/object/ir.tiff", np.zeros((3, H, W), np.float32))
    err = read_error(cap_dir)
    assert err.path == cap_dir / "pos1/object/ir.tiff" and err.field == "positions[1].object.ir"


@pytest.mark.parametrize("version", [3, 0, "1", 1.0, True, None])
def test_unknown_version(cap_dir: Path, version: object) -> None:
    data = load_manifest(cap_dir)
    if version is None:
        del data["version"]
    else:
        data["version"] = version
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == "version" and err.path == cap_dir / "manifest.json"


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("fx", 0.0, "sensor.intrinsics.fx"),
        ("fy", -365.5, "sensor.intrinsics.fy"),
        ("fx", "365", "sensor.intrinsics.fx"),
        ("cx", None, "sensor.intrinsics.cx"),
        ("width", 0, "sensor.intrinsics.width"),
        ("height", 6.5, "sensor.intrinsics.height"),
        ("k1", 10**400, "sensor.intrinsics.k1"),
    ],
)
def test_bad_intrinsics(cap_dir: Path, key: str, value: object, field: str) -> None:
    data = load_manifest(cap_dir)
    data["sensor"]["intrinsics"][key] = value
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == field


@pytest.mark.parametrize(
    ("literal", "field", "expected"),
    [
        # NaN and Infinity are not JSON, though Python's json module would accept them.
        ("NaN", "manifest", "without NaN/Infinity"),
        ("-Infinity", "manifest", "without NaN/Infinity"),
        # 1e999 is valid JSON that parses to inf.
        ("1e999", "sensor.intrinsics.fx", "finite positive focal length"),
    ],
)
def test_nan_intrinsics(cap_dir: Path, literal: str, field: str, expected: str) -> None:
    text = (cap_dir / "manifest.json").read_text()
    text = text.replace('"fx": 6.0', f'"fx": {literal}', 1)
    assert literal in text
    (cap_dir / "manifest.json").write_text(text)
    err = read_error(cap_dir)
    assert err.field == field and expected in err.expected


def test_in_memory_intrinsics_reject_nan() -> None:
    with pytest.raises(GlassgaugeError, match="fx"):
        Intrinsics(W, H, float("nan"), 6.0, 3.0, 2.0)


def test_fewer_than_two_positions(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    data["positions"] = data["positions"][:1]
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == "positions" and "at least 2" in err.expected
    cap = make_capture(gt=False)
    with pytest.raises(GlassgaugeError, match="at least 2"):
        CaptureSet(cap.sensor, cap.material, cap.board, cap.positions[:1])


@pytest.mark.parametrize(("key", "value"), [("n", 1.0), ("n", 0.5), ("n_group", 1.0), ("n", -1.5), ("n_group", "1.5")])
def test_refractive_index_not_above_one(cap_dir: Path, key: str, value: object) -> None:
    data = load_manifest(cap_dir)
    data["material"][key] = value
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == f"material.{key}" and "> 1" in err.expected
    with pytest.raises(GlassgaugeError, match="> 1"):
        Material(**{key: value})  # type: ignore[arg-type]


def test_material_is_optional(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    del data["material"]
    save_manifest(cap_dir, data)
    assert read_capture(cap_dir).material == Material(None, None)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.__setitem__("format", "other"), "format"),
        (lambda d: d.__setitem__("extra_field", 1), "extra_field"),
        (lambda d: d["sensor"].pop("depth_convention"), "sensor.depth_convention"),
        (lambda d: d["sensor"].__setitem__("depth_convention", "range"), "sensor.depth_convention"),
        (lambda d: d["sensor"].__setitem__("depth_unit", "m"), "sensor.depth_unit"),
        (lambda d: d["sensor"].__setitem__("depth_scale_mm", 0), "sensor.depth_scale_mm"),
        (
            lambda d: d["sensor"].__setitem__("baseline_corrected", "yes"),
            "sensor.baseline_corrected",
        ),
        (lambda d: d["sensor"].__setitem__("valid_range_mm", [4500, 500]), "sensor.valid_range_mm"),
        (lambda d: d["board"].__setitem__("inverse", 1), "board.inverse"),
        (lambda d: d["board"].__setitem__("bits_x", 0), "board"),
        (lambda d: d["board"].__setitem__("phase_steps", 10**9), "board.phase_steps"),
        (
            lambda d: d.__setitem__("pattern_names", ["gx00", "gy00", "gx00i", "gy00i"]),
            "pattern_names",
        ),
        (lambda d: d["positions"][1].__setitem__("name", "pos0"), "positions[1].name"),
        (lambda d: d["positions"][1].__setitem__("name", "../x"), "positions[1].name"),
        (lambda d: d["positions"][0].__setitem__("stage_mm", "12"), "positions[0].stage_mm"),
        (lambda d: d["positions"][0].pop("object"), "positions[0].object"),
        (
            lambda d: d["positions"][0]["object"]["depth"].__setitem__("frames", 0),
            "positions[0].object.depth.frames",
        ),
        (
            lambda d: d["positions"][0]["object"]["ir"].__setitem__("format", "jpeg"),
            "positions[0].object.ir.format",
        ),
        (
            lambda d: d["positions"][0]["object"]["ir"].__setitem__("file", "../../etc/passwd"),
            "positions[0].object.ir.file",
        ),
        (
            lambda d: d["positions"][0]["object"]["ir"].__setitem__("file", "/etc/passwd"),
            "positions[0].object.ir.file",
        ),
        (lambda d: d["ground_truth"].__setitem__("extra", [1]), "ground_truth.extra"),
        (
            lambda d: d["ground_truth"]["masks"].__setitem__("a/b", "x.png"),
            "ground_truth.masks.a/b",
        ),
        (lambda d: d.__setitem__("metadata", "text"), "metadata"),
    ],
)
def test_bad_manifest_fields(cap_dir: Path, mutate, field: str) -> None:
    data = load_manifest(cap_dir)
    mutate(data)
    save_manifest(cap_dir, data)
    err = read_error(cap_dir)
    assert err.field == field, err
    assert err.path == cap_dir / "manifest.json"


@pytest.mark.parametrize("payload", [b"", b"{", b"[1, 2]", b"\xff\xfe{}", b"[" * 100000])
def test_unreadable_manifest(cap_dir: Path, payload: bytes) -> None:
    (cap_dir / "manifest.json").write_bytes(payload)
    assert read_error(cap_dir).field == "manifest"


def test_non_finite_ir_is_rejected(cap_dir: Path) -> None:
    path = cap_dir / "pos1/reference/ir.tiff"
    ir = tifffile.imread(path)
    ir[2, 3, 4] = np.nan
    imwrite(path, ir)
    err = read_error(cap_dir)
    assert err.path == path and err.field == "positions[1].reference.ir"


def test_checksums_detect_changed_files(summed_dir: Path) -> None:
    data = load_manifest(summed_dir)
    files = sorted(str(p.relative_to(summed_dir)) for p in summed_dir.rglob("*") if p.is_file())
    assert sorted(data["checksums"]) == [f for f in files if f != "manifest.json"]
    path = summed_dir / "pos1/object/depth.tiff"
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0x01  # one bit of the last pixel: still a valid TIFF, so only the checksum sees it
    path.write_bytes(bytes(raw))
    err = read_error(summed_dir)
    assert err.path == path and err.field == "positions[1].object.depth.file"
    assert "checksum" in err.expected
    read_capture(drop_checksums(summed_dir))  # without checksums the change goes unnoticed


@pytest.mark.parametrize("value", ["crc32:XYZ", "md5:0123", 1234, None])
def test_malformed_checksum_entry(summed_dir: Path, value: object) -> None:
    data = load_manifest(summed_dir)
    data["checksums"]["pos0/reference/ir.tiff"] = value
    save_manifest(summed_dir, data)
    assert read_error(summed_dir).field == "checksums.pos0/reference/ir.tiff"


def test_truncated_and_garbage_images(cap_dir: Path) -> None:
    path = cap_dir / "pos0/object/depth.tiff"
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    assert read_error(cap_dir).path == path
    path.write_bytes(raw)
    mask = cap_dir / "ground_truth/masks/object.png"
    mask.write_bytes(b"not a png at all, just text" * 4)
    assert read_error(cap_dir).path == mask


def test_mask_values_and_ground_truth_shape(cap_dir: Path) -> None:
    mask = cap_dir / "ground_truth/masks/object.png"
    cv2.imwrite(str(mask), np.full((H, W), 7, np.uint8))
    assert "0 (false) and 255 (true)" in read_error(cap_dir).expected
    cv2.imwrite(str(mask), np.zeros((H, W), np.uint8))
    imwrite(cap_dir / "ground_truth/path_mm.tiff", np.zeros((3, H, W)))
    err = read_error(cap_dir)
    assert err.field == "ground_truth.path_mm" and "(2, 6, 8)" in err.expected


# --------------------------------------------------------------------------- #
# Writer
# --------------------------------------------------------------------------- #


def test_writer_refuses_existing_path(tmp_path: Path) -> None:
    cap = make_capture(gt=False)
    write_capture(cap, tmp_path / "c")
    with pytest.raises(CaptureFormatError, match="overwrite=True"):
        write_capture(cap, tmp_path / "c")
    (tmp_path / "file.txt").write_text("keep me")
    (tmp_path / "dir").mkdir()
    for other in (tmp_path / "file.txt", tmp_path / "dir"):
        with pytest.raises(CaptureFormatError, match="refusing"):
            write_capture(cap, other, overwrite=True)
    assert (tmp_path / "file.txt").read_text() == "keep me"


def test_overwrite_replaces_and_leaves_no_temporaries(tmp_path: Path) -> None:
    write_capture(make_capture(5), tmp_path / "c")
    (tmp_path / "c" / "stray.txt").write_text("from the old capture")
    new = make_capture(6, gt=False)
    write_capture(new, tmp_path / "c", overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["c"]
    assert not (tmp_path / "c" / "stray.txt").exists()
    assert_same(new, read_capture(tmp_path / "c"))


def test_failed_write_keeps_old_capture(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = make_capture(7)
    write_capture(old, tmp_path / "c")
    calls = {"n": 0}
    real = capture_write._write_bytes

    def flaky(path: Path, payload: bytes) -> None:
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError("disk full")
        real(path, payload)

    monkeypatch.setattr(capture_write, "_write_bytes", flaky)
    with pytest.raises(CaptureFormatError, match="disk full") as info:
        write_capture(make_capture(8), tmp_path / "c", overwrite=True)
    assert info.value.path == tmp_path / "c"
    calls["n"] = 0
    with pytest.raises(CaptureFormatError, match="disk full"):
        write_capture(make_capture(8), tmp_path / "new")
    assert [p.name for p in tmp_path.iterdir()] == ["c"]
    assert_same(old, read_capture(tmp_path / "c"))


def test_writer_validates_before_writing(tmp_path: Path) -> None:
    cap = make_capture(gt=False)
    cap.positions[1].object.ir[0, 0, 0] = np.inf  # arrays stay mutable; validate() re-checks
    with pytest.raises(GlassgaugeError, match=r"positions\[1\]\.object\.ir"):
        write_capture(cap, tmp_path / "c")
    cap = make_capture()
    cap.metadata["bad"] = float("nan")
    with pytest.raises(GlassgaugeError, match="metadata"):
        write_capture(cap, tmp_path / "c")
    with pytest.raises(GlassgaugeError, match="depth_format"):
        write_capture(make_capture(gt=False), tmp_path / "c", depth_format="exr")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- #
# In-memory dataclasses
# --------------------------------------------------------------------------- #


def test_dataclass_validation() -> None:
    rng = np.random.default_rng(9)
    good = make_condition(rng, 2)
    with pytest.raises(GlassgaugeError, match="depth_convention"):
        SensorInfo(INTR, depth_convention="range")  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="intrinsics"):
        SensorInfo(INTR.to_dict())  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="ir"):
        Condition(good.depth_mm, good.ir[:, :-1])
    with pytest.raises(GlassgaugeError, match="amplitude"):
        Condition(good.depth_mm, good.ir, good.ir[:2])
    with pytest.raises(GlassgaugeError, match="depth_mm"):
        Condition(good.depth_mm[0], good.ir)
    with pytest.raises(GlassgaugeError, match="depth_mm"):
        Condition(good.depth_mm > 0, good.ir)
    with pytest.raises(GlassgaugeError, match="name"):
        BoardPosition("ground_truth", None, good, good)
    with pytest.raises(GlassgaugeError, match="stage_mm"):
        BoardPosition("p", float("nan"), good, good)
    cap = make_capture(gt=False)
    with pytest.raises(GlassgaugeError, match="unique"):
        CaptureSet(cap.sensor, cap.material, cap.board, [cap.positions[0], cap.positions[0]])
    other_board = BoardPatternSpec(bits_x=2, bits_y=1, phase_steps=0, white_black=False)
    with pytest.raises(GlassgaugeError, match="IR images"):
        CaptureSet(cap.sensor, cap.material, other_board, cap.positions)
    with pytest.raises(GlassgaugeError, match="board_points_mm"):
        CaptureSet(cap.sensor, cap.material, cap.board, cap.positions, make_ground_truth(rng, k=3))
    with pytest.raises(GlassgaugeError, match="metadata"):
        CaptureSet(cap.sensor, cap.material, cap.board, cap.positions, metadata={"x": float("nan")})
    with pytest.raises(GlassgaugeError, match="masks"):
        GroundTruth(
            *[getattr(make_ground_truth(rng), n) for n, _ in GroundTruth.ARRAYS],
            masks={"m": np.zeros((H, W), np.uint8)},
        )


def test_accessors_and_dtype_coercion() -> None:
    cap = make_capture(gt=False)
    assert cap.shape == (H, W) and cap.n_positions == 2
    assert cap.pattern_names == SPEC.pattern_names()
    assert cap.position("pos1") is cap.positions[1]
    with pytest.raises(GlassgaugeError, match="pos0"):
        cap.position("nope")
    cond = cap.positions[0].reference
    assert cond.n_frames == 3 and cond.n_patterns == 4 and cond.shape == (H, W)
    valid = cond.valid_depth()
    assert not valid[0, 0, 0] and not valid[-1, 1, 2] and valid.sum() == valid.size - 2
    assert np.isnan(cond.depth_nan()[0, 0, 0]) and cond.depth_nan().dtype == np.float32
    np.testing.assert_array_equal(cond.ir_image(SPEC, "gy00"), cond.ir[2])
    ints = Condition(np.full((1, H, W), 600, np.uint16), np.ones((4, H, W), np.float64))
    assert ints.depth_mm.dtype == np.float32 and ints.ir.dtype == np.float32
    assert Material(n=1.5).group_index == 1.5 and Material(n_group=1.52).phase_index == 1.52
    assert Material(1.5098, 1.5249).group_index == 1.5249


# --------------------------------------------------------------------------- #
# Depth conventions (physics.md section 2)
# --------------------------------------------------------------------------- #


def test_depth_to_path_z_and_path_conventions() -> None:
    rays = pixel_rays(INTR)
    range_mm = np.linspace(600.0, 1200.0, H * W).reshape(H, W)
    z = (range_mm * rays[..., 2]).astype(np.float64)
    z[0, 0] = 0.0
    z[1, 1] = np.nan
    d = depth_to_path_mm(z, SensorInfo(INTR, depth_convention="z"))
    assert np.isnan(d[0, 0]) and np.isnan(d[1, 1])
    ok = np.isfinite(z) & (z > 0)
    np.testing.assert_allclose(d[ok], range_mm[ok], rtol=1e-14)
    same = depth_to_path_mm(range_mm[None], SensorInfo(INTR, depth_convention="path"))
    np.testing.assert_array_equal(same[0], range_mm)
    with pytest.raises(GlassgaugeError, match="depth_mm"):
        depth_to_path_mm(np.ones((H, W + 1)), SensorInfo(INTR))


def test_depth_to_path_removes_uncorrected_emitter_baseline() -> None:
    """The sensor measures d = (|P - E| + |P|) / 2 with the emitter at E = (b, 0, 0)."""
    b = 45.0
    rays = pixel_rays(INTR)
    rho = np.linspace(700.0, 1500.0, H * W).reshape(H, W)
    points = rho[..., None] * rays
    d = 0.5 * (np.linalg.norm(points - np.array([b, 0.0, 0.0]), axis=-1) + rho)
    sensor = SensorInfo(INTR, depth_convention="path", emitter_baseline_mm=b, baseline_corrected=False)
    np.testing.assert_allclose(depth_to_path_mm(d, sensor), rho, rtol=1e-12)
    z_sensor = SensorInfo(INTR, depth_convention="z", emitter_baseline_mm=b, baseline_corrected=False)
    np.testing.assert_allclose(depth_to_path_mm(d * rays[..., 2], z_sensor), rho, rtol=1e-12)
    # A corrected sensor's depth is taken as it is.
    done = SensorInfo(INTR, depth_convention="path", emitter_baseline_mm=b, baseline_corrected=True)
    np.testing.assert_array_equal(depth_to_path_mm(rho, done), rho)


# --------------------------------------------------------------------------- #
# Property-based: damaged captures give CaptureFormatError and nothing else
# --------------------------------------------------------------------------- #

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats(allow_nan=False) | st.text(max_size=12),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=8,
)


def json_paths(node: object, prefix: tuple = ()) -> list[tuple]:
    paths = [prefix]
    if isinstance(node, dict):
        for key, value in node.items():
            paths += json_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            paths += json_paths(value, (*prefix, i))
    return paths


def read_or_format_error(root: Path) -> None:
    try:
        cap = read_capture(root)
    except CaptureFormatError:
        return
    assert isinstance(cap, CaptureSet)
    cap.validate()


@pytest.fixture(scope="module")
def scratch(template: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One copy of the template that the property tests damage and restore per example."""
    return Path(shutil.copytree(template, tmp_path_factory.mktemp("scratch") / "cap"))


@contextmanager
def restored(*paths: Path) -> Iterator[None]:
    """Put the files back as they were, whatever the example did to them."""
    saved = {p: p.read_bytes() for p in paths}
    try:
        yield
    finally:
        for p, raw in saved.items():
            p.write_bytes(raw)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_corrupted_manifest_gives_only_format_errors(scratch: Path, data: st.DataObject) -> None:
    manifest: object = load_manifest(scratch)
    paths = json_paths(manifest)
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        path = data.draw(st.sampled_from(paths), label="path")
        op = data.draw(st.sampled_from(["replace", "delete", "add"]), label="op")
        parent: Any = manifest
        try:
            for key in path[:-1]:
                parent = parent[key]
            if not path:
                manifest = data.draw(json_values, label="root")
            elif op == "delete":
                del parent[path[-1]]
            elif op == "add" and isinstance(parent, dict):
                parent[data.draw(st.text(max_size=8), label="key")] = data.draw(json_values)
            else:
                parent[path[-1]] = data.draw(json_values, label="value")
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed this path
    with restored(scratch / "manifest.json"):
        (scratch / "manifest.json").write_text(json.dumps(manifest))
        read_or_format_error(scratch)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_corrupted_files_give_only_format_errors(scratch: Path, data: st.DataObject) -> None:
    files = sorted(str(p.relative_to(scratch)) for p in scratch.rglob("*") if p.is_file())
    rel = data.draw(st.sampled_from(files), label="file")
    target = scratch / rel
    with restored(scratch / "manifest.json", target):
        if data.draw(st.booleans(), label="drop checksums"):
            drop_checksums(scratch)  # so damage reaches the image parsers
        raw = target.read_bytes()
        op = data.draw(st.sampled_from(["flip", "truncate", "garbage", "delete", "swap"]), label="op")
        if op == "flip":
            buf = bytearray(raw)
            # Bias towards the header, where damage changes shapes and offsets.
            limit = data.draw(st.sampled_from([min(len(buf), 512), len(buf)]))
            for pos in data.draw(st.lists(st.integers(0, limit - 1), min_size=1, max_size=8)):
                buf[pos] ^= data.draw(st.integers(1, 255))
            target.write_bytes(bytes(buf))
        elif op == "truncate":
            target.write_bytes(raw[: data.draw(st.integers(0, max(len(raw) - 1, 0)))])
        elif op == "garbage":
            target.write_bytes(data.draw(st.binary(max_size=600)))
        elif op == "delete":
            target.unlink()
        else:
            other = scratch / data.draw(st.sampled_from(files), label="other")
            target.write_bytes(other.read_bytes())
        read_or_format_error(scratch)


def key_tree(node: object) -> object:
    """The manifest's structure without its values (list lengths kept for positions)."""
    if isinstance(node, dict):
        free = ("checksums", "masks", "metadata", "extra", "amplitude")  # contents vary by capture
        return {k: key_tree(v) for k, v in node.items() if k not in free}
    if isinstance(node, list) and node and isinstance(node[0], dict):
        return [key_tree(v) for v in node]
    return type(node).__name__


def test_documented_example_matches_the_writer(template: Path) -> None:
    doc = Path(__file__).parents[1] / "docs" / "capture-format.md"
    text = doc.read_text()
    block = text.split("## 9. Complete example manifest", 1)[1].split("```json", 1)[1].split("```")[0]
    example = json.loads(block)
    written = load_manifest(template)
    assert key_tree(example) == key_tree(written)
    assert example["pattern_names"] == list(BoardPatternSpec().pattern_names())
    assert set(example["checksums"]) == {
        v["file"] for p in example["positions"] for c in ("reference", "object") for v in (p[c]["depth"], p[c]["ir"])
    } | set(example["ground_truth"]["masks"].values()) | {example["ground_truth"][n] for n, _ in GroundTruth.ARRAYS}


def test_checksum_verification_can_be_skipped(summed_dir: Path) -> None:
    path = summed_dir / "pos0/reference/ir.tiff"
    raw = bytearray(path.read_bytes())
    raw[-2] ^= 0x10
    path.write_bytes(bytes(raw))
    assert "checksum" in read_error(summed_dir).expected
    read_capture(summed_dir, verify_checksums=False)


def test_ir_saturation_is_optional_and_checked(cap_dir: Path) -> None:
    data = load_manifest(cap_dir)
    assert data["sensor"]["ir_saturation"] == 65535.0
    del data["sensor"]["ir_saturation"]
    save_manifest(cap_dir, data)
    assert read_capture(cap_dir).sensor.ir_saturation is None
    data["sensor"]["ir_saturation"] = 0.0
    save_manifest(cap_dir, data)
    with pytest.raises(CaptureFormatError, match="ir_saturation"):
        read_capture(cap_dir)


def test_sensor_and_material_round_trip_through_their_dicts() -> None:
    sensor = SensorInfo(INTR, name="azure_kinect", depth_convention="path", depth_scale_mm=1.0,
                        baseline_corrected=False, valid_range_mm=(250, 5460), wavelength_nm=850, ir_saturation=1.0)
    again = SensorInfo.from_dict(json.loads(json.dumps(sensor.to_dict())), INTR)
    assert again == sensor and again.valid_range_mm == (250.0, 5460.0)
    for material in (Material(1.5098, 1.5249, "n-bk7"), Material(n_group=1.5), Material()):
        assert Material.from_dict(json.loads(json.dumps(material.to_dict()))) == material
    assert Material.from_dict({"n": 1.49}).group_index == 1.49


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("depth_convention", "range", "expected one of 'z', 'path', got 'range'"),
        ("depth_scale_mm", 0, "expected a finite positive number, got 0"),
        ("emitter_baseline_mm", None, "expected a finite number of mm, got None"),
        ("baseline_corrected", 1, "expected true or false, got 1"),
        ("valid_range_mm", [500.0], "expected [min, max] with 0 <= min < max (mm), got [500.0]"),
        ("valid_range_mm", [4500.0, 500.0], "expected [min, max] with 0 <= min < max (mm), got [4500.0, 500.0]"),
        ("wavelength_nm", 10_000, "expected an emitter wavelength in 300-2000 nm or null, got 10000"),
        ("ir_saturation", -1.0, "expected a finite positive IR level or null, got -1.0"),
        ("name", "", "expected a non-empty string, got ''"),
    ],
)
def test_sensor_from_dict_names_the_field(field: str, value: object, expected: str) -> None:
    data = {**SensorInfo(INTR).to_dict(), field: value}
    with pytest.raises(GlassgaugeError) as info:
        SensorInfo.from_dict(data, INTR)
    assert str(info.value) == f"sensor.{field}: {expected}"


def test_reader_budget_must_be_a_positive_number(cap_dir: Path) -> None:
    for bad in (0, -5, "80M", True):
        with pytest.raises(GlassgaugeError, match="max_pixels: expected a finite positive number"):
            read_capture(cap_dir, max_pixels=bad)  # type: ignore[arg-type]
