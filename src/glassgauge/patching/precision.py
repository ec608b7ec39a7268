"""Where and in which precision the CNN patcher runs.

bfloat16 autocast halves the memory traffic of the convolutions, and on
hardware with native bf16 arithmetic (CUDA GPUs with bf16, CPUs with AVX-512
BF16 or AMX) a step of the paper's network is about 2.6 x faster than in fp32.
Without it (AVX2-only CPUs, as on many users' machines) oneDNN emulates bf16
and a step is about 10 x slower than fp32, so the default precision is chosen
from the device (``docs/patching.md``).
"""

from __future__ import annotations

import torch

from glassgauge.errors import GlassgaugeError

__all__ = ["bf16_is_native", "resolve_device"]


def resolve_device(name: str) -> torch.device:
    """The torch device of ``DipParams.device``: ``"auto"`` is CUDA when available, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise GlassgaugeError(f"DipParams.device: {name!r} requested but CUDA is not available")
    return torch.device(name)


def bf16_is_native(device: torch.device) -> bool:
    """Whether bfloat16 autocast is fast on ``device`` (the default of ``DipParams.autocast_bf16``).

    On CUDA: ``torch.cuda.is_bf16_supported()``. On a CPU: only with native
    bf16 dot products, AVX-512 BF16 or AMX (``torch.backends.cpu.get_cpu_capability()``
    at least ``AVX512`` and the CPU's flags); without them oneDNN emulates bf16
    and a full-frame step of the paper's network took 8 s against 0.7 s in
    fp32 on a 2-core AVX2 EPYC (docs/patching.md).
    """
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu" or "AVX512" not in torch.backends.cpu.get_cpu_capability():
        return False
    # torch exposes the bf16/AMX flags only privately; a torch without them gets fp32.
    flags = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(bool(f()) for f in flags if callable(f))
