"""The station's error types: each says what is wrong and what to do about it."""


class StripelineError(Exception):
    """Base of every error the station reports to a user (the CLI prints it without a traceback)."""


class CalibrationError(StripelineError):
    """A calibration file is missing, unreadable or implausible; the message names the field."""


class RecordingError(StripelineError):
    """A scan recording is malformed; the message names the file and, where it applies, the row."""


class RecipeError(StripelineError):
    """A recipe file is malformed; the message names the class or measurement at fault."""
