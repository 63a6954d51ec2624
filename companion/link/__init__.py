"""The autopilot link: MAVLink 2 over UDP or serial, with PX4's rules on top."""
