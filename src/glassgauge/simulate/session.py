"""Simulate a complete capture session of a scene, with exact ground truth.

For every board position and both conditions (reference: the board alone;
object: the object in its mount in front of the board) the simulator

1. traces ``s x s`` sub-rays per pixel (:func:`glassgauge.simulate.trace_through_object`)
   to what each finally meets: the board (seen directly or through the glass),
   the mount, or the background wall; rays lost at edges or by total internal
   reflection return nothing;
2. gives each sub-ray a diffuse return of one-way optical distance
   ``d = s + n_g L + t`` (group index in glass) and amplitude
   ``a = a_1m rho T^2 cos(beta) (1000 mm / l)^2`` with ``rho`` the reflectance
   (board: ``black + (white - black) R(x, y)`` under the pattern shown),
   ``T`` the one-way Fresnel transmission, ``beta`` the incidence angle on the
   surface hit and ``l = s + L + t`` the geometric length (inverse-square
   fall-off of the emitter's light; a Lambertian surface's radiance does not
   depend on distance), plus specular returns of the front and back glass
   surfaces (``scene.Radiometry``) and, optionally, board-glass multipath;
3. merges the sub-rays of a pixel by kind of return (board through glass,
   board direct, mount, background, specular front, specular back, multipath):
   amplitudes add, the distance is the amplitude-weighted mean. Sub-rays of one
   kind differ by much less than a wavelength (1.25 m at 120 MHz), where this
   equals the phasor sum to second order; different kinds stay separate
   returns, so pixels across an edge mix phases (flying pixels);
4. applies a Gaussian lens blur of ``lens_blur_sigma_px`` to each kind's
   amplitude and amplitude-weighted distance (a blur of the returned light);
5. computes the noise-free raw samples of the returns once per condition and
   pattern (:func:`glassgauge.simulate.sensor.raw_expectation`, 3 frequencies x 3 phases;
   the pattern-independent returns once per condition) and draws the shot and
   read noise and saturation per frame (:func:`glassgauge.simulate.sensor.add_raw_noise`,
   the statistics of :func:`glassgauge.simulate.sensor.simulate_raw`); decodes each of
   ``n_frames`` depth frames with the board showing ``scene.depth_pattern``
   (:func:`glassgauge.tof.decode_raw`: unwrapping, fusion, validity; then the
   driver's flying-pixel and edge filters, :func:`glassgauge.tof.filter_flying_pixels`)
   and writes z-depth (``d / |(x_u, y_u, 1)|``, 0 where invalid); decodes only
   the amplitudes of one frame per pattern for the IR images
   (:func:`glassgauge.tof.decode_ir`).

The emitter is co-located with the camera (``SensorInfo.emitter_baseline_mm = 0``)
and the light's way back retraces its way out (reciprocity), so the one-way
distance is half the round trip. Not modelled: light reaching a board point by
a different route than the one the pixel sees it by (only near the object's
outline), the glass cylinder's flat end faces, and the smoothing of the driver's
bilateral filter. Pixels that mix surfaces are marked in
``GroundTruth.masks["mixed"]``; the driver's filters remove the flying ones among
them (``masks["hole_flying"]``), the others stay valid with wrong depths.

The steps live in their own files: tracing the sub-rays
(:mod:`~glassgauge.simulate.subrays`, steps 1-2), merging and blurring them
(:mod:`~glassgauge.simulate.returns`, steps 3-4), the recordings of one
condition (:mod:`~glassgauge.simulate.frames`, step 5) and the ground truth
(:mod:`~glassgauge.simulate.truth`); this module runs them for a whole session.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from glassgauge import tof
from glassgauge.camera import ray_norm_factor
from glassgauge.capture import BoardPosition, CaptureSet, Material, SensorInfo
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.frames import HoleTally, Recorder, decoded_frames, sensor_profile
from glassgauge.simulate.returns import Returns, blur_reach
from glassgauge.simulate.scene import BoardPlacement, Scene
from glassgauge.simulate.sensor_errors import recording_times_s
from glassgauge.simulate.subrays import (
    KIND_NAMES,
    SubRays,
    specular_lobe,
    sub_pixel_rays,
    trace_condition,
    trace_conditions,
)
from glassgauge.simulate.truth import ground_truth, mixing

__all__ = [
    "KIND_NAMES",
    "SubRays",
    "simulate_capture",
    "simulate_frames",
    "specular_lobe",
    "trace_condition",
    "trace_conditions",
]

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def simulate_frames(
    scene: Scene,
    position: int = 0,
    *,
    with_object: bool = True,
    pattern: str | None = None,
    count: int = 1,
    seed: int | None = None,
) -> list[tof.ToFFrame]:
    """Decoded ToF frames of one condition, for noise studies and tests.

    The same returns and sensor as :func:`simulate_capture` (trace, merge,
    blur; ``count`` draws of fresh noise, decoding and the driver's flying-pixel
    filters).

    Parameters
    ----------
    scene : Scene
        The scene.
    position : int
        Index into ``scene.positions``.
    with_object : bool
        Object condition (True) or reference (False).
    pattern : str, optional
        Pattern the board shows; default ``scene.depth_pattern``.
    count : int
        Number of frames.
    seed : int, optional
        Noise seed; default ``scene.seed``.

    Returns
    -------
    list of glassgauge.tof.ToFFrame
        ``distance_mm`` is the one-way distance (NaN invalid), not z-depth.
    """
    if not isinstance(position, int) or not 0 <= position < len(scene.positions):
        raise GlassgaugeError(f"position: expected an index in [0, {len(scene.positions)}), got {position!r}")
    pattern = scene.depth_pattern if pattern is None else pattern
    if pattern not in scene.board.pattern_names():
        raise GlassgaugeError(f"pattern: expected one of the board's patterns, got {pattern!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise GlassgaugeError(f"count: expected a positive integer, got {count!r}")
    intr = scene.sensor.camera
    rays = sub_pixel_rays(intr, scene.sensor.supersample)
    sub = trace_condition(scene, rays, scene.positions[position], with_object=with_object and scene.object is not None)
    rng = np.random.default_rng(scene.seed if seed is None else seed)
    returns = Returns(sub, scene, intr.shape)
    norm = ray_norm_factor(intr)
    profile = sensor_profile(scene)
    return list(decoded_frames(returns.expectation(pattern, profile), count, profile, rng, norm, scene.noise.enabled))


def simulate_capture(scene: Scene, *, seed: int | None = None, progress: bool = False) -> CaptureSet:
    """Simulate a full capture set of ``scene`` with exact ground truth.

    Parameters
    ----------
    scene : Scene
        What to simulate (:func:`glassgauge.simulate.builtin_scene`).
    seed : int, optional
        Seed of the noise; default ``scene.seed``. Same seed, same bytes.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    CaptureSet
        ``P`` positions, each with ``n_frames`` z-depth frames (float32 mm, 0
        invalid) and one IR image per pattern for both conditions, and a
        :class:`~glassgauge.capture.GroundTruth` (module docstring; the masks
        are described in ``GroundTruth.extra["masks"]``).
    """
    if not isinstance(scene, Scene):
        raise GlassgaugeError(f"scene: expected a glassgauge.simulate.Scene, got {type(scene).__name__}")
    used_seed = scene.seed if seed is None else seed
    rng = np.random.default_rng(used_seed)
    n_pos = len(scene.positions)
    bar = None
    if progress:
        total = n_pos * 2 * (scene.n_frames + len(scene.board.pattern_names()))
        bar = tqdm(total=total, desc=f"simulate {scene.name}", unit="frame")
    recorder = Recorder.of(scene, (lambda: None) if bar is None else (lambda: bar.update(1)))
    session = _Session(scene, recorder, rng, used_seed, recording_times_s(scene.sensor_errors, n_pos))
    positions = session.record_all()
    if bar is not None:
        bar.close()
    truth = ground_truth(scene, session.mixed, session.specular, session.holes)
    return CaptureSet(
        sensor=_sensor_info(scene, recorder.profile),
        material=Material(n=scene.material.n, n_group=scene.material.n_group),
        board=scene.board,
        positions=positions,
        ground_truth=truth,
        metadata=_metadata(scene, used_seed, session.times),
    )


class _Session:
    """The recordings of one simulated session, with what the ground truth needs from them.

    ``rng`` draws the noise of every position in order, reference before
    object; ``mixed``, ``specular`` and ``holes`` collect the object
    recordings' mixed and specular pixels and hole causes.
    """

    def __init__(
        self, scene: Scene, recorder: Recorder, rng: np.random.Generator, seed: int, times: F64
    ) -> None:
        self.scene = scene
        self.recorder = recorder
        self.rng = rng
        self.seed = seed
        self.times = times
        hw = scene.sensor.camera.shape
        self.mixed: B = np.zeros(hw, dtype=bool)
        self.specular: B = np.zeros(hw, dtype=bool)
        self.holes = HoleTally(hw)
        self.sub_rays = sub_pixel_rays(scene.sensor.camera, scene.sensor.supersample)

    def record_all(self) -> list[BoardPosition]:
        """Both conditions at every board position; the object is traced once for all of them."""
        scene = self.scene
        object_subs = dict(
            enumerate(trace_conditions(scene, self.sub_rays, scene.positions, with_object=scene.object is not None))
        )
        positions = []
        for i_pos, placement in enumerate(scene.positions):
            # Popped so that its memory goes once the position is done.
            positions.append(self._record_position(i_pos, placement, object_subs.pop(i_pos)))
        return positions

    def _record_position(self, i_pos: int, placement: BoardPlacement, object_sub: SubRays) -> BoardPosition:
        scene = self.scene
        hw = scene.sensor.camera.shape
        reference_sub = trace_condition(scene, self.sub_rays, placement, with_object=False)
        reference = self.recorder.condition(
            Returns(reference_sub, scene, hw),
            self.rng,
            float(self.times[i_pos, 0]),
            dark_key=(self.seed, i_pos),
        )
        returns = Returns(object_sub, scene, hw)
        mix, spec = mixing(returns, returns.stacks(scene.depth_pattern)[1], blur_reach(scene.sensor.lens_blur_sigma_px))
        self.mixed |= mix
        self.specular |= spec
        obj = self.recorder.condition(returns, self.rng, float(self.times[i_pos, 1]), holes=self.holes)
        return BoardPosition(name=placement.name, stage_mm=placement.stage_mm, reference=reference, object=obj)


def _sensor_info(scene: Scene, profile: tof.ToFProfile) -> SensorInfo:
    return SensorInfo(
        intrinsics=scene.sensor.camera,
        name="simulated_kinect_v2",
        depth_convention="z",
        depth_scale_mm=1.0,
        emitter_baseline_mm=0.0,
        baseline_corrected=True,
        valid_range_mm=profile.valid_range_mm,
        ir_saturation=profile.ir_max,
    )


def _mount_metadata(scene: Scene) -> dict[str, object]:
    obj = scene.object
    if obj is None or scene.mount.kind == "none":
        return {"kind": "none", "front_face_coplanar_with_object_front": False}
    if obj.kind == "cylinder":
        kind, coplanar = "plinth", False
        note = "plinth under the cylinder, front face tangent to the cylinder's front line"
    else:
        kind, coplanar = "frame", obj.kind in ("plate", "wedge", "step")
        note = "frame around the glass, front face in the plane of the front vertex"
    pose = obj.pose
    normal = pose.dirs_to_camera(np.array([0.0, 0.0, -1.0]))
    return {
        "kind": kind,
        "front_face_coplanar_with_object_front": coplanar,
        "front_plane_point_mm": [float(v) for v in pose.origin],
        "front_plane_normal": [float(v) for v in normal],
        "width_mm": scene.mount.width_mm,
        "reflectance": scene.mount.reflectance,
        "in_reference_condition": False,
        "note": note,
    }


def _metadata(scene: Scene, seed: int, times: F64 | None = None) -> dict[str, object]:
    extra: dict[str, object] = {}
    if not scene.sensor_errors.ideal and times is not None:
        # When each recording was taken (s after power-on): what a real capture's timestamps give.
        extra["recordings"] = {
            p.name: {"reference": {"time_s": float(times[i, 0])}, "object": {"time_s": float(times[i, 1])}}
            for i, p in enumerate(scene.positions)
        }
        extra["sensor_errors"] = scene.sensor_errors.to_dict()
    return extra | {
        "simulator": "glassgauge.simulate",
        "scene": scene.name,
        "scene_description": scene.description,
        "seed": int(seed),
        "depth_pattern": scene.depth_pattern,
        "n_frames": scene.n_frames,
        "reference_condition": "board alone (object and mount removed)",
        "mount": _mount_metadata(scene),
        "noise": scene.noise.to_dict(),
        "supersample": scene.sensor.supersample,
        "lens_blur_sigma_px": scene.sensor.lens_blur_sigma_px,
    }


