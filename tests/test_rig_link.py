"""End to end over a real pseudo-terminal or TCP socket with pyserial: the virtual rig, ``live``.

The virtual rig runs in a thread of the test process (or the ``virtual-rig`` command in
a subprocess); the client is pyserial (``serial_for_url``: a pty's path or
``socket://127.0.0.1:PORT``) or the ``live`` command.  The tests of the stream's
properties run over both transports.  Accelerated pacing (``speed``) is used where the
client's own clock does not matter.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

serial = pytest.importorskip("serial")

from pendulum_twin.cli import main  # noqa: E402
from pendulum_twin.device.clock import BOOT_MICROS  # noqa: E402
from pendulum_twin.device.commands import KEY_PULSES  # noqa: E402
from pendulum_twin.device.rig import RigModel  # noqa: E402
from pendulum_twin.device.wire import RECORDING_HEADER, LineSplitter, Sample, parse_line  # noqa: E402
from pendulum_twin.errors import LinkError  # noqa: E402
from pendulum_twin.physics.param_files import preset, preset_names, save  # noqa: E402
from pendulum_twin.rig.virtual import VirtualRig, start_in_thread  # noqa: E402

SRC = Path(__file__).resolve().parents[1] / "src"
FIX = Path(__file__).resolve().parent / "fixtures" / "rig_stream"
LAB1 = preset("lab1")


#: Both transports of the virtual rig, for the tests that run over either.
TRANSPORTS = ["pty", "socket"]
#: Python code that hides the POSIX-only modules and os.openpty (as on Windows), then runs
#: ``pendulum-twin`` with the command line after it (``python -c NO_PTY virtual-rig ...``).
NO_PTY = ("import os, sys\n"
          "for name in ('tty', 'termios', 'pty', 'fcntl'): sys.modules[name] = None\n"
          "del os.openpty\n"
          "import runpy; runpy.run_module('pendulum_twin', run_name='__main__', alter_sys=True)\n")


@contextmanager
def running_rig(speed=1.0, params=LAB1, transport="pty", **model_kw):
    rig = VirtualRig(RigModel(params, **model_kw), speed=speed, keep_log=True, transport=transport)
    thread = start_in_thread(rig)
    try:
        yield rig
    finally:
        rig.close()
        thread.join(timeout=5)


def read_for(ser, seconds, splitter, firmware="letters"):
    """(receive time, parsed line) for every line within ``seconds``."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for line in splitter.feed(ser.read(max(1, ser.in_waiting))):
            out.append((time.monotonic(), parse_line(line, firmware)))
    return out


def whole_rows(rig, kinds=("sample", "glitch")):
    """The well-formed lines the rig wrote whole, as recording fields (no pcTime)."""
    return [line.decode().rstrip("\r\n").rstrip(",").split(",") for kind, line in rig.sent if kind in kinds]


def read_recording(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def run_live(capsys, *argv):
    code = main(["live", "--headless", "--status-every", "0", *map(str, argv)])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


# --- the virtual rig over pyserial ----------------------------------------------------------


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_letters_keys_give_the_real_rigs_gaps_and_encoder_directions(transport):
    """Each key: a gap of its pulse length + 0..25 ms in `time`, no line during the pulse,
    the encoder moving the key's way (counts grow for a s d f), as in the real recordings
    (tests/test_rig_protocol.py checks the same rule on the real rig's file)."""
    keys = ["a", ";", "s", "l", "d", "k", "f", "j"]  # alternate: the cart stays off the end stops
    speed = 8.0
    with running_rig(speed=speed, seed=1, transport=transport) as rig:
        ser = serial.serial_for_url(rig.port, 115200, timeout=0.01)
        sp = LineSplitter()
        got = read_for(ser, 0.1, sp)
        for key in keys:  # one press per rig-second
            ser.write(key.encode())
            got += read_for(ser, 1.0 / speed, sp)
        ser.close()
    samples = [s for _, s in got if isinstance(s, Sample)]
    assert len(samples) == len(got) > 300
    t = np.array([s.micros for s in samples])
    enc = np.array([s.encoder for s in samples])
    assert t[0] >= BOOT_MICROS
    d = np.diff(t) / 1000.0
    gaps = np.flatnonzero(d > 40)
    assert len(gaps) == len(keys)
    for g, key in zip(gaps, keys):
        ms = KEY_PULSES[key]
        assert abs(ms) <= d[g] <= abs(ms) + 25.0, (key, d[g])
        # the pulse changes the cart's velocity its way (counts grow for left keys);
        # lab1's cart has no dry friction and rolls on for seconds, so compare rates
        rate_before = enc[g] - enc[g - 4]
        rate_after = enc[g + 5] - enc[g + 1]
        assert np.sign(rate_after - rate_before) == -np.sign(ms), (key, rate_before, rate_after)
    assert np.all(np.delete(d, gaps) == 25.0)
    assert np.max(np.abs(enc)) * LAB1.sensors.encoder_metres_per_count < LAB1.track.half_length
    assert [ms for _, ms in rig.model.pulses] == [KEY_PULSES[k] for k in keys]


@pytest.mark.skipif("rig" not in preset_names(), reason="needs the calibrated rig preset (issue 5's rig.toml)")
def test_virtual_rig_with_the_rig_preset_moves_the_cart_as_far_as_the_real_one():
    """The real file's six presses replayed into the virtual rig (no pty: the model)."""
    rows = list(csv.reader(open(FIX / "pulses_L200_R150_L150_R100_L100_R50.csv")))[1:]
    t = np.array([int(r[4]) for r in rows])
    enc = np.array([int(r[3]) for r in rows])
    gaps = np.flatnonzero(np.diff(t) > 40_000)
    pulses = [-200, 150, -150, 100, -100, 50]
    m = RigModel(preset("rig"), seed=0)
    real, virtual = [], []
    for k, (g, ms) in enumerate(zip(gaps, pulses)):
        start_tick = (t[g + 1] - t[0]) // 1000 - abs(ms)
        m.advance_to(start_tick)
        e0 = int(m.read().encoder)
        m.drive(ms)
        end = gaps[k + 1] if k + 1 < len(gaps) else len(t) - 1
        m.advance_to((t[end] - t[0]) // 1000)
        virtual.append(int(m.read().encoder) - e0)
        real.append(enc[end] - enc[g])
    real, virtual = np.array(real), np.array(virtual)
    assert np.all(np.sign(real) == np.sign(virtual))
    assert np.all(np.abs(virtual - real) <= 0.3 * np.abs(real) + 8), (real, virtual)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_millis_firmware_reads_one_byte_per_loop_then_drives(transport):
    speed = 4.0
    with running_rig(speed=speed, firmware="millis", seed=2, transport=transport) as rig:
        ser = serial.serial_for_url(rig.port, 115200, timeout=0.01)
        sp = LineSplitter()
        got = read_for(ser, 0.1, sp, "millis")
        ser.write(b"-200")
        sent_tick = rig._now_tick()
        got += read_for(ser, 0.8, sp, "millis")
        ser.close()
    assert all(isinstance(s, Sample) and s.micros is None for _, s in got)
    [(start, ms)] = rig.model.pulses
    assert ms == -200
    # 4 bytes, one per 25 ms loop, then the loop that finds none drives
    assert 75 <= start - sent_tick <= 150
    arrivals = np.array([t for t, _ in got])
    assert np.max(np.diff(arrivals)) * speed * 1000 >= 200 * 0.9
    enc = [s.encoder for _, s in got]
    assert enc[0] == 0 and enc[-1] > 50  # left: counts grow


@pytest.mark.parametrize("system", ["posix", "no-pty"])
def test_virtual_rig_command_prints_its_port_and_serves_it(tmp_path, system):
    """posix: on a pty by default.  no-pty: tty, termios, pty, fcntl and os.openpty hidden
    (as on Windows): the command still imports and runs, on a socket by default, and a pty
    asked for is one clear line."""
    env = dict(os.environ, PYTHONPATH=str(SRC))
    python = [sys.executable] + (["-c", NO_PTY] if system == "no-pty" else ["-m", "pendulum_twin"])
    if system == "no-pty":
        res = subprocess.run([*python, "virtual-rig", "--transport", "pty"], capture_output=True,
                             text=True, env=env, timeout=60)
        assert res.returncode == 2 and res.stderr.strip() == (
            "pendulum-twin virtual-rig: error: pseudo-terminals exist only on POSIX (Linux, macOS); "
            "use --transport socket (transport='socket')")
    proc = subprocess.Popen([*python, "virtual-rig", "--preset", "lab1",
                             "--speed", "4", "--duration", "20", "--seed", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/" if system == "posix" else "socket://127.0.0.1:"), port
        ser = serial.serial_for_url(port, 115200, timeout=0.01)
        sp = LineSplitter()
        got = read_for(ser, 0.2, sp)
        ser.write(b"d")
        got += read_for(ser, 0.4, sp)
        ser.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "1 pulses driven (-100 ms)" in err
    t = np.array([s.micros for _, s in got if isinstance(s, Sample)])
    d = np.diff(t) / 1000
    assert np.sum(d > 40) == 1 and 100 <= d.max() <= 125


def test_socket_rig_serves_one_client_at_a_time_and_a_reconnect_goes_on_where_it_was():
    """A second client while one is connected is refused (its port vanishes at once); the
    first streams on.  It disconnects and connects again: the board did not reset (as on the
    pty: micros and the encoder go on), and its keys drive."""
    speed = 4.0
    with running_rig(speed=speed, seed=11, transport="socket") as rig:
        first = serial.serial_for_url(rig.port, 115200, timeout=0.01)
        sp = LineSplitter()
        before = read_for(first, 0.2, sp)
        second = serial.serial_for_url(rig.port, 115200, timeout=2.0)  # (the refusal ends the wait)
        with pytest.raises(serial.SerialException, match="socket disconnected"):
            second.read(1)
        second.close()
        before += read_for(first, 0.2, sp)
        first.close()
        again = serial.serial_for_url(rig.port, 115200, timeout=0.01)
        sp = LineSplitter()
        after = read_for(again, 0.15, sp)
        again.write(b"j")
        after += read_for(again, 0.3, sp)
        again.close()
    assert rig.transport.connections == 2 and rig.transport.refused == 1
    t_before = [s.micros for _, s in before if isinstance(s, Sample)]
    t_after = [s.micros for _, s in after if isinstance(s, Sample)]
    assert len(t_before) > 25 and len(t_after) > 20
    # no line went missing while it stayed connected, across the refused client
    assert np.all(np.diff(t_before) == 25_000)
    assert t_after[0] > t_before[-1] + 300_000  # the rig time that passed while no one listened
    [(_, ms)] = rig.model.pulses
    assert ms == KEY_PULSES["j"] and np.sum(np.diff(t_after) > 40_000) == 1


def test_link_takes_pyserial_urls_and_spies_on_any_of_them(tmp_path):
    """loop:// (what is written comes back) through spy://: the link's own spy, with
    pyserial's options and hex dump, wraps a URL too (pyserial's wraps only a device)."""
    from pendulum_twin.rig.link import SerialLink
    dump = tmp_path / "dump.txt"
    link = SerialLink(f"spy://loop://?file={dump}").open()
    try:
        assert link.send(b"1,2,3,4,5\r\n")
        lines = []
        deadline = time.monotonic() + 2
        while not lines and time.monotonic() < deadline:
            lines += link.read_lines()
    finally:
        link.close()
    assert [line for _, line in lines] == [b"1,2,3,4,5\r\n"]
    text = dump.read_text()
    assert "OPEN loop://" in text and "CLOSE" in text
    row = "31 2C 32 2C 33 2C 34 2C  35 0D 0A"
    assert [line.split()[1] for line in text.splitlines() if row in line] == ["TX", "RX"]
    with pytest.raises(LinkError, match="unknown option: 'colour'"):
        SerialLink("spy://loop://?colour").open()


def _dumped(text, label):
    """The bytes of a pyserial hex dump's ``label`` (RX or TX) lines, in order."""
    out = bytearray()
    for line in text.splitlines():
        parts = line.split(None, 3)
        if len(parts) == 4 and parts[1] == label:
            out += bytes.fromhex(parts[3][:49])  # "XX " x 16, a space after the 8th; then ASCII
    return bytes(out)


def test_spy_gives_a_hex_dump_of_a_live_session_with_the_socket_rig(tmp_path, capsys):
    """live --port 'spy://socket://...?file=dump.txt': the dump holds the command live sent
    and every byte the rig wrote while it was connected, in order."""
    dump, rec = tmp_path / "dump.txt", tmp_path / "spy.csv"
    with running_rig(seed=12, transport="socket", speed=2.0) as rig:
        code, out, err = run_live(capsys, "--port", f"spy://{rig.port}?file={dump}", "--duration", "0.8",
                                  "--keys", "0.2:d", "--record", rec, "--preset", "lab1")
    assert code == 0, err
    text = dump.read_text()
    assert _dumped(text, "TX") == b"d" and [ms for _, ms in rig.model.pulses] == [KEY_PULSES["d"]]
    rx = _dumped(text, "RX")
    wrote = b"".join(line for _, line in rig.sent)
    assert len(rx) > 500 and rx in wrote  # nothing lost or changed on the way
    # one dump entry per read of what was waiting (a line is 2 rows of 16 bytes), not per
    # byte: the link reads a socket in chunks although socket://'s in_waiting is 0 or 1
    rx_rows = sum(line.split(None, 2)[1:2] == ["RX"] for line in text.splitlines())
    assert rx_rows < 5 * rx.count(b"\n")
    _, rows = read_recording(rec)  # and live recorded what the dump shows
    assert len(rows) > 20 and [r[:5] for r in rows] == [
        line.decode().rstrip("\r\n").split(",") for line in LineSplitter().feed(rx)]


# --- live: recording, faults ------------------------------------------------------------------


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_glitches_noise_and_a_pulled_cable_lose_no_whole_line(tmp_path, capsys, transport):
    rec, report = tmp_path / "run.csv", tmp_path / "run.json"
    with running_rig(glitch_rate=0.3, noise_rate=0.2, seed=5, transport=transport) as rig:
        # the cable is pulled 2 s in, in the middle of a line (late enough that a live whose
        # start-up took a second on a busy machine has still recorded 20 rows and more)
        pull = threading.Timer(2.0, rig.close, kwargs={"partial": b"-12,101,10"})
        pull.start()
        code, out, err = run_live(capsys, "--port", rig.port, "--duration", "5", "--record", rec,
                                  "--reconnect-timeout", "0.3", "--keys", "0.3:a", "--report", report)
        pull.join()
    assert code == 1
    assert "vanished" in err and "did not come back within 0.3 s" in err
    header, rows = read_recording(rec)
    assert tuple(header) == RECORDING_HEADER
    sent = whole_rows(rig)
    # lines written before the port was opened: flushed (pyserial flushes the input buffer on
    # open) or, on a socket, never written (dropped while no client was connected)
    first = sent.index(rows[0][:5])
    assert first <= 40
    assert [r[:5] for r in rows] == sent[first:]  # every whole line, in order, none invented
    rep = json.loads(report.read_text())
    assert rep["recorded_rows"] == len(rows) > 20
    kinds = [k for k, _ in rig.sent if k in ("sample", "glitch")][first:]
    assert rep["glitch_rows"] == kinds.count("glitch") > 3
    n_noise = sum(k == "noise" for k, _ in rig.sent if k in ("noise",))
    assert 0 < sum(rep["garbled"].values()) <= n_noise
    assert rep["partial_lines_cut"] == 1
    assert sum(abs(int(r[0])) > 2047 for r in rows) == rep["glitch_rows"]  # kept, as the real files
    # readable as a rig recording: every field of the header, time rising in steps of 25 ms (more where a
    # corrupted line was skipped) except across the pulse, which sits in a gap >= 200 ms
    assert all(len(r) == len(RECORDING_HEADER) for r in rows)
    t = np.array([int(r[4]) for r in rows])
    d = np.diff(t) / 1000
    [(start, ms)] = rig.model.pulses
    end = BOOT_MICROS + (start + abs(ms)) * 1000
    i = int(np.searchsorted(t, end))
    assert t[i] - t[i - 1] >= 200_000
    assert np.all(d > 0) and np.all(np.delete(d, i - 1) % 25 == 0)
    assert np.all(np.diff([float(r[5]) for r in rows]) >= 0)


def test_killed_live_keeps_every_row_it_received(tmp_path):
    rec = tmp_path / "kill.csv"
    env = dict(os.environ, PYTHONPATH=str(SRC))
    with running_rig(seed=7, glitch_rate=0.1) as rig:
        proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin", "live", "--port", rig.port,
                                 "--headless", "--status-every", "0", "--record", str(rec),
                                 "--preset", "lab1"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                if rec.exists() and rec.read_bytes().count(b"\n") > 30:
                    break
                time.sleep(0.05)
            n_sent = len(rig.sent)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=5)
        finally:
            proc.kill()
        data = rec.read_bytes()
    assert data.endswith(b"\n")  # only whole rows
    header, rows = read_recording(rec)
    assert tuple(header) == RECORDING_HEADER and len(rows) >= 30
    sent = whole_rows(rig)
    first = sent.index(rows[0][:5])
    assert [r[:5] for r in rows] == sent[first:first + len(rows)]
    # at most the few lines still in the pty's buffer at the kill were not received
    assert len(rows) >= n_sent - first - 3


@pytest.mark.parametrize("firmware", ["letters", "millis"])
def test_board_reset_starts_a_new_recording_file(tmp_path, capsys, firmware):
    """letters: micros goes back; millis (no time stamp): the ROM's boot banner shows it."""
    rec, report = tmp_path / "reset.csv", tmp_path / "reset.json"
    with running_rig(seed=8, firmware=firmware) as rig:
        timer = threading.Timer(0.8, rig.request_reboot)
        timer.start()
        # the twin models the virtual rig's parameters (the default preset is "rig" once
        # issue 5's calibration ships)
        code, out, err = run_live(capsys, "--port", rig.port, "--duration", "1.8", "--record", rec,
                                  "--report", report, "--firmware", firmware, "--keys", "0.1:k",
                                  "--preset", "lab1")
        timer.join()
    assert code == 0
    rep = json.loads(report.read_text())
    assert rep["resets"] == 1 and rep["files"] == [str(rec), str(tmp_path / "reset.2.csv")]
    assert rep["garbled"] and sum(rep["garbled"].values()) == 7  # the boot banner's lines
    assert "the rig was reset" in err
    for f in rep["files"]:
        header, rows = read_recording(f)
        t = np.array([int(r[4]) for r in rows])
        assert tuple(header) == RECORDING_HEADER and len(rows) > 10
        d = np.diff(t)
        assert np.all((d == 25_000) | (d >= 100_000)) if firmware == "letters" else np.all(d > 0)
    _, rows2 = read_recording(rep["files"][1])
    assert int(rows2[0][3]) == 0  # the encoder restarts
    if firmware == "letters":
        assert int(rows2[0][4]) == BOOT_MICROS
    # the twin is re-anchored to the restarted encoder where it is, so the cart it
    # follows (rolling on after the pulse, through the reboot) stays in step
    assert rep["shadow"]["dx_max_cm"] < 0.3 and rep["shadow"]["x_final_rig_cm"] > 5


def test_silence_is_reported_and_survived(capsys):
    rig = VirtualRig(RigModel(LAB1))  # never served: the board is silent
    try:
        code, out, err = run_live(capsys, "--port", rig.port, "--duration", "1.0", "--silence", "0.3")
    finally:
        rig.close()
    assert code == 1  # a session that received nothing did not do its job (issue 27)
    assert f"no data from {rig.port} for 0.3 s" in err and "received no data at all" in err
    assert "received 0 rows" in out


def test_a_missing_port_is_one_clear_line(capsys):
    code = main(["live", "--port", "/dev/no-such-rig", "--headless", "--duration", "1"])
    out, err = capsys.readouterr()
    assert code == 2
    assert "cannot open serial port /dev/no-such-rig" in err and "Traceback" not in err


def test_wrong_firmware_gives_a_hint(capsys):
    with running_rig(firmware="millis", speed=2.0) as rig:
        code, out, err = run_live(capsys, "--port", rig.port, "--duration", "0.6", "--firmware", "letters")
    # not one line of the firmware asked for: exit 1, saying what came (issue 27)
    assert code == 1 and "try --firmware millis" in out and "but not one line of the letters firmware" in err


# --- shadow mode ------------------------------------------------------------------------------


def shadow(capsys, tmp_path, *extra):
    report = tmp_path / f"shadow{len(list(tmp_path.iterdir()))}.json"
    code, out, err = run_live(capsys, "--virtual", "--preset", "lab1", "--duration", "1.5",
                              "--keys", "0.3:a", "--seed", "4", "--report", report, *extra)
    assert code == 0, err
    return json.loads(report.read_text())["shadow"], out


@pytest.mark.slow
def test_shadow_twin_follows_a_rig_with_its_own_parameters_and_not_a_different_one(tmp_path, capsys):
    same, out = shadow(capsys, tmp_path)
    assert "shadow twin (open loop)" in out
    # same parameters, same pulse placed at the same physics step: only noise and the
    # encoder's quantisation (1.3 mm) remain
    assert same["pulses_placed"] == 1 and same["pulses_pending"] == same["pulses_expired"] == 0
    assert same["x_final_rig_cm"] < -10  # key a: left, towards -x
    assert same["dx_max_cm"] < 0.3
    assert max(same["counts_residual_rms"]) < 5.0  # the noise is 3 counts
    other = tmp_path / "other.toml"
    save(LAB1.replace({"motor.k": 1.5 * LAB1.motor.k}), other)
    diff, _ = shadow(capsys, tmp_path, "--rig-params", other)
    assert diff["dx_max_cm"] > 3.0
    tracked, out = shadow(capsys, tmp_path, "--rig-params", other, "--track")
    assert "tracked" in out
    assert tracked["dx_max_cm"] < 0.5 * diff["dx_max_cm"]


# --- the tracked twin and the round trip through fit (LiveSession over a real pty) -----------
RIG = preset("rig") if "rig" in preset_names() else None
needs_rig = pytest.mark.skipif(RIG is None, reason="needs the calibrated rig preset (issue 5's rig.toml)")


class LoggedRig(RigModel):
    """A virtual rig that keeps its true state at every reading (by rig time [ms])."""

    def __post_init__(self):
        super().__post_init__()
        self.truth = {}

    def read(self):
        self.truth[self.tick] = self.s.copy()
        return super().read()


def run_session(model, twin, keys, until, recorder=None, speed=4.0):
    """Drive a LiveSession on a virtual rig (``speed`` x real time) over a pty: press each
    (rig time [s], key) of ``keys`` when the stream reaches it, stop at rig time ``until``.
    The link is open before the rig starts, so the twin's first sample is the rig's tick 0."""
    from pendulum_twin.rig.link import SerialLink
    from pendulum_twin.rig.session import LiveSession
    rig = VirtualRig(model, speed=speed)
    twin.warm_up()
    session = LiveSession(SerialLink(rig.port).open(), "letters", twin, recorder, on_message=lambda m: None)
    thread = start_in_thread(rig)
    keys = list(keys)
    deadline = time.monotonic() + 2 * until / speed + 5
    try:
        while time.monotonic() < deadline:
            session.poll()
            h = twin.history
            if h and keys and h[-1].t >= keys[0][0]:
                assert session.press(keys.pop(0)[1])
            if h and h[-1].t >= until:
                break
    finally:
        session.close()
        rig.close()
        thread.join(timeout=5)
    assert twin.history and twin.history[-1].t >= until, "the stream stopped early"
    return rig


@pytest.mark.slow
@needs_rig
def test_tracked_twin_stays_on_a_rig_with_other_parameters_while_the_open_loop_one_drifts():
    """The rig's rod is 5 % longer, its pivot friction 1.5 x and its motor 1.1 x the twin's.
    The open-loop twin's swing drifts out of phase (its error grows); the tracked twin
    (the EKF, compared *before* each update: its 25 ms forecast) stays on the true angle."""
    from pendulum_twin.rig.shadow import ShadowTwin
    true = RIG.replace({"pendulum.length": 1.05 * RIG.pendulum.length, "pendulum.dry": 1.5 * RIG.pendulum.dry,
                        "motor.k": 1.1 * RIG.motor.k})
    err = {}
    for track in (False, True):
        model = LoggedRig(true, seed=1, state=np.array([0.0, 0.0, 0.5, 0.0, 0.0]))  # released at rest
        twin = ShadowTwin(RIG, track=track)
        run_session(model, twin, [(3.0, "s")], 8.0)
        h = twin.history
        t = np.array([c.t for c in h])
        truth = np.array([model.truth[round(c.t * 1000)] for c in h])
        dth = np.degrees(np.abs(np.array([c.theta_twin for c in h]) - truth[:, 2]))
        dx = np.abs([c.x_twin - s[0] for c, s in zip(h, truth)])
        rms = lambda a, b: float(np.sqrt(np.mean(dth[(t >= a) & (t < b)] ** 2)))  # noqa: E731
        err[track] = (rms(0, 1), rms(6, 8), float(np.max(dx[t >= 6])))
        assert [ms for _, ms in twin.placed] == [ms for _, ms in model.pulses] == [-150]
    (open_early, open_late, open_dx), (trk_early, trk_late, trk_dx) = err[False], err[True]
    assert open_late > 2.5 * open_early and open_late > 4.0  # deg: the open loop drifts
    assert max(trk_early, trk_late) < 1.0 and trk_late < 0.1 * open_late
    # the stronger motor moved the rig's cart further: the open-loop twin keeps the
    # difference, the tracked one is on the encoder (1.3 mm a count)
    assert open_dx > 0.004 and trk_dx < 0.0015


@pytest.mark.slow
@needs_rig
def test_a_recording_made_through_live_round_trips_through_fit(tmp_path):
    """A virtual rig with known true parameters (the rig preset with the rod 3 % longer,
    1.3 x the pivot's dry friction, the motor 0.92 x, the cart 1.1 x heavier with 1.15 x
    its dry friction) driven by the rig's keys and left to swing, recorded through live's
    recorder and fitted from the file: the fit recovers the truth within 3 of its sigmas
    (plus the 1 % the fit's own synthetic drive test allows, tests/test_identify.py: the
    minimum sits 0.5-1.5 % off the truth in the drive and the pivot friction whether the
    fit starts there or not), each sigma under 10 % of the value.  Free: what pulses and
    swings determine (the equivalent length, the pivot's dry friction, the drive's three
    ratios); the sensors' latency is 0 in both (the virtual rig then reads the present state)."""
    from pendulum_twin.data.experiment import prepare
    from pendulum_twin.data.recording import load_recording
    from pendulum_twin.identify import fit as F
    from pendulum_twin.identify.free import EQ_LENGTH, apply_values, get_value
    from pendulum_twin.rig.link import StreamRecorder
    from pendulum_twin.rig.shadow import ShadowTwin
    base = RIG.replace({"sensors.accel_delay": 0.0})
    free = (EQ_LENGTH, "pendulum.dry", "motor.k", "cart.mass", "cart.dry")
    factors = (1.03, 1.3, 0.92, 1.1, 1.15)
    true = apply_values(base, free, [f * get_value(base, n) for n, f in zip(free, factors)])
    path = tmp_path / "live_round_trip.csv"
    keys = [(1.0, "a"), (3.0, ";"), (5.0, "d"), (6.0, "k"), (7.0, "s"), (8.5, "l")]
    model = RigModel(true, seed=7)
    run_session(model, ShadowTwin(base), keys, 13.6, recorder=StreamRecorder(path))
    rec = load_recording(path)
    assert [p.ms for p in rec.pulses] == [ms for _, ms in model.pulses] == [KEY_PULSES[k] for _, k in keys]
    # the recorder logged what it sent (the format's `sent` column): the pulses are known
    assert [int(v) for v in rec.sent[np.isfinite(rec.sent)]] == [KEY_PULSES[k] for _, k in keys]
    # on the virtual rig's clock of whole milliseconds: the default 2 ms grid would round
    # every other sample time (and pulse edge) by 1 ms, a bias of ~1 % in the drive
    # (a budget above the default: the pty run's timing varies the data, and with it the
    # number of Jacobian evaluations the fit needs; under load 25 were once too few)
    res = F.fit([rec], free=free, base=base, progress=False, max_nfev=60,
                experiments=[prepare(rec, base, dt=1e-3)])
    assert res.success, res.message
    for name, v, sd in zip(res.free, res.values, res.sd):
        truth, start = get_value(true, name), get_value(base, name)
        assert 0 < sd < 0.1 * abs(truth), f"{name}: sd {sd} of {truth}"
        assert abs(v - truth) <= 3 * sd + 0.01 * abs(truth), f"{name}: fitted {v} +/- {sd}, true {truth}"
        assert abs(start - truth) > 3 * sd + 0.01 * abs(truth)  # the start was off: the fit moved it


@pytest.mark.parametrize("argv, message", [
    (["virtual-rig", "--glitch-rate", "2"], "glitch_rate (--glitch-rate) 2.0: expected a probability in [0, 1]"),
    (["virtual-rig", "--speed", "0"], "--speed 0.0: expected a positive factor"),
    (["live", "--virtual", "--headless", "--keys", "1:q"], "unknown key 'q'"),
    (["live", "--virtual", "--headless", "--record", "/nonexistent/x.csv"], "--record /nonexistent/x.csv: the folder /nonexistent does not exist"),
    (["live", "--virtual", "--headless", "--duration", "-1"], "--duration -1.0"),
])
def test_bad_input_is_one_clear_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# --- the shadow window (pygame on SDL's dummy driver) -------------------------------------------


def test_shadow_window_sends_pressed_keys_and_draws_rig_and_twin_together(tmp_path, monkeypatch):
    pg = pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from pendulum_twin.rig.link import SerialLink
    from pendulum_twin.rig.session import LiveSession
    from pendulum_twin.rig.shadow import ShadowTwin
    from pendulum_twin.viz.shadow_window import ShadowWindow
    from pendulum_twin.viz.scene import GHOST, PIVOT

    window = ShadowWindow(LAB1)
    try:
        with running_rig(seed=9) as rig:
            session = LiveSession(SerialLink(rig.port).open(), "letters", ShadowTwin(LAB1))
            end = time.monotonic() + 1.4
            pressed = False
            while time.monotonic() < end:
                session.poll()
                if not pressed and session.status.samples > 5:
                    # a real key event through pygame's queue, as a keyboard makes it
                    pg.event.post(pg.event.Event(pg.KEYDOWN, key=pg.K_a, unicode="a", mod=0))
                    pressed = True
                for key in window.update(session.status):
                    session.press(key)
            session.close()
        assert session.status.commands_sent == 1 and [ms for _, ms in rig.model.pulses] == [-200]
        assert window.frames > 10 and not window.closed
        shot = window.screenshot(tmp_path / "shadow.png", session.status)
        img = pg.surfarray.array3d(pg.image.load(str(shot)))  # (w, h, 3)
    finally:
        window.close()
    c = session.status.last
    assert c.x_rig < -0.1  # key a: the cart went left

    sx, sy, sw, sh = window.scene_rect  # (the charts draw the rig's trace in GHOST too)
    scene = img[sx:sx + sw, sy:sy + sh]

    def centroid_x(colour):
        xs, _ = np.nonzero(np.all(scene == colour, axis=-1))
        assert len(xs) > 5, colour
        return xs.mean()

    # the twin's pivot (solid) sits inside the rig's cart outline (measured), both left
    # of the track's centre, where the world-to-screen map puts the cart
    expected = window.world.point(c.x_twin, 0.0)[0]
    assert abs(centroid_x(PIVOT) - expected) < 3
    assert abs(centroid_x(GHOST) - window.world.point(c.x_rig, 0.0)[0]) < 3
    assert abs(centroid_x(GHOST) - centroid_x(PIVOT)) < 4
    assert expected < window.world.point(0.0, 0.0)[0] - 20


def test_live_window_screenshot_from_the_command_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    shot = tmp_path / "live.png"
    code = main(["live", "--virtual", "--preset", "lab1", "--duration", "0.8", "--keys", "0.2:l",
                 "--screenshot", str(shot)])
    out, err = capsys.readouterr()
    assert code == 0 and shot.exists() and shot.stat().st_size > 10_000
    assert "Traceback" not in out + err


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_live_reconnects_when_the_port_comes_back(tmp_path, capsys, transport):
    """The cable is pulled and plugged in again (same port name: the pty's --link, the
    socket's address): live reopens it, and the board's fresh clock starts a new file; no
    whole line is lost."""
    rec, report = tmp_path / "re.csv", tmp_path / "re.json"
    rig1 = VirtualRig(RigModel(LAB1, seed=1), keep_log=True, transport=transport,
                      link=str(tmp_path / "rig") if transport == "pty" else None)
    # the same port again: the pty's link to a new pty, the socket's host and TCP port
    same_port = ({"link": rig1.link} if transport == "pty" else {"address": rig1.transport.address})
    port = rig1.link or rig1.port
    start_in_thread(rig1)
    rigs = [rig1]

    def replug():
        # pulled once live has recorded 15 rows (not at a fixed time: under load live may
        # take long to start)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (rec.exists() and rec.read_bytes().count(b"\n") > 15):
            time.sleep(0.02)
        rig1.close()
        time.sleep(0.3)
        rig2 = VirtualRig(RigModel(LAB1, seed=2), keep_log=True, transport=transport, **same_port)
        rigs.append(rig2)
        start_in_thread(rig2)

    timer = threading.Thread(target=replug)
    timer.start()
    try:
        code, out, err = run_live(capsys, "--port", port, "--duration", "2.2", "--record", rec,
                                  "--reconnect-timeout", "2", "--report", report)
    finally:
        timer.join()
        for r in rigs:
            r.close()
    assert code == 0, err
    rep = json.loads(report.read_text())
    assert rep["reconnects"] == 1 and rep["resets"] == 1 and len(rep["files"]) == 2
    assert "is back" in err
    for f, rig in zip(rep["files"], rigs):
        _, rows = read_recording(f)
        sent = whole_rows(rig)
        first = sent.index(rows[0][:5])
        assert len(rows) > 10 and [r[:5] for r in rows] == sent[first:first + len(rows)]
    # up to rig 1's last lines: what the kernel still held for the reader when the cable
    # went (the pty drops it at hang-up) never arrived; under load that is a line or two
    _, rows1 = read_recording(rep["files"][0])
    assert [r[:5] for r in rows1][-1] in whole_rows(rigs[0])[-4:]


def test_live_never_overwrites_a_recording_unless_told(tmp_path, capsys):
    precious = tmp_path / "precious.csv"
    precious.write_text("xAccl,yAccl,zAccl,newPosition,time\n1,2,3,4,5\n")
    code = main(["live", "--virtual", "--headless", "--duration", "0.3", "--record", str(precious)])
    err = capsys.readouterr().err
    assert code == 2 and "precious.csv: the file exists; a recording is not overwritten" in err
    assert precious.read_text().endswith("1,2,3,4,5\n")  # untouched
    code = main(["live", "--virtual", "--headless", "--duration", "0.3", "--status-every", "0",
                 "--record", str(precious), "--overwrite"])
    capsys.readouterr()
    assert code == 0 and precious.read_text().startswith("xAccl,yAccl,zAccl,newPosition,time,pcTime,sent")


def test_the_status_line_shows_both_angles_in_one_convention():
    """The rig's atan2 is in (-180, 180] deg; the twin's state is unwrapped: shown wrapped
    too (issue 28: `rig -179.8 twin -361.6 deg`), so their difference reads off the line."""
    import math

    from pendulum_twin.rig.session import LiveStatus
    from pendulum_twin.rig.shadow import Comparison
    status = LiveStatus()
    for twin_deg, shown in ((-361.6, "-1.6"), (-179.9 - 360 * 3, "-179.9"), (540.0, "-180.0"), (10.0, "+10.0")):
        status.last = Comparison(t=1.0, x_rig=0.0, x_twin=0.0, angle_rig=math.radians(-179.8),
                                 theta_twin=math.radians(twin_deg), ax_rig=0, az_rig=0, ax_twin=0.0, az_twin=0.0,
                                 twin_at_rest=False, pulses=())
        line = status.line()
        assert f"angle rig -179.8 twin {shown:>6s} deg" in line, line
        rig, twin = (float(v) for v in line.split("angle rig")[1].split("deg")[0].split("twin"))
        assert -180.0 <= twin < 180.0
        assert math.isclose(math.remainder(rig - twin, 360), math.degrees(status.last.dangle), abs_tol=0.11)
