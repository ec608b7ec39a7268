"""Depth averaging as path length, shared within a measurement (reconstruct/depth.py)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from glassgauge._parallel import thread_map
from glassgauge.capture import CaptureSet, depth_to_path_mm
from glassgauge.reconstruct import depth as depth_mod
from glassgauge.reconstruct.depth import depth_stack_to_path, prepare_depth, shared_paths


def test_linear_sensor_average_equals_the_average_of_the_frames_paths(small_capture: Callable[..., CaptureSet]):
    cap = small_capture()
    stack = cap.positions[0].reference.depth_mm
    mean, sigma, count = depth_stack_to_path(stack, cap.sensor)
    ref_mean, ref_std, ref_count = prepare_depth(depth_to_path_mm(stack, cap.sensor))
    ok = np.isfinite(ref_mean)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(mean[ok], ref_mean[ok], rtol=1e-12)
    np.testing.assert_array_equal(count, ref_count)
    many = ok & (ref_count > 1)
    np.testing.assert_allclose(sigma[many], (ref_std / np.sqrt(ref_count))[many], rtol=1e-4)


def test_shared_paths_average_each_stack_once_and_hand_out_copies(
    small_capture: Callable[..., CaptureSet], monkeypatch: pytest.MonkeyPatch
):
    cap = small_capture()
    stack = cap.positions[0].object.depth_mm
    calls = []
    real = depth_mod._average_path

    def counting(s, sensor):
        calls.append(id(s))
        return real(s, sensor)

    monkeypatch.setattr(depth_mod, "_average_path", counting)
    with shared_paths():
        first = depth_stack_to_path(stack, cap.sensor)
        first[0][...] = -1.0
        # Threads see the caller's block (thread_map copies the context).
        again = thread_map(lambda _: depth_stack_to_path(stack, cap.sensor), range(2), max_workers=2)
    assert len(calls) == 1
    assert all(np.nanmin(a[0]) > 0 for a in again)
    # Outside the block nothing is shared.
    depth_stack_to_path(stack, cap.sensor)
    assert len(calls) == 2
