"""The colour-stripe head: one shot per part decoded, moved into the laser's belt frame, rasterised and measured."""
