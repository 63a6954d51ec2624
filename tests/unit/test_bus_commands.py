"""Operator command payloads: timed start and timed formation switches."""

import json

import pytest

from companion.bus.messages import CommandError, CommandKind, parse_command

NOW = 1_800_000_000.0


def _parse(body):
    return parse_command(
        json.dumps(body).encode(),
        formations=("square", "tetrahedron"),
        fleet_wide=True,
        received_unix=NOW,
    )


def test_start_may_carry_a_wall_clock_instant():
    cmd = _parse({"command": "start", "id": 7, "at_unix": NOW + 30.0})
    assert cmd.kind is CommandKind.START and cmd.at_unix == NOW + 30.0 and cmd.id == 7
    assert _parse({"command": "start"}).at_unix is None


def test_formation_may_carry_a_mission_time():
    cmd = _parse({"command": "formation", "formation": "tetrahedron", "at_s": 62.5})
    assert cmd.formation == "tetrahedron" and cmd.at_s == 62.5


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"command": "start", "at_unix": NOW - 3600}, "at_unix"),  # in the past
        ({"command": "start", "at_unix": NOW + 10 * 86400}, "at_unix"),  # days ahead
        ({"command": "start", "at_unix": "soon"}, "at_unix"),
        ({"command": "start", "at_unix": True}, "at_unix"),
        ({"command": "formation", "formation": "square", "at_s": -1}, "at_s"),
        ({"command": "land", "at_s": 3}, "unknown key 'at_s'"),
        ({"command": "hold", "at_unix": NOW}, "unknown key 'at_unix'"),
    ],
)
def test_bad_timed_commands_are_refused_in_one_line(body, needle):
    with pytest.raises(CommandError) as err:
        _parse(body)
    assert needle in str(err.value) and "\n" not in str(err.value)
