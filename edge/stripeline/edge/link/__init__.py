"""The edge's link to the AT89C51 conveyor controller: the McuLink driver, its events and `stripeline mcu` commands."""

from .driver import McuLink
from .errors import CommandRefused, McuError, McuTimeout, NoBoardError, WrongFirmwareError
from .events import (CaptureEvent, CaptureMissed, EventSink, FaultEvent, GateEdge, LinkEvent, LinkFault, LostEvent,
                     McuReset, TriggerPulse)
from .transport import PortOpener, SerialPort

__all__ = [
    "McuLink", "GateEdge", "TriggerPulse", "CaptureEvent", "CaptureMissed", "FaultEvent", "McuReset", "LostEvent", "LinkFault", "LinkEvent", "EventSink",
    "PortOpener", "SerialPort",
    "McuError", "NoBoardError", "WrongFirmwareError", "McuTimeout", "CommandRefused",
]
