"""PX4 SITL's port convention, its overrides, collisions, and the ``[sitl]`` section's checks."""

import pytest

from companion.config import ConfigError
from companion.config.loader import parse_fleet_config
from sitl_bridge.bridge.endpoints import resolve_endpoints
from sitl_bridge.config import ClockMode, LocalOrigin, load_simulation_config


def _fleet(n, sitl=None, extra=None):
    vehicles = [
        {"id": f"V{k}", "role": "leader", "initial": [float(k), 0.0, 0.0], **(extra or {})}
        for k in range(n)
    ]
    data = {
        "fleet": {"name": "ports", "safety_distance_m": 0.2},
        "mission": {
            "duration_s": 10.0,
            "formations": [
                {"name": "f", "start_s": 0.0, "offsets": {v["id"]: [0, 0, 0] for v in vehicles}}
            ],
        },
        "vehicles": vehicles,
    }
    if sitl is not None:
        data["sitl"] = sitl
    return parse_fleet_config(data)


def _endpoints(config, gcs=False):
    sim = load_simulation_config(config)
    return resolve_endpoints(config, sim.sitl, config.vehicles, gcs)


def test_px4_sitl_convention():
    e = _endpoints(_fleet(3), gcs=True)
    assert [x.bind for x in e] == [("127.0.0.1", 14580 + k) for k in range(3)]
    assert [x.peer for x in e] == [("127.0.0.1", 14540 + k) for k in range(3)]
    assert [x.gcs_bind[1] for x in e] == [18570, 18571, 18572]
    assert all(x.gcs_peer == ("127.0.0.1", 14550) for x in e)


def test_udpout_url_means_bind_that_port_and_answer_the_sender():
    config = _fleet(1, extra={"mavlink": "udpout:127.0.0.1:30000"})
    (e,) = _endpoints(config)
    assert e.bind == ("127.0.0.1", 30000) and e.peer is None


def test_endpoint_overrides():
    sitl = {"endpoints": {"V1": {"bind": "127.0.0.1:31000", "peer": "none"}}}
    e = _endpoints(_fleet(2, sitl))
    assert e[1].bind == ("127.0.0.1", 31000) and e[1].peer is None
    assert e[0].bind == ("127.0.0.1", 14580)


def test_sixty_four_vehicles_collide_unless_the_base_port_moves():
    with pytest.raises(ConfigError) as err:
        _endpoints(_fleet(64))
    message = str(err.value)
    assert "14580" in message and "V0" in message and "V40" in message
    assert "\n" not in message
    moved = _endpoints(_fleet(64, {"bind_base_port": 24580}))
    assert moved[63].bind == ("127.0.0.1", 24643)


def test_instance_ten_companion_port_is_the_gcs_port():
    _endpoints(_fleet(11))  # fine without the GCS link
    with pytest.raises(ConfigError, match="14550"):
        _endpoints(_fleet(11), gcs=True)


def test_serial_vehicle_needs_an_endpoint():
    config = _fleet(1, extra={"mavlink": "serial:/dev/ttyAMA0:921600"})
    with pytest.raises(ConfigError, match="UDP only"):
        _endpoints(config)


def test_sitl_section_values_and_defaults():
    sim = load_simulation_config(
        _fleet(1, {"clock": "lockstep", "local_origin": "fleet", "params": {"COM_OBL_RC_ACT": 5}})
    )
    assert sim.sitl.clock is ClockMode.LOCKSTEP and sim.sitl.local_origin is LocalOrigin.FLEET
    assert sim.sitl.params == {"COM_OBL_RC_ACT": 5.0}
    assert load_simulation_config(_fleet(1)).sitl.signing_key is None


def test_signing_key_from_hex_and_file(tmp_path):
    key = bytes(range(32))
    sim = load_simulation_config(_fleet(1, {"signing_key": key.hex()}))
    assert sim.sitl.signing_key == key
    (tmp_path / "k.bin").write_bytes(key)
    sim = load_simulation_config(_fleet(1, {"signing_key_file": str(tmp_path / "k.bin")}))
    assert sim.sitl.signing_key == key


@pytest.mark.parametrize(
    ("sitl", "needle"),
    [
        ({"signing_key": "abcd"}, "sitl.signing_key"),
        ({"signing_key_file": "/nonexistent/key"}, "sitl.signing_key_file"),
        ({"params": {"COM_OBL_RC_ACT": 11}}, "sitl.params.COM_OBL_RC_ACT"),
        ({"params": {"MPC_XY_CRUSE": 3}}, "sitl.params.MPC_XY_CRUSE"),
        ({"params": {"MAV_SYS_ID": 3}}, "sitl.params.MAV_SYS_ID"),
        ({"realtime_rate_hz": 300.0}, "sitl.realtime_rate_hz"),
        ({"unsigned_allowed": ["HEARTBEET"]}, "sitl.unsigned_allowed[0]"),
        ({"endpoints": {"V9": {"bind": "127.0.0.1:1"}}}, "sitl.endpoints.V9"),
        ({"endpoints": {"V0": {"bind": "nonsense"}}}, "sitl.endpoints.V0.bind"),
        ({"clock": "fast"}, "sitl.clock"),
        ({"bogus": 1}, "sitl.bogus"),
    ],
)
def test_bad_sitl_values_are_one_line_errors_naming_the_key(sitl, needle):
    with pytest.raises(ConfigError) as err:
        load_simulation_config(_fleet(1, sitl))
    assert needle in str(err.value) and "\n" not in str(err.value)
