"""Which telemetry each link streams and when: PX4's per-mode rate tables, scheduled on sim time.

PX4 configures every MAVLink instance with a mode: the API/offboard link a companion uses runs
"onboard" rates, the ground-station link "normal" ones (raised to 50 Hz for position and attitude
in SITL). Clients change a stream with SET_MESSAGE_INTERVAL (0 = back to default, -1 = off) and
ask for one message with REQUEST_MESSAGE. Schedules count integer microseconds of the bridge's
clock, so a lockstep run emits exactly the same messages at the same simulated instants.
"""

from __future__ import annotations

from types import MappingProxyType

ONBOARD_RATES_HZ = MappingProxyType(
    {
        "HEARTBEAT": 1.0,
        "ATTITUDE": 100.0,
        "ATTITUDE_QUATERNION": 50.0,
        "LOCAL_POSITION_NED": 30.0,
        "ODOMETRY": 30.0,
        "GLOBAL_POSITION_INT": 50.0,
        "HIGHRES_IMU": 50.0,
        "TIMESYNC": 10.0,
        "ALTITUDE": 10.0,
        "VFR_HUD": 10.0,
        "POSITION_TARGET_LOCAL_NED": 10.0,
        "SYS_STATUS": 5.0,
        "EXTENDED_SYS_STATE": 5.0,
        "SYSTEM_TIME": 1.0,
        "ESTIMATOR_STATUS": 1.0,
        "GPS_GLOBAL_ORIGIN": 1.0,
        "GPS_RAW_INT": 5.0,
        "PING": 1.0,
        "HOME_POSITION": 0.5,
        "BATTERY_STATUS": 0.5,
        "WIND_COV": 10.0,
    }
)
"""PX4's onboard-mode (API link, port 14580+i) stream rates (px4-facts); GPS_RAW_INT streams at
the simulated receiver's 5 Hz; WIND_COV only once there is a wind estimate
(:mod:`.wind_estimate`)."""

GCS_RATES_HZ = MappingProxyType(
    {
        "HEARTBEAT": 1.0,
        "ATTITUDE": 50.0,
        "ATTITUDE_QUATERNION": 50.0,
        "LOCAL_POSITION_NED": 50.0,
        "GLOBAL_POSITION_INT": 50.0,
        "POSITION_TARGET_LOCAL_NED": 50.0,
        "VFR_HUD": 4.0,
        "ALTITUDE": 1.0,
        "SYS_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 1.0,
        "SYSTEM_TIME": 1.0,
        "TIMESYNC": 1.0,
        "GPS_RAW_INT": 1.0,
        "GPS_GLOBAL_ORIGIN": 0.1,
        "HOME_POSITION": 0.5,
        "BATTERY_STATUS": 0.5,
        "ESTIMATOR_STATUS": 0.5,
        "PING": 0.1,
        "WIND_COV": 0.5,
    }
)
"""Normal-mode (GCS link, port 18570+i) rates, with SITL's 50 Hz for position and attitude."""


class StreamSchedule:
    """Due times of one link's streams, in integer microseconds of the bridge clock."""

    def __init__(
        self, defaults_hz: MappingProxyType, streamable: frozenset[str], phase_us: int = 0
    ) -> None:
        """``phase_us`` delays every stream's first emission by that much modulo its interval:
        vehicles of one bridge get different phases so their 50 Hz streams do not all land on
        the same ticks (PX4 instances are not synchronised either)."""
        self._default_us = {name: round(1e6 / hz) for name, hz in defaults_hz.items()}
        self._streamable = streamable
        self._interval_us: dict[str, int] = dict(self._default_us)
        self._next_us = {name: phase_us % us for name, us in self._interval_us.items()}

    def due(self, now_us: int) -> list[str]:
        """Streams to emit at ``now_us`` (each at most once; late ones do not burst)."""
        out = []
        for name, next_us in self._next_us.items():
            if now_us >= next_us:
                out.append(name)
                following = next_us + self._interval_us[name]
                self._next_us[name] = (
                    following if following > now_us else now_us + (self._interval_us[name])
                )
        return out

    def interval_us(self, name: str) -> int:
        """Current interval, -1 when the stream is off (MESSAGE_INTERVAL's convention)."""
        return self._interval_us.get(name, -1)

    def set_interval(self, name: str, interval_us: int, now_us: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics; False when ``name`` cannot be streamed."""
        if name not in self._streamable:
            return False
        if interval_us == 0:
            interval_us = self._default_us.get(name, -1)
        if interval_us < 0:
            self._interval_us.pop(name, None)
            self._next_us.pop(name, None)
            return True
        self._interval_us[name] = interval_us
        self._next_us[name] = min(self._next_us.get(name, now_us), now_us + interval_us)
        return True

    def active(self) -> dict[str, int]:
        return dict(self._interval_us)
