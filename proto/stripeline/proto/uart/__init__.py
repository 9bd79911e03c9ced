"""The conveyor UART protocol (edge <-> AT89C51) in one namespace: its numbers, the frame codec, the messages."""

from .constants import *  # noqa: F401,F403  (the numbers of proto/stripeline_proto.h, each under its own name)
from .framing import Frame, FrameDecoder, crc16, encode_frame  # noqa: F401
from .messages import Ack, Event, Hello, Message, Nak, Status, Trigger, decode_message, encode_command  # noqa: F401
