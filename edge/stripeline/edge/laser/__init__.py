"""Sheet-of-light reconstruction: peaks per column, triangulation, profiles placed by encoder, height maps."""

from .geometry import BeltMap
from .peaks import PeakExtractor, PeakParams, extract_peaks
from .scan import HeightMap, Profile, ScanBuilder, ScanParams
from .triangulate import Triangulator

__all__ = ["BeltMap", "PeakExtractor", "PeakParams", "extract_peaks", "HeightMap", "Profile", "ScanBuilder",
           "ScanParams", "Triangulator"]
