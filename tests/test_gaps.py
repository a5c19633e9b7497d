"""A sampling gap is a pulse only when the evidence says so (issue "Calibration that
works on any rig's recordings", item 1), and the time column's unit is checked (item 3).

Synthetic recordings through the measurement model (:mod:`pendulum_twin.data.synthetic`)
are damaged as real streams get damaged: lost serial lines, rows the reader must drop,
a paused logger, a corrupted time stamp, a logger that writes milliseconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_twin import preset
from pendulum_twin.data.recording import read_text_recording
from pendulum_twin.data.synthetic import synthetic_recording
from pendulum_twin.errors import RecordingError


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


@pytest.fixture(scope="module")
def swing(rig):
    text, truth = synthetic_recording(rig, 8.0, x0=[0, 0, 0.8, 0], rng=np.random.default_rng(2))
    return text.splitlines()


@pytest.fixture(scope="module")
def presses(rig):
    text, truth = synthetic_recording(rig, 6.0, pulses=[(1.0, -200), (3.0, 150)], rng=np.random.default_rng(3))
    return text.splitlines(), truth


def notes(rec):
    return " | ".join(str(n) for n in rec.report)


def test_lost_lines_in_a_free_swing_are_not_a_pulse(swing):
    lines = swing[:100] + swing[103:]  # three serial lines lost: a 100 ms gap, a key's length
    rec = read_text_recording("\n".join(lines))
    assert rec.pulses == []
    assert len(rec.lost_gaps) == 1 and rec.lost_gaps[0][1] == pytest.approx(0.1, abs=1e-3)
    assert "samples lost, not pulses" in notes(rec)


def test_rows_with_nan_fields_make_no_phantom_pulse(swing):
    lines = list(swing)
    for k in range(200, 210):
        f = lines[k].split(",")
        f[0] = "nan"
        lines[k] = ",".join(f)
    rec = read_text_recording("\n".join(lines))
    assert rec.pulses == [] and "not a finite number" in notes(rec)
    assert rec.lost_gaps[0][1] == pytest.approx(0.275, abs=1e-3)


def test_a_pause_of_seconds_is_a_break_not_a_pulse(swing):
    head, tail = swing[:150], swing[150:]
    shifted = []
    for line in tail:
        f = line.split(",")
        f[4] = str(int(f[4]) + 5_000_000)
        shifted.append(",".join(f))
    rec = read_text_recording("\n".join(head + shifted))
    assert rec.pulses == [] and "break(s) in the stream" in notes(rec)


def test_one_corrupted_time_stamp_drops_one_row(swing):
    lines = list(swing)
    f = lines[300].split(",")
    f[4] = f[4] + "7"  # an extra digit: ten times later
    lines[300] = ",".join(f)
    rec = read_text_recording("\n".join(lines))
    assert len(rec) == len(swing) - 2 and rec.pulses == []
    assert "leaves the stream" in notes(rec)


@pytest.mark.parametrize("unit, scale", [("milliseconds", 1e-3), ("seconds", 1e-6)])
def test_time_in_other_units_is_recognised(swing, unit, scale):
    lines = [swing[0]]
    for line in swing[1:]:
        f = line.split(",")
        f[4] = repr(int(f[4]) * scale)
        lines.append(",".join(f))
    rec = read_text_recording("\n".join(lines))
    ref = read_text_recording("\n".join(swing))
    assert f"time stamps in {unit}" in notes(rec)
    assert np.allclose(rec.t, ref.t, atol=1e-9)


def test_a_time_step_of_no_known_unit_is_refused(swing):
    lines = [swing[0]]
    for k, line in enumerate(swing[1:]):
        f = line.split(",")
        f[4] = str(10 * k)
        lines.append(",".join(f))
    with pytest.raises(RecordingError, match="cannot tell the unit of the time column: its median step is 10"):
        read_text_recording("\n".join(lines))


def test_pulses_that_move_the_cart_are_still_found(presses):
    lines, truth = presses
    rec = read_text_recording("\n".join(lines))
    assert [p.ms for p in rec.pulses] == [-200, 150] and rec.lost_gaps == []


#: A press this long after a pulse's end [s] is driven after the sample that ends it, as a
#: controller answering that sample does (a byte there at the very end would be driven in
#: the same gap: the letters firmware's ``while (Serial.available())``).
AFTER = 1e-6


@pytest.mark.parametrize("pulses", [
    [(1.0, -200), (1.225, -100)],                                    # one clean interval between: on
    [(1.0, 200), (1.225, 100), (1.35, -50), (1.4 + AFTER, -50)],     # on, back, back again
    [(1.0, -100), (1.1 + AFTER, -50), (1.15 + AFTER, -50)],          # back to back: on, on
    [(1.0, -100), (1.1 + AFTER, 50)],                                # back to back: back
    [(1.0, -150), (1.15 + AFTER, -50), (1.2 + AFTER, 50), (1.25 + AFTER, 50)],
])
def test_the_direction_of_pulses_a_balancing_controller_sends_close_together(rig, pulses):
    """Pulses one interval apart or back to back, as a controller balancing the rod sends
    them, on a cart still rolling fast from the last: each one's direction as driven.
    (A pulse that keeps a fast cart going adds little, the back-EMF near its top speed;
    read against the velocity change across the previous pulse's gap taken for braking,
    it looked like a pulse the other way.)"""
    text, truth = synthetic_recording(rig, 3.0, pulses=pulses, rng=np.random.default_rng(0))
    rec = read_text_recording(text)
    assert [(round(p.start, 3), p.ms) for p in rec.pulses] == [(round(s, 3), ms) for s, ms in truth["pulses"]]


def test_a_controller_pulsing_back_to_back_keeps_its_time_unit(rig):
    """More pulse gaps than sample periods (the median step a pulse's): still micros."""
    train = [(1.0 + k * 0.05 + AFTER, 50 if k % 2 else -50) for k in range(60)]  # 1-4 s
    text, truth = synthetic_recording(rig, 4.2, pulses=train, rng=np.random.default_rng(0))
    rec = read_text_recording(text)
    steps = np.diff(rec.t)
    assert np.median(steps) > 0.04  # the premise: most steps are pulses
    assert "time stamps in" not in notes(rec)
    assert np.allclose(rec.t, truth["t"], atol=1e-5) and len(rec.pulses) == len(truth["pulses"])


def test_the_recorders_log_decides_and_a_lost_line_while_rolling_is_not_a_pulse(presses):
    """With a ``sent`` column the pulses are the logged commands: a gap of lost lines just
    after a press, while the cart still rolls (encoder moving), is not taken for one."""
    lines, truth = presses
    head = lines[0] + ",sent"
    body = [line + "," for line in lines[1:]]
    t = np.array([int(line.split(",")[4]) for line in lines[1:]]) * 1e-6
    t -= t[0]
    for start, ms in truth["pulses"]:
        k = int(np.searchsorted(t, start))  # the row before the gap
        body[k - 1] = body[k - 1][:-1] + f",{ms}"
    gap_rows = [int(np.searchsorted(t, truth["pulses"][0][0])) + 3 + j for j in range(2)]
    body = [b for k, b in enumerate(body) if k not in gap_rows]  # two lines lost while rolling
    rec = read_text_recording("\n".join([head] + body))
    assert [p.ms for p in rec.pulses] == [-200, 150]
    assert len(rec.lost_gaps) == 1 and "no command logged" in notes(rec)
    # without the log the same gap looks like a drive (the encoder changes speed across it):
    # one phantom pulse between the two real ones, which the log is there to prevent
    bare = read_text_recording("\n".join([lines[0]] + [b.rsplit(",", 1)[0] for b in body]))
    assert len(bare.pulses) == 3 and [p.ms for p in bare.pulses][::2] == [-200, 150]


def test_a_course_log_with_an_action_column_gives_its_pulses(rig):
    """The course software's log with the Lab action index of each key sent (PC clock,
    x counts only): the pulses are the logged actions, placed at the gaps they make, and
    the twin replays their travel."""
    from pendulum_twin.data.synthetic import course_recording
    from pendulum_twin.identify.replay import replay

    text, truth = course_recording(rig, 10.0, rng=np.random.default_rng(2),
                                   pulses=[(1.0, -200), (4.0, 150), (7.0, -100)])
    rec = read_text_recording(text)
    assert rec.format == "course" and rec.clock == "pc"
    assert [p.ms for p in rec.pulses] == [-200, 150, -100]
    for p, (start, _) in zip(rec.pulses, truth["pulses"]):
        assert abs(p.start - start) < 0.01  # on the log's own (PC) clock, less its start
    res = replay(rig, rec)
    assert max(abs(e) for e in res.travel_errors()) < 0.05
    bad = text.replace("\n", "\n", 1).splitlines()
    k = next(i for i, line in enumerate(bad) if line.endswith(",4") or line.endswith(",7"))
    bad[k] = bad[k][:-1] + "9"
    with pytest.raises(RecordingError, match="action 9; expected a Lab action index 0-8"):
        read_text_recording("\n".join(bad))
