"""What the view knows about a live fleet: each vehicle's newest state, status and acks.

:class:`LiveFleet` is fed raw MQTT messages (:meth:`LiveFleet.on_message`) and answers
:meth:`LiveFleet.snapshot`, the one JSON document the page draws (the replay produces the same
shape, ``replay.py``). No I/O and no clock of its own: the caller passes wall-clock times, so
the model is tested without a broker or a browser.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from companion.config import FleetConfig
from sitl_bridge.fleet.view.geometry import closest_pair, convex_hull
from sitl_bridge.fleet.view.meshloss import LinkRules, MeshLoss
from sitl_bridge.fleet.view.wire import (
    WireError,
    parse_ack,
    parse_status,
    parse_telemetry,
    split_topic,
)

AIRBORNE_M = 0.2
"""Height above which a vehicle counts for the separation banner (on the ground they sit close)."""
_COMMAND_LOG = 20
WIND_STALE_S = 5.0
"""A wind estimate this much older than its autopilot's newest state (``behind_s``; without it,
its age at the companion plus the telemetry's) is none: the autopilot stopped sending it. PX4
streams it at 10 Hz, and a lockstep fleet on a loaded box may run at 0.1 of real time; a
lockstep clock standing still ages neither (a silent vehicle is the lost rule's)."""


@dataclass(frozen=True)
class FleetInfo:
    """The fleet file's facts the view needs, for live and replay alike."""

    name: str
    """Fleet name (the MQTT topic level)."""
    ids: tuple[str, ...]
    """Vehicle ids in fleet-file order."""
    roles: dict[str, str]
    """Vehicle id -> ``leader`` / ``follower``."""
    safety_distance_m: float
    """The fleet's safety distance, m."""

    @classmethod
    def from_config(cls, config: FleetConfig) -> FleetInfo:
        return cls(
            config.fleet.name,
            config.ids,
            {v.id: v.role.value for v in config.vehicles},
            config.fleet.safety_distance_m,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "fleet": self.name,
            "ids": list(self.ids),
            "roles": self.roles,
            "safety_distance_m": self.safety_distance_m,
        }


@dataclass
class _Vehicle:
    telemetry: dict[str, Any] | None = None
    received_wall: float | None = None
    status: dict[str, Any] | None = None


@dataclass
class _Command:
    id: str
    action: str
    target: str
    expected: tuple[str, ...]
    sent_wall: float
    acks: dict[str, str] = field(default_factory=dict)
    done: bool = False
    error: str | None = None


class LiveFleet:
    """The live state; one per ``fleet view --mqtt`` process."""

    def __init__(
        self, info: FleetInfo, *, lost_after_s: float = 3.0, links: LinkRules | None = None
    ) -> None:
        self.info = info
        self.lost_after_s = lost_after_s
        self.mesh_loss = MeshLoss(links or LinkRules())
        """Per-neighbour loss over the recent window (:mod:`.meshloss`)."""
        self._vehicles = {vid: _Vehicle() for vid in info.ids}
        self._commands: deque[_Command] = deque(maxlen=_COMMAND_LOG)
        self.messages = 0
        self.malformed = 0
        self.last_error = ""
        self.version = 0
        """Bumped on every accepted message: the pusher sends a snapshot when it moved."""
        self.arrival_lag_s: deque[float] = deque(maxlen=4096)
        """Recent telemetry's age on arrival (now - its ``wall_time``): the bus's own delay."""

    # -- input -------------------------------------------------------------------------------

    def on_message(self, topic: str, payload: bytes, now: float) -> bool:
        """Take one message of the fleet's topics; False (counted, one line kept) if refused."""
        self.messages += 1
        where = split_topic(topic, self.info.name)
        if where is None or where[1] not in ("telemetry", "status", "ack"):
            return False  # commands and other fleets' topics are not ours to draw
        vid, kind = where
        try:
            if vid not in self._vehicles:
                raise WireError(f"vehicle {vid[:64]!r} is not in the fleet file")
            if kind == "telemetry":
                tm = self._vehicles[vid].telemetry = parse_telemetry(payload)
                self._vehicles[vid].received_wall = now
                if tm["wall_time"] is not None:
                    self.arrival_lag_s.append(now - tm["wall_time"])
                if "peers" in tm["mesh"]:
                    self.mesh_loss.update(vid, tm["mesh"]["peers"], now)
            elif kind == "status":
                self._vehicles[vid].status = parse_status(payload)
            else:
                self._on_ack(vid, parse_ack(payload))
        except WireError as exc:
            self.malformed += 1
            self.last_error = f"{topic[:120]}: {exc}"
            return False
        self.version += 1
        return True

    def _on_ack(self, vid: str, ack: dict[str, Any]) -> None:
        for command in self._commands:
            if command.id == ack["id"]:
                command.acks[vid] = "ok" if ack["ok"] else f"refused: {ack['error'] or ''}"
                command.done = set(command.acks) >= set(command.expected)
                return
        if ack["id"] is not None:  # another operator's (fleet command): shown all the same
            self._commands.append(
                _Command(
                    ack["id"], ack["command"] or "?", vid, (vid,), math.nan, {vid: _verdict(ack)}
                )
            )

    def note_sent(self, command_id: str, action: str, vehicle: str | None, now: float) -> None:
        """A command this process published (the acks come back through :meth:`on_message`;
        one that came before this note is kept)."""
        expected = self.info.ids if vehicle is None else (vehicle,)
        early = {}
        for c in list(self._commands):
            if c.id == command_id:
                early.update(c.acks)
                self._commands.remove(c)
        command = _Command(command_id, action, vehicle or "fleet", tuple(expected), now, early)
        command.done = bool(expected) and set(early) >= set(expected)
        self._commands.append(command)
        self.version += 1

    def note_finished(self, command_id: str, acks: dict[str, dict]) -> None:
        """The sender stopped waiting, with the acks it collected: the rest are silent."""
        for command in self._commands:
            if command.id == command_id:
                for vid, ack in acks.items():
                    command.acks.setdefault(vid, _verdict(ack))
                command.done = True
        self.version += 1

    def note_failed(self, action: str, vehicle: str | None, error: str, now: float) -> None:
        """A command that could not be sent at all (broker unreachable)."""
        self._commands.append(_Command("-", action, vehicle or "fleet", (), now, {}, True, error))
        self.version += 1

    # -- output ------------------------------------------------------------------------------

    def snapshot(self, now: float) -> dict[str, Any]:
        vehicles: dict[str, dict[str, Any]] = {}
        for vid, v in self._vehicles.items():
            vehicles[vid] = self._vehicle(vid, v, now)
        snap = frame_summary(self.info, vehicles)
        snap["mode"] = "live"
        snap["banners"] = banners(self.info, vehicles, snap["closest"], self.mesh_loss.rules)
        snap["commands"] = [_command_json(c) for c in self._commands]
        snap["input"] = {
            "messages": self.messages,
            "malformed": self.malformed,
            "last_error": self.last_error,
        }
        return snap

    def _vehicle(self, vid: str, v: _Vehicle, now: float) -> dict[str, Any]:
        out: dict[str, Any] = {"id": vid, "role": self.info.roles[vid]}
        status = v.status or {}
        age = None if v.received_wall is None else max(0.0, now - v.received_wall)
        out["status"] = status.get("status", "unknown")
        out["age_s"] = age
        out["seen"] = v.telemetry is not None
        if v.telemetry is not None:
            out.update(vehicle_fields(v.telemetry))
            wind = out["wind"]
            if wind is not None and _wind_stale(wind, age):
                out["wind"] = None  # the autopilot stopped sending it: no estimate now
        out["mesh_links"] = self.mesh_loss.links(vid)
        # A clean exit (landed, mission over) is offline but not lost; a dead companion's last
        # will (clean: false) or silence while it should be talking is.
        died = out["status"] == "offline" and status.get("clean") is not True
        silent = age is not None and age > self.lost_after_s and out.get("phase") != "done"
        out["lost"] = died or (silent and out["status"] != "offline")
        return out


def _wind_stale(wind: dict[str, Any], telemetry_age: float | None) -> bool:
    if wind["behind_s"] is not None:
        return wind["behind_s"] > WIND_STALE_S
    return (wind["age_s"] or 0.0) + (telemetry_age or 0.0) > WIND_STALE_S


def vehicle_fields(tm: dict[str, Any]) -> dict[str, Any]:
    """Telemetry -> the per-vehicle fields drawn (shared with the replay's rows)."""
    error, gains, link, mesh = tm.get("error"), tm.get("gains"), tm["link"], tm["mesh"]
    return {
        "t": tm["t"],
        "phase": tm["mode"],
        "position": tm.get("position"),
        "velocity": tm.get("velocity"),
        "desired": tm.get("desired"),
        "error_m": _norm(error[:3]) if error else None,
        "gain": max((g for g in gains if g is not None), default=None) if gains else None,
        "autopilot_mode": link.get("autopilot_mode"),
        "armed": link.get("armed"),
        "link": link,
        "mesh": mesh,
        "errors": tm["errors"],
        "degradation": tm.get("degradation"),
        "safety_interventions": tm.get("safety_interventions"),
        "seq": tm.get("seq"),
        "wall_time": tm.get("wall_time"),
        "wind": tm.get("wind"),
    }


def frame_summary(
    info: FleetInfo, vehicles: dict[str, dict[str, Any]], wind_source: str = "estimate"
) -> dict[str, Any]:
    """Mission time, the leaders' hull, the closest pair, the wind: what live and replay
    share. ``wind_source``: ``estimate`` (the autopilots', live) or ``truth`` (states.csv)."""
    placed = {
        vid: v["position"]
        for vid, v in vehicles.items()
        if v.get("position") is not None and None not in v["position"] and not v.get("lost")
    }
    hull = convex_hull([(p[0], p[1]) for vid, p in placed.items() if info.roles[vid] == "leader"])
    airborne = {vid: p for vid, p in placed.items() if p[2] > AIRBORNE_M}
    pair = closest_pair(airborne)
    closest = None
    if pair is not None:
        a, b, d = pair
        closest = {"a": a, "b": b, "d": d, "below": d < info.safety_distance_m}
    times = [v["t"] for v in vehicles.values() if v.get("t") is not None]
    return {
        "t": max(times) if times else None,
        "vehicles": vehicles,
        "hull": [list(p) for p in hull],
        "closest": closest,
        "wind": fleet_wind(vehicles, wind_source),
    }


def fleet_wind(vehicles: dict[str, dict[str, Any]], source: str) -> dict[str, Any] | None:
    """The mean of the vehicles' wind (those not lost that have one), or None: no estimate.
    Speed and compass directions are horizontal (``toward_deg``: where it blows, 0 = north)."""
    vectors = [
        v["wind"]["velocity"] for v in vehicles.values() if v.get("wind") and not v.get("lost")
    ]
    if not vectors:
        return None
    mean = [sum(w[k] for w in vectors) / len(vectors) for k in range(3)]
    toward = math.degrees(math.atan2(mean[0], mean[1])) % 360.0
    return {
        "velocity": mean,
        "speed": math.hypot(mean[0], mean[1]),
        "toward_deg": toward,
        "from_deg": (toward + 180.0) % 360.0,
        "vehicles": len(vectors),
        "source": source,
    }


def banners(
    info: FleetInfo,
    vehicles: dict[str, dict[str, Any]],
    closest: dict | None,
    links: LinkRules | None = None,
) -> list[dict[str, str]]:
    """The warnings: a vehicle lost, a pair below the safety distance, a mesh neighbour lost or
    a mesh link's loss above ``links.threshold`` over its window."""
    out = []
    for vid, v in vehicles.items():
        if v.get("lost"):
            why = "offline" if v.get("status") == "offline" else f"silent {v['age_s']:.1f} s"
            out.append({"kind": "lost", "vehicle": vid, "text": f"{vid} lost ({why})"})
    if closest is not None and closest["below"]:
        out.append(
            {
                "kind": "separation",
                "vehicle": closest["a"],
                "text": f"{closest['a']}-{closest['b']} at {closest['d']:.2f} m, below the "
                f"safety distance {info.safety_distance_m:g} m",
            }
        )
    for vid, v in vehicles.items():
        lost = (v.get("mesh") or {}).get("lost") or []
        if lost and not v.get("lost"):
            out.append(
                {"kind": "mesh", "vehicle": vid, "text": f"{vid}: mesh lost {', '.join(lost)}"}
            )
    for vid, v in vehicles.items():
        if links is None or v.get("lost"):
            continue
        for sender, (loss, _total, _n, degraded) in sorted((v.get("mesh_links") or {}).items()):
            if degraded and sender not in lost_ids(v):
                text = (
                    f"{vid}: mesh link from {sender} degraded, {100 * loss:.0f} % lost "
                    f"over {links.window_s:g} s (threshold {100 * links.threshold:g} %)"
                )
                out.append({"kind": "mesh_link", "vehicle": vid, "text": text})
    return out


def lost_ids(v: dict[str, Any]) -> list[str]:
    return (v.get("mesh") or {}).get("lost") or []


def _verdict(ack: dict[str, Any]) -> str:
    return "ok" if ack["ok"] else f"refused: {ack['error'] or ''}"


def _command_json(c: _Command) -> dict[str, Any]:
    silent = [vid for vid in c.expected if vid not in c.acks] if c.done else []
    return {
        "id": c.id,
        "action": c.action,
        "target": c.target,
        "sent_wall": None if math.isnan(c.sent_wall) else c.sent_wall,
        "acks": dict(c.acks),
        "silent": silent,
        "done": c.done,
        "error": c.error,
    }


def _norm(v: list[float | None]) -> float | None:
    if any(x is None for x in v):
        return None
    return math.sqrt(sum(x * x for x in v))  # type: ignore[operator]
