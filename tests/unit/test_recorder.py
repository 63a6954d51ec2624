"""The flight recorder's format: header, one row per step, NaN kept, CSV-readable, settings."""

from __future__ import annotations

import csv
import math
import os

import numpy as np
import pytest

from companion.config import ConfigError, parse_fleet_config
from companion.control.formation_containment import ControlOutput
from companion.recorder import (
    EVENT_COLUMNS,
    STEP_COLUMNS,
    FlightRecorder,
    RecorderSettings,
    StepRecord,
    parse_recorder_section,
    read_flight_log,
)
from tests.conftest import minimal_fleet

IDS = ("L1", "L2", "F1")


def _settings(tmp_path, **kw) -> RecorderSettings:
    return RecorderSettings(dir=tmp_path, **kw)


def _output() -> ControlOutput:
    row = lambda *v: np.array([v])  # noqa: E731
    return ControlOutput(
        acceleration=row(0.1, 0.2, 0.3),
        yaw_rate=np.array([0.05]),
        command=row(0.1, 0.2, 0.3, 0.4),
        desired=row(1.0, 2.0, 3.0, 0.5),
        error=row(0.01, -0.02, 0.03, 0.0),
        surface_error=row(0, 0, 0, 0),
        sigma=row(0.5, math.nan, 0.0, 0.0),
        u=row(0, 0, 0, 0),
        gains=row(0.8, 0.9, 1.0, 1.1),
        saturated=np.array([[True, False, True, False]]),
    )


def test_header_rows_nan_and_csv_round_trip(tmp_path) -> None:
    with FlightRecorder(
        _settings(tmp_path), IDS, "F1", extra_columns=("link_ms", "note"), start_unix=0.0
    ) as rec:
        for k in range(5):
            step = StepRecord.from_output(
                k * 0.02,
                "formation",
                np.array([0.0, -1.0, 1.5]),
                (0.0, 0.0, math.nan),
                0.25,
                0.0,
                _output(),
                ages=np.array([0.02, math.inf, 0.0]),
                degradation="nominal",
                loop_ms=0.7,
                extra=(1.5, 'a "quoted", comma'),
            )
            assert rec.record(step)
        rec.event(0.04, "mode", "takeoff -> formation")
        rec.event(0.06, "lost", "L2, after 0.5 s")
    assert rec.path.name == "F1-19700101T000000Z.csv"
    assert rec.events_path.name == "F1-19700101T000000Z.events.csv"
    with open(rec.path, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert tuple(header[: len(STEP_COLUMNS)]) == STEP_COLUMNS
    assert header[len(STEP_COLUMNS) :] == ["age_L1", "age_L2", "link_ms", "note"]
    assert len(rows) == 6 and all(len(r) == len(header) for r in rows)
    r = dict(zip(header, rows[3], strict=True))
    assert float(r["t"]) == 0.04 and r["mode"] == "formation" and r["degradation"] == "nominal"
    assert math.isnan(float(r["vz"])) and math.isnan(float(r["sigma_y"]))
    assert float(r["age_L2"]) == math.inf and float(r["age_L1"]) == 0.02
    assert (float(r["xd"]), float(r["k_yaw"]), float(r["cmd_az"])) == (1.0, 1.1, 0.3)
    assert float(r["yaw_rate_sp"]) == 0.05 and r["saturated"] == "5"  # x and z
    assert r["note"] == 'a "quoted", comma' and float(r["link_ms"]) == 1.5
    with open(rec.events_path, newline="") as fh:
        events = list(csv.reader(fh))
    assert tuple(events[0]) == EVENT_COLUMNS
    assert [e[2:] for e in events[1:]] == [
        ["mode", "takeoff -> formation"],
        ["lost", "L2, after 0.5 s"],
    ]


def test_bad_values_are_written_not_raised(tmp_path) -> None:
    with FlightRecorder(_settings(tmp_path), IDS, "L1") as rec:
        assert rec.record(
            StepRecord(
                math.nan, "x\ny", [1.0], None, "fast", math.inf,  # type: ignore[arg-type]
                desired=[1, 2, 3, 4, 5], ages=[1.0], saturated=None,  # type: ignore[arg-type]
            )
        )  # fmt: skip
    header, rows = read_flight_log(rec.path)
    r = dict(zip(header, rows[0], strict=True))
    assert r["t"] == "nan" and r["mode"] == "x y" and r["x"] == "1.0" and r["y"] == "nan"
    assert r["vx"] == "nan" and r["yaw"] == "nan" and r["yaw_rate"] == "inf"
    assert r["yawd"] == "4.0" and r["saturated"] == "0" and r["age_L2"] == "nan"


def test_two_runs_in_the_same_second_get_two_files(tmp_path) -> None:
    a = FlightRecorder(_settings(tmp_path), IDS, "L1", start_unix=100.0).open()
    b = FlightRecorder(_settings(tmp_path), IDS, "L1", start_unix=100.0).open()
    a.close()
    b.close()
    assert a.path != b.path and b.path.name.endswith("-2.csv")
    assert b.events_path.name == b.path.name[:-4] + ".events.csv"


def test_a_cut_last_line_is_dropped_by_the_reader(tmp_path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("t,x\n0.0,1.0\n0.02,1.")
    assert read_flight_log(path) == (["t", "x"], [["0.0", "1.0"]])


def test_queue_overflow_drops_and_counts(tmp_path) -> None:
    rec = FlightRecorder(_settings(tmp_path, max_pending_rows=100, flush_s=1.0), IDS, "L1")
    with rec:
        results = [rec.record(StepRecord(k, "m", (0, 0, 0), (0, 0, 0), 0, 0)) for k in range(150)]
    assert results.count(False) == 50 and rec.stats().dropped == 50
    assert rec.stats().written_rows == 100


def test_unknown_vehicle_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="X9"):
        FlightRecorder(_settings(tmp_path), IDS, "X9")


def test_settings(tmp_path) -> None:
    data = minimal_fleet()
    assert parse_recorder_section(parse_fleet_config(data)) == RecorderSettings()
    data["recorder"] = {"dir": str(tmp_path), "flush_s": 0.25, "fsync": False, "events": False}
    s = parse_recorder_section(parse_fleet_config(data))
    assert (s.dir, s.flush_s, s.fsync, s.events) == (tmp_path, 0.25, False, False)
    for table, message in (
        ({"flush_s": 2.0}, "recorder.flush_s: must be <= 1"),
        ({"flush_s": 0}, "recorder.flush_s: must be >= 0.01"),
        ({"fsync": "yes"}, "recorder.fsync: expected true or false"),
        ({"max_pending_rows": 5}, "recorder.max_pending_rows: must be >= 100"),
        ({"path": "x"}, "recorder.path: unknown key"),
    ):
        data["recorder"] = table
        with pytest.raises(ConfigError) as info:
            parse_recorder_section(parse_fleet_config(data))
        assert str(info.value).startswith(message)


def test_events_off_writes_no_events_file(tmp_path) -> None:
    with FlightRecorder(_settings(tmp_path, events=False), IDS, "L1") as rec:
        rec.event(0.0, "mode", "x")
    assert rec.events_path is None
    assert os.listdir(tmp_path) == [rec.path.name]
