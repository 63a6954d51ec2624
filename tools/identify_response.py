"""Measure how a real PX4 SIH answers offboard acceleration setpoints: dead time + first-order lag.

    PYTHONPATH=. python tools/identify_response.py --px4 $PX4_SITL_BUILD --out runs/identify

Starts one PX4 SIH (instance 0, home at the fleet origin of ``--config``), takes off in OFFBOARD
with acceleration-only setpoints (a PD hold on LOCAL_POSITION_NED at 3 m), then adds steps of
``--step`` m/s^2 on x, y and z on top of the hold, lands, and fits, per axis group, the model

    a_measured(t) + c v(t) = lag_T( a_cmd(t - d) )

(SIH's linear drag is the c v term) over a grid of dead times d and lags T against SIH's ground
truth (HIL_STATE_QUATERNION, differentiated). Prints the figures the safety filter's
``actuation_delay_s`` / ``actuation_lag_s`` (and ``_z_``) take, and writes them to
``OUT/identify.json`` with the raw series ``OUT/commands.csv`` and ``OUT/px4/states.csv``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from scipy.signal import lfilter

from companion.config import load_fleet_config
from companion.frames import enu_to_ned, ned_to_enu
from sitl_bridge.fleet.ground_truth import load_bridge_states
from sitl_bridge.px4sitl.fleet import Px4Fleet

RATE_HZ = 50.0
HOLD_M = 3.0
ACC_ONLY = 0x0C3F  # ignore position, velocity, yaw, yaw rate: acceleration setpoint (MAVSDK's)


def _send(link, a_ned, boot_ms) -> None:
    link.mav.set_position_target_local_ned_send(
        boot_ms, link.target_system, 1, mavlink.MAV_FRAME_LOCAL_NED, ACC_ONLY,
        0, 0, 0, 0, 0, 0, float(a_ned[0]), float(a_ned[1]), float(a_ned[2]), 0, 0,
    )  # fmt: skip


def _schedule(step: float) -> list[tuple[float, np.ndarray]]:
    """(duration, ENU step added to the hold) after the climb: a doublet per axis."""
    out: list[tuple[float, np.ndarray]] = [(6.0, np.zeros(3))]
    for axis in range(3):
        for sign in (1.0, -1.0):
            a = np.zeros(3)
            a[axis] = sign * step * (0.5 if axis == 2 else 1.0)
            out += [(0.8, a), (3.0, np.zeros(3))]
    return out


def fly(link, step: float, log) -> None:
    """Arm in OFFBOARD, hold 3 m with a PD loop, run the doublets, hand over to LAND."""
    link.wait_heartbeat(timeout=60)
    state = {"pos": None, "vel": None, "boot": 0}

    def poll() -> None:
        while (m := link.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
            state["pos"] = ned_to_enu(np.array([m.x, m.y, m.z]))
            state["vel"] = ned_to_enu(np.array([m.vx, m.vy, m.vz]))
            state["boot"] = m.time_boot_ms

    link.mav.command_long_send(link.target_system, 1, 511, 0, 32, 1e6 / RATE_HZ, 0, 0, 0, 0, 0)
    t0 = time.monotonic()
    while state["pos"] is None and time.monotonic() - t0 < 60:
        poll()
        time.sleep(0.02)
    home = state["pos"].copy()
    phases = _schedule(step)
    started = None
    armed_at = None
    asked = t0
    next_tick = time.monotonic()
    while True:
        poll()
        now = time.monotonic()
        if armed_at is None:
            _send(link, np.zeros(3), state["boot"])
            hb = link.messages.get("HEARTBEAT")
            if now - asked > 1.0:  # OFFBOARD (main mode 6), then arm, once a second until seen
                asked = now
                offboard = hb is not None and hb.custom_mode == 0x00060000
                cmd, p1, p2 = (400, 1, 0) if offboard else (176, 1, 6)
                link.mav.command_long_send(link.target_system, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0)
            if hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                armed_at = now
            time.sleep(0.02)
            if now - t0 > 120:
                raise RuntimeError("PX4 did not arm in OFFBOARD within 120 s")
            continue
        t = now - armed_at
        climb = min(1.0, t / 6.0)
        ref = home + np.array([0.0, 0.0, HOLD_M * (3 * climb**2 - 2 * climb**3)])
        a = 2.0 * (ref - state["pos"]) - 2.5 * state["vel"] + np.array([0, 0, 0.3 if t < 1 else 0])
        extra = np.zeros(3)
        if t > 8.0:
            started = started or now
            extra = _doublet(phases, now - started)
            if extra is None:
                break
        cmd = np.clip(a + extra, -4.0, 4.0)
        _send(link, enu_to_ned(cmd), state["boot"])
        log.write(f"{now:.4f},{cmd[0]:.5g},{cmd[1]:.5g},{cmd[2]:.5g}\n")
        next_tick += 1.0 / RATE_HZ
        time.sleep(max(0.0, next_tick - time.monotonic()))
    _land(link)


def _doublet(phases, elapsed: float):
    """The schedule's extra acceleration ``elapsed`` s into it; None once it has ended."""
    start = 0.0
    for duration, value in phases:
        if elapsed < start + duration:
            return value
        start += duration
    return None


def _land(link) -> None:
    """Hand over to PX4's LAND and wait (up to 40 s) until it disarms."""
    link.mav.command_long_send(link.target_system, 1, 21, 0, 0, 0, 0, math.nan, 0, 0, 0)
    t_land = time.monotonic()
    while time.monotonic() - t_land < 40:
        hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            return


def _lagged(cmd: np.ndarray, dt: float, delay: float, tau: float) -> np.ndarray:
    shift = round(delay / dt)
    d = np.concatenate([np.repeat(cmd[:1], shift), cmd[: len(cmd) - shift]]) if shift else cmd
    if tau <= 0:
        return d
    k = dt / (tau + dt)
    out, _ = lfilter([k], [1.0, k - 1.0], d, zi=[d[0] * (1.0 - k)])
    return out


def fit(t, cmd, vel, axes) -> dict:
    """Best (delay, lag, drag) for the axes given, least squares over the doublets."""
    dt = float(np.median(np.diff(t)))
    acc = np.gradient(vel, dt, axis=0)
    best = (math.inf, 0.0, 0.0, 0.0)
    for delay in np.arange(0.0, 0.25, dt / 2):
        for tau in np.arange(0.0, 0.4, 0.01):
            resid, drag = 0.0, []
            for ax in axes:
                model = _lagged(cmd[:, ax], dt, delay, tau)
                c = float(
                    np.dot(model - acc[:, ax], vel[:, ax])
                    / max(np.dot(vel[:, ax], vel[:, ax]), 1e-9)
                )
                resid += float(np.sum((acc[:, ax] + c * vel[:, ax] - model) ** 2))
                drag.append(c)
            if resid < best[0]:
                best = (resid, float(delay), float(tau), float(np.mean(drag)))
    rms = math.sqrt(best[0] / (len(t) * len(axes)))
    return {"delay_s": round(best[1], 3), "lag_s": round(best[2], 3),
            "drag_per_s": round(best[3], 3), "residual_rms_m_s2": round(rms, 3)}  # fmt: skip


def analyse(out: Path, vid: str) -> dict:
    truth = load_bridge_states(out / "px4" / "states.csv", (vid,))
    cmds = np.loadtxt(out / "commands.csv", delimiter=",", skiprows=1, ndmin=2)
    meta = json.loads((out / "epoch.json").read_text())
    tc = cmds[:, 0] - meta["epoch_monotonic"]
    t = truth["t"]
    keep = (t >= tc[0] + 8.0) & (t <= tc[-1])
    t = t[keep]
    vel = np.stack([truth[k][keep, 0] for k in ("vx", "vy", "vz")], axis=-1)
    cmd = np.stack([np.interp(t, tc, cmds[:, 1 + k]) for k in range(3)], axis=-1)
    return {"horizontal": fit(t, cmd, vel, (0, 1)), "vertical": fit(t, cmd, vel, (2,))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--px4", type=Path, required=True, help="PX4's build/px4_sitl_default")
    p.add_argument("--config", type=Path, default=Path("configs/px4-sih-1.toml"))
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--step", type=float, default=2.0, help="doublet amplitude, m/s^2")
    args = p.parse_args(argv)
    config = load_fleet_config(args.config)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "logs").mkdir(exist_ok=True)
    fleet = Px4Fleet(config, args.px4, args.out)
    try:
        fleet.start(lambda line: print(line, file=sys.stderr))
        (args.out / "epoch.json").write_text(
            json.dumps({"epoch_monotonic": fleet.recorder.epoch})  # type: ignore[union-attr]
        )
        link = mavutil.mavlink_connection(config.vehicles[0].mavlink_url, source_system=245)
        try:
            with (args.out / "commands.csv").open("w") as log:
                log.write("monotonic,ax,ay,az\n")
                fly(link, args.step, log)
        finally:
            link.close()
    finally:
        fleet.close()
    result = analyse(args.out, config.vehicles[0].id)
    (args.out / "identify.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
