"""stripeline: an open structured-light inspection station (laser line and colour stripes on a conveyor)."""

__version__ = "0.1.0"
