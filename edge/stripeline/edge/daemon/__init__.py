"""The edge daemon: station config, encoder pairing, part tracking, and the capture/processing threads."""
