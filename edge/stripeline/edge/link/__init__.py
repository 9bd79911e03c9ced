"""The edge's link to the AT89C51 conveyor controller: protocol codec, driver and `stripeline mcu` commands."""

from .driver import FaultEvent, GateEdge, LostEvent, McuLink, McuReset, TriggerPulse
from .errors import CommandRefused, McuError, McuTimeout, NoBoardError, WrongFirmwareError

__all__ = [
    "McuLink", "GateEdge", "TriggerPulse", "FaultEvent", "McuReset", "LostEvent",
    "McuError", "NoBoardError", "WrongFirmwareError", "McuTimeout", "CommandRefused",
]
