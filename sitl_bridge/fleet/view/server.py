"""The view's HTTP side (aiohttp): the page and its assets, snapshots, replay frames, commands.

Routes:

- ``GET /`` and ``GET /static/NAME``: the page, its script and style, read from the installed
  package (nothing is fetched from elsewhere: the view works offline).
- ``GET /api/info``: live or replay, the fleet's ids, roles and safety distance; for a replay
  the time range and every trail.
- ``GET /ws`` (live): a WebSocket of snapshots. Flow control: the page sends ``ready`` after
  drawing one, and the next is the state at that moment, so a slow page skips states rather
  than falling behind.
- ``GET /api/frame?t=S`` (replay): the snapshot at mission time ``S``.
- ``POST /api/command`` (live): ``{"action", "vehicle" | null, "confirm"}``; a fleet-wide
  command needs ``"confirm": true``. JSON only, and same-origin only (a page of another site
  cannot command the fleet through the operator's browser).
- ``GET /api/health``: counters (messages, malformed, broker connection).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import time
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from sitl_bridge.fleet.command import ACTIONS
from sitl_bridge.fleet.view.live import Live
from sitl_bridge.fleet.view.replay import Replay

_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css"}
_IDLE_PUSH_S = 0.5
"""Without news a snapshot still goes out this often (ages grow, a silent vehicle gets lost)."""


def _assets() -> dict[str, tuple[bytes, str]]:
    """Every file of the package's ``static/`` folder, read once."""
    root = resources.files("sitl_bridge.fleet.view") / "static"
    out = {}
    for item in root.iterdir():
        suffix = "." + item.name.rsplit(".", 1)[-1]
        if item.is_file() and suffix in _TYPES:
            out[item.name] = (item.read_bytes(), _TYPES[suffix])
    return out


def build_app(source: Live | Replay, *, lost_after_s: float | None = None) -> web.Application:
    app = web.Application(client_max_size=4096)
    app["source"] = source
    app["assets"] = _assets()
    app["lost_after_s"] = lost_after_s
    app.router.add_get("/", _index)
    app.router.add_get("/static/{name}", _static)
    app.router.add_get("/favicon.ico", _no_icon)
    app.router.add_get("/api/info", _info)
    app.router.add_get("/api/health", _health)
    if isinstance(source, Live):
        app.router.add_get("/ws", _ws)
        app.router.add_post("/api/command", _command)
    else:
        app.router.add_get("/api/frame", _frame)
    return app


async def _index(request: web.Request) -> web.Response:
    body, kind = request.app["assets"]["index.html"]
    return web.Response(body=body, content_type=kind, headers={"Cache-Control": "no-cache"})


async def _no_icon(_request: web.Request) -> web.Response:
    return web.Response(status=204)


async def _static(request: web.Request) -> web.Response:
    asset = request.app["assets"].get(request.match_info["name"])
    if asset is None:
        raise web.HTTPNotFound(text="no such file")
    return web.Response(body=asset[0], content_type=asset[1], headers={"Cache-Control": "no-cache"})


async def _info(request: web.Request) -> web.Response:
    source = request.app["source"]
    if isinstance(source, Live):
        body: dict[str, Any] = {
            "mode": "live",
            **source.fleet.info.to_json(),
            "broker": source.broker.url,
            "lost_after_s": source.fleet.lost_after_s,
            "mesh_loss": dataclasses.asdict(source.fleet.mesh_loss.rules),
            "actions": list(ACTIONS),
        }
    else:
        body = {"mode": "replay", **source.info.to_json(), **source.meta()}
    return web.json_response(body)


async def _health(request: web.Request) -> web.Response:
    source = request.app["source"]
    if isinstance(source, Live):
        f = source.fleet
        body = {
            "mode": "live",
            "messages": f.messages,
            "malformed": f.malformed,
            "superseded": source.superseded,
            "arrival_lag_s": list(f.arrival_lag_s),
            "last_error": f.last_error,
            "broker_connected": source.broker.connected,
            "broker_error": source.broker.error,
        }
    else:
        body = {"mode": "replay", "directory": str(source.directory)}
    return web.json_response(body)


def live_snapshot(live: Live) -> dict[str, Any]:
    snap = live.fleet.snapshot(time.time())
    snap["broker"] = {
        "url": live.broker.url,
        "connected": live.broker.connected,
        "error": live.broker.error,
    }
    snap["input"]["superseded"] = live.superseded
    snap["server_wall"] = time.time()
    return snap


async def _ws(request: web.Request) -> web.WebSocketResponse:
    live: Live = request.app["source"]
    ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
    await ws.prepare(request)
    seen = -1
    try:
        while not ws.closed:
            if live.fleet.version == seen:
                live.changed.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(_IDLE_PUSH_S):
                        await live.changed.wait()
            seen = live.fleet.version
            await ws.send_str(json.dumps(live_snapshot(live), allow_nan=False))
            msg = await ws.receive()  # the page's "ready": one snapshot in flight at most
            if msg.type != WSMsgType.TEXT:
                break
    except (ConnectionResetError, RuntimeError):
        pass  # the page went away mid-send
    return ws


async def _frame(request: web.Request) -> web.Response:
    replay: Replay = request.app["source"]
    try:
        t = float(request.query.get("t", "nan"))
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise web.HTTPBadRequest(text="t: expected a finite number of seconds")
    return web.json_response(replay.frame(t))


async def _command(request: web.Request) -> web.Response:
    live: Live = request.app["source"]
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc != request.host:
        raise web.HTTPForbidden(text="commands only from the view's own page")
    if request.content_type != "application/json":
        raise web.HTTPUnsupportedMediaType(text="expected application/json")
    try:
        body = await request.json()
    except ValueError:
        raise web.HTTPBadRequest(text="not JSON") from None
    if not isinstance(body, dict):
        raise web.HTTPBadRequest(text="expected a JSON object")
    action, vehicle = body.get("action"), body.get("vehicle")
    if action not in ACTIONS:
        raise web.HTTPBadRequest(text=f"action: expected one of {', '.join(ACTIONS)}")
    if vehicle is not None and vehicle not in live.fleet.info.ids:
        raise web.HTTPBadRequest(text="vehicle: not in the fleet file")
    if vehicle is None and body.get("confirm") is not True:
        raise web.HTTPBadRequest(text="a fleet-wide command needs confirm: true")
    live.command(action, vehicle)
    return web.json_response({"accepted": True, "action": action, "vehicle": vehicle}, status=202)
