"""The remote lab's test harness: `pendulum-twin serve` as a real subprocess on a free port,
and a websocket client (the `websockets` package) that reads its messages."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
import urllib.request

import pytest


class Server:
    """``pendulum-twin serve ARGS --listen HOST:0`` running; ``url`` its base URL."""

    def __init__(self, *args, host: str = "127.0.0.1", port: int = 0, timeout: float = 60.0):
        self.proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin", "serve", *args,
                                      "--listen", f"{host}:{port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"serve exited: {self.proc.wait()} {self.proc.stderr.read()}")
            self.lines.append(line.strip())
            if line.startswith("http://"):
                self.url = line.strip().replace("0.0.0.0", "127.0.0.1")
                break
        else:
            self.close()
            raise RuntimeError("serve did not print its URL")
        self.ws_url = self.url.replace("http://", "ws://") + "ws"

    def get(self, path: str, timeout: float = 5.0) -> bytes:
        with urllib.request.urlopen(self.url + path.lstrip("/"), timeout=timeout) as r:
            return r.read()

    def rigs(self) -> list[dict]:
        return json.loads(self.get("/api/rigs"))["rigs"]

    def close(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.stderr.read() if self.proc.stderr else ""


class Client:
    """A websocket client of the lab; ``hello`` the server's first message."""

    def __init__(self, ws):
        self.ws = ws
        self.hello = None
        self.received: list[dict] = []

    @classmethod
    async def connect(cls, server: Server, query: str = "", **kw):
        import websockets
        # an unbounded incoming queue: a test that reads nothing for a while must not hold
        # back the server's close frame behind unread states (the client's own backpressure)
        kw.setdefault("max_queue", None)
        ws = await websockets.connect(server.ws_url + (f"?{query}" if query else ""), **kw)
        c = cls(ws)
        c.hello = await c.next_of("hello")
        return c

    async def recv(self, timeout: float = 5.0) -> dict:
        m = json.loads(await asyncio.wait_for(self.ws.recv(), timeout))
        self.received.append(m)
        return m

    async def next_of(self, kind: str, timeout: float = 10.0, where=lambda m: True) -> dict:
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {kind} message within {timeout} s")
            m = await self.recv(left)
            if m.get("msg") == kind and where(m):
                return m

    async def collect(self, seconds: float) -> list[dict]:
        """Every message for ``seconds``."""
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                out.append(await self.recv(left))
            except asyncio.TimeoutError:
                break
        return out

    async def send(self, obj) -> None:
        await self.ws.send(obj if isinstance(obj, (str, bytes)) else json.dumps(obj))

    async def close(self) -> None:
        await self.ws.close()


def need_web():
    for mod in ("starlette", "uvicorn", "websockets", "pyld"):
        pytest.importorskip(mod, reason=f"the web extra ({mod}) is not installed: pip install -e '.[web]'")
