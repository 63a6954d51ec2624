"""What stands in for the real world: physics, a PX4-like autopilot, wind, the harness."""
