"""The cloud hop: a gateway publishes its rig to a hub, which serves it to viewers elsewhere.

The gateway (``serve --port DEVICE --hub ws://HUB/publish``) keeps everything that drives
the rig (the loop, the guard, the watchdog, the recorder): :func:`publish` opens ONE
outgoing websocket to the hub, sends every message of its rig's stream over it as it is
(the same JSON-LD text its own page gets), and carries out the commands the hub sends
back as a client of its own would (the hub's operator drives when nobody at the gateway
does).  A hub that goes away is reconnected with backoff (1 s, doubling to 30 s); the
gateway serves its own page meanwhile.

The hub (``serve --relay``) has no rig of its own: each publishing gateway is a
:class:`RemoteStation` in its lab, watched and driven through the hub's page like a rig
of its own; the operator's commands are forwarded to the gateway and its replies routed
back.  A gateway that leaves stays listed as down; when it publishes again under the
same name its viewers see its stream again without reconnecting.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from urllib.parse import urlencode

from .protocol import MAX_FRAME, error_message

log = logging.getLogger(__name__)

#: Reconnect delays [s]: the first, and the longest after doubling.
BACKOFF = (1.0, 30.0)


class RemoteStation:
    """A gateway's rig as the hub serves it (the part of :class:`~.station.Station` the app uses)."""

    mode = "hub"
    recordings: list = []

    def __init__(self, name: str, hello: dict):
        self.id = name
        self.firmware = hello.get("firmware", "letters")
        self.geometry = hello.get("geometry")
        self.created = time.monotonic()
        self.last: dict | None = None
        self._info = {"msg": "status", "rig": name, "mode": "hub", "link": "up", "error": None, "loop": "armed",
                      "controller": "keys", "recording": False, "recordings": 0, "samples": 0, "pulses": 0}
        self.publish = lambda msg: None
        self._send = None  # the gateway connection's send (a coroutine function), None while it is away
        self.loop: asyncio.AbstractEventLoop | None = None

    def info(self) -> dict:
        out = dict(self._info)
        out.update(rig=self.id, mode="hub", age=round(time.monotonic() - self.created, 1))
        if self._send is None:
            out.update(link="down", error="the gateway is not connected to the hub")
        return out

    def forward(self, command: dict) -> str | None:
        """A command for the gateway (any thread); None, or why it cannot go."""
        if self._send is None or self.loop is None:
            return "the gateway is not connected to the hub"
        text = json.dumps(command)
        self.loop.call_soon_threadsafe(lambda: asyncio.ensure_future(self._send(text)))
        return None

    # what the app asks of a station: forwarded; the gateway's reply comes back to the operator
    def press(self, ms: int) -> str | None:
        from ..device.commands import ACTION_PULSES
        return self.forward({"action": ACTION_PULSES.index(int(ms))})  # every key's pulse is an action

    def control(self, on) -> str | None:
        return self.forward({"control": "toggle" if on is None else "on" if on else "off"})

    def rearm(self) -> None:
        self.forward({"rearm": True})

    def drop_keys(self) -> None:
        self.forward({"drive": False})

    def start_recording(self):
        self.forward({"record": "start"})

    def stop_recording(self):
        self.forward({"record": "stop"})
        return None

    def close(self) -> None:
        pass


async def relay(lab, ws) -> None:
    """The hub's ``/publish`` endpoint: one gateway's stream in, its operator's commands out."""
    from starlette.websockets import WebSocketDisconnect
    if not lab.may_drive(ws.query_params.get("token")) or ws.headers.get("origin") is not None:
        await ws.close(code=1008)  # a gateway needs the hub's operator token, and is no browser page
        return
    await ws.accept()
    try:
        first = json.loads(await ws.receive_text())
        name = str(first.get("rig", ""))[:40]
        if first.get("msg") != "publish" or not name.replace("-", "").replace("_", "").isalnum():
            await ws.send_text(error_message("publish: expected {\"msg\": \"publish\", \"rig\": NAME, ...}"))
            await ws.close()
            return
    except (WebSocketDisconnect, ValueError, AttributeError):
        return
    st = lab.stations.get(name)
    if st is None:
        if len(lab.stations) >= lab.max_rigs:
            await ws.send_text(error_message(f"the hub is full: {lab.max_rigs} rigs"))
            await ws.close()
            return
        st = RemoteStation(name, first)
        lab.stations[name] = st
        lab.viewers.setdefault(name, set())
    elif not isinstance(st, RemoteStation) or st._send is not None:
        await ws.send_text(error_message(f"publish: a rig {name!r} is already served here"))
        await ws.close()
        return
    st.loop = asyncio.get_running_loop()
    st._send = ws.send_text
    lab._fan_out(name, json.dumps(st.info()))
    try:
        while True:
            text = await ws.receive_text()
            if len(text) > 64 * MAX_FRAME:
                continue
            if text.startswith('{"msg": "reply"'):
                op = lab.operators.get(name)
                if op is not None:
                    op.push(json.loads(text)["text"])
                continue
            if text.startswith('{"@context"'):
                try:
                    st.last = json.loads(text)
                except ValueError:
                    continue
            elif text.startswith('{"msg": "status"'):
                try:
                    st._info = json.loads(text)
                except ValueError:
                    continue
            lab._fan_out(name, text)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        st._send = None
        lab._fan_out(name, json.dumps(st.info()))


async def publish(lab, station, url: str, hub_client, handle, token: str | None = None,
                  name: str | None = None) -> None:
    """The gateway's side: publish ``station`` to the hub at ``url`` (``ws://HOST:PORT/publish``)
    until cancelled, reconnecting with backoff; the hub's commands are carried out by
    ``handle(lab, hub_client, text)`` as a client's (``hub_client``: the app's viewer that
    stands for the hub, its rig ``station``)."""
    import websockets

    target = url + ("?" + urlencode({"token": token}) if token else "")
    delay = BACKOFF[0]
    lab.hub_status = "connecting"
    while True:
        try:
            async with websockets.connect(target, max_size=None, max_queue=None) as ws:
                delay = BACKOFF[0]
                lab.hub_status = "up"
                await ws.send(json.dumps({"msg": "publish", "rig": name or station.id, "firmware": station.firmware,
                                          "geometry": lab.geometry}))
                await ws.send(json.dumps(station.info()))
                lab.hub_queue = asyncio.Queue(64)

                async def forward():
                    while True:
                        await ws.send(await lab.hub_queue.get())

                sender = asyncio.create_task(forward())
                try:
                    async for text in ws:
                        sid = station.id
                        if sid not in lab.operators:  # the hub's operator drives when nobody here does
                            lab.operators[sid] = hub_client
                        reply = handle(lab, hub_client, text)
                        if callable(reply):
                            reply = await asyncio.get_running_loop().run_in_executor(None, reply)
                        if reply is not None:
                            await ws.send(json.dumps({"msg": "reply", "text": reply}))
                finally:
                    sender.cancel()
                    lab.hub_queue = None
                    if lab.operators.get(station.id) is hub_client:
                        del lab.operators[station.id]
                        station.drop_keys()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the hub is away (refused, closed, gone): again after the delay
            lab.hub_status = f"down ({type(exc).__name__}); retrying in {delay:g} s"
            log.info("serve: the hub %s: %s; retrying in %g s", url, exc, delay)
        await asyncio.sleep(delay)
        delay = min(BACKOFF[1], 2 * delay)
