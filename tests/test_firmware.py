"""The project's own rig firmware (``ours``): its C++ core, the sketch, the core in the twin's loop.

The C++ core's unit tests and the Arduino sketch (against a stub of the Arduino headers)
are compiled with the machine's compiler and run; the compiled core (``ours-sil``) and
its Python model are held equal tick for tick; the safeties are checked on the virtual
rig (physics, a real pty); the stream's stock columns through the recording reader.
"""

from __future__ import annotations

import random
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.device import sil
from pendulum_twin.device.clock import BOOT_MICROS
from pendulum_twin.device.firmware import TickFirmware, make_firmware, run_offline
from pendulum_twin.device.ours import BRAKE, DRIVE, OursCore
from pendulum_twin.device.rig import RigModel
from pendulum_twin.device.wire import (OURS_COLUMNS, STREAM_COLUMNS, Garbled, OursSample, format_pulse,
                                       parse_event, parse_line)
from pendulum_twin.errors import FirmwareBuildError
from pendulum_twin.physics.param_files import preset

TESTS = Path(__file__).resolve().parent / "firmware"
ROOT = Path(__file__).resolve().parents[1]


def _compiler() -> str:
    try:
        return sil.find_compiler()
    except FirmwareBuildError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


def _build_and_run(tmp_path: Path, name: str, sources, defines=()) -> subprocess.CompletedProcess:
    exe = tmp_path / (name + (".exe" if sys.platform == "win32" else ""))
    flags = ("-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror", *defines)
    sil.run_compiler(sil.compile_command(_compiler(), exe, sources, include=(TESTS, TESTS / "stub", sil.SKETCH),
                                         flags=flags), f"compiling {name}")
    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)


# -- the C++ ----------------------------------------------------------------------------------

def test_the_cores_unit_tests_pass_and_their_harness_can_fail(tmp_path):
    """tests/firmware/test_core.cpp (the protocol's rules on a fake board) passes; built with
    a failing check added, the same harness exits nonzero."""
    sources = (TESTS / "test_core.cpp", sil.CORE_SOURCES[0])
    res = _build_and_run(tmp_path, "test_core", sources)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 failed" in res.stdout and "checks" in res.stdout
    bad = _build_and_run(tmp_path, "test_core_selfcheck", sources, ("-DRIG_TEST_SELFCHECK",))
    assert bad.returncode != 0 and "1 failed" in bad.stdout


@pytest.mark.parametrize("core_api", [2, 3])
def test_the_arduino_sketch_compiles_and_runs_against_a_stub_of_the_arduino_headers(tmp_path, core_api):
    """pendulum_rig.ino with -Wall -Werror against tests/firmware/stub, for both ESP32 core
    APIs (ledcSetup/ledcAttachPin before 3.0, ledcAttach after), then run: its pins, PWM
    and accelerometer bytes (tests/firmware/ino_main.cpp)."""
    res = _build_and_run(tmp_path, f"ino_{core_api}", (TESTS / "ino_main.cpp", sil.CORE_SOURCES[0]),
                         (f"-DESP_ARDUINO_VERSION_MAJOR={core_api}",))
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_syntax_error_in_the_sketch_fails_its_build(tmp_path):
    """The compile check sees the sketch itself: a broken copy does not build."""
    broken = tmp_path / "pendulum_rig"
    (broken / "src").mkdir(parents=True)
    text = (sil.SKETCH / "pendulum_rig.ino").read_text().replace("void loop() {", "void loop() {{", 1)
    (broken / "pendulum_rig.ino").write_text(text)
    for f in sil.CORE_SOURCES:
        (broken / "src" / f.name).write_text(f.read_text())
    main = tmp_path / "main.cpp"
    main.write_text(f'#include "{(broken / "pendulum_rig.ino").as_posix()}"\nint main() {{ setup(); return 0; }}\n')
    with pytest.raises(FirmwareBuildError, match="failed"):
        _build_and_run(tmp_path, "broken", (main, sil.CORE_SOURCES[0]), ("-DESP_ARDUINO_VERSION_MAJOR=3",))


# -- the build step ---------------------------------------------------------------------------

def test_the_build_is_cached_and_a_missing_compiler_is_a_clear_error(monkeypatch, tmp_path):
    _compiler()
    lib = sil.build()
    assert lib.is_file() and sil.build() == lib  # the second call finds it
    assert lib.parent.name.startswith("firmware-")
    monkeypatch.setenv("CXX", "no-such-compiler-xyz")
    with pytest.raises(FirmwareBuildError, match="CXX='no-such-compiler-xyz'"):
        sil.build()
    monkeypatch.delenv("CXX")
    monkeypatch.setenv("PATH", str(tmp_path))  # no compiler anywhere
    with pytest.raises(FirmwareBuildError, match=r"no C\+\+ compiler found.*--firmware ours"):
        sil.build(force=True)
    # ... and everything else works without one: the firmware's Python model on the rig
    m = RigModel(preset("rig"), firmware="ours", seed=0)
    lines = run_offline(make_firmware(m), 100.0, [(10.0, b"P-50\n")])
    assert any(parse_line(line, "ours").command == "P-50" for _, line, kind, _ in lines if kind == "sample")


def test_no_compiler_is_one_line_from_the_command_line(monkeypatch, tmp_path, capsys):
    from pendulum_twin.cli import main

    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert main(["virtual-rig", "--firmware", "ours-sil", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "error: no C++ compiler found" in err and "Traceback" not in err


def test_the_firmware_sources_ship_with_the_package():
    """Every file of src/pendulum_twin/firmware matches pyproject.toml's package data, so
    ``pip install`` from the repository carries what the build step compiles."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["pendulum_twin"]
    pkg = ROOT / "src" / "pendulum_twin"
    files = [f.relative_to(pkg) for f in (pkg / "firmware").rglob("*") if f.is_file()]
    assert len(files) >= 4
    unshipped = [str(f) for f in files if not any(f.match(pattern) for pattern in data)]
    assert not unshipped, f"not in pyproject.toml's package data: {unshipped}"
    for f in (*sil.CORE_SOURCES, sil.HOST_SOURCE, sil.SKETCH / "pendulum_rig.ino"):
        assert f.relative_to(pkg) in files


# -- the compiled core and its Python model -----------------------------------------------------

def _random_line(rnd: random.Random) -> bytes:
    """A command line, often out of range or malformed, or noise, or a keep-alive."""
    r = rnd.random
    n = lambda lo, hi: rnd.randint(lo, hi)  # noqa: E731
    pick = rnd.choice([
        lambda: f"P{n(-1100, 1100)}", lambda: f"P{n(-300, 300)}", lambda: f"D{n(-1100, 1100)}:{n(-5, 1100)}",
        lambda: "B", lambda: "C", lambda: "R", lambda: "?", lambda: f"S{n(-5, 250)}", lambda: f"W{n(0, 6000)}",
        lambda: f"E{n(-400, 100)}:{n(-100, 400)}", lambda: f"U{n(0, 1100)}:{n(0, 11000)}",
        lambda: "", lambda: "P" + "9" * n(1, 40), lambda: f"D{n(-9, 9)}", lambda: f"X{n(0, 9)}",
    ])
    line = pick().encode()
    if r() < 0.08:  # noise: any bytes, newlines and non-ASCII included
        line = bytes(rnd.randrange(256) for _ in range(n(1, 45)))
    return line + (b"\r\n" if r() < 0.2 else b"\n")


def test_the_compiled_core_and_its_python_model_agree_tick_for_tick():
    """10^5 ticks (1 ms each, across micros' 32-bit wrap) of random command lines (in range
    and not, malformed, oversized, noise, keep-alives, cut across ticks, with quiet spells
    for the watchdog), an encoder that the drive moves and that meets the end stops, and
    accelerometer values with I2C garbage: the bridge, the wake-up, the command in force and
    every byte printed, the same at every tick."""
    _compiler()
    rnd = random.Random(25)
    seeds = rnd.randrange(1 << 30)
    accel_py, accel_c = (random.Random(seeds) for _ in range(2))

    def reading(g):
        return lambda: (g.choice((g.randint(-2048, 2047), 67110626)), g.randint(-2048, 2047), g.randint(-2048, 2047))

    py, c = OursCore(reading(accel_py)), sil.SilCore(reading(accel_c))
    now = (1 << 32) - 40_000_000  # 40 s before the wrap
    py.begin(now)
    c.begin(now)
    assert py.take() == c.take() != b""
    enc, pending, quiet = 0, b"", 0
    kinds = set()
    for tick in range(100_000):
        now = (now + 1000) & 0xFFFF_FFFF
        if quiet:
            quiet -= 1
        elif rnd.random() < 0.03:
            pending += _random_line(rnd)
            if rnd.random() < 0.05:
                quiet = rnd.randint(100, 600)  # the link goes quiet
        if pending:
            cut = rnd.randint(1, len(pending))  # a line may arrive in pieces
            for core in (py, c):
                core.feed(pending[:cut])
            pending = pending[cut:]
        s_py, s_c = py.poll(now, enc), c.poll(now, enc)
        assert s_py == s_c, (tick, s_py, s_c)
        out_py, out_c = py.take(), c.take()
        assert out_py == out_c, (tick, out_py, out_c)
        kinds.update(line.split(b",")[0] for line in out_py.splitlines() if line.startswith(b"#"))
        if s_py[0] == DRIVE:  # the cart moves as driven (counts grow towards -x)
            enc += -1 if s_py[1] > 0 else 1
        enc += rnd.choice((-1, 0, 0, 1))
        enc = max(-450, min(450, enc))
    # the run met every kind of line the firmware prints
    assert kinds == {b"#version", b"#config", b"#error", b"#refused", b"#stop", b"#armed"}


def test_the_twin_runs_the_same_under_the_compiled_core_and_its_model(rig):
    """The virtual rig (physics, sensors) under ``ours-sil`` and under ``ours``, the same
    random commands: the same lines, pulses and states."""
    _compiler()
    rnd = random.Random(3)
    writes = [(float(rnd.uniform(0, 4000)), format_pulse(rnd.choice((-1, 1)) * rnd.randint(1, 300), "ours"))
              for _ in range(40)] + [(1000.0, b"S200\n"), (2500.3, b"D-600:200\n"), (3000.0, b"S40\n")]
    runs = []
    for variant in ("ours", "ours-sil"):
        m = RigModel(rig, firmware="ours", seed=5, glitch_rate=0.02)
        lines = run_offline(make_firmware(m, 3.0, variant), 4000.0, writes)
        runs.append((m, lines))
    (m1, a), (m2, b) = runs
    assert [(t, ln, k) for t, ln, k, _ in a] == [(t, ln, k) for t, ln, k, _ in b]
    assert m1.pulses == m2.pulses and len(m1.pulses) > 10
    np.testing.assert_array_equal(np.array([s for *_, s in a]), np.array([s for *_, s in b]))


def test_the_core_polled_only_at_its_wake_ups_is_the_core_polled_every_tick(rig):
    """The virtual rig runs the core at its wake-ups (its next sample, a byte's arrival;
    every tick while it drives) and the physics in one piece between: the same lines,
    pulses and states as a pass at every millisecond, with a disturbance and I2C glitches."""
    writes = [(120.0, b"P-180\n"), (500.5, b"S90\n"), (700.0, b"D400:300\n"), (800.0, b"C\n"),
              (1300.0, b"U600:400\n"), (1310.0, b"P1000\n")]
    runs = []
    for every in (False, True):
        m = RigModel(rig, firmware="ours", seed=8, disturbance=0.002, glitch_rate=0.05)
        runs.append((m, run_offline(TickFirmware(m, 2.0, every_tick=every), 2500.0, writes)))
    (m1, a), (m2, b) = runs
    assert [(t, ln, k) for t, ln, k, _ in a] == [(t, ln, k) for t, ln, k, _ in b]
    np.testing.assert_array_equal(np.array([s for *_, s in a]), np.array([s for *_, s in b]))
    assert m1.pulses == m2.pulses and len(m1.pulses) == 2


# -- the firmware on the virtual rig -------------------------------------------------------------

def _samples(lines):
    return [(tick, parse_line(line, "ours")) for tick, line, kind, _ in lines if kind in ("sample", "glitch")]


@pytest.mark.parametrize("variant", ["ours", "ours-sil"])
def test_samples_come_during_a_pulse_which_lasts_its_length(rig, variant):
    """A 300 ms pulse (longer than the course's keys): samples every 25 ms throughout, each
    naming the command and its start; it started at its line's arrival and lasted 300 ms."""
    if variant == "ours-sil":
        _compiler()
    m = RigModel(rig, firmware="ours", seed=0)
    lines = run_offline(make_firmware(m, 0.0, variant), 1000.0, [(200.4, b"P-230\n")])
    assert m.pulses == [(201, -230)]  # read at the first tick after its arrival
    samples = _samples(lines)
    ticks = np.array([t for t, _ in samples])
    assert np.all(np.diff(ticks) == 25)  # no gap: the pulse does not blind the stream
    during = [s for t, s in samples if 201 <= t < 431]
    assert len(during) == 9 and all(s.command == "P-230" and s.command_start == BOOT_MICROS + 201_000
                                    for s in during)
    assert during[-1].encoder > during[0].encoder + 10  # the cart went left: the counts grew
    after = [s for t, s in samples if t >= 431]
    assert all(s.command == "B" and s.command_start == during[0].command_start + 230_000 for s in after)


@pytest.mark.parametrize("variant", ["ours", "ours-sil"])
def test_the_end_stop_guard_stops_and_refuses_a_drive_towards_the_stop(rig, variant):
    """End stops set 20 counts (2.5 cm) either side: a long pulse left is stopped where the
    count reaches the limit, the cart stays short of the next, a pulse towards the stop is
    refused, one away from it runs."""
    if variant == "ours-sil":
        _compiler()
    m = RigModel(rig, firmware="ours", seed=1)
    writes = [(10.0, b"E-20:20\n"), (50.0, b"P-400\n"), (600.0, b"P-100\n"), (700.0, b"P60\n")]
    lines = run_offline(make_firmware(m, 0.0, variant), 1200.0, writes)
    events = [parse_event(line) for _, line, kind, _ in lines if kind == "event"]
    stops = [e for e in events if e.kind == "stop"]
    assert len(stops) == 1 and stops[0].seq == 2 and stops[0].text.startswith("end stop: encoder 2")
    refused = [e for e in events if e.kind == "refused"]
    assert [e.seq for e in refused] == [3] and "end stop" in refused[0].text
    (start, ms), (start2, ms2) = m.pulses
    assert start == 50 and -400 < ms < -20 and (start2, ms2) == (700, 60)
    enc = [s.encoder for t, s in _samples(lines) if t < 700]
    assert max(enc) < 20 + 25  # braked at the limit: the cart coasts on a little, no more


def test_the_watchdog_brakes_a_pulse_when_the_link_goes_quiet(rig):
    """Over a real pty, the compiled core in the virtual rig: a 1000 ms pulse and then
    silence is braked after the watchdog's 250 ms (rig time) with a stop line; the next
    pulse is refused until ``R`` re-arms it."""
    serial = pytest.importorskip("serial")
    from pendulum_twin.rig.virtual import HAS_PTY, VirtualRig

    if not HAS_PTY:
        pytest.skip("no pseudo-terminals here")
    _compiler()
    rig_ = VirtualRig(RigModel(rig, firmware="ours", seed=2), speed=4.0, transport="pty", variant="ours-sil")
    t = threading.Thread(target=rig_.serve, daemon=True)
    t.start()
    port = serial.Serial(rig_.port, 115200, timeout=5.0)
    try:
        def until(kind):
            while True:
                line = port.readline()
                assert line, f"no {kind} line"
                ev = parse_event(line)
                if ev is not None and ev.kind == kind:
                    return ev

        port.write(b"?\n")  # the board's lines from before the port opened may be gone: ask
        while until("config").seq != 1:  # power-on's own, if it was not lost
            pass
        port.write(b"P1000\n")
        stop = until("stop")
        assert stop.seq == 2 and stop.text == "watchdog: no byte for 250 ms"
        port.write(b"P200\n")
        assert "send R to re-arm" in until("refused").text
        port.write(b"R\nP100\n")
        until("armed")
        while len(rig_.model.pulses) < 2:  # the re-armed pulse's end
            assert port.readline()
    finally:
        rig_.stop()
        t.join(5.0)
        port.close()
        rig_.close()
    (start, ms), (_, ms2) = rig_.model.pulses[:2]
    assert ms == 250 and ms2 == 100  # the quiet pulse braked at the watchdog, the re-armed one whole
    assert rig_.counts["event"] >= 7  # power-on's version and config, ?'s, stop, refused, armed


def test_the_stock_columns_still_read_by_the_recording_reader(rig, tmp_path):
    """The ours stream as a team's logger saves it (the board's lines under a header of its
    columns, the event lines too) reads with the project's recording reader: its stock
    columns are the samples' values, the extra columns and the event lines set aside."""
    from pendulum_twin.data.reader import read_columns
    from pendulum_twin.data.recording import load_recording

    m = RigModel(rig, firmware="ours", seed=4, state=np.array([0.0, 0.0, 0.6, 0.0, 0.0]))
    lines = run_offline(TickFirmware(m), 2000.0, [(500.0, b"P-150\n")])
    path = tmp_path / "ours.csv"
    path.write_bytes(",".join(STREAM_COLUMNS + OURS_COLUMNS).encode() + b"\r\n"
                     + b"".join(line for _, line, _, _ in lines))
    samples = [s for _, s in _samples(lines)]
    fmt, _, cols, _, notes, _, _ = read_columns(path)  # the reader: the file's columns as read
    assert fmt.name == "esp32" and len(cols["time"]) == len(samples) > 70
    for field, name in (("time", "micros"), ("ax", "ax"), ("ay", "ay"), ("az", "az"), ("encoder", "encoder")):
        np.testing.assert_array_equal(cols[field], [getattr(s, name) for s in samples])
    assert any("command, commandstart, seq" in str(n) for n in notes)  # set aside, and said so
    rec = load_recording(path)  # ... and cleaned into a recording on the board's clock
    np.testing.assert_array_equal(rec.time_us, [s.micros for s in samples])
    assert rec.clock == "board" and not rec.pulses  # no gap: the pulse is not in the clock
    # and each sample line is also a sample in the course's letters shape, once cut to its stock columns
    for _, line, kind, _ in lines:
        if kind == "sample":
            stock = b",".join(line.split(b",")[:5]) + b"\r\n"
            assert parse_line(stock, "letters") == parse_line(line, "ours")


def test_the_ours_lines_parse_strictly():
    ok = parse_line(b"-5,40,1016,12,347570,D-300:20,347000,4\r\n", "ours")
    assert isinstance(ok, OursSample) and ok == (-5, 40, 1016, 12, 347570)  # the stock columns: the tuple
    assert (ok.command, ok.command_start, ok.seq) == ("D-300:20", 347000, 4)
    assert parse_line(b"-5,40,1016,12,347570,P-100,347000,4\r\n") == parse_line(
        b"-5,40,1016,12,347570,P-100,347000,4", "ours")
    for bad, kind in ((b"-5,40,1016,12,347570\r\n", "fields"), (b"1,2,3,4,5,Q,6,7\r\n", "not-command"),
                      (b"1,2,3,4,5,P-1,x,7\r\n", "not-integer"), (b"1,2,3,4,,P1,6,7\r\n", "fields"),
                      (b"#stop,3,347570,watchdog: no byte for 250 ms\r\n", "event")):
        res = parse_line(bad, "ours")
        assert isinstance(res, Garbled) and res.kind == kind, (bad, res)
    assert parse_event(b"#refused,7,12,length: 1..1000 ms\r\n") == ("refused", 7, 12, "length: 1..1000 ms")
    assert parse_event(b"#armed,2,99\r\n") == ("armed", 2, 99, "")
    assert parse_event(b"1,2,3,4,5\r\n") is None and parse_event(b"#nonsense,1,2\r\n") is None
    assert format_pulse(-200, "ours") == b"P-200\n" and format_pulse(1000, "ours") == b"P1000\n"
    from pendulum_twin.errors import ScheduleError
    with pytest.raises(ScheduleError, match="1 to 1000 ms"):
        format_pulse(1001, "ours")


def test_a_python_model_pass_brakes_like_the_board_after_begin():
    """Power-on: brake, the version line first (what the PC recognises the firmware by)."""
    core = OursCore()
    core.begin(346_570)
    first = core.take().splitlines()[0]
    assert parse_event(first) == ("version", 0, 346_570, "pendulum-rig,1,dropped=0")
    assert core.state(346_570)[:2] == (BRAKE, 0)


def test_live_reads_the_virtual_rig_running_the_compiled_core(capsys, tmp_path):
    """``live --virtual --firmware ours-sil``: the session reads the stream (samples during
    the pulse, the event lines counted, not garbled, the shadow twin on the command the
    samples name) and records it in the stock format."""
    pytest.importorskip("serial")
    from pendulum_twin.cli import main
    from pendulum_twin.data.recording import load_recording

    _compiler()
    rec = tmp_path / "live.csv"
    code = main(["live", "--virtual", "--firmware", "ours-sil", "--headless", "--status-every", "0",
                 "--speed", "4", "--duration", "2", "--keys", "0.5:a", "--record", str(rec)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "0 garbled lines skipped" in out and "pendulum-rig,1" in out and "version" in out
    assert "pulses placed 1, unmatched 0" in out  # the shadow twin ran the pulse the samples named
    r = load_recording(rec)
    assert len(r.time_us) > 60 and np.all(np.diff(r.time_us) == 25_000)  # no gap for the 200 ms pulse
