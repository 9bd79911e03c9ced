"""The conveyor UART protocol (edge <-> AT89C51) in one namespace: its numbers, the frame codec, the messages."""

from . import constants
from .constants import *  # noqa: F403  (the numbers of proto/stripeline_proto.h, each under its own name)
from .framing import Frame, FrameDecoder, crc16, encode_frame
from .messages import Ack, Event, Hello, Message, Nak, Status, Trigger, decode_message, encode_command

__all__ = [name for name in dir(constants) if name.isupper()] + [
    "Frame", "FrameDecoder", "crc16", "encode_frame",
    "Ack", "Event", "Hello", "Message", "Nak", "Status", "Trigger", "decode_message", "encode_command",
]
