"""Operator commands' stamps, lifetimes, signatures and replay cache (companion/bus/gate.py)."""

import dataclasses
import hashlib
import hmac
import json

import pytest

from companion.bus.gate import CommandGate
from companion.bus.messages import CommandError, canonical_body, parse_command
from companion.bus.settings import CommandAuth, MqttSettings
from companion.bus.signing import DOMAIN, build_command, command_tag, verify

NOW = 1_800_000_000.0
KEY = bytes(range(32))
TOPIC = "quadfleet/show/F1/command"
BASE = MqttSettings("127.0.0.1", 1883, False)
SIGNED = dataclasses.replace(BASE, command_auth=CommandAuth.HMAC, command_key=KEY)


def payload(kind="hold", *, id="op-1", sent=NOW, lifetime=None, key=None, topic=TOPIC, **kw):
    return build_command(
        kind, topic=topic, id=id, sent_unix=sent, lifetime_s=lifetime, key=key, **kw
    )


def admit(gate, data, now=NOW, topic=TOPIC):
    cmd = parse_command(data, formations=("ring",), received_unix=now)
    gate.admit(cmd, topic, now)
    return cmd


def refusal(gate, data, now=NOW, topic=TOPIC) -> str:
    with pytest.raises(CommandError) as err:
        admit(gate, data, now, topic)
    assert "\n" not in str(err.value)
    return str(err.value)


# -- canonical encoding and HMAC -------------------------------------------------------------


def test_canonical_body_is_sorted_compact_ascii_json_without_the_signature():
    cmd = parse_command(
        b'{ "sig": "' + b"ab" * 32 + b'", "id": "\xc3\xa9t\xc3\xa9",\n "sent_unix": 1.5e9,'
        b' "command": "land", "lifetime_s": 5 }'
    )
    assert cmd.canonical == b'{"command":"land","id":"\\u00e9t\\u00e9","lifetime_s":5,' + (
        b'"sent_unix":1500000000.0}'
    )
    assert canonical_body({"b": 1, "a": 0.1}) == b'{"a":0.1,"b":1}'


def test_tag_is_hmac_sha256_over_domain_topic_and_body():
    body = b'{"command":"hold","id":"x"}'
    expected = hmac.new(KEY, DOMAIN + b"\0" + TOPIC.encode() + b"\0" + body, hashlib.sha256)
    assert command_tag(KEY, TOPIC, body) == expected.digest()
    assert command_tag(KEY, TOPIC.replace("F1", "F2"), body) != expected.digest()


def test_a_signed_payload_verifies_after_any_reformatting_of_its_json():
    data = json.loads(payload("formation", key=KEY, lifetime=2.5, formation="ring", at_s=3))
    # Another client's layout: keys reordered, spaces, the same values.
    text = json.dumps(dict(reversed(list(data.items()))), indent=2)
    cmd = parse_command(text, formations=("ring",))
    assert verify(KEY, TOPIC, cmd)
    assert not verify(bytes(32), TOPIC, cmd)
    assert not verify(KEY, "quadfleet/show/command", cmd)
    data["at_s"] = 4
    assert not verify(KEY, TOPIC, parse_command(json.dumps(data), formations=("ring",)))


@pytest.mark.parametrize(
    ("sig", "needle"),
    [("AB" * 32, "lowercase hex"), ("ab" * 31, "64 lowercase"), (7, "sig:"), ("zz" * 32, "sig:")],
)
def test_malformed_signatures_are_refused_by_the_parser(sig, needle):
    with pytest.raises(CommandError, match=needle):
        parse_command(json.dumps({"command": "land", "sig": sig}))


# -- stamps and lifetimes --------------------------------------------------------------------


def test_a_fresh_stamped_command_is_admitted_and_keeps_its_stamp():
    cmd = admit(CommandGate(BASE), payload(sent=NOW - 1.0, lifetime=3.0), now=NOW)
    assert cmd.sent_unix == NOW - 1.0 and cmd.lifetime_s == 3.0


@pytest.mark.parametrize(
    ("sent", "lifetime", "needle", "reason"),
    [
        (NOW - 5.01, None, "sent 5.0 s ago, lifetime 5 s", "stale"),  # the [mqtt] default
        (NOW - 2.5, 2.0, "lifetime 2 s", "stale"),
        (NOW + 1.5, None, "1.5 s in the future", "future"),
    ],
)
def test_stale_and_future_commands_are_refused_saying_why(sent, lifetime, needle, reason):
    gate = CommandGate(BASE)
    assert needle in refusal(gate, payload(sent=sent, lifetime=lifetime))
    assert gate.refused == {reason: 1}


def test_the_clock_tolerance_admits_a_slightly_fast_operator_clock():
    admit(CommandGate(BASE), payload(sent=NOW + 0.9))
    lenient = dataclasses.replace(BASE, clock_tolerance_s=3.0)
    admit(CommandGate(lenient), payload(sent=NOW + 2.9))


def test_unstamped_commands_are_refused_unless_the_fleet_allows_them():
    data = payload(sent=None)
    assert "sent_unix: missing" in refusal(CommandGate(BASE), data)
    lax = CommandGate(dataclasses.replace(BASE, require_stamp=False))
    admit(lax, data)
    assert "replay" in refusal(lax, data)  # still remembered by its id
    admit(lax, data, now=NOW + BASE.command_lifetime_s + 0.1)  # ... for the lifetime only


@pytest.mark.parametrize("lifetime", [0, -1, 301, "5"])
def test_lifetimes_out_of_range_are_malformed(lifetime):
    with pytest.raises(CommandError, match="lifetime_s"):
        parse_command(json.dumps({"command": "hold", "sent_unix": NOW, "lifetime_s": lifetime}))


# -- replays ---------------------------------------------------------------------------------


def test_a_repeated_id_is_a_replay_even_with_another_body():
    gate = CommandGate(BASE)
    admit(gate, payload("hold", id=42))
    assert "replay: id 42" in refusal(gate, payload("start", id=42, sent=NOW + 0.5))
    admit(gate, payload("start", id="42"))  # the string "42" is another id
    assert gate.refused["replay"] == 1


def test_without_an_id_the_same_body_is_a_replay_but_a_new_stamp_is_not():
    gate = CommandGate(BASE)
    admit(gate, payload(id=None))
    assert "replay" in refusal(gate, payload(id=None))
    admit(gate, payload(id=None, sent=NOW + 0.01))


def test_an_id_is_forgotten_once_its_lifetime_is_over_when_the_stamp_refuses_it():
    gate = CommandGate(BASE)
    data = payload(lifetime=1.0)
    admit(gate, data)
    assert "replay" in refusal(gate, data, now=NOW + 0.99)
    assert "stale" in refusal(gate, data, now=NOW + 1.01)
    assert len(gate) == 0


def test_the_replay_cache_is_bounded_and_fails_closed():
    gate = CommandGate(BASE, capacity=3)
    for k in range(3):
        admit(gate, payload(id=k))
    assert "busy" in refusal(gate, payload(id=3))
    admit(gate, payload(id=3, sent=NOW + 4.0), now=NOW + 5.5)  # the first three expired
    assert len(gate) == 1


# -- signatures ------------------------------------------------------------------------------


def test_signed_fleet_refuses_unsigned_and_badly_signed_commands():
    gate = CommandGate(SIGNED)
    assert "unsigned" in refusal(gate, payload())
    assert "bad signature" in refusal(gate, payload(key=bytes(32)))
    other = payload(key=KEY, topic="quadfleet/show/F2/command")
    assert "bad signature" in refusal(gate, other)
    admit(gate, payload(key=KEY))
    assert gate.refused == {"unsigned": 1, "bad_signature": 2}


def test_the_signature_is_checked_before_the_replay_cache_remembers_an_id():
    gate = CommandGate(SIGNED)
    refusal(gate, payload(id="x", key=bytes(32)))  # a forger cannot burn the operator's id
    admit(gate, payload(id="x", key=KEY))


def test_an_altered_stamp_breaks_the_signature():
    data = json.loads(payload(key=KEY))
    data["sent_unix"] += 1.0
    assert "bad signature" in refusal(CommandGate(SIGNED), json.dumps(data))
