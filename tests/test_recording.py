"""Readers of the rig's recordings: real files, a table of bad inputs, pulse recovery."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.data.recording import load_recording
from pendulum_twin.errors import RecordingError

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"

HEADER = "xAccl,yAccl,zAccl,newPosition,time,pcTime"


def rows(n=40, start=346574, period=25004, x=-3, z=1012, enc=0, pc=True, noise=True):
    """n clean ESP32 lines (with a little sensor noise, as a live sensor has)."""
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        dx, dz = (rng.integers(-4, 5, 2) if noise else (0, 0))
        t = start + k * period
        line = f"{x + dx},{90 + dx},{z + dz},{enc},{t}"
        out.append(line + (f",{t / 1000 + 90:.3f}" if pc else ""))
    return out


def write(tmp_path, lines, name="rec.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def notes(rec):
    return " | ".join(str(n) for n in rec.report)


# -- real recordings -------------------------------------------------------------------
def test_real_pulse_file_recovers_its_key_and_travel():
    rec = load_recording(FIX / "pulse_L200_17.7cm.csv")
    assert rec.format == "esp32"  # header names pcTime, rows do not carry it
    assert len(rec.pulses) == 1
    p = rec.pulses[0]
    assert p.ms == -200 and p.key == "a"  # left: counts grow
    assert p.travel == 142
    # the pulse sits inside the gap and ends just before the first sample after it
    after = rec.t[p.index + 1]
    assert rec.t[p.index] < p.start < p.end < after and after - p.end < 1e-3


def test_six_presses_are_recovered_in_order_with_direction():
    rec = load_recording(FIX / "pulses_L200_R150_L150_R100_L100_R50.csv")
    assert [p.key for p in rec.pulses] == ["a", "l", "s", "k", "d", "j"]


def test_swing_file_reads_with_pc_time():
    rec = load_recording(FIX / "swing_90deg_b.csv")
    assert rec.format == "esp32+pc" and rec.pc_time is not None
    assert not rec.pulses
    assert np.all(np.diff(rec.t) > 0)
    # the PC receives each line about 90 ms after the board stamps it
    lag = rec.pc_time - rec.time_us / 1000.0
    assert 50 < np.median(lag) < 150


def test_course_format():
    rec = load_recording(FIX / "course_format_recording.csv")
    assert rec.format == "course"
    assert np.all(np.isnan(rec.az))
    assert "stale" in notes(rec)  # the zeros logged before the board answers
    assert np.all(np.diff(rec.t) > 0)


def test_dead_sensor_file_is_refused_naming_file_and_reason():
    with pytest.raises(RecordingError) as exc:
        load_recording(FIX / "swing_90deg_a_dead_sensor_head.csv")
    msg = str(exc.value)
    assert "swing_90deg_a_dead_sensor_head.csv" in msg and "frozen accelerometer" in msg
    assert "(-1033, 104, 219)" in msg


# -- bad inputs --------------------------------------------------------------------------
BAD = [
    # (name, lines, error fragment)
    ("empty", [], "empty"),
    ("header only", [HEADER], "no usable rows"),
    ("unknown format", ["a,b,c", "1,2,3"] * 10, "unknown format"),
    ("no time column", ["xAccl,yAccl,zAccl,newPosition"] + ["1,2,1000,0"] * 20, "time"),
    ("no usable rows", [HEADER] + ["x,y,z,w,v,u"] * 30, "no usable rows"),
    ("frozen sensor", [HEADER] + rows(60, noise=False), "frozen accelerometer"),
    ("dead sensor reading zeros", [HEADER] + [f"0,0,0,0,{346574 + 25004 * k}" for k in range(40)], "frozen"),
    ("no gravity", [HEADER] + [f"{k % 3},{k % 5},{k % 4},0,{346574 + 25004 * k}" for k in range(40)],
     "no gravity"),
    ("too few columns, no header", ["1,2,3"] * 20, "unknown format"),
]


@pytest.mark.parametrize("name,lines,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_an_error_naming_file_and_reason(tmp_path, name, lines, fragment):
    path = write(tmp_path, lines, name=name.replace(" ", "_") + ".csv")
    with pytest.raises(RecordingError) as exc:
        load_recording(path)
    assert path.name in str(exc.value)
    assert fragment in str(exc.value)


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        load_recording(tmp_path / "nope.csv")


QUIRKS = [
    # (name, edit(lines) -> lines, expected note fragment, expected number of samples)
    ("truncated last line", lambda L: L + ["12,90,10"], "wrong number of fields", 40),
    ("repeated time stamp", lambda L: L[:20] + [L[20]] + L[20:], "repeated time stamp", 40),
    ("backward time stamp", lambda L: L[:20] + ["1,90,1012,0,500000,590.0"] + L[20:], "leaves the stream", 40),
    ("two backward time stamps", lambda L: L[:20] + ["1,90,1012,0,500000,590.0"] * 2 + L[20:], "before an earlier", 40),
    ("text in a field", lambda L: L[:10] + ["1,90,abc,0,999999,1.0"] + L[10:], "not a finite number", 40),
    ("extra column", lambda L: [L[0] + ",extra"] + [x + ",7" for x in L[1:]], "extra column", 40),
    ("I2C garbage", lambda L: L[:15] + ["67110626,375,0,0," + L[15].split(",")[4] + ",1.0"] + L[16:],
     "outside the 12-bit range", 40),
    ("stale first rows", lambda L: [L[0], "1234,23,0,0,300000,1.0", "1234,23,0,0,301000,1.1"] + L[1:],
     "stale", 40),
    ("missing pcTime in rows", lambda L: [L[0]] + [",".join(x.split(",")[:5]) for x in L[1:]], None, 40),
    ("no header", lambda L: L[1:], "no header", 40),
]


@pytest.mark.parametrize("name,edit,fragment,n", QUIRKS, ids=[q[0] for q in QUIRKS])
def test_quirks_are_cleaned_and_reported(tmp_path, name, edit, fragment, n):
    lines = edit([HEADER] + rows(40))
    rec = load_recording(write(tmp_path, lines))
    assert len(rec) == n
    assert np.all(np.diff(rec.t) > 0)
    if fragment:
        assert fragment in notes(rec)
    else:
        assert rec.report == []
    if name == "I2C garbage":
        assert np.count_nonzero(~rec.valid) == 1  # masked, its time stamp kept


def test_micros_wraparound_is_unwrapped(tmp_path):
    start = 2 ** 32 - 10 * 25004
    lines = [HEADER] + [",".join(r.split(",")[:4] + [str((start + 25004 * k) % 2 ** 32)])
                        for k, r in enumerate(rows(40))]
    rec = load_recording(write(tmp_path, lines))
    assert len(rec) == 40 and "wrapped" in notes(rec)
    assert np.allclose(np.diff(rec.t), 0.025004)


def test_single_spike_is_masked_not_the_swing(tmp_path):
    lines = [HEADER] + rows(40)
    parts = lines[20].split(",")
    parts[0] = str(int(parts[0]) + 700)
    lines[20] = ",".join(parts)
    rec = load_recording(write(tmp_path, lines))
    assert "spike" in notes(rec)
    assert np.flatnonzero(~rec.valid).tolist() == [19]


def test_pulse_from_a_gap_and_the_encoder_direction(tmp_path):
    base = rows(40, enc=0)
    t_gap = int(base[-1].split(",")[4]) + 100_363  # a 100 ms pulse: gap = 100 ms + 0.36 ms
    after = rows(40, start=t_gap, enc=-42)
    lines = [HEADER] + base + after
    rec = load_recording(write(tmp_path, lines))
    assert [(p.ms, p.key) for p in rec.pulses] == [(100, "k")]  # counts fall: right, +x
    assert rec.pulses[0].travel == -42


@pytest.mark.parametrize("pulses", [[(1.0, -200), (1.22, 50)], [(1.0, 200), (1.22, -50)],
                                    [(1.0, -200), (1.22, -50)], [(1.0, -150), (1.2, 50), (1.4, -50)]])
def test_pulse_direction_while_the_cart_still_rolls(pulses):
    """A short pulse against a cart still rolling from the previous one: the cart keeps
    moving its old way across the gap, yet the pulse is read as the way it pushed (the
    velocity change, not the displacement)."""
    from pendulum_twin.data.recording import read_text_recording
    from pendulum_twin.data.synthetic import synthetic_recording
    from pendulum_twin.physics.param_files import preset
    # a heavier, freer cart than the rig's, so that it still rolls fast at the next press
    rolling = preset("rig").replace({"cart.mass": 0.6, "cart.dry": 2.0})
    text, truth = synthetic_recording(rolling, 2.5, pulses=pulses, rng=np.random.default_rng(1))
    rec = read_text_recording(text, "rolling.csv")
    assert [p.ms for p in rec.pulses] == [ms for _, ms in pulses]
    # the case that makes it hard (and that these presses must produce, or the test tests
    # nothing): the displacement across the second gap is against the pulse
    g = rec.pulses[1].index
    if pulses[1][1] * pulses[0][1] < 0:
        assert np.sign(rec.encoder[g + 1] - rec.encoder[g]) == -np.sign(pulses[0][1])  # counts grow: left


def test_a_new_format_is_one_register_call(tmp_path, monkeypatch):
    """docs/architecture.md's worked path: a logger that writes milliseconds and names
    the columns its own way is read by registering a Format, nothing else; the
    recording is then the same as the ESP32 stream's (nothing downstream sees a name)."""
    from pendulum_twin.data import formats

    monkeypatch.setattr(formats, "FORMATS", list(formats.FORMATS))  # the test's own registry
    formats.register(formats.Format(
        name="lab2-logger", columns={"t_ms": "time", "acc_x": "ax", "acc_z": "az", "enc": "encoder"},
        required=("time", "ax", "az", "encoder"), clock="board", time_scale=1000.0, has_z=True,
        encoder_sign=1.0, sniff=lambda h: {"t_ms", "acc_x", "acc_z", "enc"} <= h,
        description="the Lab-2 logger t_ms,acc_x,acc_z,enc"), first=True)
    esp = rows(40, start=346000, period=25000, pc=False)
    same = [f"{int(f[4]) // 1000},{f[0]},{f[2]},{f[3]}" for f in (line.split(",") for line in esp)]
    a = load_recording(write(tmp_path, [HEADER.rsplit(",", 1)[0]] + esp, "esp.csv"))
    b = load_recording(write(tmp_path, ["t_ms,acc_x,acc_z,enc"] + same, "new.csv"))
    assert b.format == "lab2-logger" and b.has_z and b.clock == "board"
    assert np.array_equal(a.t, b.t) and np.array_equal(a.ax, b.ax) and np.array_equal(a.encoder, b.encoder)
    with pytest.raises(RecordingError, match="expected the Lab-2 logger"):
        load_recording(write(tmp_path, ["foo,bar"] + ["1,2"] * 20, "odd.csv"))
