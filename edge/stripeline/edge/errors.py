"""The edge's error types for its files: each message names the file, the field and what to do."""

from stripeline.proto.errors import StripelineError

__all__ = ["StripelineError", "CalibrationError", "RecordingError", "RecipeError"]


class CalibrationError(StripelineError):
    """A calibration file is missing, unreadable or implausible; the message names the field."""


class RecordingError(StripelineError):
    """A scan recording is malformed; the message names the file and, where it applies, the row."""


class RecipeError(StripelineError):
    """A recipe file is malformed; the message names the class or measurement at fault."""
