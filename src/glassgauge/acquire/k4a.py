"""Azure Kinect and Orbbec Femto Bolt/Mega through the K4A API (``pyk4a``, extra ``k4a``).

The depth camera streams uint16 z-depth in mm (0 invalid) and a uint16 IR
image of the same pixels (active IR: the ToF amplitude of the camera's own
850 nm light). The Orbbec Femto cameras work through Orbbec's K4A wrapper
library, which pyk4a loads in place of Microsoft's.

Intrinsics come from the device's factory calibration for the depth mode
(``calibration.get_camera_matrix(CalibrationType.DEPTH)`` and
``get_distortion_coefficients``). The SDK's lens model is the 8-coefficient
rational one (``k1..k6, p1, p2``), which capture-set v1's five Brown-Conrady
coefficients cannot hold; when ``k4..k6`` are not all zero the five are
fitted to it by linear least squares over the pixels where the rational
model is invertible (:func:`fit_brown5`), and the fit's rms in pixels is
recorded. A chessboard calibration (``glassgauge calibrate-camera``) does
better where that rms is large.

``ir_mode="passive"`` grabs the IR images in the ``PASSIVE_IR`` mode (emitter
off: the board must shine by itself, e.g. an 850 nm backlit panel), which has
the 1024 x 1024 geometry of ``WFOV_UNBINNED``; depth frames still come from
that depth mode, the device restarting between the two.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from glassgauge.acquire.device import F32, Camera, DepthFrame, check_frame, import_sdk
from glassgauge.camera import Intrinsics
from glassgauge.capture import SensorInfo
from glassgauge.errors import GlassgaugeError

__all__ = ["DEPTH_MODES", "K4ACamera", "fit_brown5"]

#: Depth mode -> (width, height, valid range mm, highest fps), from the Azure Kinect hardware specification.
DEPTH_MODES: dict[str, tuple[int, int, tuple[float, float], int]] = {
    "NFOV_2X2BINNED": (320, 288, (500.0, 5460.0), 30),
    "NFOV_UNBINNED": (640, 576, (500.0, 3860.0), 30),
    "WFOV_2X2BINNED": (512, 512, (250.0, 2880.0), 30),
    "WFOV_UNBINNED": (1024, 1024, (250.0, 2210.0), 15),
}


def fit_brown5(
    matrix: ArrayLike, dist: ArrayLike, size: tuple[int, int], step_px: int = 8
) -> tuple[tuple[float, float, float, float, float], float]:
    """Five Brown-Conrady coefficients closest to an OpenCV distortion model.

    Pixels on a grid are undistorted with the full model (``cv2.undistortPoints``, iterated to convergence),
    kept where that round-trips within 0.01 px, and ``(k1, k2, p1, p2, k3)``
    solve, in least squares, the linear system

        x_d - x = x (k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
        y_d - y = y (k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

    Parameters
    ----------
    matrix : array_like, shape (3, 3)
        Camera matrix.
    dist : array_like
        OpenCV distortion coefficients (4, 5, 8, ... values).
    size : (int, int)
        Image ``(width, height)``.

    Returns
    -------
    coeffs : tuple of 5 floats
        ``(k1, k2, p1, p2, k3)``.
    rms_px : float
        Rms distance between the two models' distorted pixels.
    """
    k = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    d = np.asarray(dist, dtype=np.float64).ravel()
    w, h = size
    u, v = np.meshgrid(np.arange(0, w, step_px, dtype=np.float64), np.arange(0, h, step_px, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=-1)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    # The default runs 5 fixed iterations; strong distortion needs them to converge.
    und = cv2.undistortPoints(pix.reshape(-1, 1, 2), k, d, None, None, None, criteria).reshape(-1, 2)
    back = cv2.projectPoints(
        np.hstack([und, np.ones((len(und), 1))]).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d
    )[0].reshape(-1, 2)
    ok = np.all(np.isfinite(back), axis=1) & (np.linalg.norm(back - pix, axis=1) < 0.01)
    if ok.sum() < 20:
        raise GlassgaugeError("the factory lens model could not be inverted on enough pixels to fit 5 coefficients")
    x, y = und[ok, 0], und[ok, 1]
    xd = (pix[ok, 0] - k[0, 2]) / k[0, 0]
    yd = (pix[ok, 1] - k[1, 2]) / k[1, 1]
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3], axis=1)
    ay = np.stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3], axis=1)
    a = np.vstack([ax, ay])
    b = np.concatenate([xd - x, yd - y])
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    res = a @ coef - b
    rms = float(np.sqrt(np.mean((res[: len(x)] * k[0, 0]) ** 2 + (res[len(x) :] * k[1, 1]) ** 2)))
    k1, k2, p1, p2, k3 = (float(c) for c in coef)
    return (k1, k2, p1, p2, k3), rms


class K4ACamera(Camera):
    """An Azure Kinect (or Orbbec Femto through its K4A wrapper) depth camera.

    Parameters
    ----------
    depth_mode : str
        One of :data:`DEPTH_MODES` (pyk4a ``DepthMode`` names).
    ir_mode : {"active", "passive"}
        IR images with the emitter on (the depth mode's IR), or in ``PASSIVE_IR``
        (only with ``WFOV_UNBINNED``, the same geometry).
    device_id : int
        Which connected device.
    name : str
        ``sensor.name`` of the capture (e.g. ``"orbbec_femto_bolt"``).
    timeout_ms : int
        Longest wait for a capture.
    sdk : module, optional
        The ``pyk4a`` module (tests pass a fake); imported on :meth:`open` otherwise.
    """

    def __init__(
        self,
        depth_mode: str = "NFOV_UNBINNED",
        ir_mode: str = "active",
        device_id: int = 0,
        name: str = "azure_kinect",
        timeout_ms: int = 2000,
        sdk: ModuleType | object | None = None,
    ) -> None:
        if depth_mode not in DEPTH_MODES:
            raise GlassgaugeError(f"depth_mode: expected one of {sorted(DEPTH_MODES)}, got {depth_mode!r}")
        if ir_mode not in ("active", "passive"):
            raise GlassgaugeError(f"ir_mode: expected 'active' or 'passive', got {ir_mode!r}")
        if ir_mode == "passive" and depth_mode != "WFOV_UNBINNED":
            raise GlassgaugeError(
                "ir_mode 'passive': the PASSIVE_IR images are 1024 x 1024 like WFOV_UNBINNED; use that depth mode"
            )
        self.depth_mode = depth_mode
        self.ir_mode = ir_mode
        self.device_id = int(device_id)
        self.name = name
        self.timeout_ms = int(timeout_ms)
        self._sdk: Any = sdk
        self._dev: Any = None
        self._mode_on: str | None = None
        self._sensor: SensorInfo | None = None
        self._fit_rms_px: float | None = None
        self.ir_saturation = 65535.0

    def _config(self, mode: str) -> Any:
        k4a = self._sdk
        fps = DEPTH_MODES.get(mode, DEPTH_MODES["WFOV_UNBINNED"])[3]
        return k4a.Config(
            color_resolution=k4a.ColorResolution.OFF,
            depth_mode=getattr(k4a.DepthMode, mode),
            camera_fps=getattr(k4a.FPS, f"FPS_{fps}"),
            synchronized_images_only=False,
        )

    def _start(self, mode: str) -> None:
        if self._mode_on == mode:
            return
        if self._dev is not None:
            self._dev.stop()
        self._dev = self._sdk.PyK4A(config=self._config(mode), device_id=self.device_id)
        self._dev.start()
        self._mode_on = mode

    def open(self) -> None:
        if self._sdk is None:
            self._sdk = import_sdk("pyk4a", "k4a", "the Azure Kinect / Orbbec Femto camera")
        self._start(self.depth_mode)
        cal = self._dev.calibration
        dtype = self._sdk.CalibrationType.DEPTH
        k = np.asarray(cal.get_camera_matrix(dtype), dtype=np.float64)
        dist = np.asarray(cal.get_distortion_coefficients(dtype), dtype=np.float64).ravel()
        w, h, valid, _ = DEPTH_MODES[self.depth_mode]
        if dist.size > 5 and np.any(dist[5:] != 0):
            coeffs, self._fit_rms_px = fit_brown5(k, dist, (w, h))
        else:
            five = np.zeros(5)
            five[: min(5, dist.size)] = dist[:5]
            coeffs = (float(five[0]), float(five[1]), float(five[2]), float(five[3]), float(five[4]))
            self._fit_rms_px = 0.0
        intr = Intrinsics(width=w, height=h, fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]),
                          cy=float(k[1, 2]), dist=coeffs)
        self._sensor = SensorInfo(intr, name=self.name, depth_convention="z", depth_scale_mm=1.0,
                                  emitter_baseline_mm=0.0, baseline_corrected=True, valid_range_mm=valid)

    def close(self) -> None:
        if self._dev is not None:
            self._dev.stop()
            self._dev = None
            self._mode_on = None

    def sensor_info(self) -> SensorInfo:
        if self._sensor is None:
            raise GlassgaugeError("K4A camera: open() it first")
        return self._sensor

    def _capture(self, mode: str) -> Any:
        if self._dev is None:
            raise GlassgaugeError("K4A camera: open() it before grabbing")
        self._start(mode)
        return self._dev.get_capture(timeout=self.timeout_ms)

    def grab_depth(self) -> DepthFrame:
        cap = self._capture(self.depth_mode)
        depth = check_frame(cap.depth, self.sensor_info().shape, "K4A depth")
        return DepthFrame(depth, float(cap.depth_timestamp_usec) * 1e-6)

    def grab_ir(self) -> F32:
        cap = self._capture("PASSIVE_IR" if self.ir_mode == "passive" else self.depth_mode)
        return check_frame(cap.ir, self.sensor_info().shape, "K4A IR")

    def device_metadata(self) -> dict[str, object]:
        meta: dict[str, Any] = {"sdk": "pyk4a", "depth_mode": self.depth_mode, "ir_mode": self.ir_mode,
                                "device_id": self.device_id, "intrinsics": "factory calibration (depth camera)",
                                "intrinsics_fit_rms_px": self._fit_rms_px}
        if self._dev is None:
            return meta
        serial = getattr(self._dev, "serial", None)
        meta["serial"] = None if serial is None else str(serial)
        # pyk4a exposes no firmware version.
        meta["firmware"] = None
        meta.update(self.status())
        return meta

    def status(self) -> dict[str, object]:
        """The sensor's temperature from the IMU sample, degrees C (None where the device has none)."""
        if self._dev is None:
            return {}
        try:
            sample = self._dev.get_imu_sample(timeout=self.timeout_ms)
        except Exception as exc:  # the IMU may be off or missing (some Femto models)
            return {"temperature_c": None, "temperature_error": str(exc) or type(exc).__name__}
        return {"temperature_c": None if sample is None else float(sample["temperature"])}
