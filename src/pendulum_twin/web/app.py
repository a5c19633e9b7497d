"""The remote lab's ASGI app (Starlette): the page, the instructor's list, the websocket.

Routes: ``/`` the page (``static/index.html``: the rig drawn on a canvas from the
streamed state, the keys, the charts, recording); ``/rigs`` the instructor's page and
``/api/rigs`` its JSON; ``/ws?rig=ID&token=T`` the websocket; ``/context.jsonld`` and
``/vocab.jsonld`` (:mod:`.protocol`); ``/rigs/ID/recording.csv`` the rig's last recording.

Who may drive: on a loopback address every client may (one at a time per rig); on any
other address only a client that gives the operator token (``token=`` in the websocket's
query; the page takes it from its URL's ``#token=``).  Everyone else watches.  A
websocket from a browser must come from the page's own origin (or one of
``allowed_origins``); messages are bounded in size (:data:`~.protocol.MAX_FRAME` bytes
per frame, :data:`~.protocol.MAX_MESSAGE` characters) and rate (:class:`~.protocol.RateLimit`).

``--virtual``: each visitor who may drive gets a virtual rig of their own
(:class:`~.station.VirtualStation`), closed when they leave (after ``grace`` s, for a page
reload) or after ``session_limit`` s; at most ``max_rigs`` at once.  ``--port``: one
:class:`~.station.SerialStation`, the rig beside the gateway.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import tempfile
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Callable
from urllib.parse import urlsplit

from ..errors import WebError, require
from ..viz import scene
from .protocol import CONTEXT, VOCAB, RateLimit, error_message, parse_command
from .station import Station

log = logging.getLogger(__name__)

#: State messages a viewer may fall behind by before the oldest are dropped (40 per second).
VIEWER_QUEUE = 8


def geometry(params) -> dict:
    """What the page needs to draw the rig as :class:`pendulum_twin.viz.scene.Scene` does
    (its fit of the track and the swing into the canvas, its parts' sizes and colours)."""
    near, far = scene.rod_extent(params)
    return {"half_length": params.track.half_length, "length": params.pendulum.length, "rod": [near, far],
            "cart": [scene.CART_WIDTH, scene.CART_HEIGHT], "rod_width": scene.ROD_WIDTH,
            "stop_height": scene.STOP_HEIGHT, "com_radius": scene.COM_RADIUS, "margin_px": 28,
            "pad": [0.03, 0.02],
            "colours": {k: "#%02x%02x%02x" % getattr(scene, k.upper()) for k in
                        ("rail", "stop", "cart", "rod", "com", "tip", "pivot", "ghost", "ghost_rod")}}


@dataclass(eq=False)
class Viewer:
    """One websocket client."""

    ws: object
    may_drive: bool
    rig: Station | None = None
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(VIEWER_QUEUE))
    dropped: int = 0
    limit: RateLimit = field(default_factory=RateLimit)
    owns: bool = False  # its own virtual rig

    def push(self, text: str) -> None:
        q = self.queue
        if q.full():  # a slow viewer skips frames rather than fall behind
            q.get_nowait()
            self.dropped += 1
        q.put_nowait(text)


class Lab:
    """The stations, who watches and who drives each, and the limits.

    Parameters
    ----------
    make_station : called with (context URL, folder) for a new virtual rig, or None.
    gateway : the one station of ``--port``, or None.
    params : the twin's parameters (the page's geometry).
    token : the operator token (None: every client may drive; only on loopback).
    """

    def __init__(self, params, make_station: Callable[..., Station] | None = None, gateway: Station | None = None,
                 token: str | None = None, allowed_origins=(), max_rigs: int = 20, session_limit: float = 1800.0,
                 grace: float = 10.0, base_url: str = "http://127.0.0.1:8000", relay: bool = False,
                 hub_url: str | None = None, hub_token: str | None = None):
        self.params, self.make_station, self.gateway = params, make_station, gateway
        self.token, self.allowed_origins = token, set(allowed_origins)
        self.max_rigs, self.session_limit, self.grace = int(max_rigs), float(session_limit), float(grace)
        self.context_url = base_url.rstrip("/") + "/context.jsonld"
        self._folder = tempfile.TemporaryDirectory(prefix="pendulum-twin-serve-")
        self.folder = Path(self._folder.name)
        self.stations: dict[str, Station] = {}
        self.viewers: dict[str, set[Viewer]] = {}
        self.operators: dict[str, Viewer] = {}
        self.orphaned: dict[str, float] = {}
        self.loop: asyncio.AbstractEventLoop | None = None
        self.relay, self.hub_url, self.hub_token = relay, hub_url, hub_token
        self.hub_queue: asyncio.Queue | None = None  # the gateway's stream to the hub, while connected
        self.hub_status: str | None = None
        self._starting = 0
        self.geometry = geometry(params)
        if gateway is not None:
            self._add(gateway)

    # -- stations ------------------------------------------------------------------------------
    def _add(self, st: Station) -> None:
        self.stations[st.id] = st
        self.viewers.setdefault(st.id, set())
        st.publish = lambda msg, sid=st.id: self._publish(sid, msg)

    def _publish(self, sid: str, msg: dict) -> None:  # any thread
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        text = json.dumps(msg)
        try:
            loop.call_soon_threadsafe(self._fan_out, sid, text)
        except RuntimeError:  # the loop closed meanwhile
            pass

    def _fan_out(self, sid: str, text: str) -> None:
        for v in tuple(self.viewers.get(sid, ())):
            v.push(text)
        q = self.hub_queue
        if q is not None and self.gateway is not None and sid == self.gateway.id:
            if q.full():  # the hub is slow: it skips states as a viewer does
                q.get_nowait()
            q.put_nowait(text)

    async def new_virtual(self) -> Station:
        """A virtual rig for a visitor (built off the event loop), or WebError when the lab is full."""
        if len(self.stations) + self._starting >= self.max_rigs:
            raise WebError(f"the lab is full: {self.max_rigs} rigs (--max-rigs) are running; watch one "
                           "from /rigs, or come back later")
        self._starting += 1
        try:
            st = await asyncio.get_running_loop().run_in_executor(None, self.make_station, self.context_url,
                                                                  self.folder)
        finally:
            self._starting -= 1
        self._add(st)
        return st

    def close_station(self, sid: str) -> None:
        st = self.stations.pop(sid, None)
        self.orphaned.pop(sid, None)
        self.operators.pop(sid, None)
        for v in self.viewers.pop(sid, set()):
            v.push(error_message(f"the rig {sid} was closed"))
        if st is not None:
            st.close()

    async def reaper(self) -> None:
        """Close virtual rigs past their time, or left without their visitor and any viewer for
        ``grace`` s."""
        while True:
            await asyncio.sleep(0.5)
            now = time.monotonic()
            for sid, st in list(self.stations.items()):
                if st.mode in ("gateway", "hub"):
                    continue
                if now - st.created > self.session_limit:
                    self.close_station(sid)
                elif sid in self.orphaned and self.viewers.get(sid):
                    self.orphaned[sid] = now  # watched still: it waits for the last viewer
                elif sid in self.orphaned and now - self.orphaned[sid] > self.grace:
                    self.close_station(sid)

    def close(self) -> None:
        for sid in list(self.stations):
            self.close_station(sid)
        self._folder.cleanup()

    # -- who may do what -------------------------------------------------------------------------
    def may_drive(self, token: str | None) -> bool:
        if self.token is None:
            return True
        return token is not None and hmac.compare_digest(token.encode(), self.token.encode())

    def origin_ok(self, origin: str | None, host: str | None) -> bool:
        """A browser's websocket only from the page's own origin (or an allowed one); a
        client that sends no Origin is not a browser page (no cross-site request)."""
        if origin is None:
            return True
        if origin in self.allowed_origins:
            return True
        return host is not None and urlsplit(origin).netloc == host

    def listing(self) -> list[dict]:
        out = []
        for sid, st in self.stations.items():
            info = st.info()
            op = self.operators.get(sid)
            info.update(viewers=len(self.viewers.get(sid, ())), operator=op is not None,
                        x=None if st.last is None else st.last["x"],
                        theta=None if st.last is None else st.last["theta"])
            out.append(info)
        return out


def _static(name: str) -> str:
    return resources.files("pendulum_twin.web").joinpath("static", name).read_text(encoding="utf-8")


def create_app(lab: Lab):
    """The Starlette app on ``lab``."""
    require("starlette", "web")
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
    from starlette.routing import Route, WebSocketRoute
    from starlette.websockets import WebSocketDisconnect

    pages = {"index": _static("index.html"), "rigs": _static("rigs.html")}

    async def index(request):
        return HTMLResponse(pages["index"])

    async def rigs_page(request):
        return HTMLResponse(pages["rigs"])

    async def api_rigs(request):
        return JSONResponse({"rigs": lab.listing(), "max_rigs": lab.max_rigs, "hub": lab.hub_status})

    def jsonld(doc):
        return Response(json.dumps(doc, indent=1), media_type="application/ld+json",
                        headers={"Access-Control-Allow-Origin": "*"})

    async def context(request):
        return jsonld(CONTEXT)

    async def vocab(request):
        return jsonld(VOCAB)

    async def recording(request):
        st = lab.stations.get(request.path_params["rig"])  # a key of our own dict: no path from the client
        if st is None or not st.recordings:
            return Response("no recording of this rig", status_code=404, media_type="text/plain")
        path = st.recordings[-1]
        return FileResponse(path, media_type="text/csv", filename=path.name)

    async def ws_endpoint(ws):
        if not lab.origin_ok(ws.headers.get("origin"), ws.headers.get("host")):
            await ws.close(code=1008)  # policy violation: another site's page
            return
        await ws.accept()
        v = Viewer(ws, lab.may_drive(ws.query_params.get("token")))
        wanted = ws.query_params.get("rig")
        try:
            if wanted:
                v.rig = lab.stations.get(wanted)
                if v.rig is None:
                    await ws.send_text(error_message(f"rig: no rig {wanted[:40]!r}; the rigs are "
                                                     f"{', '.join(lab.stations) or 'none'}"))
                    await ws.close()
                    return
                if wanted in lab.orphaned and v.may_drive:  # its visitor is back (a page reload)
                    lab.orphaned.pop(wanted)
                    v.owns = True
            elif lab.gateway is not None:
                v.rig = lab.gateway
            elif v.may_drive and lab.make_station is not None:
                try:
                    v.rig = await lab.new_virtual()
                except WebError as exc:
                    await ws.send_text(error_message(str(exc)))
                    await ws.close()
                    return
                v.owns = True
            else:
                first = next(iter(lab.stations.values()), None)
                if first is None:
                    await ws.send_text(error_message("no rig is running yet; watching needs a rig"))
                    await ws.close()
                    return
                v.rig = first
        except WebSocketDisconnect:
            return
        sid = v.rig.id
        lab.viewers.setdefault(sid, set()).add(v)
        if v.may_drive and sid not in lab.operators:
            lab.operators[sid] = v
        sender = asyncio.create_task(_send_loop(v))
        try:
            await ws.send_text(json.dumps(_hello(lab, v)))
            await ws.send_text(json.dumps(v.rig.info()))
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                text = msg.get("text")
                if text is None:
                    await ws.send_text(error_message("message: expected JSON text, got binary data"))
                    continue
                reply = handle(lab, v, text)
                if callable(reply):  # slow work (the controller's first build): off the event loop
                    reply = await asyncio.get_running_loop().run_in_executor(None, reply)
                if reply is not None:
                    await ws.send_text(reply)
        except WebSocketDisconnect:
            pass
        finally:
            sender.cancel()
            lab.viewers.get(sid, set()).discard(v)
            if lab.operators.get(sid) is v:
                del lab.operators[sid]
                v.rig.drop_keys()  # the pulse in flight ends; the rig brakes
            if v.owns and sid in lab.stations:
                lab.orphaned[sid] = time.monotonic()

    @contextlib.asynccontextmanager
    async def lifespan(app):
        lab.loop = asyncio.get_running_loop()
        reaper = asyncio.create_task(lab.reaper())
        publisher = None
        if lab.hub_url and lab.gateway is not None:
            from .hub import publish
            hub_client = Viewer(ws=None, may_drive=True, rig=lab.gateway)
            publisher = asyncio.create_task(publish(lab, lab.gateway, lab.hub_url, hub_client, handle, lab.hub_token))
        try:
            yield
        finally:
            reaper.cancel()
            if publisher is not None:
                publisher.cancel()
            await asyncio.get_running_loop().run_in_executor(None, lab.close)

    routes = [Route("/", index), Route("/rigs", rigs_page), Route("/api/rigs", api_rigs),
              Route("/context.jsonld", context), Route("/vocab.jsonld", vocab),
              Route("/rigs/{rig}/recording.csv", recording), WebSocketRoute("/ws", ws_endpoint)]
    if lab.relay:
        from .hub import relay

        async def publish_endpoint(ws):
            await relay(lab, ws)

        routes.append(WebSocketRoute("/publish", publish_endpoint))
    return Starlette(routes=routes, lifespan=lifespan)


async def _send_loop(v: Viewer) -> None:
    try:
        while True:
            text = await v.queue.get()
            await v.ws.send_text(text)
    except asyncio.CancelledError:
        raise
    except Exception:  # the socket went: the receiving side ends the connection
        return


def _hello(lab: Lab, v: Viewer) -> dict:
    from ..device.commands import ACTION_PULSES, KEY_PULSES
    return {"msg": "hello", "rig": v.rig.id, "mode": v.rig.mode, "firmware": v.rig.firmware,
            "role": "operator" if lab.operators.get(v.rig.id) is v else "viewer", "may_drive": v.may_drive,
            "context": lab.context_url, "geometry": getattr(v.rig, "geometry", None) or lab.geometry, "keys": KEY_PULSES, "actions": list(ACTION_PULSES),
            "rigs": list(lab.stations)}


def handle(lab: Lab, v: Viewer, text: str):
    """One message from a client: the reply (None: none; a state change is streamed), or a
    function that makes it, to run off the event loop."""
    if not v.limit.allow():
        return error_message(f"rate: more than {v.limit.rate:g} messages per second; "
                             "this one was dropped") if v.limit.should_warn() else None
    try:
        name, value = parse_command(text)
    except WebError as exc:
        return error_message(str(exc))
    st, sid = v.rig, v.rig.id
    if name == "ping":
        return json.dumps({"msg": "pong", "ping": value, "gateway_time": time.time()})
    if name == "drive":
        if not v.may_drive:
            return error_message("drive: watching only; driving needs the operator token (#token=... in the URL)")
        op = lab.operators.get(sid)
        if value:
            if op is not None and op is not v:
                return error_message("drive: another operator drives this rig; watch until they give it back")
            lab.operators[sid] = v
        elif op is v:
            del lab.operators[sid]
            st.drop_keys()
        return json.dumps({"msg": "role", "role": "operator" if lab.operators.get(sid) is v else "viewer"})
    shown = "key" if name == "pulse" else name
    if lab.operators.get(sid) is not v:
        why = ("watching only: driving needs the operator token (#token=... in the URL)" if not v.may_drive
               else "another operator drives this rig" if sid in lab.operators
               else 'you are watching; send {"drive": true} to take the rig')
        return error_message(f"{shown}: refused: {why}")
    if name == "pulse":
        why = st.press(value)
        if why is None:  # accepted: it goes out at the next sample (its time, for the delays' split)
            return json.dumps({"msg": "ack", "pulse": value, "gateway_time": time.time()})
        return error_message(f"key: refused: {why}")
    if name == "control":
        def hand_over():
            why = st.control(None if value == "toggle" else value == "on")
            return None if why is None else error_message(f"control: refused: {why}")
        return hand_over
    if name == "rearm":
        st.rearm()
        return None
    if name == "record":
        if value == "start":
            st.start_recording()
            return json.dumps({"msg": "recording", "state": "on"})
        path = st.stop_recording()
        return json.dumps({"msg": "recording", "state": "off",
                           "url": None if path is None else f"/rigs/{sid}/recording.csv"})
    return error_message(f"{name}: not handled")  # pragma: no cover - parse_command knows them all
