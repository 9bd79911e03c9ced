"""The edge's link to the AT89C51 conveyor controller: protocol codec, driver and `stripeline mcu` commands."""
