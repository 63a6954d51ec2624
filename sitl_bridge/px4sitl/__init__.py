"""Real PX4 SITL (SIH) instances for ``fleet sitl --autopilot px4``."""
