"""Host side of the station: dashboards that subscribe to the stations over Zenoh."""
