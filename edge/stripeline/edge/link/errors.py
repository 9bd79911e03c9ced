"""Typed errors of the MCU link; each message says what to check."""

from ..errors import StripelineError


class McuError(StripelineError):
    """Base of the MCU link's errors."""


class NoBoardError(McuError):
    """The serial port could not be opened."""


class WrongFirmwareError(McuError):
    """Something answers on the port, but not the stripeline conveyor firmware (or another protocol version)."""


class McuTimeout(McuError):
    """The MCU did not answer a command in time, after every retry."""


class CommandRefused(McuError):
    """The MCU answered NAK; `.nak` holds the error code."""

    def __init__(self, message: str, nak):
        super().__init__(message)
        self.nak = nak
