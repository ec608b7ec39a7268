import json
import re

import numpy as np
import pytest

from glassgauge.cli import main
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import (
    OUTSIDE_VALUE,
    BoardPatternSpec,
    board_reflectance,
    gray_to_binary,
    parse_pattern_name,
    render_pattern,
)
from glassgauge.patterns.files import print_pitch_mm, write_pattern_files

SPEC = BoardPatternSpec(width_mm=64.0, height_mm=48.0, bits_x=4, bits_y=3, phase_steps=4)


def test_gray_stripes_encode_the_stripe_index():
    w = SPEC.stripe_width_x_mm
    x = (np.arange(2**SPEC.bits_x) + 0.5) * w
    code = np.zeros(x.shape, np.int64)
    for b in range(SPEC.bits_x):
        bit = board_reflectance(SPEC, f"gx{b:02d}", x, 10.0)
        assert set(np.unique(bit)) <= {0.0, 1.0}
        code |= bit.astype(np.int64) << (SPEC.bits_x - 1 - b)
    assert np.array_equal(gray_to_binary(code), np.arange(2**SPEC.bits_x))


def test_edges_inverse_white_black_and_outside():
    w = SPEC.stripe_width_y_mm
    # The least significant bit flips at y = w (stripes are half-open [k w, (k+1) w)).
    lsb = f"gy{SPEC.bits_y - 1:02d}"
    assert board_reflectance(SPEC, lsb, 3.0, w - 1e-9) == 0.0
    assert board_reflectance(SPEC, lsb, 3.0, w) == 1.0
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, SPEC.width_mm, 500), rng.uniform(0, SPEC.height_mm, 500)
    for name in SPEC.pattern_names():
        if name.startswith("g") and not name.endswith("i"):
            total = board_reflectance(SPEC, name, x, y) + board_reflectance(SPEC, name + "i", x, y)
            assert np.all(total == 1.0)
    assert np.all(board_reflectance(SPEC, "white", x, y) == 1.0)
    assert np.all(board_reflectance(SPEC, "black", x, y) == 0.0)
    outside = board_reflectance(SPEC, "gx00", np.array([-0.1, SPEC.width_mm, 5.0]), np.array([5.0, 5.0, -1]))
    assert np.all(outside == OUTSIDE_VALUE)
    assert np.isnan(board_reflectance(SPEC, "px0", np.nan, 1.0))


def test_fringe_formula():
    x = np.linspace(0, SPEC.width_mm, 101, endpoint=False)
    period = SPEC.phase_period_x_mm
    for k in range(SPEC.phase_steps):
        got = board_reflectance(SPEC, f"px{k}", x, 1.0)
        expected = 0.5 + 0.5 * np.cos(2 * np.pi * x / period - 2 * np.pi * k / SPEC.phase_steps)
        np.testing.assert_allclose(got, expected, atol=1e-12)
    # The y fringes depend on y only.
    assert np.ptp(board_reflectance(SPEC, "py1", x, 7.0)) == 0.0


def test_broadcasting_and_names():
    out = board_reflectance(SPEC, "gx01", np.zeros((3, 1)), np.zeros((1, 4)))
    assert out.shape == (3, 4)
    assert parse_pattern_name(SPEC, "gy02i").inverse
    for bad in ("gx09", "px4", "grey", "gx1"):
        with pytest.raises(GlassgaugeError, match="pattern name"):
            board_reflectance(SPEC, bad, 0.0, 0.0)


def test_render_pattern_is_exact_when_the_pitch_divides_the_stripe():
    pitch = SPEC.stripe_width_x_mm / 4
    img = render_pattern(SPEC, "gx03", pitch)
    assert img.dtype == np.float32 and img.shape == (round(48 / pitch), round(64 / pitch))
    # LSB Gray stripes: one stripe wide first, then two stripes wide.
    row = img[0]
    edges = np.flatnonzero(np.diff(row)) + 1
    assert edges[:3].tolist() == [4, 12, 20]
    with pytest.raises(GlassgaugeError, match="pitch"):
        render_pattern(SPEC, "gx03", -1.0)
    assert render_pattern(SPEC, "white", (2.0, 4.0)).shape == (12, 32)


def test_write_pattern_files(tmp_path):
    out = tmp_path / "board"
    files = write_pattern_files(SPEC, out, dpi=25.4)
    names = SPEC.pattern_names()
    assert len(files) == len(names) + 2
    meta = json.loads((out / "patterns.json").read_text())
    assert meta["pattern_names"] == list(names)
    assert BoardPatternSpec.from_dict(meta["board"]) == SPEC
    pdf = (out / "board.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    # Physical size: the page is the patterned area plus 15 mm margins and a 30 mm footer, in points.
    boxes = re.findall(rb"/MediaBox \[ 0 0 ([\d.]+) ([\d.]+) \]", pdf)
    assert len(boxes) == len(names)
    w_pt, h_pt = (float(v) for v in boxes[0])
    assert w_pt == pytest.approx((64 + 30) / 25.4 * 72) and h_pt == pytest.approx((48 + 60) / 25.4 * 72)
    import cv2

    img = cv2.imread(str(out / "display" / "02_gx00.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (48, 64) and set(np.unique(img)) == {0, 255}
    with pytest.raises(GlassgaugeError, match="exists"):
        write_pattern_files(SPEC, out)
    write_pattern_files(SPEC, out, print_format="svg", overwrite=True)
    assert len(list((out / "svg").glob("*.svg"))) == len(names)
    px, _py = print_pitch_mm(SPEC)
    assert SPEC.stripe_width_x_mm / px == round(SPEC.stripe_width_x_mm / px) and px <= 0.5


def test_cli_patterns(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = [
        "patterns",
        "--out",
        str(out),
        "--board-width-mm",
        "32",
        "--board-height-mm",
        "16",
        "--bits",
        "3",
        "--phase-steps",
        "0",
        "--dpi",
        "25.4",
    ]
    assert main(argv) == 0
    assert "14 patterns" in capsys.readouterr().out
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err
    assert main([*argv, "--overwrite", "--format", "svg"]) == 0
    assert (
        main(
            [
                "patterns",
                "--out",
                str(tmp_path / "x"),
                "--board-width-mm",
                "-1",
                "--board-height-mm",
                "10",
            ]
        )
        == 2
    )
