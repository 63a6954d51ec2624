"""``[safety]`` of a fleet file -> :class:`~companion.control.safety.SafetySettings`.

Lives above both the fleet file and the pure filter (it also reads ``[link]``: what PX4 does
with a silent vehicle), so neither has to know the other. ``[safety.sweep]`` belongs to the
Monte Carlo study and is validated by ``sitl_bridge.fleet.sweep.config``; it is only skipped here.
"""

from __future__ import annotations

from companion.config import ConfigError, FleetConfig, TableReader
from companion.control.safety.settings import FilterKind, SafetySettings
from companion.settings import PX4_COM_OF_LOSS_T_S, AutopilotAction, parse_link_section


def parse_safety_section(config: FleetConfig, *, exact_ticks: bool = False) -> SafetySettings:
    """``[safety]`` of a fleet file -> :class:`SafetySettings`; one-line ConfigError on bad keys.

    ``exact_ticks``: the runner's control ticks are exactly one period apart (``fleet sim``,
    lockstep), so a broadcast command stays in force one period after its stamp; that is then
    the default of ``command_hold_s`` (0 otherwise: a realtime tick may run late, docs/safety.md).
    """
    r = TableReader(config.subsystem_tables.get("safety", {}), "safety")
    d = SafetySettings()
    period = 1.0 / config.controller.rate_hz
    kind = r.string("filter", d.filter.value, choices=[k.value for k in FilterKind])
    out = SafetySettings(
        filter=FilterKind(kind),
        k1=r.number("k1", d.k1, positive=True, maximum=100.0),
        k2=r.number("k2", d.k2, positive=True, maximum=100.0),
        detour_gain=r.number("detour_gain", d.detour_gain, non_negative=True, maximum=10.0),
        stall_speed_m_s=r.number("stall_speed_m_s", d.stall_speed_m_s, positive=True),
        share=r.number("share", d.share, positive=True, maximum=1.0),
        margin_m=r.number("margin_m", d.margin_m, non_negative=True),
        disturbance_m_s2=r.number("disturbance_m_s2", d.disturbance_m_s2, non_negative=True),
        actuation_delay_s=_seconds(r, "actuation_delay_s", d.actuation_delay_s),
        actuation_lag_s=_seconds(r, "actuation_lag_s", d.actuation_lag_s),
        actuation_delay_z_s=_seconds(r, "actuation_delay_z_s", d.actuation_delay_z_s),
        actuation_lag_z_s=_seconds(r, "actuation_lag_z_s", d.actuation_lag_z_s),
        silent_after_s=r.number("silent_after_s", d.silent_after_s, positive=True),
        silent_speed_m_s=r.number("silent_speed_m_s", d.silent_speed_m_s, non_negative=True),
        silent_brake_m_s2=r.number("silent_brake_m_s2", d.silent_brake_m_s2, positive=True),
        silent_hold_m=r.number("silent_hold_m", d.silent_hold_m, non_negative=True),
        **_silent_failsafe(config),
        command_hold_s=r.number(
            "command_hold_s", period if exact_ticks else 0.0, non_negative=True, maximum=period
        ),
        radius_m=r.number("radius_m", d.radius_m, positive=True),
        polygon_sides=r.integer("polygon_sides", d.polygon_sides, minimum=8, maximum=64),
    )
    if r.has("sweep"):
        r.raw("sweep")  # the Monte Carlo study's own table (sitl_bridge.fleet.sweep.config)
    r.done()
    floor = config.fleet.safety_distance_m + out.margin_m
    if out.radius_m <= floor:
        raise ConfigError(
            f"safety.radius_m: must exceed safety_distance_m + margin_m ({floor:g} m), "
            f"got {out.radius_m:g}"
        )
    return out


def _silent_failsafe(config: FleetConfig) -> dict:
    """What PX4 does with a vehicle whose companion fell silent, from the fleet's ``[link]``."""
    link = parse_link_section(config, read_key=False)
    timeout = link.offboard_loss_timeout_s or PX4_COM_OF_LOSS_T_S
    return {
        "silent_stops": link.offboard_loss_action in (AutopilotAction.HOLD, AutopilotAction.LAND),
        "silent_loss_timeout_s": timeout + 1.0 / config.controller.rate_hz,
    }


def _seconds(r: TableReader, name: str, default: float) -> float:
    return r.number(name, default, non_negative=True, maximum=1.0)
