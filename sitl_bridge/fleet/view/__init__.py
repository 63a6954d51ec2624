"""``fleet view``: the operator's browser ground station, live from MQTT or replayed from a run."""
