"""glassgauge: full-surface thickness of transparent plates with a CW-ToF camera.

Data flow of :func:`glassgauge.pipeline.measure` (docs/architecture.md)::

    capture                     capture.read_capture -> CaptureSet
      -> depth and holes        reconstruct.depth_stack_to_path, patching.detect_holes/detect_specular
      -> decode and board       patterns.decode_board, reconstruct.light_paths_from_capture
         calibration            (patterns.calibrate_board per board position)
      -> light paths            reconstruct.LightPaths (V1, B_k, V2, D per pixel)
      -> fill                   reconstruct.fill_light_paths (excess path E = D - B1.V1, patching.fill)
      -> solve                  reconstruct.reconstruct, reconstruct.choose_fill (re-solve policy)
      -> thickness and          reconstruct.Reconstruction
         uncertainty
      -> report                 measurement.Measurement, report.write_outputs

``camera`` holds the camera model, ``tof`` the ToF sensor model of the
simulator, ``simulate`` produces capture sets with exact ground truth,
``demo`` runs a simulated scene end to end, ``metrics`` compares results with
it and ``cli`` is the ``glassgauge`` command. The physics is in
docs/physics.md.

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
