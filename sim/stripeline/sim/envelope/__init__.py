"""Issue 10's independent oracle: random envelope scenes with exact truth, and a physical renderer sharing no pipeline geometry."""

from .render import EnvelopeScan, render_scan, write_recording
from .scene import EnvelopePart, EnvelopeScene, random_scene

__all__ = ["EnvelopePart", "EnvelopeScene", "EnvelopeScan", "random_scene", "render_scan", "write_recording"]
