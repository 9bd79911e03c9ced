"""The edge daemon: its collaborators' ports, capture, pairing, part windows, finishing, health, commands, the Station."""
