"""The remote lab's delays and load (docs/remote-lab.md quotes this script's output).

    python benchmarks/remote_lab.py viewers --viewers 50 --duration 60
    python benchmarks/remote_lab.py rigs --rigs 20 --duration 60
    python benchmarks/remote_lab.py hops --duration 20
    python benchmarks/remote_lab.py page --loads 10 --screenshot phone.png

``viewers``: one ``pendulum-twin serve --virtual`` (a subprocess), one operator pressing a
key every 1.5 s (j and f in turn) and N viewers of the same rig, all websocket clients in
this process.  For each key: the page's delay (the operator's send to the first state
message showing the cart moved by 1 mm, on this machine's clock), the gateway's share
(its ``ack`` of the key to that message's ``gateway_time``: the loop's wait for the next
sample, the pulse, the sample after it) and the difference, what the web adds (two
websocket hops, the event loop, the queues).  Viewer lag: each state message's arrival at
a viewer less its ``gateway_time``.  The server's memory (VmRSS of /proc) every second.

``rigs``: N operators, each with a virtual rig of its own, for the duration: each rig's
message rate at its client and the server's late frames (a line out more than a sample
period after its board time, from ``/api/rigs``).

``hops``: the delays of each hop on one rig: the virtual board's line to the gateway's
message (inside the gateway's share of a key's delay), the gateway to a page on this
machine (a viewer's lag), and a real serial link: the gateway beside a virtual rig on a pty
(``serve --port``: the pty, pyserial, the reading thread) against ``serve --virtual``,
the same key's delays; and that gateway publishing to a hub (``serve --relay``) on this
machine, the page at the hub (its lag is the two hops'; the loop stays on the gateway).  Lags are counted from 1 s after every client connected.

``page``: the page in headless Chromium (/usr/bin/chromium through Playwright) loaded
``--loads`` times: the navigation's load time (``loadEventEnd``) and the time to the first
state drawn, on a desktop and on a phone-sized viewport (390 x 844, its screenshot).

``--json FILE`` writes the numbers (the slow test reads them).  Clients and server share
the machine: the load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
from web_server import Server  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_s(pid: int) -> float:
    """CPU time [s] (user + system) the process has used."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(values, q):
    v = sorted(values)
    if not v:
        return float("nan")
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


async def _connect(server, query=""):
    import websockets
    return await websockets.connect(server.ws_url + (f"?{query}" if query else ""), max_queue=None,
                                    ping_interval=None)


async def _first(ws, kind):
    while True:
        m = json.loads(await ws.recv())
        if m.get("msg") == kind:
            return m


async def viewers(server, n_viewers: int, duration: float, key_every: float = 1.5) -> dict:
    op = await _connect(server)
    hello = await _first(op, "hello")
    rig = hello["rig"]
    views = [await _connect(server, f"rig={rig}") for _ in range(n_viewers)]
    lags: list[float] = []
    when: list[float] = []
    offsets: list[float] = []  # gateway time less board time: the board-to-gateway hop plus a constant
    measuring = [False]  # from when all have connected and read what came meanwhile
    counts = [0] * n_viewers

    async def watch(i, ws):
        try:
            async for text in ws:
                now = time.time()
                m = json.loads(text)
                if m.get("msg") == "state" and measuring[0]:
                    lags.append(now - m["gateway_time"])
                    if i == 0 and m["board_time"] is not None:
                        offsets.append(m["gateway_time"] - m["board_time"])
                    when.append(now)
                    counts[i] += 1
        except Exception:
            pass

    tasks = [asyncio.create_task(watch(i, ws)) for i, ws in enumerate(views)]
    page, gateway, web = [], [], []
    last = {"x": 0.0}
    state_q: asyncio.Queue = asyncio.Queue()

    async def operator_reader():
        async for text in op:
            m = json.loads(text)
            await state_q.put((time.time(), m))

    reader = asyncio.create_task(operator_reader())
    pid = server.proc.pid
    mem = [(0.0, rss_mb(pid))]
    t0 = time.monotonic()
    key = "j"
    await asyncio.sleep(1.0)
    measuring[0] = True
    t_measure = time.monotonic()
    while time.monotonic() - t0 < duration:
        while not state_q.empty():  # the latest x before the key
            _, m = state_q.get_nowait()
            if m.get("msg") == "state":
                last["x"] = m["x"]
        x0 = last["x"]
        sent = time.time()
        await op.send(json.dumps({"key": key}))
        ack = None
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            arrived, m = await asyncio.wait_for(state_q.get(), 3.0)
            if m.get("msg") == "ack":
                ack = m["gateway_time"]
            elif m.get("msg") == "state":
                last["x"] = m["x"]
                if abs(m["x"] - x0) > 1e-3 and ack is not None:
                    page.append(arrived - sent)
                    gateway.append(m["gateway_time"] - ack)
                    web.append(page[-1] - gateway[-1])
                    break
        key = "f" if key == "j" else "j"
        mem.append((time.monotonic() - t0, rss_mb(pid)))
        await asyncio.sleep(max(0.0, key_every - (time.time() - sent)))
    elapsed = time.monotonic() - t0
    mem.append((elapsed, rss_mb(pid)))
    reader.cancel()
    for t in tasks:
        t.cancel()
    for ws in views + [op]:
        await ws.close()
    if os.environ.get("LAB_DEBUG"):
        t00 = when[0] if when else 0
        for sec in range(int(elapsed) + 2):
            chunk = [l for l, w in zip(lags, when) if sec <= w - t00 < sec + 1]
            print(sec, len(chunk), round(pct(chunk, 50) * 1e3, 1), round(pct(chunk, 99) * 1e3, 1), file=sys.stderr)
    half = [m for t, m in mem if t >= elapsed / 2]
    first = [m for t, m in mem if t < elapsed / 2]
    ms = lambda v: round(v * 1e3, 1)  # noqa: E731
    return {"viewers": n_viewers, "duration_s": round(elapsed, 1), "keys": len(page),
            "page_p50_ms": ms(pct(page, 50)), "page_p99_ms": ms(pct(page, 99)),
            "gateway_p50_ms": ms(pct(gateway, 50)), "gateway_p99_ms": ms(pct(gateway, 99)),
            "web_p50_ms": ms(pct(web, 50)), "web_p99_ms": ms(pct(web, 99)), "web_max_ms": ms(max(web, default=0)),
            "board_to_gateway_above_min_p50_ms": ms(pct(offsets, 50) - min(offsets, default=0)),
            "board_to_gateway_above_min_p99_ms": ms(pct(offsets, 99) - min(offsets, default=0)),
            "viewer_lag_p50_ms": ms(pct(lags, 50)), "viewer_lag_p99_ms": ms(pct(lags, 99)),
            "viewer_lag_max_ms": ms(max(lags, default=0)), "viewer_rate_hz_min": round(min(counts) / (time.monotonic() - t_measure), 1),
            "viewer_rate_hz_mean": round(sum(counts) / n_viewers / (time.monotonic() - t_measure), 1),
            "rss_mb_start": round(mem[0][1], 1), "rss_mb_first_half": round(statistics.mean(first), 1),
            "rss_mb_second_half": round(statistics.mean(half), 1), "rss_mb_end": round(mem[-1][1], 1)}


async def rigs(server, n_rigs: int, duration: float) -> dict:
    clients = [await _connect(server) for _ in range(n_rigs)]
    ids = [(await _first(ws, "hello"))["rig"] for ws in clients]
    counts = [0] * n_rigs

    async def read(i, ws):
        try:
            async for text in ws:
                if '"msg": "state"' in text:
                    counts[i] += 1
        except Exception:
            pass

    await asyncio.sleep(1.0)  # the rigs' first samples
    before = {r["rig"]: r for r in server.rigs()}
    tasks = [asyncio.create_task(read(i, ws)) for i, ws in enumerate(clients)]
    t0, c0 = time.monotonic(), cpu_s(server.proc.pid)
    await asyncio.sleep(duration)
    elapsed = time.monotonic() - t0
    cores = (cpu_s(server.proc.pid) - c0) / elapsed
    after = {r["rig"]: r for r in server.rigs()}
    for t in tasks:
        t.cancel()
    for ws in clients:
        await ws.close()
    late = sum(after[i]["late_frames"] - before[i]["late_frames"] for i in ids)
    samples = sum(after[i]["samples"] - before[i]["samples"] for i in ids)
    return {"rigs": n_rigs, "duration_s": round(elapsed, 1), "samples": samples,
            "rate_hz_min": round(min(counts) / elapsed, 1), "rate_hz_mean": round(sum(counts) / n_rigs / elapsed, 1),
            "late_frames": late, "late_max_ms": max(after[i]["late_max_ms"] for i in ids),
            "server_cores": round(cores, 2), "rss_mb": round(rss_mb(server.proc.pid), 1)}


def page(server, loads: int, screenshot: str | None) -> dict:
    from playwright.sync_api import sync_playwright
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run"]
    out = {}
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=flags)
        for name, kw in (("desktop", {}), ("phone", {"viewport": {"width": 390, "height": 844}, "is_mobile": True,
                                                     "has_touch": True, "device_scale_factor": 2})):
            load, first = [], []
            for k in range(loads):
                ctx = b.new_context(**kw)
                pg = ctx.new_page()
                t0 = time.monotonic()
                pg.goto(server.url)
                pg.wait_for_function("window.twin && window.twin.frames > 0", timeout=15000)
                first.append(time.monotonic() - t0)
                load.append(pg.evaluate("() => { const t = performance.getEntriesByType('navigation')[0];"
                                        " return t.loadEventEnd - t.startTime; }") / 1e3)
                if name == "phone" and k == loads - 1:
                    out["phone_scroll_width_px"] = pg.evaluate("document.documentElement.scrollWidth")
                    if screenshot:
                        pg.wait_for_timeout(500)
                        pg.screenshot(path=screenshot, full_page=True)
                ctx.close()
            out[f"{name}_load_p50_ms"] = round(pct(load, 50) * 1e3, 1)
            out[f"{name}_load_max_ms"] = round(max(load) * 1e3, 1)
            out[f"{name}_first_state_p50_ms"] = round(pct(first, 50) * 1e3, 1)
            out[f"{name}_first_state_max_ms"] = round(max(first) * 1e3, 1)
        b.close()
    out["html_bytes"] = len(server.get("/"))
    return out


async def hop(server, duration: float, key_every: float = 1.5) -> dict:
    return await viewers(server, 1, duration, key_every)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("viewers", "rigs", "hops", "page"))
    ap.add_argument("--loads", type=int, default=10)
    ap.add_argument("--screenshot", metavar="FILE.png")
    ap.add_argument("--viewers", type=int, default=50)
    ap.add_argument("--rigs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    if args.what == "page":
        server = Server("--virtual", "--grace", "0")
        try:
            out = page(server, args.loads, args.screenshot)
        finally:
            server.close()
    elif args.what == "hops":
        out = {}
        server = Server("--virtual")
        try:
            out["virtual"] = asyncio.run(hop(server, args.duration))
        finally:
            server.close()
        from pendulum_twin.device.rig import RigModel
        from pendulum_twin.physics.param_files import default_preset, preset
        from pendulum_twin.rig.virtual import VirtualRig, start_in_thread
        rig = VirtualRig(RigModel(preset(default_preset())), transport="pty")
        start_in_thread(rig)
        server = Server("--port", rig.port)
        try:
            time.sleep(1.0)
            out["serial"] = asyncio.run(hop(server, args.duration))
        finally:
            server.close()
        # the cloud hop: the same gateway publishing to a hub on this machine, the page at the hub
        hub = Server("--relay")
        server = Server("--port", rig.port, "--hub", hub.ws_url.replace("/ws", "/publish"))
        try:
            end = time.monotonic() + 20
            while time.monotonic() < end and [r["link"] for r in hub.rigs()] != ["up"]:
                time.sleep(0.2)
            time.sleep(1.0)
            out["hub"] = asyncio.run(hop(hub, args.duration))
        finally:
            server.close()
            hub.close()
            rig.close()
    else:
        server = Server("--virtual", "--max-rigs", str(max(20, args.rigs)))
        try:
            out = asyncio.run(viewers(server, args.viewers, args.duration) if args.what == "viewers"
                              else rigs(server, args.rigs, args.duration))
        finally:
            server.close()
    out["load_average"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    out["cpus"] = os.cpu_count()
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
