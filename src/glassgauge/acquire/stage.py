"""Moving the board: a typed reading, or a serial G-code stage.

A stage's :meth:`Stage.move_to` puts the board at a reading (mm along the
stage axis) and returns the reading it reports; that reading goes into the
capture's ``positions[].stage_mm``, and the session checks it against the move
the depth frames measure (:func:`glassgauge.acquire.gates.board_moved`).

- :class:`TypedStage`: the operator moves the board by hand (or with any
  stage) and types the reading.
- :class:`GcodeStage`: a stage driven by G-code over a serial port, for
  firmware that answers ``M400`` and ``M114`` (Marlin, RepRapFirmware,
  Klipper; GRBL does not): ``G21`` (mm), ``G90`` (absolute),
  ``G1 X... F...``, ``M400`` (wait until the move is done), ``M114`` (report
  the position). Opened with pyserial (extra ``stage``), or on any object
  with ``write(bytes)``, ``readline() -> bytes`` and ``close()``.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from typing import Protocol

from glassgauge.acquire.device import import_sdk
from glassgauge.acquire.operator import Action, Operator
from glassgauge.errors import GlassgaugeError

__all__ = ["GcodeStage", "SerialPort", "Stage", "TypedStage"]


class Stage(ABC):
    """Moves the board along the camera's view."""

    @abstractmethod
    def move_to(self, stage_mm: float) -> float:
        """Move to ``stage_mm``; returns the reading after the move, mm."""

    def close(self) -> None:  # noqa: B027 - most stages hold nothing to release
        """Release the stage."""


class TypedStage(Stage):
    """The operator moves the board and types the stage reading."""

    def __init__(self, operator: Operator) -> None:
        self.operator = operator

    def move_to(self, stage_mm: float) -> float:
        self.operator.request(
            Action("move_board", f"Move the board to {stage_mm:g} mm on the stage (keep it facing the camera).")
        )
        return self.operator.read_number("Type the stage reading after the move, mm")


class SerialPort(Protocol):
    """What :class:`GcodeStage` needs of a serial port (pyserial's ``Serial`` has it)."""

    def write(self, data: bytes) -> int | None: ...

    def readline(self) -> bytes: ...

    def close(self) -> None: ...


_POS_RE = re.compile(r"\b([XYZ]):\s*(-?\d+(?:\.\d*)?)")


class GcodeStage(Stage):
    """A serial G-code stage.

    Parameters
    ----------
    port : str or SerialPort
        Device name for pyserial (``"/dev/ttyUSB0"``, ``"COM3"``) or an open port.
    axis : {"X", "Y", "Z"}
        The axis that moves the board.
    feed_mm_min : float
        Feed rate of the moves, mm/min.
    baudrate : int
        Serial speed when ``port`` is a name.
    tolerance_mm : float
        Largest accepted difference between the target and the reported position.
    max_lines : int
        Lines read while waiting for one ``ok`` before giving up (the port's
        read timeout bounds each line).
    """

    def __init__(
        self,
        port: str | SerialPort,
        axis: str = "X",
        feed_mm_min: float = 600.0,
        baudrate: int = 115200,
        tolerance_mm: float = 0.05,
        max_lines: int = 200,
    ) -> None:
        if axis not in ("X", "Y", "Z"):
            raise GlassgaugeError(f"axis: expected 'X', 'Y' or 'Z', got {axis!r}")
        if not feed_mm_min > 0:
            raise GlassgaugeError(f"feed_mm_min: expected a positive feed rate, got {feed_mm_min!r}")
        if not tolerance_mm > 0:
            raise GlassgaugeError(f"tolerance_mm: expected > 0, got {tolerance_mm!r}")
        self.axis = axis
        self.feed_mm_min = float(feed_mm_min)
        self.tolerance_mm = float(tolerance_mm)
        self.max_lines = int(max_lines)
        if isinstance(port, str):
            serial = import_sdk("serial", "stage", "the serial G-code stage")
            self.port: SerialPort = serial.Serial(port, baudrate=baudrate, timeout=5.0)
        else:
            self.port = port
        self.send("G21")
        self.send("G90")

    def send(self, command: str) -> list[str]:
        """Send one G-code line and wait for ``ok``; returns the lines before it."""
        self.port.write((command + "\n").encode("ascii"))
        lines: list[str] = []
        for _ in range(self.max_lines):
            line = self.port.readline().decode("ascii", errors="replace").strip()
            if not line:
                continue
            low = line.lower()
            if low.startswith("ok"):
                return lines
            if low.startswith(("error", "!!", "alarm")):
                raise GlassgaugeError(f"stage: {command!r} was refused: {line!r} (home the stage or check limits)")
            lines.append(line)
        raise GlassgaugeError(f"stage: no 'ok' after {command!r} (is the port right and the controller on?)")

    def position_mm(self) -> float:
        """The axis position the controller reports (``M114``)."""
        for line in self.send("M114"):
            values = dict(_POS_RE.findall(line.split("Count")[0]))
            if self.axis in values:
                return float(values[self.axis])
        raise GlassgaugeError(f"stage: M114 did not report the {self.axis} position")

    def move_to(self, stage_mm: float) -> float:
        self.send(f"G1 {self.axis}{stage_mm:.3f} F{self.feed_mm_min:.0f}")
        self.send("M400")
        reading = self.position_mm()
        if abs(reading - stage_mm) > self.tolerance_mm:
            raise GlassgaugeError(
                f"stage: asked for {stage_mm:.3f} mm, the controller reports {reading:.3f} mm "
                f"(more than {self.tolerance_mm} mm off): check for a stall or a limit switch"
            )
        return reading

    def close(self) -> None:
        self.port.close()
