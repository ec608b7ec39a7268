"""glassgauge: full-surface thickness of transparent plates with a CW-ToF camera.

Data flow (one module or subpackage per stage)::

    capture -> patching (depth preparation) -> patterns (board decoding and
    calibration) -> reconstruct (light paths, surfaces, thickness) -> report

``camera`` and ``tof`` hold the sensor models, ``simulate`` produces capture
sets with exact ground truth, ``metrics`` compares results with it and ``cli``
is the ``glassgauge`` command.

Dtype policy: geometry and reconstruction compute in float64; images and
stacks (depth, IR) are float32 in memory and on disk; masks are bool. Lengths
are millimetres, angles radians, image arrays ``(H, W)`` and stacks
``(N, H, W)``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("glassgauge")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from glassgauge.errors import GlassgaugeError

__all__ = ["GlassgaugeError", "__version__"]
