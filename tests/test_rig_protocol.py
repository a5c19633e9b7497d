"""The rig's protocol as pure functions on bytes, against bytes of the real rig's stream."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.device.clock import MICROS_WRAP, time_step
from pendulum_twin.device.commands import KEY_PULSES
from pendulum_twin.device.wire import (
    BOOT_BANNER,
    COUNT_MAX,
    Garbled,
    LineSplitter,
    MillisCommandParser,
    Sample,
    decode_letters,
    format_key,
    format_pulse,
    format_sample,
    parse_line,
)
from pendulum_twin.errors import LinkError, ScheduleError

FIX = Path(__file__).resolve().parent / "fixtures" / "rig_stream"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "rig"


def wire_lines(name: str) -> list[bytes]:
    return (FIX / name).read_bytes().splitlines(keepends=True)


def test_real_stream_lines_parse_to_their_values():
    lines = wire_lines("letters_pulse_L200.bin")
    # against the real file where it is (CI has shared/ beside the checkout)
    real = SHARED / "pulse_L200_17.7cm.csv"
    rows = (list(csv.reader(open(real)))[1:71] if real.exists()
            else [x.decode().strip().split(",") for x in lines])
    assert len(lines) == 70
    for line, row in zip(lines, rows):
        s = parse_line(line, "letters")
        assert isinstance(s, Sample), s
        assert list(s) == [int(v) for v in row[:5]]
        assert s.glitch is None
    # the line after the 200 ms pulse: the gap and the encoder moving left (counts grow)
    s55, s56 = parse_line(lines[55]), parse_line(lines[56])
    assert 200_000 <= s56.micros - s55.micros <= 225_000
    assert s56.encoder > s55.encoder


def test_i2c_garbage_is_a_sample_with_a_glitch_reason():
    lines = wire_lines("letters_dead_sensor.bin")
    s = parse_line(lines[1], "letters")
    assert isinstance(s, Sample) and s.ax == 67110626
    assert "xAccl 67110626" in s.glitch and "12-bit" in s.glitch
    stale = [parse_line(x) for x in lines[2:]]
    assert all(x.glitch is None for x in stale) and len({x[:4] for x in stale}) == 1
    assert parse_line(b"0,0,2048,0,1\r\n").glitch.startswith("zAccl 2048")
    assert parse_line(f"0,{COUNT_MAX},-2048,0,1\r\n".encode()).glitch is None


def test_millis_firmware_lines_and_strict_shapes():
    # the course firmware prints the same values with a trailing comma and no micros
    s = parse_line(b"-12,101,1007,0,\r\n", "millis")
    assert s == Sample(-12, 101, 1007, 0, None)
    assert parse_line(b"-12,101,1007,0,\r\n") == s  # lenient: either shape
    assert parse_line(b"-12,101,1007,0\n") == s
    # with the firmware given, the other shape is garbled: a lost field is caught
    assert parse_line(b"-12,101,1007,0,346576\r\n", "millis").kind == "fields"
    assert parse_line(b"-12,101,1007,0,\r\n", "letters").kind == "fields"
    assert parse_line(b"-12,101,1007,0\r\n", "millis").kind == "fields"
    assert parse_line(b"101,1007,0,346576\r\n", "letters").kind == "fields"
    with pytest.raises(LinkError, match="firmware 'xyz'"):
        parse_line(b"1,2,3,4,5", "xyz")


@pytest.mark.parametrize("line, kind", [
    (b"\r\n", "empty"),
    (b"12,3\xf5,1010,0,346570\r\n", "non-ascii"),
    (b"1027,172,3771570\r\n", "fields"),
    (b"1,2,3,4,5,6\r\n", "fields"),
    (b"1,2,3a,4,5\r\n", "not-integer"),
    (b"1,+2,3,4,5\r\n", "not-integer"),
    (b"1,2,3,4,1_000\r\n", "not-integer"),
    (b"1,2,3,4,-5\r\n", "micros-range"),  # micros() is unsigned
    (b"1,2,3,4,4294967296\r\n", "micros-range"),
])
def test_garbage_is_garbled_with_a_reason(line, kind):
    g = parse_line(line)
    assert isinstance(g, Garbled) and g.kind == kind and g.raw == line and g.reason


def test_boot_banner_is_garbled():
    assert all(isinstance(parse_line(x), Garbled) for x in BOOT_BANNER)


def test_splitter_keeps_partial_lines_across_any_chunking():
    data = (FIX / "letters_pulse_L200.bin").read_bytes()
    whole = data.splitlines(keepends=True)
    rng = np.random.default_rng(0)
    for _ in range(20):
        sp = LineSplitter()
        got, pos = [], 0
        while pos < len(data):
            n = int(rng.integers(1, 60))
            got += sp.feed(data[pos:pos + n])
            pos += n
        assert got == whole and sp.pending == b""
    sp = LineSplitter()
    assert sp.feed(b"1,2,3,4,5\r\n6,7") == [b"1,2,3,4,5\r\n"] and sp.pending == b"6,7"
    assert sp.feed(b",8,9,10\r\n") == [b"6,7,8,9,10\r\n"]
    assert sp.reset() == b""


def test_splitter_drops_overlong_noise():
    sp = LineSplitter(max_line=50)
    assert sp.feed(b"\xff" * 200) == [] and sp.overlong == 1 and sp.pending == b""
    assert sp.feed(b"1,2,3,4,5\r\n") == [b"1,2,3,4,5\r\n"]


def test_format_commands_of_both_firmwares():
    for key, ms in KEY_PULSES.items():
        assert format_key(key, "letters") == key.encode()
        assert format_pulse(ms, "letters") == key.encode()
        assert format_key(key, "millis") == str(ms).encode()
    assert format_pulse(-200, "millis") == b"-200"  # no terminator: the firmware takes none
    assert format_pulse(75, "millis") == b"75"  # the course firmware takes any length
    with pytest.raises(ScheduleError, match="75"):
        format_pulse(75, "letters")
    with pytest.raises(ScheduleError, match="0 ms"):
        format_pulse(0, "millis")
    with pytest.raises(ScheduleError, match="whole"):
        format_pulse(12.5, "millis")
    with pytest.raises(ScheduleError, match="unknown key 'q'"):
        format_key("q", "letters")


def test_letters_decoder_and_sample_format_round_trip():
    assert decode_letters(b"a;x\nj") == [-200, 200, 50]
    s = Sample(-3, 94, 1014, 120, 371492)
    assert format_sample(s, "letters") == b"-3,94,1014,120,371492\r\n"
    assert format_sample(s, "millis") == b"-3,94,1014,120,\r\n"
    assert parse_line(format_sample(s, "letters"), "letters") == s
    assert parse_line(format_sample(s, "millis"), "millis") == s._replace(micros=None)


def test_millis_command_parser_is_the_firmwares_state_machine():
    def run(data: bytes):
        p = MillisCommandParser()
        for b in data:
            p.feed_byte(b)
        return p.idle(), p.idle()

    assert run(b"-200") == (-200, None)
    assert run(b"150") == (150, None)
    assert run(b"-200150") == (-200150, None)  # two commands within one loop merge
    assert run(b"\n200")[0] < 0  # '\n' taken as a digit: delay(-3600), the firmware hangs
    assert run(b"a")[0] == ord("a") - ord("0")  # a letter key drives a 49 ms right pulse
    assert run(b"")[0] is None


def test_time_step_tells_resets_from_the_32_bit_wrap():
    assert time_step(346570, 371492) == (24922, False)
    assert time_step(MICROS_WRAP - 10_000, 15_000) == (25_000, False)
    d, reset = time_step(5_000_000, 346570)
    assert reset
    assert time_step(100, 100) == (0, False)


def test_real_recording_gaps_are_pulse_length_plus_up_to_25_ms():
    """The claim the shadow twin places pulses by (README: gap = pulse + up to 25 ms)."""
    rows = list(csv.reader(open(FIX / "pulses_L200_R150_L150_R100_L100_R50.csv")))[1:]
    t = np.array([int(r[4]) for r in rows])
    enc = np.array([int(r[3]) for r in rows])
    d = np.diff(t) / 1000.0
    gaps = np.flatnonzero(d > 40)
    pulses = [-200, 150, -150, 100, -100, 50]  # keys a l s k d j
    assert len(gaps) == len(pulses)
    for g, ms in zip(gaps, pulses):
        assert abs(ms) <= d[g] <= abs(ms) + 25.0
        # the encoder moves with the key: counts grow for left keys (negative ms)
        assert np.sign(enc[g + 8] - enc[g]) == -np.sign(ms)
    assert np.all(np.abs(np.delete(d, gaps) - 25.0) < 1.0)


@pytest.mark.parametrize("firmware", ["letters", "millis"])
def test_virtual_rig_faults_have_the_rates_and_shapes_asked_for(firmware):
    """RigModel without a pty: I2C failures are well-formed lines with garbage xAccl and
    the previous y, z; wire noise is never a well-formed line."""
    from pendulum_twin.device.rig import RigModel
    from pendulum_twin.physics.param_files import preset

    n, rate_g, rate_n = 4000, 0.1, 0.05
    m = RigModel(preset("lab1"), firmware=firmware, glitch_rate=rate_g, noise_rate=rate_n, seed=11)
    kinds, stale, checked = [], (0, 0), 0  # the buffer holds zeros before the first read
    for _ in range(n):
        line, kind = m.sample_line()
        kinds.append(kind)
        res = parse_line(line, firmware)
        if kind == "noise":
            assert isinstance(res, Garbled)
            stale = None  # the read behind a corrupted line is unknown here
        else:
            assert isinstance(res, Sample)
            assert (res.glitch is not None) == (kind == "glitch")
            if kind == "glitch":
                assert res.ax > 2047
                if stale is not None:
                    assert (res.ay, res.az) == stale
                    checked += 1
            else:
                stale = (res.ay, res.az)
        m.advance_to(m.tick + 25)
    assert checked > 100
    # binomial: within 4 standard deviations
    for kind, p in (("noise", rate_n), ("glitch", (1 - rate_n) * rate_g)):
        k = kinds.count(kind)
        assert abs(k - n * p) < 4 * np.sqrt(n * p * (1 - p)), (kind, k)
    # hanging at rest: z reads 1 g, x the offset (0), within the 3-count noise
    clean = [parse_line(format_sample(m.read(), firmware)) for _ in range(50)]
    clean = [s for s in clean if s.glitch is None]
    assert abs(np.mean([s.az for s in clean]) - 1024 * 9.81 / 9.80665) < 2
    assert abs(np.mean([s.ax for s in clean])) < 2
