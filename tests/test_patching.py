"""Hole detection, the classical fillers and the patch_depth registry."""

import numpy as np
import pytest

from glassgauge.errors import GlassgaugeError
from glassgauge.patching import METHODS, DipParams, detect_holes, fill, patch_depth
from glassgauge.patching.classical import normalize_guide
from glassgauge.patching.holes import depth_sentinels

CLASSICAL = [m for m in METHODS if not m.startswith("cnn")]
# Fillers whose estimate is a convex combination of known depths (no overshoot).
CONVEX = ["median", "gaussian", "bilateral", "joint_bilateral", "fgs"]

H, W = 64, 80


def _grid():
    return np.mgrid[0:H, 0:W].astype(np.float64)


def _plane(slope_x=0.3, slope_y=0.2, z0=700.0):
    y, x = _grid()
    return (z0 + slope_x * x + slope_y * y).astype(np.float32)


def _round_hole(cy=30, cx=40, r=8):
    y, x = _grid()
    return (y - cy) ** 2 + (x - cx) ** 2 < r**2


def _guide():
    _, x = _grid()
    return (1000.0 + 5.0 * x).astype(np.float32)


# ---------------------------------------------------------------- detect_holes


def test_detect_holes_flags_invalid_values_and_range():
    d = np.full((4, 5), 800.0, np.float32)
    d[0, 0], d[0, 1], d[0, 2], d[0, 3] = 0.0, np.nan, np.inf, -5.0
    d[1, 0], d[1, 1] = 400.0, 5000.0
    holes = detect_holes(d)
    expected = np.zeros_like(holes)
    expected[0, :4] = True
    expected[1, :2] = True
    np.testing.assert_array_equal(holes, expected)
    assert not detect_holes(d, range_mm=None)[1, :2].any()


def test_detect_holes_uses_sensor_validity():
    d = np.full((4, 5), 800.0, np.float32)
    valid = np.ones((4, 5), bool)
    valid[2, 3] = False
    holes = detect_holes(d, valid=valid)
    assert holes.sum() == 1 and holes[2, 3]


def test_detect_holes_flying_pixel_and_dilation():
    d = _plane()
    d[20, 30] += 120.0  # a flying pixel between foreground and background
    assert not detect_holes(_plane(), flying_threshold_mm=30.0).any()
    holes = detect_holes(d, flying_threshold_mm=30.0)
    assert holes.sum() == 1 and holes[20, 30]
    grown = detect_holes(d, flying_threshold_mm=30.0, dilate_px=2)
    assert grown.sum() == 25 and grown[18:23, 28:33].all()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"valid": np.ones((3, 3), bool)},
        {"valid": np.ones((H, W), np.uint8)},
        {"range_mm": (900.0, 500.0)},
        {"flying_threshold_mm": -1.0},
        {"dilate_px": -1},
    ],
)
def test_detect_holes_rejects_bad_parameters(kwargs):
    with pytest.raises(GlassgaugeError):
        detect_holes(_plane(), **kwargs)


def test_detect_holes_rejects_non_image():
    with pytest.raises(GlassgaugeError, match="depth_mm"):
        detect_holes(np.zeros((2, 3, 4)))


# ---------------------------------------------------------------- fillers


@pytest.mark.parametrize("method", CLASSICAL)
def test_no_holes_comes_back_unchanged(method):
    d = _plane() + np.float32(0.123)
    out = patch_depth(d, np.zeros((H, W), bool), method=method, guide=_guide())
    assert out.dtype == np.float32 and out.shape == (H, W)
    np.testing.assert_array_equal(out, d)


@pytest.mark.parametrize("method", CLASSICAL)
def test_valid_pixels_bit_exact_and_holes_filled(method):
    rng = np.random.default_rng(1)
    d = _plane() + rng.normal(0, 1.5, (H, W)).astype(np.float32)
    holes = _round_hole() | _round_hole(10, 70, 5)
    d[holes] = 0.0
    out = patch_depth(d, holes, method=method, guide=_guide())
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out[~holes], d[~holes])
    assert np.isfinite(out).all()
    assert (out[holes] > 600).all()  # no zero leaked in


@pytest.mark.parametrize("method", CLASSICAL)
def test_constant_map_filled_with_the_constant(method):
    d = np.full((H, W), 812.5, np.float32)
    holes = _round_hole(r=12)
    d[holes] = np.nan
    out = patch_depth(d, holes, method=method, guide=_guide())
    np.testing.assert_allclose(out[holes], 812.5, atol=1e-3)


@pytest.mark.parametrize("method", CLASSICAL)
def test_plane_filled_within_tolerance(method):
    # Biharmonic reproduces planes exactly; the others extrapolate from the hole border,
    # so their error is bounded by about the slope (0.36 mm/px) times the hole radius.
    truth = _plane()
    radius = 8
    holes = _round_hole(r=radius)
    d = truth.copy()
    d[holes] = np.nan
    out = patch_depth(d, holes, method=method, guide=_guide())
    tol_mm = 1e-3 if method == "biharmonic" else 1.25 * np.hypot(0.3, 0.2) * radius
    assert np.abs(out[holes] - truth[holes]).max() < tol_mm


@pytest.mark.parametrize("method", CONVEX)
def test_convex_fillers_stay_within_valid_range(method):
    rng = np.random.default_rng(2)
    d = (750.0 + rng.normal(0, 3.0, (H, W))).astype(np.float32)
    holes = _round_hole(r=15)
    d[holes] = 0.0
    out = patch_depth(d, holes, method=method, guide=_guide())
    lo, hi = d[~holes].min(), d[~holes].max()
    assert (out[holes] >= lo - 1e-3).all() and (out[holes] <= hi + 1e-3).all()


@pytest.mark.parametrize("method", CLASSICAL)
def test_nan_and_inf_are_holes_even_outside_the_mask(method):
    d = _plane()
    d[5, 5], d[40, 60] = np.nan, np.inf
    out = patch_depth(d, np.zeros((H, W), bool), method=method, guide=_guide())
    assert np.isfinite(out).all()
    assert abs(out[5, 5] - _plane()[5, 5]) < 2.0


@pytest.mark.parametrize("method", CLASSICAL)
def test_all_holes_raise(method):
    d = np.full((H, W), np.nan, np.float32)
    with pytest.raises(GlassgaugeError, match="every pixel is a hole"):
        patch_depth(d, np.zeros((H, W), bool), method=method, guide=_guide())


def test_joint_bilateral_follows_the_guide_edge():
    # A 15 mm depth step with the IR guide stepping at the same column.
    y, x = _grid()
    truth = np.where(x < 40, 700.0, 715.0).astype(np.float32)
    guide = np.where(x < 40, 1000.0, 850.0).astype(np.float32)
    holes = (np.abs(x - 40) < 6) & (np.abs(y - 32) < 10)
    d = truth.copy()
    d[holes] = np.nan
    err = {
        m: np.sqrt(np.mean((patch_depth(d, holes, method=m, guide=guide)[holes] - truth[holes]) ** 2))
        for m in ("gaussian", "joint_bilateral")
    }
    assert err["joint_bilateral"] < 0.2 * err["gaussian"]


def test_guide_scaling_ignores_the_glare_in_the_holes():
    # A saturated spot (2 % of the image) inside a hole would set the 99th percentile.
    y, x = _grid()
    guide = np.where(x < 40, 1000.0, 850.0)
    spot = (y - 20) ** 2 + (x - 20) ** 2 < 36
    holes = (y - 20) ** 2 + (x - 20) ** 2 < 81
    guide[spot] = 65535.0
    plain = normalize_guide(guide, guide.shape)
    assert np.ptp(plain[~holes]) < 0.01  # the edge is squeezed into 0.2 % of the range
    scaled = normalize_guide(guide, guide.shape, holes)
    assert np.ptp(scaled[~holes]) > 0.9 and scaled.max() <= 1.0
    # Inside the hole the spot took the surrounding guide's value (the bright side, x < 40).
    np.testing.assert_allclose(scaled[spot], 1.0, atol=0.02)
    # No glare: the same scaling as without holes.
    np.testing.assert_array_equal(
        normalize_guide(np.where(spot, 1000.0, guide), guide.shape, holes),
        normalize_guide(np.where(spot, 1000.0, guide), guide.shape),
    )


def test_fgs_keeps_the_guide_edge_beside_a_saturated_spot():
    y, x = _grid()
    truth = np.where(x < 40, 700.0, 715.0).astype(np.float32)
    guide = np.where(x < 40, 1000.0, 850.0)
    holes = (np.abs(x - 40) < 6) & (np.abs(y - 32) < 10)
    spot = (y - 20) ** 2 + (x - 20) ** 2 < 36
    guide[spot] = 65535.0
    holes |= (y - 20) ** 2 + (x - 20) ** 2 < 81
    d = np.where(holes, np.nan, truth).astype(np.float32)
    edge = (np.abs(x - 40) < 6) & (np.abs(y - 32) < 10)
    out = patch_depth(d, holes, method="fgs", guide=guide)
    assert np.sqrt(np.mean((out[edge] - truth[edge]) ** 2)) < 1.0


def test_even_median_window_anchor():
    # A hole pixel with known left/up neighbours only in a 4x4 window spanning offsets -2..1.
    d = np.arange(H * W, dtype=np.float32).reshape(H, W) + 1000
    holes = np.zeros((H, W), bool)
    holes[30, 40] = True
    out = patch_depth(d, holes, method="median")
    window = d[28:32, 38:42].astype(np.float64).ravel()
    window = window[window != d[30, 40]]
    assert out[30, 40] == pytest.approx(np.median(window))


def test_patch_depth_rejects_bad_input():
    d = _plane()
    holes = _round_hole()
    with pytest.raises(GlassgaugeError, match="method"):
        patch_depth(d, holes, method="nope")
    with pytest.raises(GlassgaugeError, match="params"):
        patch_depth(d, holes, method="median", params={"radius": 3})
    with pytest.raises(GlassgaugeError, match="params"):
        patch_depth(d, holes, method="median", params=DipParams(steps=1))
    with pytest.raises(GlassgaugeError, match="size"):
        patch_depth(d, holes, method="median", params={"size": 0})
    with pytest.raises(GlassgaugeError, match="guide"):
        patch_depth(d, holes, method="joint_bilateral")
    with pytest.raises(GlassgaugeError, match="guide"):
        patch_depth(d, holes, method="fgs", guide=np.ones((3, 3)))
    with pytest.raises(GlassgaugeError, match="holes"):
        patch_depth(d, holes.astype(np.uint8), method="telea")
    with pytest.raises(GlassgaugeError, match="holes"):
        patch_depth(d, holes[:10], method="telea")


# --- specular contamination ---------------------------------------------------


def _stacks(*, glass=None, glare=None, gain=1.0, scale=1.0, noise_rel=0.004, sat=None, seed=0, off_board=None):
    """IR stacks (reference, object) of a board seen head-on, 1.2 mm per pixel.

    ``glass``: mask darkened by the transmission 0.845; ``glare``: pattern-free light added to every
    object frame (H, W); ``gain``: object recording's gain; ``off_board``: mask that sees nothing (0).
    Shot-like noise ``noise_rel sqrt(I / white)`` of the white level per frame.
    """
    from glassgauge.patterns import BoardPatternSpec, board_reflectance

    spec = BoardPatternSpec()
    rng = np.random.default_rng(seed)
    y, x = _grid()
    bx, by = 200.0 + 1.2 * x, 150.0 + 1.2 * y
    white, black = 4000.0 * scale, 380.0 * scale
    clean = np.stack([black + (white - black) * board_reflectance(spec, n, bx, by) for n in spec.pattern_names()])

    def record(stack):
        if noise_rel > 0:
            stack = stack + rng.normal(size=stack.shape) * noise_rel * white * np.sqrt(np.maximum(stack, 0) / white)
        if off_board is not None:
            stack = np.where(off_board, 0.0, stack)
        return stack if sat is None else np.minimum(stack, sat)

    obj = clean.copy()
    if glass is not None:
        obj = np.where(glass, 0.845 * obj, obj)
    if glare is not None:
        obj = obj + glare
    return spec, record(clean).astype(np.float32), record(gain * obj).astype(np.float32)


def _glare(cy=32, cx=40, peak=200.0, width=2.5):
    """Pattern-free glare in units of the white level: a Gaussian spot."""
    y, x = _grid()
    return 4000.0 * peak * np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / (2 * width**2))


def _plate():
    y, x = _grid()
    return (y > 12) & (y < 52) & (x > 15) & (x < 65)


def test_detect_specular_finds_the_glare_and_keeps_the_rim():
    from glassgauge.patching import detect_specular

    glare = _glare()
    spec, ref, obj = _stacks(glass=_plate(), glare=glare, sat=65535.0)
    mask = detect_specular(obj, ref, spec, saturation=65535.0, dilate_px=0)
    # Every pixel whose glare exceeds 3 % of the board's return (6 noise sigmas) is caught ...
    assert mask[glare > 0.03 * 0.845 * 4000.0].all()
    # ... and nothing where the glare is below 1e-4 of it: the plate's rim and the board beside it stay.
    assert not mask[glare < 1e-4 * 4000.0].any()
    grown = detect_specular(obj, ref, spec, saturation=65535.0, dilate_px=2)
    assert grown.sum() > mask.sum() and not grown[glare < 1e-6].any()


def test_detect_specular_noise_and_transmission_alone_are_clean():
    from glassgauge.patching import detect_specular

    for seed in range(3):
        spec, ref, obj = _stacks(glass=_plate(), seed=seed)
        assert not detect_specular(obj, ref, spec).any()


def test_detect_specular_lens_brightening_and_dark_mount_are_not_glare():
    from glassgauge.patching import detect_specular

    spec, ref, obj = _stacks(seed=4)
    plate = _plate()
    lens = obj.copy()
    lens[:, plate] *= 1.6  # a lens concentrating the board's light: white and black alike
    assert not detect_specular(lens, ref, spec).any()
    mount = obj.copy()
    _, x = _grid()
    frame = (x < 8)[None] & np.ones(obj.shape, bool)
    mount[frame] = 0.3 * mount[frame] + 700.0  # a dark mount mixed in: pattern-free but darker
    assert not detect_specular(mount, ref, spec).any()


def test_detect_specular_estimates_the_gain_from_the_board_seen_directly():
    from glassgauge.patching import detect_specular

    glare = _glare(peak=0.6, width=3.0)  # weak: about 0.6 of the board's return at its peak
    spec, ref, obj = _stacks(glass=_plate(), glare=glare, gain=0.55, seed=1)
    depth = np.full((3, H, W), 1000.0)
    depth_obj = np.where(_plate(), 1012.0, depth)
    found = detect_specular(obj, ref, spec, depth_object_mm=depth_obj, depth_reference_mm=depth, dilate_px=0)
    # With the measured gain (0.55) the glare is brighter than the darker recording expects.
    assert found[glare > 0.3 * 4000.0].all()
    # Assumed equal gain, the darker object recording hides it.
    assert not detect_specular(obj, ref, spec, dilate_px=0).any()


@pytest.mark.parametrize("scale", [1.0, 1.0 / 65535.0])
def test_detect_specular_noise_free_scaled_and_unlit_zero(scale):
    from glassgauge.patching import detect_specular

    _, x = _grid()
    off = x < 6
    glare = _glare() * scale
    spec, ref, obj = _stacks(glass=_plate(), glare=glare, scale=scale, noise_rel=0.0, off_board=off,
                             sat=65535.0 * scale)
    # No saturation level given: the clipped core is found next to the glare's unclipped ring.
    mask = detect_specular(obj, ref, spec, dilate_px=0)
    assert mask[glare > 0.02 * 4000.0 * scale].all()
    assert not mask[off].any() and not mask[glare < 1e-4 * 4000.0 * scale].any()


def test_detect_specular_bad_inputs():
    from glassgauge.patching import detect_specular

    spec, ref, obj = _stacks()
    with pytest.raises(GlassgaugeError, match="ir_reference"):
        detect_specular(obj, ref[:, :10], spec)
    with pytest.raises(GlassgaugeError, match="ir_reference"):
        detect_specular(obj[0], ref[0], spec)
    with pytest.raises(GlassgaugeError, match="k_sigma"):
        detect_specular(obj, ref, spec, k_sigma=0.0)
    with pytest.raises(GlassgaugeError, match="saturation"):
        detect_specular(obj, ref, spec, saturation=-1.0)
    with pytest.raises(GlassgaugeError, match="dilate_px"):
        detect_specular(obj, ref, spec, dilate_px=-1)
    with pytest.raises(GlassgaugeError, match="depth_object_mm"):
        detect_specular(obj, ref, spec, depth_object_mm=np.ones((2, 3)), depth_reference_mm=np.ones((H, W)))


# ---------------------------------------------------------------- the fill contract: explicit mask, input dtype


def _signed_field():
    # An excess-path-like field around zero: zeros and negative values are data.
    y, x = _grid()
    return -1.0 + 0.02 * x + 0.01 * y


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("method", CLASSICAL)
def test_fill_keeps_the_dtype_and_every_value_outside_the_mask(method, dtype):
    values = _signed_field().astype(dtype)
    values[3, 3], values[60, 5] = 0.0, -0.0
    holes = _round_hole(r=6)
    assert (values[~holes] <= 0).sum() > 1000  # many zero or negative values outside the mask
    out = fill(np.where(holes, np.nan, values).astype(dtype), holes, method=method, guide=_guide())
    assert out.dtype == dtype
    np.testing.assert_array_equal(out[~holes], values[~holes])
    assert np.isfinite(out[holes]).all()


@pytest.mark.parametrize("method", CLASSICAL)
def test_fill_round_trip_on_a_plane_in_float64(method):
    # A plane with holes comes back as the plane: biharmonic exactly (far below the float32 step of
    # these values, so no float32 round trip), the window fillers within slope times radius.
    truth = _signed_field() + 1000.0
    radius = 6
    holes = _round_hole(r=radius) | _round_hole(10, 70, 3)
    out = fill(np.where(holes, np.nan, truth), holes, method=method, guide=_guide())
    assert out.dtype == np.float64
    err = np.abs(out[holes] - truth[holes]).max()
    tol = 1e-7 if method == "biharmonic" else 1.25 * np.hypot(0.02, 0.01) * radius
    assert err < tol
    if method == "biharmonic":
        assert err < np.spacing(np.float32(1000.0))


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16])
def test_patch_depth_keeps_the_dtype_and_treats_depth_sentinels_as_holes(dtype):
    d = _plane().astype(np.float64)
    d[5, 5] = 0.0
    out = patch_depth(d.astype(dtype), np.zeros((H, W), bool), method="biharmonic")
    assert out.dtype == (np.float64 if dtype == np.uint16 else dtype)
    assert out[5, 5] == pytest.approx(_plane()[5, 5], abs=1.0)
    np.testing.assert_array_equal(np.delete(out.ravel(), 5 * W + 5), np.delete(d.astype(dtype).ravel(), 5 * W + 5))


def test_depth_sentinels_are_zero_negative_and_non_finite():
    d = np.array([[800.0, 0.0, -3.0], [np.nan, np.inf, 1e-3]])
    np.testing.assert_array_equal(depth_sentinels(d), [[False, True, True], [True, True, False]])
