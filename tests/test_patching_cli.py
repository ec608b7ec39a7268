"""``glassgauge patch`` on small files."""

import argparse

import cv2
import numpy as np
import pytest
import tifffile

from glassgauge.cli import EXIT_BAD_INPUT, EXIT_OK, main
from glassgauge.cli.patch import CNN_FIT_SCALE, _cnn_params


def _depth():
    y, x = np.mgrid[0:40, 0:50]
    d = (700.0 + 0.5 * x + 0.25 * y).astype(np.float32)
    d[10:16, 20:28] = 0.0
    return d


def test_patch_tiff_round_trip(tmp_path, capsys):
    src = tmp_path / "depth.tiff"
    tifffile.imwrite(src, _depth())
    out = tmp_path / "filled.tiff"
    assert main(["patch", str(src), "--out", str(out), "--method", "biharmonic"]) == EXIT_OK
    filled = tifffile.imread(out)
    d = _depth()
    assert filled.dtype == np.float32
    np.testing.assert_array_equal(filled[d > 0], d[d > 0])
    y, x = np.mgrid[0:40, 0:50]
    np.testing.assert_allclose(filled[10:16, 20:28], (700.0 + 0.5 * x + 0.25 * y)[10:16, 20:28], atol=1e-2)
    np.testing.assert_array_equal(tifffile.imread(src), d)  # input untouched
    assert "48 of 2000" in capsys.readouterr().out


def test_patch_png_needs_scale_and_refuses_existing_out(tmp_path, capsys):
    src = tmp_path / "depth.png"
    cv2.imwrite(str(src), np.round(_depth()).astype(np.uint16))
    out = tmp_path / "filled.tiff"
    assert main(["patch", str(src), "--out", str(out)]) == EXIT_BAD_INPUT
    assert "--depth-scale-mm" in capsys.readouterr().err
    assert main(["patch", str(src), "--out", str(out), "--depth-scale-mm", "1"]) == EXIT_OK
    assert main(["patch", str(src), "--out", str(out), "--depth-scale-mm", "1"]) == EXIT_BAD_INPUT
    assert "--overwrite" in capsys.readouterr().err
    assert (
        main(
            [
                "patch",
                str(src),
                "--out",
                str(out),
                "--depth-scale-mm",
                "1",
                "--overwrite",
                "--method",
                "median",
            ]
        )
        == EXIT_OK
    )


@pytest.mark.parametrize(
    "extra",
    [
        ["--method", "joint_bilateral"],
        ["--method", "telea", "--steps", "5"],
        ["--method", "telea", "--fit-scale", "2"],
        ["--method", "cnn", "--fit-scale", "0"],
        ["--method", "cnn", "--time-budget-s", "0"],
        ["--method", "median", "--fp32"],
        ["--guide", "missing.tiff"],
    ],
)
def test_patch_bad_arguments(tmp_path, extra):
    src = tmp_path / "depth.tiff"
    tifffile.imwrite(src, _depth())
    assert main(["patch", str(src), "--out", str(tmp_path / "o.tiff"), *extra]) == EXIT_BAD_INPUT


def test_patch_refuses_to_overwrite_input(tmp_path):
    src = tmp_path / "depth.tiff"
    tifffile.imwrite(src, _depth())
    assert main(["patch", str(src), "--out", str(src), "--overwrite"]) == EXIT_BAD_INPUT
    assert main(["patch", str(tmp_path / "none.tiff"), "--out", str(tmp_path / "o.tiff")]) == EXIT_BAD_INPUT


def _cnn_args(**kw):
    base = {"seed": 0, "device": "cpu", "progress": False, "fit_scale": None, "fp32": False, "steps": None,
            "time_budget_s": 60.0}
    return argparse.Namespace(**{**base, **kw})


def test_cnn_defaults_choose_the_precision_and_share_the_time_budget():
    params = _cnn_params(_cnn_args())
    # bf16 only where the hardware has it (bf16_is_native), never forced: emulated bf16 is ~10 x slower.
    assert params.autocast_bf16 is None
    assert params.fit_scale == CNN_FIT_SCALE > 1
    # The fit gets what is left of the command's budget once torch is loaded.
    assert 1.0 <= params.time_budget_s < 60.0
    forced = _cnn_params(_cnn_args(fp32=True, fit_scale=1, steps=7))
    assert forced.autocast_bf16 is False and forced.fit_scale == 1 and forced.steps == 7
