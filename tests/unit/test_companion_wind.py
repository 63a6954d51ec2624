"""The companion relays the autopilot's wind estimate (WIND_COV) in its operator telemetry.

Real pymavlink bytes through the companion's whole receive path (``MavlinkVehicle.ingest``:
latch, signature, clock rules), then :func:`companion.link.telemetry.wind_telemetry` and the
bus's telemetry schema. No estimate is absent, never a zero; a non-finite one is no estimate.
"""

from __future__ import annotations

import json
import math

import pytest

from companion.bus.messages import dumps, telemetry_body
from companion.link.telemetry import wind_telemetry
from tests.unit.test_link import AP, _autopilot, _hb, _sender


def _wind(mav, north, east, down=0.0, var=0.05):
    return mav.wind_cov_encode(1_000_000, north, east, down, var, 0.0, 489.4, 0.0, 0.0).pack(mav)


def test_wind_cov_is_kept_and_relayed_in_world_enu():
    ap, real = _autopilot(), _sender()
    assert ap.ingest(_hb(real), AP, at=1.0) == 1
    assert wind_telemetry(ap.telemetry, 1.0) is None  # PX4 sent none: no estimate
    assert ap.ingest(_wind(real, 1.2, -0.5, 0.25), AP, at=2.0) == 1
    out = wind_telemetry(ap.telemetry, 2.5, state_at=2.25)
    assert out["velocity"] == pytest.approx([-0.5, 1.2, -0.25])  # ENU: east, north, up
    assert out["var_horiz"] == pytest.approx(0.05) and out["age_s"] == pytest.approx(0.5)
    assert out["behind_s"] == pytest.approx(0.25)  # older than the newest state by that much
    body = telemetry_body({"t": 1.0, "mode": "flying", "wind": out})
    assert json.loads(dumps(body))["wind"]["velocity"] == pytest.approx([-0.5, 1.2, -0.25])


def test_a_non_finite_estimate_is_no_estimate_and_a_forged_one_never_gets_in():
    ap, real = _autopilot(), _sender()
    ap.ingest(_hb(real), AP, at=1.0)
    ap.ingest(_wind(real, math.nan, 1.0), AP, at=1.5)
    assert wind_telemetry(ap.telemetry, 1.6) is None
    ap.ingest(_wind(real, 3.0, 0.0, var=math.inf), AP, at=2.0)
    assert wind_telemetry(ap.telemetry, 2.0)["var_horiz"] is None
    assert ap.ingest(_wind(_sender(), 9.0, 9.0), ("127.0.0.1", 1), at=2.1) == 0  # not the AP
    assert wind_telemetry(ap.telemetry, 2.2)["velocity"][1] == pytest.approx(3.0)
