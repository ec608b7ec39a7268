"""Synthesise the recordings of one condition: depth frames, IR images, dark-board frames.

Step 5 of :mod:`glassgauge.simulate.session`: the noise-free raw samples of
the merged returns (:meth:`glassgauge.simulate.returns.Returns.expectation`,
3 frequencies x 3 phases) are computed once per condition and pattern; each
frame draws only its shot and read noise and saturation
(:func:`glassgauge.simulate.sensor.add_raw_noise`, the statistics of
:func:`glassgauge.simulate.sensor.simulate_raw`) and is decoded as the driver does
(:func:`glassgauge.tof.decode_raw`: unwrapping, fusion, validity; then the
flying-pixel and edge filters, :func:`glassgauge.tof.filter_flying_pixels`).
Depth is written as z-depth (``d / |(x_u, y_u, 1)|``, 0 where invalid); IR
images decode only the amplitudes of one frame per pattern
(:func:`glassgauge.tof.decode_ir`). Per-recording sensor errors
(:mod:`glassgauge.simulate.sensor_errors`) shift the decoded distances.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from glassgauge import tof
from glassgauge.camera import Intrinsics, ray_norm_factor, undistort_normalized
from glassgauge.capture import Condition
from glassgauge.simulate.returns import Returns
from glassgauge.simulate.scene import Scene
from glassgauge.simulate.sensor import add_raw_noise, raw_noise_sigma
from glassgauge.simulate.sensor_errors import apply_recording_errors

__all__ = [
    "HOLE_CAUSES",
    "HoleTally",
    "Recorder",
    "decoded_frames",
    "normalised_x",
    "sensor_profile",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

#: Ground-truth hole masks and the decoder's invalidity flag behind each.
HOLE_CAUSES = (
    ("hole_low_amplitude", tof.INVALID_LOW_AMPLITUDE),
    ("hole_saturated", tof.INVALID_SATURATED),
    ("hole_unwrap", tof.INVALID_UNWRAP),
    ("hole_range", tof.INVALID_RANGE),
    ("hole_flying", tof.INVALID_FLYING),
)


def sensor_profile(scene: Scene) -> tof.ToFProfile:
    """The simulated sensor: the Kinect v2 profile with the scene's ambient offset."""
    return replace(tof.KINECT_V2_TOF, ambient_offset=scene.noise.ambient_offset)


def normalised_x(intr: Intrinsics) -> F64:
    """Undistorted normalised image coordinate ``x_u`` of every pixel centre, shape (H, W)."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    xy = undistort_normalized(np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], axis=-1), intr)
    return np.asarray(xy[..., 0], dtype=np.float64)


def decoded_frames(
    mean: F32,
    count: int,
    profile: tof.ToFProfile,
    rng: np.random.Generator,
    norm: F64,
    noise: bool,
) -> Iterator[tof.ToFFrame]:
    """``count`` decoded depth frames of the noise-free samples ``mean`` (:meth:`Returns.expectation`).

    The scene is static: the noise level is computed once and each frame draws
    only its noise (:func:`sensor.add_raw_noise`), the same statistics as a
    :func:`sensor.simulate_raw` per frame. Each frame is decoded and
    flying-pixel filtered (:func:`tof.filter_flying_pixels`) as the driver does.
    """

    def decode(raw: F32) -> tof.ToFFrame:
        frame = tof.decode_raw(raw, profile, ray_norm=norm)
        return tof.filter_flying_pixels(frame, profile, ray_norm=norm)

    if not noise:
        sat = np.float32(profile.saturation_level)
        frame = decode(np.clip(mean, -sat, sat))
        for _ in range(count):
            yield frame
        return
    sigma = raw_noise_sigma(mean, profile)
    for _ in range(count):
        yield decode(add_raw_noise(mean, profile, rng, sigma=sigma))


def _ir_image(mean: F32, profile: tof.ToFProfile, rng: np.random.Generator, noise: bool) -> F32:
    """One IR image of the noise-free samples ``mean``: amplitudes only (:func:`tof.decode_ir`)."""
    if noise:
        raw = add_raw_noise(mean, profile, rng)
    else:
        sat = np.float32(profile.saturation_level)
        raw = np.clip(mean, -sat, sat, out=mean)
    return tof.decode_ir(raw, profile).ir


def _zdepth(frame: tof.ToFFrame, norm: F64) -> F32:
    """z-depth as the sensor writes it: ``d / |(x_u, y_u, 1)|``, 0 where invalid."""
    z = np.where(frame.valid, frame.distance_mm.astype(np.float64) / norm, 0.0)
    return np.nan_to_num(z, nan=0.0).astype(np.float32)



class HoleTally:
    """Per-pixel counts of each hole cause over the object-condition depth frames (:data:`HOLE_CAUSES`)."""

    def __init__(self, hw: tuple[int, int]) -> None:
        self.counts = {name: np.zeros(hw) for name, _ in HOLE_CAUSES}
        self.n_frames = 0

    def add(self, frame: tof.ToFFrame) -> None:
        """Count the invalid pixels of one decoded frame by cause."""
        for name, flag in HOLE_CAUSES:
            self.counts[name] += (frame.reason & flag) > 0
        self.n_frames += 1

    def masks(self) -> dict[str, NDArray[np.bool_]]:
        """``hole_<cause>``: invalid for that cause in at least half of the frames; ``hole``: any of them."""
        if not self.n_frames:
            return {}
        masks: dict[str, NDArray[np.bool_]] = {}
        any_hole = np.zeros(next(iter(self.counts.values())).shape, dtype=bool)
        for name, count in self.counts.items():
            masks[name] = count / self.n_frames >= 0.5
            any_hole |= masks[name]
        masks["hole"] = any_hole
        return masks


@dataclass(frozen=True, eq=False)
class Recorder:
    """Records the conditions of one session: the sensor, its ray norms and ``x_u`` shared by every recording.

    Parameters
    ----------
    scene : Scene
        The scene (frames, patterns, noise switch, sensor errors).
    profile : glassgauge.tof.ToFProfile
        The sensor (:func:`sensor_profile`).
    norm : ndarray, shape (H, W)
        ``|(x_u, y_u, 1)|`` of every pixel (:func:`glassgauge.camera.ray_norm_factor`).
    x_u : ndarray, shape (H, W)
        :func:`normalised_x`, for the sensor errors' lateral drift.
    tick : callable
        Called once per frame written (a progress bar).
    """

    scene: Scene
    profile: tof.ToFProfile
    norm: F64
    x_u: F64
    tick: Callable[[], object]

    @classmethod
    def of(cls, scene: Scene, tick: Callable[[], object]) -> Recorder:
        """The recorder of ``scene``'s camera."""
        intr = scene.sensor.camera
        return cls(scene, sensor_profile(scene), ray_norm_factor(intr), normalised_x(intr), tick)

    def condition(
        self,
        returns: Returns,
        rng: np.random.Generator,
        time_s: float,
        *,
        holes: HoleTally | None = None,
        dark_key: tuple[int, int] | None = None,
    ) -> Condition:
        """Depth frames (counted into ``holes``), one IR image per pattern and, with ``dark_key``, dark-board frames.

        ``rng`` draws the depth frames' noise, then the IR images'; the
        dark-board frames have their own stream seeded by ``dark_key``
        (seed, position), so that they change nothing else.
        """
        scene = self.scene
        depth = np.empty((scene.n_frames, *returns.hw), dtype=np.float32)
        frames = decoded_frames(
            returns.expectation(scene.depth_pattern, self.profile),
            scene.n_frames,
            self.profile,
            rng,
            self.norm,
            scene.noise.enabled,
        )
        for i, frame in enumerate(frames):
            if not scene.sensor_errors.ideal:
                frame = self._with_errors(frame, time_s)
            depth[i] = _zdepth(frame, self.norm)
            if holes is not None:
                holes.add(frame)
            self.tick()
        patterns = scene.board.pattern_names()
        ir = np.empty((len(patterns), *returns.hw), dtype=np.float32)
        for j, pattern in enumerate(patterns):
            ir[j] = _ir_image(returns.expectation(pattern, self.profile), self.profile, rng, scene.noise.enabled)
            self.tick()
        dark = None
        if dark_key is not None and scene.sensor_errors.dark_depth_frames:
            dark = self._dark_depth(returns, time_s, dark_key)
        return Condition(depth_mm=depth, ir=ir, depth_dark_mm=dark)

    def _with_errors(self, frame: tof.ToFFrame, time_s: float) -> tof.ToFFrame:
        shifted = apply_recording_errors(frame.distance_mm, frame.amplitude, self.scene.sensor_errors, time_s, self.x_u)
        return replace(frame, distance_mm=shifted)

    def _dark_depth(self, returns: Returns, time_s: float, key: tuple[int, int]) -> F32:
        """Depth frames of a reference recording while the board shows black (own noise stream)."""
        count = self.scene.sensor_errors.dark_depth_frames
        rng = np.random.default_rng([key[0], 7919, key[1]])
        mean = returns.expectation("black", self.profile)
        out = np.empty((count, *returns.hw), dtype=np.float32)
        frames = decoded_frames(mean, count, self.profile, rng, self.norm, self.scene.noise.enabled)
        for i, frame in enumerate(frames):
            out[i] = _zdepth(self._with_errors(frame, time_s), self.norm)
        return out
