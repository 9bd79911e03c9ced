"""The base of the station's error types: each says what is wrong and what to do about it."""


class StripelineError(Exception):
    """Base of every error the station reports to a user (the CLI prints it without a traceback)."""


class UsageError(StripelineError):
    """The command line is wrong in a way argparse cannot see (flags that contradict): exit 2, as a usage error."""
