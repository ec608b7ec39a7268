"""The untrained-CNN patcher: tiny networks, few steps."""

import numpy as np
import pytest
import torch

from glassgauge.errors import GlassgaugeError
from glassgauge.patching import DipParams, fit_dip, patch_depth
from glassgauge.patching.dip import DipNet, bf16_is_native
from glassgauge.patching.regions import coarsen as _coarsen
from glassgauge.patching.regions import crop_boxes as _crop_boxes

# A two-level network (stride 4) keeps every fit well under a second.
TINY = {
    "widths": (4, 8),
    "steps": 30,
    "device": "cpu",
    "crop_margin_px": None,
    "early_stopping": False,
}
H, W = 23, 37  # not a multiple of the stride


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    # Tiny convolutions run fastest single-threaded on a shared machine.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W]
    truth = (700.0 + 0.4 * x + 0.2 * y).astype(np.float32)
    d = truth + rng.normal(0, 1.0, (H, W)).astype(np.float32)
    holes = (y - 11) ** 2 + (x - 18) ** 2 < 25
    d[holes] = np.nan
    return d, holes, truth


def test_paper_network_size_and_shape():
    net = DipNet(2, (16, 32, 64, 128, 128, 128), 5, 3, sigmoid=True)
    n_params = sum(p.numel() for p in net.parameters())
    assert 2.9e6 < n_params < 3.2e6  # about 3.0 M with a 2-channel input (patching-facts.md)
    with torch.no_grad():
        out = net(torch.zeros(1, 2, 192, 256))
    assert out.shape == (1, 1, 192, 256)
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0


def _leaves(module):
    return [m for m in module.modules() if not list(m.children())]


def test_every_convolution_followed_by_batchnorm_and_leaky_relu():
    net = DipNet(2, (4, 8), 5, 3, sigmoid=True)
    layers = _leaves(net.encoder) + _leaves(net.decoder)
    convs = [i for i, m in enumerate(layers) if isinstance(m, torch.nn.Conv2d)]
    head = list(net.out)
    assert isinstance(head[0], torch.nn.Conv2d) and head[0].kernel_size == (1, 1)
    assert isinstance(head[1], torch.nn.Sigmoid)
    for i in convs:
        assert isinstance(layers[i + 1], torch.nn.BatchNorm2d)
        assert isinstance(layers[i + 2], torch.nn.LeakyReLU)
        assert layers[i + 2].negative_slope == pytest.approx(0.2)
    strided = [layers[i].stride for i in convs if layers[i].stride == (2, 2)]
    assert len(strided) == 2
    assert sum(isinstance(m, torch.nn.Upsample) and m.mode == "nearest" for m in layers) == 2


def test_guided_decoder_takes_the_guide_at_every_level():
    net = DipNet(2, (4, 8, 8), 5, 3, sigmoid=True, guide_channels=1)
    first_convs = [level[2] for level in net.decoder]  # upsample, pad, conv, ...
    assert [c.in_channels for c in first_convs] == [8 + 1, 8 + 1, 8 + 1]
    x, g = torch.zeros(1, 2, 64, 64), torch.rand(1, 1, 64, 64)
    net.eval()
    with torch.no_grad():
        a, b = net(x, g), net(x, 1.0 - g)
    assert a.shape == (1, 1, 64, 64)
    assert float((a - b).abs().max()) > 0  # the output depends on the guide
    with pytest.raises(GlassgaugeError, match="guide"):
        net(x)


def test_guided_method_follows_a_guide_edge_and_needs_the_guide():
    # A step whose wall inside the hole is visible only in the guide.
    y, x = np.mgrid[0:H, 0:W]
    truth = np.where(x < 20, 800.0, 830.0).astype(np.float32)
    guide = np.where(x < 20, 1000.0, 600.0).astype(np.float32)
    holes = (y > 8) & (y < 24) & (x > 12) & (x < 28)
    d = np.where(holes, np.nan, truth).astype(np.float32)
    out = patch_depth(d, holes, method="cnn_guided", guide=guide, params=DipParams(**{**TINY, "steps": 150}))
    assert np.array_equal(out[~holes], d[~holes])
    left, right = holes & (x < 18), holes & (x > 22)
    assert float(np.median(out[right]) - np.median(out[left])) > 15.0
    with pytest.raises(GlassgaugeError, match="guide"):
        patch_depth(d, holes, method="cnn_guided", params=DipParams(**TINY))


def test_patch_keeps_valid_pixels_and_fills_holes():
    d, holes, _ = _scene()
    out = patch_depth(d, holes, method="cnn", params=DipParams(**TINY))
    assert out.shape == (H, W) and out.dtype == np.float32
    np.testing.assert_array_equal(out[~holes], d[~holes])
    assert np.isfinite(out).all()
    lo, hi = np.nanmin(d), np.nanmax(d)
    assert (out[holes] > lo - 5).all() and (out[holes] < hi + 5).all()


def test_deterministic_for_a_seed():
    d, holes, _ = _scene()
    a = patch_depth(d, holes, method="cnn", params=DipParams(**TINY, seed=3))
    b = patch_depth(d, holes, method="cnn", params=DipParams(**TINY, seed=3))
    c = patch_depth(d, holes, method="cnn", params=DipParams(**TINY, seed=4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[holes], c[holes])


def test_masked_loss_never_sees_hole_pixels():
    d, holes, _ = _scene()
    target = np.where(holes, 0.0, (d - 690.0) / 40.0)
    p = DipParams(**TINY)
    r1 = fit_dip(np.where(holes, 1e6, target), ~holes, params=p)
    r2 = fit_dip(np.where(holes, -3.0, target), ~holes, params=p)
    np.testing.assert_array_equal(r1.output, r2.output)
    np.testing.assert_array_equal(r1.loss_history, r2.loss_history)
    assert r1.loss_history[-1] < r1.loss_history[0]


def test_no_holes_comes_back_unchanged():
    _, _, truth = _scene()
    out = patch_depth(truth, np.zeros((H, W), bool), method="cnn", params=DipParams(**TINY))
    np.testing.assert_array_equal(out, truth)
    assert out is not truth


def test_nan_inf_handled_and_all_holes_raise():
    d, holes, _ = _scene()
    d[0, 0], d[5, 30] = np.inf, 0.0
    out = patch_depth(d, holes, method="cnn", params=DipParams(**TINY))
    assert np.isfinite(out).all()
    with pytest.raises(GlassgaugeError, match="every pixel is a hole"):
        patch_depth(np.full((H, W), np.nan), np.zeros((H, W), bool), method="cnn", params=DipParams(**TINY))


def test_early_stopping_without_ground_truth():
    d, holes, _ = _scene()
    target = np.where(holes, 0.0, (d - 690.0) / 40.0)
    p = DipParams(
        widths=(4, 8),
        steps=400,
        device="cpu",
        crop_margin_px=None,
        lr=0.05,
        es_window=5,
        es_patience=10,
    )
    res = fit_dip(target, ~holes, params=p)
    assert res.stopped_early and res.steps_run < 400
    assert res.best_step <= res.steps_run - p.es_patience


def test_hybrid_guide_crop_and_warm_start():
    d, holes, truth = _scene()
    guide = np.tile(np.linspace(0, 1, W, dtype=np.float32), (H, 1))
    p = DipParams(widths=(4, 8), steps=20, device="cpu", crop_margin_px=4, early_stopping=False)
    out = patch_depth(d, holes, method="cnn_hybrid", guide=guide, params=p)
    np.testing.assert_array_equal(out[~holes], d[~holes])
    assert np.sqrt(np.mean((out[holes] - truth[holes]) ** 2)) < 5.0
    target = np.where(holes, 0.0, (d - 690.0) / 40.0)
    first = fit_dip(target, ~holes, params=p)
    warm = fit_dip(target, ~holes, params=p, init_state=first.state_dict)
    assert warm.loss_history[0] < first.loss_history[0]


def test_callback_sees_the_output_at_the_requested_steps():
    d, holes, _ = _scene()
    target = np.where(holes, 0.0, (d - 690.0) / 40.0)
    seen = []
    res = fit_dip(
        target,
        ~holes,
        params=DipParams(**TINY),
        callback=lambda k, loss, out: seen.append((k, loss, out.shape)),
        callback_every=10,
    )
    assert [k for k, _, _ in seen] == [0, 10, 20, 29]
    assert all(shape == (H, W) for _, _, shape in seen)
    assert seen[-1][1] == pytest.approx(res.loss_history[-1])
    with pytest.raises(GlassgaugeError, match="callback_every"):
        fit_dip(target, ~holes, params=DipParams(**TINY), callback_every=0)


def test_coarsen_is_the_masked_block_mean():
    x = np.arange(20.0).reshape(4, 5)
    known = np.ones((4, 5), bool)
    known[0, 0] = False
    mean, ok = _coarsen(x, known, 2)
    assert mean.shape == (2, 3) and ok.all()
    assert mean[0, 0] == pytest.approx((1 + 5 + 6) / 3)  # the unknown pixel is left out
    assert mean[1, 2] == pytest.approx((14 + 14 + 19 + 19) / 4)  # edge-padded last column
    none_known = np.zeros((4, 5), bool)
    assert not _coarsen(x, none_known, 2)[1].any()


def test_coarse_fit_keeps_valid_pixels_and_fills_a_plane():
    d, holes, truth = _scene()
    p = DipParams(**{**TINY, "steps": 60}, fit_scale=2)
    out = patch_depth(d, holes, method="cnn", params=p)
    np.testing.assert_array_equal(out[~holes], d[~holes])
    assert np.sqrt(np.mean((out[holes] - truth[holes]) ** 2)) < 5.0


def test_crop_boxes_merge_and_fall_back_to_full_frame():
    holes = np.zeros((100, 120), bool)
    holes[10:14, 10:14] = True
    holes[80:84, 100:104] = True
    boxes = _crop_boxes(holes, 5, stride=4, min_size=12)
    assert [(b[0].start, b[0].stop, b[1].start, b[1].stop) for b in boxes] == [
        (5, 19, 5, 19),
        (75, 89, 95, 109),
    ]
    holes[16:20, 16:20] = True  # its grown box overlaps the first one
    assert len(_crop_boxes(holes, 5, stride=4, min_size=12)) == 2
    assert _crop_boxes(holes, 60, stride=4, min_size=12) == [(slice(0, 100), slice(0, 120))]
    # With the paper's network each crop pads to 192 x 192: one padded frame is cheaper.
    assert _crop_boxes(holes, 5) == [(slice(0, 100), slice(0, 120))]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"steps": 0},
        {"lr": -1.0},
        {"kernel_down": 4},
        {"widths": ()},
        {"device": "tpu"},
        {"crop_margin_px": -2},
        {"input_noise_std": -0.1},
        {"seed": -1},
        {"fit_scale": 0},
        {"autocast_bf16": "yes"},
        {"time_budget_s": 0.0},
        {"time_budget_s": float("inf")},
    ],
)
def test_params_validated(kwargs):
    with pytest.raises(GlassgaugeError, match="DipParams"):
        DipParams(**kwargs)


def test_time_budget_ends_the_fit_with_a_valid_output():
    d, holes, _ = _scene()
    mask = ~holes
    target = np.where(mask, (d - 700.0) / 30.0, 0.0)
    res = fit_dip(target, mask, params=DipParams(**{**TINY, "steps": 10_000, "time_budget_s": 0.2}))
    assert res.out_of_time and res.stopped_early and res.steps_run < 10_000
    assert np.isfinite(res.output).all()
    free = fit_dip(target, mask, params=DipParams(**{**TINY, "steps": 5, "time_budget_s": None}))
    assert not free.out_of_time and free.steps_run == 5


def test_default_precision_follows_the_cpu():
    # bf16 autocast only where the CPU computes bf16 natively; AVX2-only CPUs emulate it, 10 x slower.
    native = bf16_is_native(torch.device("cpu"))
    if "AVX512" not in torch.backends.cpu.get_cpu_capability():
        assert not native
    assert DipParams().autocast_bf16 is None


def test_bad_base_and_params_type():
    d, holes, _ = _scene()
    with pytest.raises(GlassgaugeError, match="base"):
        patch_depth(d, holes, method="cnn", params=DipParams(**TINY, base="cnn"))
    with pytest.raises(GlassgaugeError, match="params"):
        patch_depth(d, holes, method="cnn", params={"steps": 3})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda():
    d, holes, _ = _scene()
    out = patch_depth(d, holes, method="cnn", params=DipParams(**{**TINY, "device": "cuda"}))
    assert np.isfinite(out).all()
