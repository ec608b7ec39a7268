"""Hole patching with an untrained encoder-decoder CNN (Deep Image Prior).

The paper's section 2.3 (eq. 10-11): with ``z`` a fixed input code and
``f_theta`` a randomly initialised network,

    theta* = argmin_theta  sum_p m(p) (f_theta(z)(p) - x0(p))^2 / sum_p m(p),
    x* = f_theta*(z),

where ``x0`` is the normalised depth map and ``m`` the valid-pixel mask: the
loss never sees a hole pixel, and the network's structure is the only prior
that decides what goes into the holes (Ulyanov et al., "Deep Image Prior").

Architecture (the paper's, which is DIP's large-hole inpainting setting):
six encoder levels of 16, 32, 64, 128, 128, 128 filters, each two 5 x 5
convolutions (the first with stride 2 for downsampling), then six decoder
levels of nearest-neighbour 2x upsampling, a 3 x 3 and a 1 x 1 convolution;
batch norm and leaky ReLU (slope 0.2, eq. 12) after every convolution,
reflection padding, no skip connections, a final 1 x 1 convolution. The input
``z`` is a 2-channel meshgrid in [-1, 1] (plus, optionally, the IR guide and a
classical fill as extra channels); DIP's input perturbation
``z + N(0, sigma_z^2)`` is drawn afresh each step.

Guided decoder (``guide_decoder=True``, the ``cnn_guided`` method): the IR
amplitude image ``g``, scaled to [0, 1], is also concatenated, average-pooled
to each level's size, to the input of every decoder level (in the manner of
Uezato et al., "Guided Deep Decoder", ECCV 2020). Through the input alone the
guide must pass the 64x bottleneck and its edges are lost; at the decoder
levels a depth step can follow the guide's edge inside a hole. The loss and
the rest of the network are unchanged.

Depth normalisation: ``x0 = 0.1 + 0.8 (d - d_lo) / (d_hi - d_lo)`` over the
valid pixels of the fitted region, so the sigmoid output (paper mode) can
reach every value; the output maps back to mm by the inverse.

Hybrid mode (``base`` set): the network gets the classical fill ``b`` as an
input channel and its (unbounded) output is a correction added to a smoothed
copy of that fill, ``x = G_sigma * b + f_theta(z)``; the loss is unchanged.

Sizes that are not a multiple of the network's stride ``s = 2^levels`` are
reflection-padded (to at least ``(kernel_down // 2 + 1) s`` per side, so the
deepest level exceeds its padding: 192 px for the paper's network); padded
pixels are outside the loss and cropped away.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal, cast

import cv2
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn
from tqdm.auto import tqdm

from glassgauge.errors import GlassgaugeError
from glassgauge.patching.classical import normalize_guide
from glassgauge.patching.field import as_field, check_holes
from glassgauge.patching.params import DipParams
from glassgauge.patching.precision import bf16_is_native, resolve_device
from glassgauge.patching.regions import coarsen, crop_boxes, min_fit_side, padded_side
from glassgauge.patching.registry import CLASSICAL_METHODS

__all__ = ["DipNet", "DipParams", "DipResult", "bf16_is_native", "fit_dip", "patch_dip"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class DipResult:
    """Output of :func:`fit_dip` on one region.

    Attributes
    ----------
    output : ndarray of float32, shape (h, w)
        Network output in the normalised units of the fitted target.
    steps_run : int
        Adam steps taken.
    stopped_early : bool
        Whether early stopping (or the time budget) ended the fit.
    best_step : int
        Step whose output was returned.
    loss_history : ndarray of float64, shape (steps_run,)
        Masked MSE per step (normalised units).
    seconds : float
        Wall time of the fit.
    state_dict : dict
        Network weights at the end, for a warm start (``init_state``).
    out_of_time : bool
        Whether ``DipParams.time_budget_s`` ended the fit.
    """

    output: F32
    steps_run: int
    stopped_early: bool
    best_step: int
    loss_history: NDArray[np.float64]
    seconds: float
    state_dict: dict[str, torch.Tensor] = field(repr=False)
    out_of_time: bool = False


def _conv(cin: int, cout: int, k: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.ReflectionPad2d(k // 2),
        nn.Conv2d(cin, cout, k, stride=stride),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(0.2),
    ]


class DipNet(nn.Module):
    """The paper's encoder-decoder without skip connections (module docstring).

    Parameters
    ----------
    in_channels : int
        Channels of the input code.
    widths : sequence of int
        Filters per level.
    kernel_down, kernel_up : int
        Encoder and decoder kernel sizes.
    sigmoid : bool
        Apply a sigmoid to the output (paper mode) or not (hybrid mode).
    guide_channels : int
        Channels of a guide image concatenated, average-pooled to each level's
        size, to the input of every decoder level (guided decoder); 0 is the
        paper's network.

    Notes
    -----
    Input ``(N, in_channels, H, W)`` with ``H, W`` multiples of ``2^len(widths)``,
    guide ``(N, guide_channels, H, W)``; output ``(N, 1, H, W)``.
    """

    def __init__(
        self,
        in_channels: int,
        widths: tuple[int, ...],
        kernel_down: int,
        kernel_up: int,
        sigmoid: bool,
        guide_channels: int = 0,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = in_channels
        for w in widths:
            layers += _conv(cin, w, kernel_down, stride=2) + _conv(w, w, kernel_down)
            cin = w
        self.encoder = nn.Sequential(*layers)
        self.guide_channels = guide_channels
        levels: list[nn.Module] = []
        for w in reversed(widths):
            up = nn.Upsample(scale_factor=2, mode="nearest")
            levels.append(nn.Sequential(up, *_conv(cin + guide_channels, w, kernel_up), *_conv(w, w, 1)))
            cin = w
        self.decoder = nn.ModuleList(levels)
        head: list[nn.Module] = [nn.Conv2d(cin, 1, 1)]
        if sigmoid:
            head += [nn.Sigmoid()]
        self.out = nn.Sequential(*head)

    def features(self, x: torch.Tensor, guide: torch.Tensor | None = None) -> torch.Tensor:
        """Last hidden feature map, shape (N, widths[0], H, W)."""
        if self.guide_channels and (guide is None or guide.shape[1] != self.guide_channels):
            raise GlassgaugeError(f"guide: expected {self.guide_channels} channels for the guided decoder")
        feat: torch.Tensor = self.encoder(x)
        n = len(self.decoder)
        for i, module in enumerate(self.decoder):
            level = cast(nn.Sequential, module)
            feat = level[0](feat)
            if self.guide_channels and guide is not None:
                factor = 2 ** (n - 1 - i)
                g = guide if factor == 1 else nn.functional.avg_pool2d(guide, factor)
                feat = torch.cat([feat, g.to(feat.dtype)], dim=1)
            feat = level[1:](feat)
        return feat

    def head(self, feat: torch.Tensor) -> torch.Tensor:
        """Output channel from the hidden features (1 x 1 convolution, sigmoid in paper mode)."""
        out: torch.Tensor = self.out(feat)
        return out

    def forward(self, x: torch.Tensor, guide: torch.Tensor | None = None) -> torch.Tensor:
        """Map the input code (and guide) to one output channel of the same size."""
        return self.head(self.features(x, guide))


def _meshgrid(h: int, w: int) -> NDArray[np.float32]:
    yy, xx = np.meshgrid(np.linspace(-1.0, 1.0, h), np.linspace(-1.0, 1.0, w), indexing="ij")
    return np.stack([xx, yy]).astype(np.float32)


def fit_dip(
    target: ArrayLike,
    mask: ArrayLike,
    *,
    params: DipParams,
    extra_inputs: ArrayLike | None = None,
    base: ArrayLike | None = None,
    guide: ArrayLike | None = None,
    init_state: dict[str, torch.Tensor] | None = None,
    callback: Callable[[int, float, NDArray[np.float32]], None] | None = None,
    callback_every: int = 50,
) -> DipResult:
    """Fit the untrained network to the valid pixels of one (normalised) region.

    Minimises the masked loss of the module docstring with Adam.

    Parameters
    ----------
    target : array_like, shape (h, w)
        Normalised depth ``x0`` (any finite values where ``mask`` is False).
    mask : array_like of bool, shape (h, w)
        ``True`` where the pixel enters the loss (valid depth).
    params : DipParams
        Network and optimiser settings.
    extra_inputs : array_like, shape (c, h, w), optional
        Input channels added to the meshgrid (IR guide, base fill), each about [0, 1].
    base : array_like, shape (h, w), optional
        Hybrid mode: the output is ``base + f_theta(z)`` without sigmoid.
    guide : array_like, shape (h, w), optional
        Guide image (about [0, 1]) fed to every decoder level (guided decoder).
    init_state : dict, optional
        Weights to start from (warm start from a previous frame of the same size).
    callback : callable, optional
        Called as ``callback(step, loss, output)`` every ``callback_every`` steps and
        at the last step, with ``output`` the current (h, w) output in normalised units
        (for monitoring a fit, e.g. the error against a known truth in a benchmark).
    callback_every : int
        Steps between callback calls.

    Returns
    -------
    DipResult
        ``output`` holds the fitted map in the normalised units of ``target``
        (the caller maps it back to mm).
    """
    t0 = time.perf_counter()
    if isinstance(callback_every, bool) or not isinstance(callback_every, int) or callback_every < 1:
        raise GlassgaugeError(f"callback_every: expected an integer >= 1, got {callback_every!r}")
    inp = _padded_inputs(target, mask, params, extra_inputs, base, guide)
    device = resolve_device(params.device)
    net = _build_net(inp, params, device, init_state)
    tensors = _Tensors.of(inp, device, params.channels_last)
    stopper = _EarlyStopping(params, tensors.unseen)
    monitor = None
    if callback is not None:

        def monitor(step: int, loss: float, out: torch.Tensor) -> None:
            if step % callback_every == 0 or step == params.steps - 1:
                callback(step, loss, inp.crop(out).cpu().numpy().astype(np.float32))

    deadline = None if params.time_budget_s is None else t0 + params.time_budget_s
    losses, last_out, out_of_time = _train(net, tensors, params, stopper, deadline, monitor)
    use_best = stopper.stopped and stopper.best_out is not None
    final = stopper.best_out if use_best and stopper.best_out is not None else last_out
    return DipResult(
        output=np.ascontiguousarray(inp.crop(final).cpu().numpy(), dtype=np.float32),
        steps_run=len(losses),
        stopped_early=stopper.stopped,
        best_step=stopper.best_step if use_best else len(losses) - 1,
        loss_history=np.asarray(losses, dtype=np.float64),
        seconds=time.perf_counter() - t0,
        state_dict={k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        out_of_time=out_of_time,
    )


def _build_net(
    inp: _Padded, params: DipParams, device: torch.device, init_state: dict[str, torch.Tensor] | None
) -> DipNet:
    """The network for ``inp``, seeded by ``params.seed`` without touching the global RNG, on ``device``."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(params.seed)
        net = DipNet(
            inp.z.shape[0],
            params.widths,
            params.kernel_down,
            params.kernel_up,
            sigmoid=inp.base is None,
            guide_channels=0 if inp.guide is None else 1,
        )
    if init_state is not None:
        net.load_state_dict(init_state)
    net = net.to(device)
    if params.channels_last:
        net = net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    return net


@dataclass(frozen=True)
class _Tensors:
    """The padded inputs of one fit on the device (``(1, c, H, W)``), and the pixels outside the loss."""

    z: torch.Tensor
    target: torch.Tensor
    mask: torch.Tensor
    base: torch.Tensor | None
    guide: torch.Tensor | None
    unseen: torch.Tensor
    fmt: torch.memory_format

    @classmethod
    def of(cls, inp: _Padded, device: torch.device, channels_last: bool) -> _Tensors:
        """Move ``inp`` to ``device`` (the image inputs channels-last when asked)."""
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        guide = None
        if inp.guide is not None:
            guide = torch.from_numpy(inp.guide)[None, None].to(device).contiguous(memory_format=fmt)
        return cls(
            z=torch.from_numpy(inp.z)[None].to(device).contiguous(memory_format=fmt),
            target=torch.from_numpy(inp.target)[None, None].to(device),
            mask=torch.from_numpy(inp.mask.astype(np.float32))[None, None].to(device),
            base=None if inp.base is None else torch.from_numpy(inp.base)[None, None].to(device),
            guide=guide,
            unseen=torch.from_numpy(~inp.mask)[None, None].to(device),
            fmt=fmt,
        )


def _train(
    net: DipNet,
    t: _Tensors,
    params: DipParams,
    stopper: _EarlyStopping,
    deadline: float | None,
    monitor: Callable[[int, float, torch.Tensor], None] | None,
) -> tuple[list[float], torch.Tensor, bool]:
    """Adam on the masked loss until ``params.steps``, early stopping or ``deadline``.

    Returns the loss per step, the last output and whether the deadline ended the fit.
    """
    device = t.z.device
    gen = torch.Generator(device=device)
    gen.manual_seed(params.seed + 1)
    n_valid = t.mask.sum()
    opt = torch.optim.Adam(net.parameters(), lr=params.lr)
    use_bf16 = bf16_is_native(device) if params.autocast_bf16 is None else params.autocast_bf16
    autocast = (
        torch.autocast(device_type=device.type, dtype=torch.bfloat16) if use_bf16 else contextlib.nullcontext()
    )
    last_out: torch.Tensor | None = None
    losses: list[float] = []
    bar = tqdm(total=params.steps, disable=not params.progress, desc="cnn patch", leave=False)
    try:
        for step in range(params.steps):
            opt.zero_grad(set_to_none=True)
            zin = t.z
            if params.input_noise_std > 0:
                noise = torch.randn(t.z.shape, generator=gen, device=device)
                zin = t.z + params.input_noise_std * noise.contiguous(memory_format=t.fmt)
            with autocast:
                feat = net.features(zin, t.guide)
            # The 1 x 1 output head runs in fp32: bf16's 8-bit mantissa would quantise the depth.
            out = net.head(feat.float())
            if t.base is not None:
                out = out + t.base
            loss = (((out - t.target) * t.mask) ** 2).sum() / n_valid
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            last_out = out.detach()
            bar.update(1)
            bar.set_postfix(loss=f"{losses[-1]:.2e}")
            if monitor is not None:
                monitor(step, losses[-1], last_out)
            if deadline is not None and time.perf_counter() > deadline:
                # Out of time: the early-stopping best so far stands in for the converged output.
                stopper.stopped = True
                return losses, last_out, True
            if params.early_stopping and stopper.update(step, last_out):
                break
    finally:
        bar.close()
    if last_out is None:  # pragma: no cover - DipParams validates steps >= 1
        raise GlassgaugeError("DipParams.steps: expected at least one step")
    return losses, last_out, False


@dataclass(frozen=True)
class _Padded:
    """The fit's inputs, padded to the network's stride (``pads`` per axis, before and after)."""

    pads: tuple[tuple[int, int], tuple[int, int]]
    shape: tuple[int, int]
    z: NDArray[np.float32]
    target: NDArray[np.float32]
    mask: NDArray[np.bool_]
    base: NDArray[np.float32] | None
    guide: NDArray[np.float32] | None

    def crop(self, out: torch.Tensor) -> torch.Tensor:
        """The ``(h, w)`` region of a padded ``(1, 1, H, W)`` output."""
        (r0, _), (c0, _) = self.pads
        return out[0, 0, r0 : r0 + self.shape[0], c0 : c0 + self.shape[1]]


def _padded_inputs(
    target: ArrayLike,
    mask: ArrayLike,
    params: DipParams,
    extra_inputs: ArrayLike | None,
    base: ArrayLike | None,
    guide: ArrayLike | None,
) -> _Padded:
    """Check the fit's inputs and pad them (input code, target, mask, base, guide)."""
    x0 = np.asarray(target, dtype=np.float32)
    m = np.asarray(mask, dtype=bool)
    if x0.ndim != 2 or m.shape != x0.shape:
        raise GlassgaugeError(f"mask: expected shape {x0.shape}, got {m.shape}")
    if not m.any():
        raise GlassgaugeError("mask: no valid pixel to fit")
    h, w = x0.shape
    s = params.stride
    min_size = min_fit_side(params)
    ph, pw = padded_side(h, s, min_size) - h, padded_side(w, s, min_size) - w
    pads = ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2))
    # Reflection needs pad < size; edge mode covers regions smaller than the padding.
    mode: Literal["reflect", "edge"] = "reflect" if max(pads[0]) < h and max(pads[1]) < w else "edge"
    chans = [_meshgrid(h, w)]
    if extra_inputs is not None:
        extra = np.asarray(extra_inputs, dtype=np.float32)
        if extra.ndim != 3 or extra.shape[1:] != (h, w):
            raise GlassgaugeError(f"extra_inputs: expected shape (c, {h}, {w}), got {extra.shape}")
        chans.append(extra)
    z_np = np.stack([np.pad(c, pads, mode=mode) for c in np.concatenate(chans)])
    guidep = None
    if guide is not None:
        g = np.asarray(guide, dtype=np.float32)
        if g.shape != (h, w):
            raise GlassgaugeError(f"guide: expected shape ({h}, {w}), got {g.shape}")
        guidep = np.pad(g, pads, mode=mode)
    return _Padded(
        pads=pads,
        shape=(h, w),
        z=z_np.astype(np.float32),
        target=np.pad(np.where(m, x0, 0.0), pads, mode="constant").astype(np.float32),
        mask=np.pad(m, pads, mode="constant"),
        base=None if base is None else np.pad(np.asarray(base, dtype=np.float32), pads, mode=mode),
        guide=guidep,
    )


class _EarlyStopping:
    """ES-WMV (Wang et al. 2023): stop when the windowed variance of the unseen output stops falling."""

    def __init__(self, params: DipParams, unseen: torch.Tensor) -> None:
        self._window: deque[torch.Tensor] = deque(maxlen=params.es_window)
        self._patience = params.es_patience
        self._unseen = unseen if bool(unseen.any()) else None
        self._best_var = np.inf
        self.best_step = 0
        self.best_out: torch.Tensor | None = None
        self.stopped = False

    def update(self, step: int, out: torch.Tensor) -> bool:
        """Take the output of ``step``; True when the fit should stop."""
        self._window.append(out[self._unseen] if self._unseen is not None else out.flatten())
        if len(self._window) < (self._window.maxlen or 0):
            return False
        var = float(torch.stack(list(self._window)).var(dim=0, unbiased=False).mean())
        if var < self._best_var:
            self._best_var, self.best_step, self.best_out = var, step, out
        elif step - self.best_step >= self._patience:
            self.stopped = True
        return self.stopped


def patch_dip(
    values: ArrayLike,
    holes: ArrayLike,
    guide: ArrayLike | None = None,
    *,
    params: DipParams | None = None,
    init_state: dict[str, torch.Tensor] | None = None,
) -> NDArray[np.floating]:
    """Fill the holes of a depth map (or any scalar field) with the untrained CNN.

    Each crop region (see ``DipParams.crop_margin_px``) is normalised, fitted
    with :func:`fit_dip` and mapped back; hole pixels take the network's
    output and the others are returned bit-exact. ``params.time_budget_s`` is
    shared by the regions: each fit gets what is left over the regions left.

    Parameters
    ----------
    values : array_like, shape (H, W)
        The field (depth in mm, ...); finite outside ``holes``.
    holes : array_like of bool, shape (H, W)
        Hole mask.
    guide : array_like, shape (H, W), optional
        IR amplitude image (an input channel when ``params.use_guide``).
    params : DipParams, optional
        Settings; defaults to ``DipParams()``.
    init_state : dict, optional
        Warm-start weights (only with a single fitted region of the same size).

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    t0 = time.perf_counter()
    p = DipParams() if params is None else params
    depth = as_field(values)
    hole = check_holes(depth, holes)
    if not hole.any():
        return depth.copy()
    wants_guide = p.use_guide or p.guide_decoder
    gimg = normalize_guide(guide, depth.shape, hole) if (guide is not None and wants_guide) else None
    base_full = None if p.base is None else _base_fill(depth, hole, guide, p)
    out = depth.copy()
    # Padded areas are compared at the fitted (coarse) resolution.
    boxes = crop_boxes(hole, p.crop_margin_px, p.stride * p.fit_scale, min_fit_side(p) * p.fit_scale)
    for index, (rs, cs) in enumerate(boxes):
        sub = depth[rs, cs].astype(np.float64)
        known = ~hole[rs, cs]
        if not known.any():
            raise GlassgaugeError("depth_mm: a hole region has no valid pixel around it; raise crop_margin_px")
        lo, hi = float(sub[known].min()), float(sub[known].max())
        span = hi - lo if hi > lo else 1.0

        def norm(a: NDArray[np.float64], lo: float = lo, span: float = span) -> NDArray[np.float64]:
            return 0.1 + 0.8 * (a - lo) / span

        f = p.fit_scale
        target, fit_known = coarsen(np.where(known, norm(sub), 0.0), known, f)
        extra = []
        gsub = None if gimg is None else coarsen(gimg[rs, cs], np.ones_like(known), f)[0]
        if gsub is not None and p.use_guide:
            extra.append(gsub)
        base = None
        if base_full is not None:
            base = coarsen(norm(base_full[rs, cs]), np.ones_like(known), f)[0]
            extra.append(np.clip(base, -0.5, 1.5))
        fit_params = p
        if p.time_budget_s is not None:
            left = max(p.time_budget_s - (time.perf_counter() - t0), 1e-3)
            fit_params = replace(p, time_budget_s=left / (len(boxes) - index))
        res = fit_dip(
            target,
            fit_known,
            params=fit_params,
            extra_inputs=np.stack(extra) if extra else None,
            base=base,
            guide=gsub if p.guide_decoder else None,
            init_state=init_state,
        )
        fitted = res.output.astype(np.float64)
        if f > 1:
            # Bilinear upsampling back to the crop (pixel centres aligned by cv2.resize).
            size = (sub.shape[1] + (-sub.shape[1]) % f, sub.shape[0] + (-sub.shape[0]) % f)
            up = np.asarray(cv2.resize(fitted, size, interpolation=cv2.INTER_LINEAR), dtype=np.float64)
            fitted = up[: sub.shape[0], : sub.shape[1]]
        region = (fitted - 0.1) / 0.8 * span + lo
        sub_out = out[rs, cs]
        sub_out[~known] = region[~known].astype(depth.dtype)
    if not np.isfinite(out).all():
        raise GlassgaugeError("CNN patching produced non-finite values; try a smaller lr")
    return out


def _base_fill(
    depth: NDArray[np.floating], hole: NDArray[np.bool_], guide: ArrayLike | None, p: DipParams
) -> NDArray[np.float64]:
    """The hybrid mode's base: the classical fill ``p.base``, Gaussian-smoothed by ``p.base_sigma_px``."""
    if p.base not in CLASSICAL_METHODS:
        raise GlassgaugeError(f"DipParams.base: expected a classical method name, got {p.base!r}")
    base_full = CLASSICAL_METHODS[p.base](depth, hole, guide).astype(np.float64)
    if p.base_sigma_px > 0:
        blurred = cv2.GaussianBlur(base_full, (0, 0), p.base_sigma_px, borderType=cv2.BORDER_REFLECT)
        base_full = np.asarray(blurred, dtype=np.float64)
    return np.asarray(base_full, dtype=np.float64)
