"""Parts on the belt: segmentation of the height map, measurements, recipe, classification and decision."""
