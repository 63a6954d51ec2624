"""flight_control."""
