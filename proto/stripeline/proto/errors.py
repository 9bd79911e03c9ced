"""The base of the station's error types: each says what is wrong and what to do about it."""


class StripelineError(Exception):
    """Base of every error the station reports to a user (the CLI prints it without a traceback)."""
