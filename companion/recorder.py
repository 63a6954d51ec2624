"""The flight recorder: every control step of one vehicle as a CSV row, crash-safe to a second.

Files, one pair per run, in ``[recorder] dir`` (or the CLI's ``--log DIR``):

- ``<vehicle>-<YYYYmmddTHHMMSS>Z.csv``: one row per control step, header :data:`STEP_COLUMNS`,
  then ``age_<id>`` for every other vehicle of the fleet (fleet order), then any extra columns.
  Units SI, world ENU: ``t`` mission time (s), ``wall_time`` Unix time (s), ``mode`` and
  ``degradation`` words, ``x y z`` (m), ``vx vy vz`` (m/s), ``yaw`` (rad), ``yaw_rate`` (rad/s),
  desired state ``xd yd zd yawd``, error ``ex ey ez eyaw``, sliding variable ``sigma_*``,
  adaptive gains ``k_*``, command ``cmd_ax cmd_ay cmd_az`` (m/s²) ``cmd_yaw_acc`` (rad/s²), the
  yaw-rate setpoint ``yaw_rate_sp``, ``saturated`` (bits x=1 y=2 z=4 yaw=8), ``loop_ms`` the
  latency from the LOCAL_POSITION_NED the step used coming off the socket to its setpoint
  being sent (ms), ``late_ms`` how late the step started against its realtime schedule (ms; 0
  in lockstep; more than one control period is a deadline miss), ``state_boot_ms`` the
  ``time_boot_ms`` of that LOCAL_POSITION_NED (autopilot clock; a step reusing the previous
  step's state repeats it), neighbour ages ``age_<id>`` (s; ``inf`` never heard).
- ``<same stem>.events.csv``: ``t,wall_time,kind,detail`` for mode changes, lost and recovered
  neighbours, operator commands — whatever the companion reports through :meth:`event`.

Numbers are written with ``repr`` (shortest exact round trip); NaN and infinities as ``nan``,
``inf``, ``-inf``, which both the ``csv`` module (then ``float()``) and pandas read back.

Durability: :meth:`FlightRecorder.record` only formats the row and appends it to an in-memory
queue (microseconds; see ``tests/bench/bench_recorder.py``). A writer thread owned by the
recorder writes the queue every ``flush_s`` (≤ 1 s) with ``os.write`` straight to the file
descriptor (no user-space buffer), so a crash or SIGKILL of the process loses at most the last
``flush_s`` of rows: what was written is in the kernel. With ``fsync = true`` (the default) the
thread also fsyncs after each write, so a power cut loses at most about the same; the control
loop never waits for it. After a SIGKILL in the middle of a write the last line may be cut
short: :func:`read_flight_log` drops an unterminated last line.
"""

from __future__ import annotations

import asyncio
import collections
import csv
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from companion.config import FleetConfig
from companion.control.formation_containment import ControlOutput
from companion.recorder_settings import RecorderSettings, parse_recorder_section

STEP_COLUMNS: tuple[str, ...] = (
    "t", "wall_time", "mode", "degradation",
    "x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate",
    "xd", "yd", "zd", "yawd",
    "ex", "ey", "ez", "eyaw",
    "sigma_x", "sigma_y", "sigma_z", "sigma_yaw",
    "k_x", "k_y", "k_z", "k_yaw",
    "cmd_ax", "cmd_ay", "cmd_az", "cmd_yaw_acc",
    "yaw_rate_sp", "saturated", "loop_ms", "late_ms",
    "state_boot_ms",
)  # fmt: skip
"""Fixed leading columns of every step log."""
EVENT_COLUMNS: tuple[str, ...] = ("t", "wall_time", "kind", "detail")

__all__ = [
    "EVENT_COLUMNS",
    "STEP_COLUMNS",
    "FlightRecorder",
    "RecorderSettings",
    "RecorderStats",
    "StepRecord",
    "parse_recorder_section",
    "read_flight_log",
]

_NAN = math.nan
_NAN4 = (_NAN, _NAN, _NAN, _NAN)
_NO_SAT = (False, False, False, False)


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One control step as the recorder writes it (sequences may be tuples or numpy rows)."""

    t: float
    """Mission time, s."""
    mode: str
    """State-machine mode."""
    position: Sequence[float]
    """Own position (3), m."""
    velocity: Sequence[float]
    """Own velocity (3), m/s."""
    yaw: float
    """Own yaw, rad."""
    yaw_rate: float
    """Own yaw rate, rad/s."""
    desired: Sequence[float] = _NAN4
    """Desired state [x, y, z, yaw]."""
    error: Sequence[float] = _NAN4
    """Tracking (leader) or containment (follower) error."""
    sigma: Sequence[float] = _NAN4
    """Sliding variable."""
    gains: Sequence[float] = _NAN4
    """Adaptive gains K."""
    command: Sequence[float] = _NAN4
    """Command [ax, ay, az, yaw'']."""
    yaw_rate_setpoint: float = _NAN
    """Yaw-rate setpoint sent, rad/s."""
    saturated: Sequence[bool] = _NO_SAT
    """Per axis: the command hit a limit."""
    ages: Sequence[float] = ()
    """(N,) neighbour ages in fleet order (the own entry is skipped), s."""
    degradation: str = ""
    """Degradation action (nominal / hold / land)."""
    loop_ms: float = _NAN
    """State receipt (LOCAL_POSITION_NED off the socket) -> setpoint sent, ms."""
    late_ms: float = _NAN
    """How late the step started against its schedule, ms (> one period: a deadline miss)."""
    state_boot_ms: float = _NAN
    """``time_boot_ms`` of the LOCAL_POSITION_NED the step used (autopilot clock), ms."""
    extra: Sequence[float | str] = ()
    """Values of the recorder's ``extra_columns``."""

    @classmethod
    def from_output(
        cls,
        t: float,
        mode: str,
        position: Sequence[float],
        velocity: Sequence[float],
        yaw: float,
        yaw_rate: float,
        output: ControlOutput,
        *,
        row: int = 0,
        ages: Sequence[float] = (),
        degradation: str = "",
        loop_ms: float = _NAN,
        late_ms: float = _NAN,
        state_boot_ms: float = _NAN,
        extra: Sequence[float | str] = (),
        command: Sequence[float] | None = None,
    ) -> StepRecord:
        """From the controller's output (row ``row``: a companion controls one agent);
        ``command``: what was sent instead of the law's command (the safety filter's)."""
        return cls(
            t,
            mode,
            position,
            velocity,
            yaw,
            yaw_rate,
            output.desired[row],
            output.error[row],
            output.sigma[row],
            output.gains[row],
            output.command[row] if command is None else command,
            float(output.yaw_rate[row]),
            output.saturated[row],
            ages,
            degradation,
            loop_ms,
            late_ms,
            state_boot_ms,
            extra,
        )


@dataclass(frozen=True)
class RecorderStats:
    """Counters since the recorder opened."""

    rows: int
    """Rows accepted by :meth:`FlightRecorder.record`."""
    dropped: int
    """Rows refused because the queue was full (disk too slow)."""
    written_rows: int
    """Rows written to the file so far."""
    flushes: int
    """Writes done by the writer thread."""
    write_errors: int
    """Writes or fsyncs that failed (the rows of that write are lost, recording goes on)."""
    max_write_s: float
    """Longest write + fsync, s (time the writer thread was busy, not the control loop)."""
    last_error: str
    """Last write error, one line."""


class FlightRecorder:
    """Writes one vehicle's step and event logs; open it with ``with`` or ``async with``."""

    def __init__(
        self,
        settings: RecorderSettings,
        vehicle_ids: Sequence[str],
        vehicle_id: str,
        *,
        directory: str | os.PathLike[str] | None = None,
        extra_columns: Sequence[str] = (),
        start_unix: float | None = None,
    ) -> None:
        if vehicle_id not in vehicle_ids:
            raise ValueError(f"vehicle {vehicle_id!r} is not in the fleet")
        self.settings = settings
        self.vehicle_id = vehicle_id
        self.directory = Path(directory) if directory is not None else settings.dir
        self._own = list(vehicle_ids).index(vehicle_id)
        self._n = len(vehicle_ids)
        others = [v for v in vehicle_ids if v != vehicle_id]
        self._extra = len(extra_columns)
        self.columns: tuple[str, ...] = (
            *STEP_COLUMNS,
            *(f"age_{v}" for v in others),
            *extra_columns,
        )
        self.start_unix = time.time() if start_unix is None else start_unix
        self.path: Path | None = None
        self.events_path: Path | None = None
        self._fd: int | None = None
        self._events_fd: int | None = None
        self._rows: collections.deque[str] = collections.deque()
        self._events: collections.deque[str] = collections.deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # serialises writes (thread vs close)
        self._count = self._dropped = self._written = self._flushes = self._errors = 0
        self._max_write = 0.0
        self._last_error = ""

    @classmethod
    def for_vehicle(
        cls,
        config: FleetConfig,
        vehicle_id: str,
        settings: RecorderSettings | None = None,
        **kwargs: object,
    ) -> FlightRecorder:
        settings = settings if settings is not None else parse_recorder_section(config)
        return cls(settings, config.ids, vehicle_id, **kwargs)  # type: ignore[arg-type]

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> FlightRecorder:
        if self._fd is not None:
            return self
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self.start_unix))
        self._fd, self.path = _create(self.directory, f"{self.vehicle_id}-{stamp}", ".csv")
        _write_all(self._fd, (",".join(self.columns) + "\n").encode())
        if self.settings.events:
            self._events_fd, self.events_path = _create(
                self.directory, self.path.name[: -len(".csv")], ".events.csv", exact=True
            )
            _write_all(self._events_fd, (",".join(EVENT_COLUMNS) + "\n").encode())
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"recorder-{self.vehicle_id}", daemon=True
        )
        self._thread.start()
        return self

    def close(self) -> None:
        """Write everything queued, fsync, close. Blocks for one write: call it off the loop."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        self._flush(final=True)
        for fd in (self._fd, self._events_fd):
            if fd is not None:
                os.close(fd)
        self._fd = self._events_fd = None

    def __enter__(self) -> FlightRecorder:
        return self.open()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    async def __aenter__(self) -> FlightRecorder:
        return self.open()

    async def __aexit__(self, *exc_info: object) -> None:
        await asyncio.to_thread(self.close)

    # -- the control loop's side -------------------------------------------------------------

    def record(self, step: StepRecord) -> bool:
        """Format and queue one row; never raises on bad values, never waits for the disk."""
        if len(self._rows) >= self.settings.max_pending_rows:
            self._dropped += 1
            return False
        fields = [
            _num(step.t),
            repr(time.time()),
            _text(step.mode),
            _text(step.degradation),
        ]
        fields += _nums(step.position, 3)
        fields += _nums(step.velocity, 3)
        fields.append(_num(step.yaw))
        fields.append(_num(step.yaw_rate))
        for values in (step.desired, step.error, step.sigma, step.gains, step.command):
            fields += _nums(values, 4)
        fields.append(_num(step.yaw_rate_setpoint))
        fields.append(str(_bits(step.saturated)))
        fields.append(_num(step.loop_ms))
        fields.append(_num(step.late_ms))
        fields.append(_num(step.state_boot_ms))
        ages = _nums(step.ages, self._n)
        del ages[self._own]
        fields += ages
        if self._extra:
            extra = list(step.extra)[: self._extra]
            extra += [""] * (self._extra - len(extra))
            fields += [_text(v) if isinstance(v, str) else _num(v) for v in extra]
        self._rows.append(",".join(fields) + "\n")
        self._count += 1
        return True

    def event(self, t: float, kind: str, detail: str = "") -> None:
        """Queue one line of the events log (mode change, lost neighbour, command, ...)."""
        if not self.settings.events:
            return
        self._events.append(f"{_num(t)},{time.time()!r},{_text(kind)},{_text(detail)}\n")

    def stats(self) -> RecorderStats:
        return RecorderStats(
            self._count,
            self._dropped,
            self._written,
            self._flushes,
            self._errors,
            self._max_write,
            self._last_error,
        )

    # -- the writer thread -------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.wait(self.settings.flush_s):
            self._flush()

    def _flush(self, final: bool = False) -> None:
        with self._lock:
            rows = _drain(self._rows)
            events = _drain(self._events)
            if not rows and not events and not final:
                return
            t0 = time.perf_counter()
            for fd, lines in ((self._fd, rows), (self._events_fd, events)):
                if fd is None or not lines:
                    continue
                try:
                    _write_all(fd, "".join(lines).encode())
                    if self.settings.fsync:
                        os.fsync(fd)
                    if fd == self._fd:
                        self._written += len(lines)
                except OSError as exc:
                    self._errors += 1
                    self._last_error = f"{exc.strerror or exc} writing {self.path}"
            self._flushes += 1
            self._max_write = max(self._max_write, time.perf_counter() - t0)


def read_flight_log(path: str | os.PathLike[str]) -> tuple[list[str], list[list[str]]]:
    """Header and rows with the ``csv`` module, dropping a last line cut short by a crash."""
    text = Path(path).read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(text.splitlines()))
    return (rows[0], rows[1:]) if rows else ([], [])


# -- helpers ---------------------------------------------------------------------------------


def _create(directory: Path, stem: str, suffix: str, exact: bool = False) -> tuple[int, Path]:
    """Create a new file exclusively; a second run in the same second gets ``-2``, ``-3``..."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | getattr(os, "O_CLOEXEC", 0)
    for k in range(1, 1000):
        path = directory / (f"{stem}{suffix}" if k == 1 else f"{stem}-{k}{suffix}")
        try:
            return os.open(path, flags, 0o644), path
        except FileExistsError:
            if exact:
                raise
    raise FileExistsError(f"{directory}: too many logs named {stem}")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _drain(queue: collections.deque[str]) -> list[str]:
    out = []
    try:
        while True:
            out.append(queue.popleft())
    except IndexError:
        return out


def _num(value: object) -> str:
    try:
        return repr(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return "nan"


def _nums(values: object, n: int) -> list[str]:
    try:
        items = values.tolist() if hasattr(values, "tolist") else list(values)  # type: ignore[union-attr]
    except TypeError:
        items = []
    items = items[:n]
    try:  # the common case in one pass (a row has ~45 numbers, 50-100 rows a second)
        out = list(map(repr, map(float, items)))
    except (TypeError, ValueError, OverflowError):
        out = [_num(v) for v in items]
    if len(out) < n:
        out += ["nan"] * (n - len(out))
    return out


def _bits(values: object) -> int:
    try:
        return sum(1 << k for k, v in enumerate(list(values)[:4]) if v)  # type: ignore[call-overload]
    except TypeError:
        return 0


def _text(value: str) -> str:
    """CSV field: quoted only when it has to be."""
    text = str(value)
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""').replace("\r", " ").replace("\n", " ") + '"'
    return text
