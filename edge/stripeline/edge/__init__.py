"""Edge side of the station: reconstruction, calibration, parts, classification, link to the MCU, daemon."""
