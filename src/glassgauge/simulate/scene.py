"""Simulation scenes: everything a simulated capture session depends on, as data.

A :class:`Scene` is a frozen dataclass with a plain-JSON form
(:meth:`Scene.to_dict`, :meth:`Scene.from_dict`, :func:`load_scene`): sensor,
object and its pose, material, mount, board patterns and positions,
radiometry, noise settings, number of depth frames and seed. All positions are
in the camera frame (camera at the origin, emitter co-located), mm.

One file per job, all names re-exported here: the parts in
:mod:`~glassgauge.simulate.specs`, the scene itself and its JSON round trip in
:mod:`~glassgauge.simulate.scene_spec`, the built-in scenes and
:func:`load_scene` in :mod:`~glassgauge.simulate.catalog`.

Radiometric defaults (documented assumptions, not measurements):

- ``amplitude_at_1m = 320``: the ToF amplitude (libfreenect2 units) of a
  Lambertian surface of reflectance 1 seen at 1000 mm, normal incidence. The
  white board (0.85) at 1 m then has ``a = 272``, where the sensor model's
  single-frame noise is ``tof.distance_sigma_mm(272) = 1.47`` mm, a little
  above the 1.3 mm that Fankhauser et al. (2015) measured at 1 m after the
  driver's filtering (which the sensor model does not apply).
- Board reflectance at 860 nm: white 0.85, black 0.08 (matte print or an LCD
  panel seen in the near infrared); the pattern value ``R`` in [0, 1] of
  :func:`glassgauge.patterns.board_reflectance` maps to
  ``black + (white - black) R``.
- Specular lobe of the glass surfaces: at normal incidence the front-surface
  return is ``specular_ratio = 80`` times the return of the white board at
  the same distance (for ``plate30`` at normal incidence 165 and 228 times
  the white board's return seen through the plate at the near and far
  position; docs/physics.md section 2: 100-250) and falls off as
  ``R(theta)/R(0) cos^2(pi theta / (2 theta_max))`` up to ``theta_max = 2.5 deg``
  and is exactly 0 beyond (emitter size, surface figure and lens flare lumped
  together; ``theta`` is the angle between the ray and the surface normal).
  It saturates the sensor within about 1.6 deg of normal incidence.
- Beyond the board: a background wall at 5000 mm (outside the 4500 mm range:
  out-of-range holes, as in a room), reflectance 0.5.

Off by default: board-glass interreflection (``multipath_gain = 0``) and
systematic "wiggling" (``wiggle_amplitude_mm = 0``); see :class:`NoiseSpec`.
"""

from glassgauge.simulate.catalog import SCENE_NAMES, VARIANT_SUFFIXES, builtin_scene, load_scene
from glassgauge.simulate.scene_spec import Scene
from glassgauge.simulate.specs import (
    BoardPlacement,
    MaterialSpec,
    NoiseSpec,
    Radiometry,
    SensorSpec,
    scale_intrinsics,
)

__all__ = [
    "SCENE_NAMES",
    "VARIANT_SUFFIXES",
    "BoardPlacement",
    "MaterialSpec",
    "NoiseSpec",
    "Radiometry",
    "Scene",
    "SensorSpec",
    "builtin_scene",
    "load_scene",
    "scale_intrinsics",
]
