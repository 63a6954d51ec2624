"""``fleet command FLEET land|hold|start``: one operator command, stamped and signed, and its acks.

The fleet file says how: ``[mqtt] url`` (or ``--mqtt``), the CA for ``mqtts://``, and the
command rules (``command_lifetime_s``; ``command_auth = "hmac"`` with its key signs). The command
goes to one vehicle (``--vehicle``) or the whole fleet; every addressed vehicle must ack it
within ``--wait-ack`` seconds. One line per vehicle is printed. Exit 0 when every vehicle acked
``ok``, 1 when one refused or stayed silent, 2 for bad input, 3 when the broker is unreachable.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import secrets
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from companion.config import ConfigError, FleetConfig, load_fleet_config

if TYPE_CHECKING:  # the MQTT client and the bus are imported where used: `fleet`'s parser
    import aiomqtt  # builds this command's arguments for every command (issue 11)

    from companion.bus.settings import MqttSettings

EXIT_OK, EXIT_REFUSED, EXIT_BROKER = 0, 1, 3
ACTIONS = ("land", "hold", "start")


def add_parser(sub) -> None:
    c = sub.add_parser(
        "command", help="send an operator command (stamped, signed per the fleet file) + acks"
    )
    c.add_argument("config", type=Path)
    c.add_argument("action", choices=ACTIONS)
    c.add_argument("--vehicle", metavar="ID", help="only this vehicle (default: the fleet)")
    c.add_argument("--mqtt", metavar="URL", help="broker (default: [mqtt] url)")
    c.add_argument("--lifetime", type=float, metavar="S", help="default [mqtt] command_lifetime_s")
    c.add_argument("--wait-ack", type=float, default=10.0, metavar="S", help="default 10")
    c.add_argument("--username", help="operator's broker user (default: [mqtt] username)")
    c.add_argument("--password-file", type=Path, help="its password (first line)")


def run(args) -> int:
    import aiomqtt

    from companion.bus.messages import MAX_LIFETIME_S

    config = load_fleet_config(args.config)
    settings = operator_settings(config, args)
    lifetime = settings.command_lifetime_s if args.lifetime is None else args.lifetime
    if not (math.isfinite(lifetime) and 0.0 < lifetime <= MAX_LIFETIME_S):
        raise ConfigError(f"--lifetime must be in (0, {MAX_LIFETIME_S:g}] s, got {lifetime:g}")
    if not (math.isfinite(args.wait_ack) and 0.0 < args.wait_ack <= 3600.0):
        raise ConfigError(f"--wait-ack must be in (0, 3600] s, got {args.wait_ack:g}")
    vehicles = config.ids if args.vehicle is None else (config.vehicle(args.vehicle).id,)
    try:
        _, acks = asyncio.run(
            send_command(
                config,
                settings,
                args.action,
                args.vehicle,
                lifetime_s=lifetime,
                wait_ack_s=args.wait_ack,
                on_sent=_say_sent,
            )
        )
    except aiomqtt.MqttError as exc:
        print(
            f"fleet: error: broker {settings.host}:{settings.port}: {_line(exc)}", file=sys.stderr
        )
        return EXIT_BROKER
    status = EXIT_OK
    for vid in vehicles:
        ack = acks.get(vid)
        if ack is None:
            print(f"{vid}: {args.action}: no ack within {args.wait_ack:g} s")
            status = EXIT_REFUSED
        elif ack["ok"]:
            print(f"{vid}: {args.action}: ok")
        else:
            print(f"{vid}: {args.action}: refused: {_line(ack['error'])}")
            status = EXIT_REFUSED
    return status


def operator_settings(config: FleetConfig, args) -> MqttSettings:
    """The fleet's ``[mqtt]`` with the operator's overrides (a bare url needs no section).

    ``args`` has ``config`` (the fleet file's path), ``mqtt``, ``username`` and
    ``password_file`` (``fleet command``'s and ``fleet view``'s options)."""
    from companion.bus.settings import MqttSettings, parse_mqtt_section

    settings = parse_mqtt_section(config)
    if args.mqtt is not None:
        parts = urlsplit(args.mqtt)
        try:
            port = parts.port
        except ValueError:
            port = -1
        if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname or port == -1:
            raise ConfigError(
                f"--mqtt: expected mqtt://HOST[:PORT] or mqtts://..., got {args.mqtt!r}"
            )
        tls = parts.scheme == "mqtts"
        host, port = parts.hostname, port or (8883 if tls else 1883)
        if settings is None:
            settings = MqttSettings(host, port, tls)
        settings = dataclasses.replace(settings, host=host, port=port, tls=tls)
    if settings is None:
        raise ConfigError(f"{args.config}: no [mqtt] section: pass --mqtt URL")
    if args.username is not None:
        settings = dataclasses.replace(settings, username=args.username, password=None)
    if args.password_file is not None:
        lines = args.password_file.read_text(encoding="utf-8").splitlines()
        settings = dataclasses.replace(settings, password=lines[0] if lines else "")
    return settings


async def send_command(
    config: FleetConfig,
    settings: MqttSettings,
    action: str,
    vehicle: str | None,
    *,
    lifetime_s: float,
    wait_ack_s: float,
    on_sent=None,
) -> tuple[str, dict[str, dict]]:
    """Publish one stamped (and, when the fleet says so, signed) command; collect its acks.

    The one operator command path (``fleet command`` and ``fleet view``): returns the command
    id and the acks that came within ``wait_ack_s``, by vehicle. ``on_sent(id, topic, signed)``
    is called once it is published, before any ack is waited for. Raises ``aiomqtt.MqttError``
    when the broker cannot be reached."""
    from companion.bus.messages import Topics
    from companion.bus.signing import build_command

    fleet = config.fleet.name
    topics = Topics(fleet, vehicle or "+")
    topic = topics.command if vehicle else topics.fleet_command
    expected = {vehicle} if vehicle else set(config.ids)
    command_id = f"op-{secrets.token_hex(6)}"
    acks: dict[str, dict] = {}
    async with _client(settings) as client:
        await client.subscribe(topics.ack, qos=1)  # before publishing: no ack is missed
        payload = build_command(
            action,
            topic=topic,
            id=command_id,
            sent_unix=time.time(),
            lifetime_s=lifetime_s,
            key=settings.command_key,
        )
        await client.publish(topic, payload, qos=1)
        if on_sent is not None:
            on_sent(
                command_id, topic, settings.command_key is not None, action, vehicle, lifetime_s
            )
        try:
            async with asyncio.timeout(wait_ack_s):
                async for message in client.messages:
                    ack = _ack(message.payload, command_id)
                    if ack is not None and ack["vehicle"] in expected - set(acks):
                        acks[ack["vehicle"]] = ack
                        if set(acks) == expected:
                            break
        except TimeoutError:
            pass
    return command_id, acks


def _client(settings: MqttSettings) -> aiomqtt.Client:
    import aiomqtt

    from companion.bus.bus import tls_parameters

    return aiomqtt.Client(
        settings.host,
        settings.port,
        username=settings.username,
        password=settings.password,
        identifier=f"quadfleet-operator-{os.getpid()}-{secrets.token_hex(3)}",
        tls_params=tls_parameters(settings),
        timeout=10.0,
    )


def _say_sent(command_id, topic, signed, action, vehicle, lifetime_s) -> None:
    print(
        f"sent {action} {command_id} to {vehicle or 'the fleet'} on {topic} "
        f"({'signed' if signed else 'unsigned'}, lifetime {lifetime_s:g} s)",
        flush=True,
    )


def _ack(payload, command_id: str) -> dict | None:
    """A vehicle's ack of this command, or None (anything else on the topic is ignored)."""
    try:
        body = json.loads(payload)
    except (TypeError, ValueError):
        return None
    if not isinstance(body, dict) or body.get("id") != command_id:
        return None
    if not isinstance(body.get("vehicle"), str) or not isinstance(body.get("ok"), bool):
        return None
    error = body.get("error")
    return {"vehicle": body["vehicle"], "ok": body["ok"], "error": str(error)[:300]}


def _line(text: object) -> str:
    return " ".join(str(text).split())[:300] or "refused"
