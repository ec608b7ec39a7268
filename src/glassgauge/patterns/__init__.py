"""Reference-board patterns: specification, generation, decoding, calibration."""

from glassgauge.patterns.spec import BoardPatternSpec

__all__ = ["BoardPatternSpec"]
