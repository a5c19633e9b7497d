"""The remote lab's protocol (`pendulum-twin serve`): a real server on a free port, real
websocket clients, real rigs (a virtual rig per visitor; the gateway on a real pty).

Each test can fail: the state messages must expand under the served context into the
SOSA/QUDT terms; a key must move the cart the way the key table says; a viewer's key, a
bad message, a flood must leave the rig alone (checked on the rig's own pulse count and
its stream); a dead port must show on the page while the server keeps serving.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import time
import urllib.request

import numpy as np
import pytest

from web_server import Client, Server, need_web

need_web()

from pendulum_twin.device.commands import KEY_PULSES  # noqa: E402
from pendulum_twin.web import protocol  # noqa: E402


@pytest.fixture(scope="module")
def lab():
    server = Server("--virtual", "--grace", "0.5", "--seed", "3")
    yield server
    server.close()


def run(coro):
    return asyncio.run(coro)


def rig_info(server, rig):
    return next(r for r in server.rigs() if r["rig"] == rig)


def loader_for(server):
    """pyld's document loader: the context and vocabulary from the running server."""
    def load(url, options=None):
        assert url.startswith(server.url), url
        with urllib.request.urlopen(url, timeout=5) as r:
            return {"contentType": "application/ld+json", "contextUrl": None, "documentUrl": url,
                    "document": json.loads(r.read())}
    return load


def test_state_messages_expand_into_sosa_and_qudt(lab):
    from pyld import jsonld

    async def go():
        c = await Client.connect(lab)
        m = await c.next_of("state")
        await c.close()
        return c.hello, m

    hello, m = run(go())
    assert m["@context"] == lab.url + "context.jsonld" == hello["context"]
    load = loader_for(lab)
    [node] = jsonld.expand(m, {"documentLoader": load})
    sosa, pt = protocol.SOSA, protocol.PT
    assert node["@type"] == [sosa + "Observation"]
    assert node[sosa + "hasFeatureOfInterest"] == [{"@id": f"urn:pendulum-twin:rig:{hello['rig']}"}]
    assert node[sosa + "madeBySensor"][0]["@id"].startswith("urn:pendulum-twin:rig:")
    assert node[sosa + "resultTime"][0]["@type"] == protocol.XSD + "dateTime"
    # nothing of the message is lost in the expansion: every member is a term of the context
    assert len(node) == len(m) - 1  # less @context
    units = {}
    [vocab] = [jsonld.expand(json.loads(lab.get("/vocab.jsonld")))]
    for prop in vocab:
        units[prop["@id"]] = prop[protocol.QUDT + "hasUnit"][0]["@id"]
        assert prop[protocol.RDFS + "subPropertyOf"] == [{"@id": sosa + "hasSimpleResult"}]
    for term, unit in (("x", "M"), ("x_dot", "M-PER-SEC"), ("theta", "RAD"), ("theta_dot", "RAD-PER-SEC"),
                       ("energy", "J"), ("command", "MilliSEC"), ("board_time", "SEC"), ("gateway_time", "SEC")):
        iri = pt + protocol.QUANTITIES[term][0]
        assert node[iri][0]["@value"] == pytest.approx(m[term]), term
        assert units[iri] == protocol.UNIT + unit, term
    # the state in SI units: hanging at rest, the energy the rod's potential at the bottom
    assert abs(m["x"]) < 1e-6 and abs(m["theta"]) < 1e-2 and m["command"] == 0
    assert m["gateway_time"] == pytest.approx(time.time(), abs=30)


def test_a_key_moves_the_cart_its_way_and_a_viewer_cannot(lab):
    async def go():
        op = await Client.connect(lab)
        rig = op.hello["rig"]
        assert op.hello["role"] == "operator"
        viewer = await Client.connect(lab, f"rig={rig}")
        assert viewer.hello["role"] == "viewer" and viewer.hello["rig"] == rig
        await op.next_of("state", where=lambda m: m["seq"] > 10)  # the loop is ready
        await viewer.send({"key": "a"})
        err = await viewer.next_of("error")
        assert "refused" in err["error"] and "another operator" in err["error"]
        quiet = await viewer.collect(0.4)
        assert rig_info(lab, rig)["pulses"] == 0
        assert all(abs(s["x"]) < 1e-6 for s in quiet if s.get("msg") == "state")
        for key, sign in (("j", 1), ("f", -1)):
            x0 = (await op.next_of("state"))["x"]
            t0 = time.monotonic()
            await op.send({"key": key})
            moved = await op.next_of("state", timeout=2, where=lambda m: abs(m["x"] - x0) > 2e-3)
            seen = await viewer.next_of("state", timeout=2, where=lambda m: m["seq"] >= moved["seq"])
            assert math.copysign(1, moved["x"] - x0) == sign == math.copysign(1, KEY_PULSES[key])
            assert seen["x"] == moved["x"]  # the viewer sees the same rig
            assert time.monotonic() - t0 < 0.5
            await op.collect(0.8)
        assert rig_info(lab, rig)["pulses"] == 2
        await op.close()
        await viewer.close()

    run(go())


BAD = [
    ("not json", "not JSON"),
    ('{"key": "z"}', "key: \"z\"; expected one of the rig's keys"),
    ('{"action": 9}', "action: 9; expected a Lab action index 0-8"),
    ('{"action": true}', "action: true"),
    ('{"launch": 1}', "unknown command 'launch'"),
    ('{"key": "a", "action": 1}', "expected an object of one member"),
    ('[1, 2]', "expected an object of one member"),
    ('{"path": "/etc/passwd"}', "unknown command 'path'"),
    ('{"record": "/tmp/x.csv"}', 'record: "/tmp/x.csv"; expected "start" or "stop"'),
    ('{"key": "' + "a" * 300 + '"}', "characters; expected at most 256"),
    (b"\x00\x01", "expected JSON text, got binary data"),
]


def test_a_bad_message_gets_one_error_and_nothing_happens(lab):
    async def go():
        c = await Client.connect(lab)
        await c.next_of("state", where=lambda m: m["seq"] > 10)
        for text, expected in BAD:
            await c.send(text)
            got = await c.collect(0.2)
            errors = [m for m in got if m.get("msg") == "error"]
            assert len(errors) == 1 and expected in errors[0]["error"], (text, errors)
            assert all(m["msg"] in ("state", "error") for m in got)
            assert all(m["command"] == 0 and abs(m["x"]) < 1e-6 for m in got if m["msg"] == "state")
        assert rig_info(lab, c.hello["rig"])["pulses"] == 0
        await c.close()

    run(go())


def test_a_flood_of_keys_queues_no_pulses(lab):
    async def go():
        c = await Client.connect(lab)
        rig = c.hello["rig"]
        await c.next_of("state", where=lambda m: m["seq"] > 10)
        t0 = time.monotonic()
        for _ in range(300):
            await c.send({"key": "f"})
        flood = time.monotonic() - t0
        got = await c.collect(0.3)
        errors = [m["error"] for m in got if m.get("msg") == "error"]
        assert any(e.startswith("rate: more than 20 messages per second") for e in errors)
        assert any("one key at a time" in e for e in errors)
        n_after = rig_info(lab, rig)["pulses"]
        await c.collect(1.5)
        # nothing was queued: no pulse goes out once the flood is over
        assert rig_info(lab, rig)["pulses"] == n_after
        # and no more than the rig can drive one at a time (50 ms each, a sample apart)
        assert 1 <= n_after <= (flood + 0.3) / 0.075 + 1
        await c.close()

    run(go())


def test_a_client_gone_mid_pulse_leaves_the_rig_braked(lab):
    async def go():
        op = await Client.connect(lab)
        rig = op.hello["rig"]
        viewer = await Client.connect(lab, f"rig={rig}")
        await op.next_of("state", where=lambda m: m["seq"] > 10)
        await op.send({"key": "a"})
        await op.next_of("state", where=lambda m: m["command"] == -200)  # in flight
        await op.send({"key": "s"})  # waits for the first to end
        await op.ws.close()
        after = [m for m in await viewer.collect(1.2) if m.get("msg") == "state"]
        assert rig_info(lab, rig)["pulses"] == 1  # the waiting key went with its operator
        assert all(m["command"] == 0 and m["drive"] == "brake" for m in after[-20:])
        assert abs(after[-1]["x_dot"]) < 0.01  # braked to rest
        await viewer.close()

    run(go())


def test_recording_downloads_as_a_rig_log_the_reader_reads(lab, tmp_path):
    from pendulum_twin.data.recording import load_recording

    async def go():
        c = await Client.connect(lab)
        await c.next_of("state", where=lambda m: m["seq"] > 10)
        await c.send({"record": "start"})
        assert (await c.next_of("recording"))["state"] == "on"
        await c.collect(0.3)
        await c.send({"key": "k"})
        states = [m for m in await c.collect(1.0) if m.get("msg") == "state"]
        await c.send({"record": "stop"})
        done = await c.next_of("recording")
        await c.close()
        return done, states

    done, states = run(go())
    path = tmp_path / "run.csv"
    path.write_bytes(lab.get(done["url"]))
    rec = load_recording(path)
    assert len(rec.t) >= len(states) - 2
    sent = np.asarray(rec.sent, dtype=float)
    sent = sent[np.isfinite(sent)]
    assert list(sent) == [KEY_PULSES["k"]]  # the pulse the page asked for, logged as sent
    assert [round(p.ms) for p in rec.pulses] == [KEY_PULSES["k"]]  # and recovered from the stream
    # the encoder's travel is the cart's: the right pulse moves it by the state's x
    x_end = states[-1]["x"]
    assert x_end > 0.005
    assert states[-1]["encoder"] < 0  # counts grow towards -x


def test_an_origin_of_another_site_is_refused(lab):
    import websockets

    async def go():
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            await websockets.connect(lab.ws_url, origin="http://evil.example")
        ok = await Client.connect(lab, origin=lab.url.rstrip("/"))
        await ok.close()
        return info.value.response.status_code

    assert run(go()) == 403


def test_off_loopback_only_the_token_drives_and_the_rigs_are_capped():
    import websockets
    server = Server("--virtual", "--max-rigs", "1", host="0.0.0.0")
    try:
        [line] = [x for x in server.lines if x.startswith("operator token")]
        token = line.rsplit(" ", 1)[1]
        assert len(token) >= 16 and f"#token={token}" in line

        async def first(query=""):
            async with websockets.connect(server.ws_url + query) as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 20))

        async def go():
            assert "no rig is running yet" in (await first())["error"]
            assert (await first("?token=wrong"))["msg"] == "error"
            op = await Client.connect(server, f"token={token}")
            rig = op.hello["rig"]
            assert op.hello["role"] == "operator" and op.hello["may_drive"]
            full = await first(f"?token={token}")
            assert "the lab is full: 1 rigs (--max-rigs)" in full["error"]
            watcher = await Client.connect(server, f"rig={rig}")
            assert watcher.hello["role"] == "viewer" and not watcher.hello["may_drive"]
            await watcher.next_of("state", where=lambda m: m["seq"] > 10)
            for cmd in ({"key": "a"}, {"drive": True}, {"record": "start"}):
                await watcher.send(cmd)
                assert "watching only" in (await watcher.next_of("error"))["error"]
            await op.send({"key": "j"})
            moved = await watcher.next_of("state", where=lambda m: m["x"] > 2e-3)
            assert moved["command"] == 0 or moved["command"] == 50
            await op.close()
            await watcher.close()

        run(go())
    finally:
        server.close()


def test_the_gateway_serves_a_rig_on_a_real_pty_and_outlives_its_port(tmp_path):
    pytest.importorskip("serial")
    from pendulum_twin.device.rig import RigModel
    from pendulum_twin.physics.param_files import default_preset, preset
    from pendulum_twin.rig.virtual import HAS_PTY, VirtualRig, start_in_thread
    if not HAS_PTY:
        pytest.skip("pseudo-terminals exist only on POSIX")
    link = tmp_path / "rig"  # the port does not exist yet: the page says so, the server serves on
    server = Server("--port", str(link))
    rig = None
    try:
        async def go():
            nonlocal rig
            c = await Client.connect(server)
            assert c.hello["mode"] == "gateway" and c.hello["role"] == "operator"
            down = await c.next_of("status", where=lambda m: m["link"] == "down")
            assert f"cannot open serial port {link}" in down["error"]
            assert b"remote lab" in server.get("/")
            rig = VirtualRig(RigModel(preset(default_preset())), transport="pty", link=str(link))
            start_in_thread(rig)
            await c.next_of("status", timeout=10, where=lambda m: m["link"] == "up")
            first = await c.next_of("state", where=lambda m: m["seq"] > 12)
            assert "twin" in first and first["board_time"] > 0  # the shadow twin beside the rig
            await c.send({"key": "j"})
            moved = await c.next_of("state", timeout=3, where=lambda m: m["encoder"] < -5)
            await c.collect(0.3)
            rest = await c.next_of("state")
            # the tracker's estimate follows the encoder (counts grow towards -x)
            per_count = preset(default_preset()).sensors.encoder_metres_per_count
            assert moved["x"] > 0 and rest["x"] == pytest.approx(-rest["encoder"] * per_count, abs=3e-3)
            assert [ms for _, ms in rig.model.pulses] == [KEY_PULSES["j"]]
            rig.close()
            gone = await c.next_of("status", timeout=15, where=lambda m: m["link"] == "down")
            assert str(link) in gone["error"]
            assert [r["link"] for r in server.rigs()] == ["down"]
            again = await Client.connect(server)  # the server still serves
            assert again.hello["rig"] == "rig" and again.hello["role"] == "viewer"
            await again.close()
            await c.close()

        run(go())
    finally:
        if rig is not None:
            rig.close()
        server.close()


def test_g_hands_the_rig_to_the_swing_up_and_back(lab):
    async def go():
        c = await Client.connect(lab)
        rig = c.hello["rig"]
        start = await c.next_of("state", where=lambda m: m["seq"] > 10)
        await c.send({"control": "toggle"})
        await c.next_of("status", timeout=60, where=lambda m: m["controller"] == "auto")
        await c.send({"key": "a"})
        assert "the controller drives" in (await c.next_of("error"))["error"]
        driven = [m for m in await c.collect(3.0) if m.get("msg") == "state"]
        assert all(m["controller"] == "auto" for m in driven[2:])
        n_auto = rig_info(lab, rig)["pulses"]
        assert n_auto >= 3
        # it pumps: the rod's energy rises well above hanging at rest
        assert max(m["energy"] for m in driven) > start["energy"] + 0.05
        await c.send({"control": "off"})
        await c.next_of("status", where=lambda m: m["controller"] == "keys")
        await c.collect(0.4)
        n_off = rig_info(lab, rig)["pulses"]
        await c.collect(1.0)
        assert rig_info(lab, rig)["pulses"] == n_off  # the keys again: nothing without one
        await c.close()

    run(go())


@pytest.mark.slow
def test_fifty_viewers_and_an_operator(tmp_path):
    """The load test of the issue, short (10 s; benchmarks/remote_lab.py viewers --duration 60
    for the minute docs/remote-lab.md quotes, and the targets: 60 ms, 100 ms): every key
    reaches the page, the server's memory flat, the viewers at the rig's 40 Hz, and the
    delays bounded loosely (a test is no benchmark: CI shares this 2-core machine, and one
    run at load 8 saw a viewer lag p99 of 100.3 ms)."""
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / "load.json"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "remote_lab.py"
    subprocess.run([sys.executable, str(script), "viewers", "--viewers", "50", "--duration", "10",
                    "--json", str(out)], check=True, capture_output=True, timeout=180)
    r = json.loads(out.read_text())
    assert r["keys"] >= 5
    assert r["web_p99_ms"] <= 250, r
    assert r["viewer_lag_p99_ms"] <= 400, r
    assert r["rss_mb_end"] - r["rss_mb_first_half"] < 10, r
    # 40 Hz less the samples the pulses take (the letters firmware is silent while it drives)
    assert r["viewer_rate_hz_mean"] >= 30 and r["viewer_rate_hz_min"] >= 20, r


def test_a_gateway_publishes_its_rig_to_a_hub_that_may_go_away(tmp_path):
    pytest.importorskip("serial")
    from pendulum_twin.device.rig import RigModel
    from pendulum_twin.physics.param_files import default_preset, preset
    from pendulum_twin.rig.virtual import HAS_PTY, VirtualRig, start_in_thread
    if not HAS_PTY:
        pytest.skip("pseudo-terminals exist only on POSIX")
    rig = VirtualRig(RigModel(preset(default_preset())), transport="pty")
    start_in_thread(rig)
    hub = Server("--relay")
    port = int(hub.url.rsplit(":", 1)[1].strip("/"))
    gateway = Server("--port", rig.port, "--hub", f"ws://127.0.0.1:{port}/publish")
    servers = [hub, gateway]

    def wait_for(what, check, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if check():
                    return
            except OSError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"not within {timeout} s: {what}")

    try:
        wait_for("the rig on the hub", lambda: [r["link"] for r in hub.rigs()] == ["up"])

        async def go(server):
            c = await Client.connect(server, "rig=rig")
            assert c.hello["mode"] == "hub" and c.hello["role"] == "operator"
            first = await c.next_of("state", where=lambda m: m["seq"] > 12)
            assert "twin" in first  # the gateway's own stream, as it is
            e0 = (await c.next_of("state"))["encoder"]
            await c.send({"key": "j"})
            ack = await c.next_of("ack", timeout=3)  # the gateway's reply, routed back
            assert ack["pulse"] == KEY_PULSES["j"]
            await c.next_of("state", timeout=3, where=lambda m: m["encoder"] < e0 - 5)
            await c.close()

        run(go(hub))
        assert [ms for _, ms in rig.model.pulses] == [KEY_PULSES["j"]]
        hub.close()
        wait_for("the gateway to see the hub gone",
                 lambda: json.loads(gateway.get("/api/rigs"))["hub"].startswith("down"), timeout=10)
        assert [r["link"] for r in gateway.rigs()] == ["up"]  # it serves on
        hub = Server("--relay", port=port)  # back: the gateway reconnects by itself
        servers.append(hub)
        wait_for("the rig on the hub again", lambda: [r["link"] for r in hub.rigs()] == ["up"], timeout=40)
        run(go(hub))
        assert len(rig.model.pulses) == 2
    finally:
        for s in servers:
            s.close()
        rig.close()


def test_a_frame_over_the_bound_closes_the_connection(lab):
    import websockets

    async def go():
        c = await Client.connect(lab)
        await c.send("x" * (protocol.MAX_FRAME + 1))
        with pytest.raises(websockets.exceptions.ConnectionClosed) as info:
            for _ in range(200):
                await c.recv()
        return info.value.rcvd.code if info.value.rcvd else None

    assert run(go()) == 1009  # message too big: nothing of it reached the rig


@pytest.mark.parametrize("argv, expected", [
    (["--virtual", "--listen", "8000"], "--listen '8000': expected HOST:PORT, e.g. 127.0.0.1:8000"),
    (["--virtual", "--max-rigs", "0"], "--max-rigs 0: expected at least 1"),
    (["--virtual", "--hub", "ws://h/publish"], "--hub publishes the rig of --port to a hub; give --port DEVICE"),
    (["--port", "/dev/x", "--hub", "http://h"], "--hub 'http://h': expected a websocket URL"),
    (["--virtual", "--token-file", "{short}"], "the token is 5 characters; expected one line of at least 16"),
    (["--virtual", "--token-file", "{missing}"], "missing: not found; expected the operator token"),
])
def test_serve_refuses_bad_flags_in_one_line(argv, expected, tmp_path, capsys):
    from pendulum_twin.cli import main
    (tmp_path / "short").write_text("abcde\n")
    argv = [a.format(short=tmp_path / "short", missing=tmp_path / "missing") for a in argv]
    assert main(["serve", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pendulum-twin serve: error: ") and expected in err[0], err
