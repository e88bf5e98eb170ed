"""The console's web side (Starlette): the page, its static files, the gains schemas, the
recordings, and one WebSocket per page that carries frames out and commands in.

Frames: every FRAME_PERIOD_S each page gets the min/max bins completed since its last
frame (its own bin width: window / plot width in pixels) and a snapshot of the axis.

The claim: the console holds the service's claim for one page at a time. Only that page's
commands are relayed; its heartbeats (every 0.25 s over the WebSocket) are relayed as the
service's `heartbeat`, so a page that dies or freezes loses the claim at the service and
the axis holds, exactly as for any other silent commander.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path
from typing import Any

from anyio import to_thread
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from ehss_rt.channel.client import ChannelError
from ehss_rt.host.console.blackbox_view import BlackBoxView
from ehss_rt.host.console.decimate import SERIES, to_json_list
from ehss_rt.host.console.gains import gains_form
from ehss_rt.host.console.link import ServiceLink

FRAME_PERIOD_S = 0.04  # 25 frames/s
MAX_COLS = 4000
# what a page may ask the service to do (everything else is refused before it leaves)
COMMANDS = frozenset({"claim", "release", "activate", "deactivate", "select_controller",
                      "set_gains", "load_trajectory", "start", "stop", "hold", "reset"})


class Page:
    """One connected page: its bin width and how far it has been sent."""

    def __init__(self, ws: WebSocket, n: int) -> None:
        self.ws = ws
        self.n = n
        self.cols = 1000
        self.k_next: int | None = None
        self.stats: dict[str, Any] = {}


class Console:
    def __init__(self, link: ServiceLink, blackbox: BlackBoxView | None = None) -> None:
        self.link = link
        self.blackbox = blackbox or BlackBoxView(None, "not configured")
        self.owner: Page | None = None  # the page that holds the claim
        self.pages: list[Page] = []
        self._n = 0
        self.browser_stats: dict[str, Any] = {}

    @property
    def dt(self) -> float:
        return self.link.window_s / 1000.0

    def claim_view(self, page: Page) -> dict[str, Any]:
        ch = (self.link.state.health or {}).get("channel") or {}
        if self.owner is page and self.link.claimed:
            holder = "you"
        elif self.owner is not None:
            holder = "another page of this console"
        elif (self.link.state.status.get("channel") or {}).get("claimed"):
            holder = f"another client ({ch.get('commander') or 'unnamed'})"
        else:
            holder = "nobody"
        return {"holder": holder, "you": holder == "you"}

    # ------------------------------------------------------------------ frames

    def frame(self, page: Page) -> dict[str, Any]:
        if self.owner is not None and not self.link.claimed:
            self.owner = None  # lost at the service (restart, timeout): nobody holds it here
        dt = self.link.window_s / page.cols
        b = self.link.bins(dt, page.k_next)
        out: dict[str, Any] = {"type": "frame", "dt": dt, "window_s": self.link.window_s,
                               "sent_wall": time.time()}
        if b.get("n", 1) != 0 and "k" in b:
            out["reset"] = page.k_next is None or b["k0"] != page.k_next
            out["k"] = b["k"].tolist()
            out["mm"] = {s: [to_json_list(b["mm"][s][0], 4), to_json_list(b["mm"][s][1], 4)]
                         for s in SERIES}
            out["t_last"] = b["t_last"]
            out["t_wall"] = self.link.wall_of(b["t_last"])
            page.k_next = b["k_to"]
        snap = self.link.snapshot()
        snap["claim"] = self.claim_view(page)
        snap["error"] = self.link.error_stats(1.0)
        out["snap"] = snap
        return out

    async def pump(self, page: Page) -> None:
        next_t = time.monotonic()
        while True:
            msg = await to_thread.run_sync(self.frame, page)
            await page.ws.send_text(json.dumps(msg, default=_plain))
            next_t += FRAME_PERIOD_S
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if next_t < time.monotonic() - 1.0:
                next_t = time.monotonic()  # a stalled machine: do not burst to catch up

    # ------------------------------------------------------------------ commands

    async def handle(self, page: Page, msg: dict[str, Any]) -> dict[str, Any] | None:
        op = msg.get("op")
        if op == "hb":
            if self.owner is page and self.link.claimed:
                try:
                    await to_thread.run_sync(lambda: self.link.command("heartbeat"))
                except ChannelError as exc:
                    return {"type": "reply", "id": None, "control": "claim", "ok": False,
                            "code": exc.code, "message": exc.message}
            return None
        if op == "hello":
            page.cols = max(50, min(MAX_COLS, int(msg.get("cols") or 1000)))
            page.k_next = None
            from ehss_rt.reference import REFERENCE_NAMES

            return {"type": "hello", "hello": self.link.state.hello,
                    "window_s": self.link.window_s, "frame_period_s": FRAME_PERIOD_S,
                    "references": [n for n in REFERENCE_NAMES if n != "waypoints"],
                    "blackbox": {"available": self.blackbox.available,
                                 "why": self.blackbox.why}}
        if op == "stats":
            page.stats = self.browser_stats = {k: v for k, v in msg.items() if k != "op"}
            return None
        rid, control = msg.get("id"), msg.get("control")
        try:
            data = await self._command(page, op, msg)
        except ChannelError as exc:
            return {"type": "reply", "id": rid, "control": control, "ok": False,
                    "code": exc.code, "message": exc.message}
        return {"type": "reply", "id": rid, "control": control, "ok": True, "data": data}

    async def _command(self, page: Page, op: Any, msg: dict[str, Any]) -> Any:
        if op == "gains":
            return await to_thread.run_sync(lambda: gains_form(self.link, str(msg.get("name"))))
        if op == "recordings":
            return self.link.recordings()
        if op == "blackbox":  # read-only, as the recordings: no claim needed
            if not self.blackbox.available:
                raise ChannelError("unavailable", f"black box: {self.blackbox.why}")
            return await to_thread.run_sync(self.blackbox.rows)
        if op not in ("cmd", "waypoints", "record"):
            raise ChannelError("unknown_type", f"unknown op {op!r}")
        kind = msg.get("type") if op == "cmd" else op
        if kind == "claim":
            if self.owner is not None and self.owner is not page:
                raise ChannelError("claimed_by_other", "another page of this console holds "
                                   "the claim; release it there first")
            data = await to_thread.run_sync(lambda: self.link.command("claim"))
            self.owner = page
            return data
        if self.owner is not page or not self.link.claimed:
            who = "another page of this console" if self.owner not in (None, page) else None
            raise ChannelError("not_claimed", f"{who} holds the claim" if who else
                               "claim the axis first (Claim button): no command without it")
        if kind == "record":
            return await to_thread.run_sync(self._record, str(msg.get("action")))
        if kind == "waypoints":
            spec = await to_thread.run_sync(_waypoints, msg)
            fields = {"spec": spec, "duration": msg.get("duration"),
                      "approach": bool(msg.get("approach"))}
            return await to_thread.run_sync(lambda: self.link.command("load_trajectory",
                                                                      **fields))
        if kind not in COMMANDS:
            raise ChannelError("unknown_type", f"the console does not relay {kind!r}")
        fields = msg.get("fields") or {}
        if not isinstance(fields, dict):
            raise ChannelError("invalid_field", "fields must be a map")
        data = await to_thread.run_sync(lambda: self.link.command(str(kind), **fields))
        if kind == "release":
            self.owner = None
        return data

    def _record(self, action: str) -> dict[str, Any]:
        if action == "start":
            self.link.start_recording()
            return {"recording": True}
        if action == "stop":
            path = self.link.stop_recording()
            return {"recording": False, "file": path.name, "files": self.link.recordings()}
        raise ChannelError("bad_args", f"record: action start or stop, not {action!r}")

    def closed(self, page: Page) -> None:
        self.pages.remove(page)
        if self.owner is page:
            # stop heartbeating: the service's own timeout takes the claim and holds the axis
            self.owner = None
            self.link.claimed = False
            self.link.event("the page holding the claim went away: the service holds the "
                            "axis when its heartbeat timeout expires")

    # ------------------------------------------------------------------ socket

    async def websocket(self, ws: WebSocket) -> None:
        await ws.accept()
        self._n += 1
        page = Page(ws, self._n)
        self.pages.append(page)
        pump = asyncio.create_task(self.pump(page))
        try:
            while True:
                text = await ws.receive_text()
                try:
                    msg = json.loads(text)
                    if not isinstance(msg, dict):
                        raise ValueError("not a JSON object")
                except ValueError as exc:
                    await ws.send_text(json.dumps({"type": "reply", "ok": False,
                                                   "code": "bad_envelope", "message": str(exc)}))
                    continue
                reply = await self.handle(page, msg)
                if reply is not None:
                    await ws.send_text(json.dumps(reply, default=_plain))
        except WebSocketDisconnect:
            pass
        finally:
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await pump
            self.closed(page)


def _plain(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def _waypoints(msg: dict[str, Any]) -> dict[str, Any]:
    """An uploaded waypoint file, read as `ehss-host run --waypoints` reads it."""
    from ehss_rt.reference.waypoints import WaypointError, parse_waypoints

    text = msg.get("text")
    if not isinstance(text, str) or not text.strip():
        raise ChannelError("bad_trajectory", "the waypoint file is empty")
    rate = msg.get("rate")
    try:
        return parse_waypoints(text, float(rate) if rate else None,
                               source=str(msg.get("filename") or "file"))
    except WaypointError as exc:  # its message, in the page's words
        raise ChannelError("bad_trajectory", str(exc)) from None


def _static(name: str) -> str:
    return resources.files("ehss_rt.host.console").joinpath("static", name).read_text()


def make_app(link: ServiceLink, blackbox: BlackBoxView | None = None) -> Starlette:
    console = Console(link, blackbox)

    async def index(request: Request) -> Response:
        return HTMLResponse(_static("index.html"), headers={"cache-control": "no-store"})

    async def recording(request: Request) -> Response:
        p = link.recording_path(request.path_params["name"])
        if p is None:
            return Response("no such recording", status_code=404)
        return FileResponse(p, filename=p.name)

    async def blackbox_file(request: Request) -> Response:
        p = console.blackbox.path(request.path_params["name"])
        if p is None:
            return Response("no such black-box file", status_code=404)
        return FileResponse(p, filename=p.name)

    async def stats(request: Request) -> Response:
        return JSONResponse({"browser": console.browser_stats, "pages": len(console.pages),
                             "link": {"lost_samples": link.lost_samples,
                                      "connected": link.state.connected}})

    static_dir = Path(str(resources.files("ehss_rt.host.console").joinpath("static")))
    routes = [
        Route("/", index),
        Route("/api/recordings/{name}", recording),
        Route("/api/blackbox/{name}", blackbox_file),
        Route("/api/stats", stats),
        WebSocketRoute("/ws", console.websocket),
        Mount("/static", StaticFiles(directory=static_dir), name="static"),
    ]

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        link.start()
        yield
        await to_thread.run_sync(link.close)

    app = Starlette(routes=routes, lifespan=lifespan)
    app.state.console = console
    return app
