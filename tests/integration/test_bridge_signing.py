"""MAVLink 2 signing through a bridge process, as PX4 applies it.

With a key set: unsigned commands get no effect and no ack, signed ones work, a wrong key is
refused and counted, an unsigned HEARTBEAT too (PX4's allow-list is RADIO_STATUS, ADSB_VEHICLE
and COLLISION), and what the bridge sends is signed, HEARTBEAT included. SETUP_SIGNING: unsigned
only while no key is set, never while armed.
"""

from __future__ import annotations

import json
import time

from pymavlink.dialects.v20 import common as mavlink

from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import wait_standby, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _armed(client) -> bool:
    hb = client.heartbeat_state(1, 3.0)
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def _setup_signing(client, key: bytes) -> None:
    client.send(mavlink.MAVLink_setup_signing_message(1, 1, list(key), 0))
    time.sleep(0.3)


def test_configured_key_refuses_unsigned_and_bad_signatures(tmp_path, bridges):
    fleet = write_fleet(tmp_path, sitl={"signing_key": KEY.hex()})
    proc = bridges(fleet, "--realtime", "--out", str(tmp_path / "run"))
    client = fleet.client()
    assert wait_standby(client, 1)
    hb = client.heartbeat_state(1, 3.0)
    assert hb._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED  # outgoing is signed

    assert client.command_acks(1, ARM, 1, timeout=2.0) == []  # unsigned: no ack, no effect
    assert not _armed(client)
    client.set_key(OTHER)
    assert client.command_acks(1, ARM, 1, timeout=2.0) == []  # wrong key
    assert not _armed(client)
    client.set_key(None)
    for _ in range(3):
        client.heartbeat()  # PX4 does not allow HEARTBEAT unsigned: refused
    client.set_key(KEY)
    for _ in range(2):
        client.heartbeat()
    acks = client.command_acks(1, ARM, 1)
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert _armed(client)

    proc.stop()
    counters = json.loads((tmp_path / "run" / "bridge_stats.json").read_text())["vehicles"]["L1"]
    c = counters["counters"]
    assert c["rx_unsigned_refused"] >= 4 and c["rx_bad_signature"] >= 1
    assert c["rx_heartbeats"] == 2  # the signed ones only


def test_setup_signing_rules(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    assert wait_standby(client, 1)
    _setup_signing(client, KEY)  # no key yet: accepted unsigned
    assert client.command_acks(1, ARM, 1, timeout=2.0) == []  # now unsigned is refused
    _setup_signing(client, OTHER)  # unsigned, while a key is set: refused
    client.set_key(KEY)
    acks = client.command_acks(1, ARM, 1)
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED  # KEY still the key

    _setup_signing(client, OTHER)  # signed, but armed: refused
    client.set_key(OTHER)
    assert client.command_acks(1, ARM, 0, timeout=2.0) == []
    client.set_key(KEY)
    acks = client.command_acks(1, ARM, 0)
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED  # disarmed (still KEY)
    assert not _armed(client)

    client.send(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))  # signed: remove
    time.sleep(0.3)
    client.set_key(None)
    acks = client.command_acks(1, ARM, 1)
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
