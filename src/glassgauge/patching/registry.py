"""The classical hole fillers by name (no torch): the CNN's hybrid mode takes its base fill from here."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from glassgauge.patching.classical import (
    fill_biharmonic,
    fill_bilateral,
    fill_fgs,
    fill_gaussian,
    fill_joint_bilateral,
    fill_median,
    fill_ns,
    fill_telea,
)

__all__ = ["CLASSICAL_METHODS", "Filler"]

#: A hole filler ``(values, holes, guide=None, **params) -> (H, W)`` in the dtype of ``values``.
Filler = Callable[..., NDArray[np.floating]]

#: The classical fillers by name (``glassgauge.patching.METHODS`` adds the CNNs).
CLASSICAL_METHODS: dict[str, Filler] = {
    "median": fill_median,
    "gaussian": fill_gaussian,
    "bilateral": fill_bilateral,
    "joint_bilateral": fill_joint_bilateral,
    "telea": fill_telea,
    "ns": fill_ns,
    "biharmonic": fill_biharmonic,
    "fgs": fill_fgs,
}
