"""Fleet files: every bad input is one clear line naming the key or vehicle; good ones load."""

import math

import pytest

from companion.config import ConfigError, Role, load_fleet_config, parse_fleet_config
from tests.conftest import PAPER, minimal_fleet, run_fleet


def _with(change):
    data = minimal_fleet()
    change(data)
    return data


def _set(path, value):
    def change(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return change


def _drop(path):
    def change(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    return change


BAD = [
    ("unknown neighbour", _set(("vehicles", 2, "neighbours"), ["L1", "L9"]), "L9"),
    ("duplicate id", _set(("vehicles", 1, "id"), "L1"), "duplicate vehicle id 'L1'"),
    ("leader with neighbours", _set(("vehicles", 0, "neighbours"), ["F1"]), "vehicle L1"),
    ("unreachable follower", _set(("vehicles", 2, "neighbours"), []), "F1"),
    ("negative safety", _set(("fleet", "safety_distance_m"), -1.0), "fleet.safety_distance_m"),
    ("zero gain", _set(("controller", "sgasmc"), {"alpha": 0.0}), "controller.sgasmc.alpha"),
    ("negative lambda", _set(("controller", "lambda"), [3, 3, -1, 3]), "controller.lambda[2]"),
    ("nan", _set(("fleet", "safety_distance_m"), math.nan), "must be finite"),
    ("inf", _set(("controller", "rate_hz"), math.inf), "controller.rate_hz"),
    ("missing fleet", _drop(("fleet",)), "fleet: missing"),
    ("missing name", _drop(("fleet", "name")), "fleet.name: missing"),
    ("missing vehicles", _drop(("vehicles",)), "vehicles: missing"),
    ("wrong type", _set(("fleet", "safety_distance_m"), "0.3"), "expected a number"),
    ("bool as number", _set(("controller", "rate_hz"), True), "expected a number"),
    ("bad role", _set(("vehicles", 0, "role"), "captain"), "vehicles[0].role"),
    ("typo key", _set(("controller", "lamda"), 3.0), "controller.lamda: unknown key"),
    ("unknown section", _set(("fleeet",), {}), "fleeet: unknown key"),
    ("short initial", _set(("vehicles", 0, "initial"), [1.0, 2.0]), "vehicles[0].initial"),
    ("underground", _set(("vehicles", 0, "initial"), [1.0, 2.0, -1.0]), "z must be >= 0"),
    ("bad kind", _set(("controller", "kind"), "lqr"), "controller.kind"),
    ("bad mavlink", _set(("vehicles", 0, "mavlink"), "carrier-pigeon:1"), "vehicles[0].mavlink"),
    ("bad port", _set(("vehicles", 0, "mavlink"), "udpin:0.0.0.0:99999"), "vehicles[0].mavlink"),
    ("mesh clash", _set(("vehicles", 1, "mesh"), "127.0.0.1:15540"), "mesh address"),
    (
        "missing offset",
        _set(("mission", "formations", 0, "offsets"), {"L1": [1, 0, 0]}),
        "offsets.L2: missing",
    ),
    (
        "segment too short",
        _set(
            ("mission", "segments"),
            [{"kind": "takeoff", "start_s": 19.0, "altitude_m": 1.0, "duration_s": 3.0}],
        ),
        "needs 3 s",
    ),
    (
        "bad segment kind",
        _set(("mission", "segments"), [{"kind": "warp", "start_s": 0.0}]),
        "mission.segments[0].kind",
    ),
    ("name with slash", _set(("fleet", "name"), "a/b"), "MQTT topic"),
]


@pytest.mark.parametrize(("label", "change", "needle"), BAD, ids=[b[0] for b in BAD])
def test_bad_configs_give_one_clear_line(label, change, needle):
    with pytest.raises(ConfigError) as err:
        parse_fleet_config(_with(change))
    message = str(err.value)
    assert needle in message
    assert "\n" not in message
    assert "Traceback" not in message


def test_minimal_fleet_loads_with_defaults():
    cfg = parse_fleet_config(minimal_fleet())
    assert [v.id for v in cfg.followers] == ["F1"]
    f1 = cfg.vehicle("F1")
    assert f1.role is Role.FOLLOWER and f1.index == 2
    assert f1.mavlink_url == "udpin:0.0.0.0:14542"  # PX4 SITL convention 14540 + instance
    assert f1.mesh_address == ("127.0.0.1", 15542)
    assert cfg.controller.sliding_lambda == (3.0, 3.0, 3.0, 3.0)


def test_unknown_vehicle_lookup_names_the_fleet():
    cfg = parse_fleet_config(minimal_fleet())
    with pytest.raises(ConfigError, match="L1, L2, F1"):
        cfg.vehicle("X9")


def test_paper_config_loads():
    cfg = load_fleet_config(PAPER)
    assert len(cfg.leaders) == 4 and len(cfg.followers) == 4
    assert cfg.controller.sgasmc.alpha == 4.0 and cfg.controller.sgasmc.beta == 0.125
    assert cfg.controller.sliding_lambda == (3.0,) * 4
    assert cfg.vehicle("F2").initial == (-2.0, 0.0, 0.0, 0.0)
    assert math.isclose(cfg.vehicle("L1").initial[3], math.pi)


def test_broken_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fleet\nname = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_fleet_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_fleet_config(tmp_path / "absent.toml")


def _fleet(*args):
    return run_fleet(*args, timeout=120)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("[fleet]\nname='x'\nsafety_distance_m=0\n", "fleet.safety_distance_m"),
        ("not toml at all = = =", "not valid TOML"),
    ],
)
def test_fleet_check_cli_reports_one_line_and_exit_2(tmp_path, content, needle):
    path = tmp_path / "fleet.toml"
    path.write_text(content)
    proc = _fleet("check", str(path))
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_fleet_cli_bad_arguments_are_one_line():
    proc = _fleet("sim")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1


def test_fleet_check_paper_prints_weights():
    proc = _fleet("check", str(PAPER))
    assert proc.returncode == 0, proc.stderr
    assert "containment weights" in proc.stdout and "OK" in proc.stdout
