"""Emulated PX4 autopilot, split the way PX4 is (one module per MAVLink concern).

``link`` (UDP + pymavlink framing), ``signing``, ``receiver`` (addressing, dispatch), ``streams``
(rate tables, SET_MESSAGE_INTERVAL), ``telemetry`` (messages from the plant's truth),
``commander`` (arming, modes, failsafes), ``commands`` (one handler per MAV_CMD), ``offboard``
(SET_POSITION_TARGET_LOCAL_NED), ``navigator`` (Takeoff, Hold, Land, Return), ``params`` /
``param_protocol``, ``timesync``, ``modes`` (custom_mode encoding), ``counters`` and
``vehicle`` (one PX4 composed of all of them).
"""
