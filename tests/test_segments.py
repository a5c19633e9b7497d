"""Recordings cut into experiments (issue "Calibration that works on any rig's recordings",
item 2): rest, handled (lifts, holds), free swings from their releases, pulse clusters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pendulum_twin import preset
from pendulum_twin.data.experiment import predict, prepare_all
from pendulum_twin.data.recording import load_recording, read_text_recording
from pendulum_twin.data import segments
from pendulum_twin.data.segments import rolling_median, savgol_derivatives, segment, summary
from pendulum_twin.data.synthetic import handled_recording, synthetic_recording

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"
PLAN = [("rest", 2.0), ("lift", 1.5, 1.2), ("hold", 1.0), ("swing", 14.0),
        ("lift", 2.0, -0.9), ("hold", 1.5), ("swing", 14.0),
        ("lift", 1.0, 0.6), ("hold", 0.8), ("swing", 10.0)]


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


@pytest.fixture(scope="module")
def releases(rig):
    text, truth = handled_recording(rig, PLAN, rng=np.random.default_rng(4))
    return read_text_recording(text), truth


def test_every_release_starts_a_swing_and_no_hand_is_simulated(rig, releases):
    rec, truth = releases
    segs = segment(rec, rig)
    swings = [s for s in segs if s.kind == "swing"]
    assert len(swings) == 3, summary(rec, segs)
    for s, (t_release, angle) in zip(swings, truth["releases"]):
        assert s.start == "hold"
        assert abs(rec.t[s.i0] - t_release) < 0.06  # the last held sample before the release
    # no sample of a lift or a hold is in a swing
    in_swing = np.zeros(len(rec), bool)
    for s in swings:
        in_swing[s.i0 + 1:s.i1] = True
    for kind, a, b in truth["steps"]:
        if kind in ("lift", "hold"):
            inside = (rec.t > a + 0.05) & (rec.t < b - 0.05)
            assert not in_swing[inside].any(), (kind, a, b)
    covered = sum(s.i1 - s.i0 for s in segs)
    assert covered == len(rec) and [s.i0 for s in segs] == sorted(s.i0 for s in segs)


def test_the_twin_predicts_each_release_from_its_own_start(rig, releases):
    """With the true parameters, each experiment's prediction from its estimated start
    (no fit at all) stays within a tenth of a radian of the readings, and >= 60 % of the
    file is simulated."""
    rec, truth = releases
    exps = prepare_all(rec, rig)
    assert len(exps) == 3
    simulated = sum(e.k1 - e.k0 for e in exps)
    assert simulated >= 0.6 * len(rec)
    for e in exps:
        s0, zero = e.initial_state(e.local_init)
        th, _, _ = predict(e, [rig], s0[None])
        rms = np.sqrt(np.nanmean((th[0] - zero - e.theta_meas) ** 2))
        assert rms < 0.12, (e.name, rms)


def test_a_noisy_first_sample_is_not_a_release(rig):
    text, _ = synthetic_recording(rig, 5.0, pulses=[(1.5, -150)], rng=np.random.default_rng(5))
    lines = text.splitlines()
    f = lines[1].split(",")
    f[0] = str(int(f[0]) + 55)  # 0.054 rad off for one sample at rest
    lines[1] = ",".join(f)
    rec = read_text_recording("\n".join(lines))
    segs = segment(rec, rig)
    kinds = [s.kind for s in segs]
    assert kinds[0] == "rest" and "pulses" in kinds and "swing" not in kinds[:kinds.index("pulses")]
    pulses = segs[kinds.index("pulses")]
    assert rec.t[pulses.i0] < rec.pulses[0].start < rec.t[pulses.i1 - 1]


def test_a_spike_in_a_hold_does_not_release_it(rig):
    plan = [("rest", 1.0), ("lift", 1.0, 0.8), ("hold", 2.0), ("swing", 6.0)]
    text, truth = handled_recording(rig, plan, rng=np.random.default_rng(6))
    lines = text.splitlines()
    k = 1 + int(np.searchsorted(truth["t"], 3.0))  # inside the hold
    f = lines[k].split(",")
    f[0] = str(int(f[0]) - 400)
    lines[k] = ",".join(f)
    rec = read_text_recording("\n".join(lines))
    swings = [s for s in segment(rec, rig) if s.kind == "swing"]
    assert len(swings) == 1 and abs(rec.t[swings[0].i0] - truth["releases"][0][0]) < 0.06


def test_real_recordings_are_cut_as_recorded(rig):
    swing = load_recording(FIX / "swing_90deg_b.csv")
    segs = segment(swing, rig)
    assert [s.kind for s in segs if s.kind in ("swing", "pulses")] == ["swing"]
    s = next(s for s in segs if s.kind == "swing")
    assert s.start == "hold" and (s.i1 - s.i0) > 0.85 * len(swing)
    pulses = load_recording(FIX / "pulses_L200_R150_L150_R100_L100_R50.csv")
    segs = segment(pulses, rig)
    cluster = [s for s in segs if s.kind == "pulses"]
    assert len(cluster) == 1
    assert all(pulses.t[cluster[0].i0] < p.start < pulses.t[cluster[0].i1 - 1] for p in pulses.pulses)


def test_a_course_format_swing_is_read_and_simulated_from_the_x_axis(rig):
    """The course software's log (PC time in ms, raw x counts, x_pivot) of a free swing
    below 90 degrees: the repeated polls are dropped (25 ms samples again), the angle comes
    from the x axis, and the whole swing is one simulated experiment."""
    from pendulum_twin.data.synthetic import course_recording

    text, truth = course_recording(rig, 12.0, x0=[0, 0, 1.0, 0], rng=np.random.default_rng(1))
    rec = read_text_recording(text)
    assert rec.format == "course" and not rec.has_z and rec.clock == "pc"
    assert np.median(np.diff(rec.t)) == pytest.approx(0.025, abs=1e-3)
    exps = prepare_all(rec, rig)
    assert len(exps) == 1 and exps[0].k1 - exps[0].k0 > 0.9 * len(rec)
    # the twin's x-axis reading from the estimated start follows the log (the PC's poll
    # jitter, up to 8.5 ms, is most of what is left)
    from pendulum_twin.identify.stages import estimate_initial_state

    e = exps[0]
    local, _ = estimate_initial_state(e, rig)
    s0, zero = e.initial_state(local)
    th, _, _ = predict(e, [rig], s0[None])
    assert np.sqrt(np.nanmean((th[0] - zero - e.theta_meas) ** 2)) < 0.04


@pytest.mark.parametrize("width", [1, 2, 3, 4, 5, 8, 39, 40, 41])
def test_rolling_median_is_the_window_median_with_nearest_ends(width):
    """Against a window-by-window sort (independent of scipy, whose 1-D median_filter is
    wrong at random in 1.15.0-1.15.2), and against median_filter where it is sound."""
    rng = np.random.default_rng(width)
    x = np.round(rng.normal(size=257), 2)  # ties too
    left = width // 2
    padded = np.concatenate([np.full(left, x[0]), x, np.full(width - 1 - left, x[-1])])
    expected = np.array([np.sort(padded[i:i + width])[left] for i in range(x.size)])
    np.testing.assert_array_equal(rolling_median(x, width), expected)
    import scipy
    from scipy.ndimage import median_filter
    if tuple(int(v) for v in scipy.__version__.split(".")[:2]) >= (1, 16):
        np.testing.assert_array_equal(rolling_median(x, width), median_filter(x, size=width, mode="nearest"))


def test_rolling_median_in_blocks_equals_one_block(monkeypatch):
    x = np.random.default_rng(3).normal(size=1000)
    whole = rolling_median(x, 7)
    monkeypatch.setattr(segments, "_MEDIAN_BLOCK", 64)
    np.testing.assert_array_equal(rolling_median(x, 7), whole)


@pytest.mark.parametrize("window", [5, 7, 9])
def test_savgol_derivatives_are_scipys_savgol_filter(window):
    from scipy.signal import savgol_filter
    rng = np.random.default_rng(window)
    t = np.arange(60) * 0.025
    y = np.sin(3.0 * t) + 0.01 * rng.normal(size=t.size)
    d1, d2 = savgol_derivatives(y, window, 3, 0.025)
    for d, got in ((1, d1), (2, d2)):
        want = savgol_filter(y, window, 3, deriv=d, delta=0.025, mode="interp")
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))
    # and a cubic is differentiated exactly, edges included
    cubic = 1.0 + 2.0 * t - 0.5 * t ** 2 + 0.3 * t ** 3
    d1, d2 = savgol_derivatives(cubic, window, 3, 0.025)
    np.testing.assert_allclose(d1, 2.0 - t + 0.9 * t ** 2, atol=1e-9)
    np.testing.assert_allclose(d2, -1.0 + 1.8 * t, atol=1e-8)


# -- issue "Calibration that starts anywhere", item 2: holds anywhere, blocked pulses ----

def _stretched(params, factor):
    """``params`` with a pendulum ``factor`` times as long (the same rod, scaled)."""
    return params.replace({"pendulum.length": params.pendulum.length * factor,
                           "pendulum.inertia": params.pendulum.inertia * factor ** 2})


@pytest.mark.parametrize("where, hold, angle, factor", [
    ("start", 0.3, 1.2, 1.0), ("start", 0.6, -0.8, 1.0), ("mid", 0.3, 0.4, 1.0), ("mid", 0.6, 1.2, 1.0),
    ("start", 0.6, 1.2, 0.5), ("mid", 0.6, -0.8, 2.0)])
def test_a_hold_anywhere_is_released_from_its_own_state(rig, where, hold, angle, factor):
    """A hold of 0.3 s or more, at the file's first sample or after a lift, is a hold: the
    swing after it starts from it, its release dated within one sample period of the true
    one (for a pendulum half or twice as long as the preset's too: the fall's own shape
    dates it), the simulation's start in the state of that release, and the twin (true
    parameters, no fit) follows the swing from there."""
    from pendulum_twin.device.clock import SAMPLE_PERIOD

    true = _stretched(rig, factor)
    lead = [("hold", hold, angle)] if where == "start" else [("rest", 2.0), ("lift", 1.0, angle), ("hold", hold)]
    text, truth = handled_recording(true, lead + [("swing", 8.0)], rng=np.random.default_rng(7))
    rec = read_text_recording(text)
    t_release = truth["releases"][0][0]
    segs = segment(rec, rig)
    swings = [s for s in segs if s.kind == "swing"]
    assert len(swings) == 1 and swings[0].start == "hold", summary(rec, segs)
    s = swings[0]
    assert abs(s.release - t_release) < SAMPLE_PERIOD, summary(rec, segs)
    assert rec.t[s.i0] <= s.release < rec.t[s.i0 + 1]
    assert abs(s.held - angle) < 0.02
    # the experiment starts at the first sample after the release, in the state of the
    # twin released there (within what half a sample period of the release's date moves:
    # the fall's drop and rate)
    from pendulum_twin.physics.layout import S_TH, S_THD
    from pendulum_twin.sim.rollout import simulate

    exp = prepare_all(rec, true)[0]
    local = dict(zip(exp.local_names, exp.local_init))
    k0 = exp.k0
    assert k0 == s.i0 + 1
    tau = rec.t[k0] - t_release
    state = simulate(true, [0.0, 0.0, angle, 0.0], None, duration=tau, dt=tau / 50).states[-1]
    w2 = true.pendulum.mass * true.world.g * true.pendulum.length / true.J_p
    gravity = w2 * abs(np.sin(angle))  # the rod's angular acceleration at the release [rad/s^2]
    assert abs(local["theta0"] - state[S_TH]) < 0.005 + gravity * SAMPLE_PERIOD ** 2 / 4
    assert abs(local["theta_dot0"] - state[S_THD]) < gravity * SAMPLE_PERIOD / 2
    s0, zero = exp.initial_state(exp.local_init)
    th, _, _ = predict(exp, [true], s0[None])
    assert np.sqrt(np.nanmean((th[0] - zero - exp.theta_meas) ** 2)) < 0.03


def test_a_file_that_never_rests_at_hanging_swings_about_it(rig):
    """Without a rest near hanging (a hold, a release, the file cut before the rod rests),
    the hold is not taken for the rest angle: the hanging angle is the swing's centre."""
    text, truth = handled_recording(rig, [("hold", 0.6, 1.2), ("swing", 6.0)], rng=np.random.default_rng(8))
    rec = read_text_recording(text)
    assert abs(segments.signals(rec, rig).rest_angle) < 0.03
    kinds = [s.kind for s in segment(rec, rig)]
    assert kinds == ["handled", "swing"], kinds


@pytest.fixture(scope="module")
def at_the_stop(rig):
    """A cart at the track's end stop: two presses into the stop (the cart cannot move),
    then presses that move it away and back (not as far as the stop)."""
    from pendulum_twin.data.synthetic import synthetic_recording

    presses = [(1.013, 100), (2.507, 200), (4.011, -150), (6.009, 50), (7.517, -100)]
    text, truth = synthetic_recording(rig, 10.0, pulses=presses, x0=[rig.track.half_length, 0, 0, 0],
                                      rng=np.random.default_rng(3))
    return read_text_recording(text), truth


def test_pulses_that_do_not_move_the_cart_are_found_and_not_simulated_as_travel(rig, at_the_stop):
    rec, truth = at_the_stop
    served = truth["pulses"]
    assert len(served) == 5
    assert [round(p.start, 2) for p in rec.blocked_pulses] == [round(s, 2) for s, _ in served[:2]]
    assert [p.ms for p in rec.pulses] == [ms for _, ms in served[2:]]
    assert any("did not move the cart" in str(n) for n in rec.report)
    assert "did not move the cart" in rec.summary()
    described = [s.describe(rec) for s in segment(rec, rig) if s.blocked(rec)]
    assert len(described) == 1 and "2 pulse(s) that did not move the cart" in described[0]
    # a twin without the stop (it does not know where the rig's stops are) keeps the cart
    # still through them: they are not driven
    from pendulum_twin.identify.replay import replay

    res = replay(rig.replace({"track.half_length": 5.0}), rec)
    for p in rec.blocked_pulses:
        inside = np.isfinite(res.encoder_pred) & (rec.t > p.start - 0.3) & (rec.t < p.end + 1.0)
        if inside.any():
            assert np.ptp(res.encoder_pred[inside]) < 1.0
    assert len(res.travel) == 3


def test_a_course_log_without_an_action_column_gets_its_pulses_from_the_encoder(rig):
    """The course software's log of key presses, without the action column: the pulses
    are the gaps across which the cart's velocity changes, their lengths and directions
    the keys', their spacing the presses' (the PC's poll moves each by a few ms), and the
    file is simulated as a pulse recording."""
    from pendulum_twin.data.synthetic import course_recording

    presses = [(1.0, -100), (3.0, 100), (5.0, -150), (7.0, 150), (9.0, -50), (11.0, 50)]
    text, truth = course_recording(rig, 13.0, rng=np.random.default_rng(2), pulses=presses, action=False)
    assert text.splitlines()[0] == "time,theta,x_pivot"
    rec = read_text_recording(text)
    assert rec.format == "course" and rec.sent is None
    served = truth["pulses"]
    assert [p.ms for p in rec.pulses] == [ms for _, ms in served]
    spacing = np.diff([p.start for p in rec.pulses]) - np.diff([s for s, _ in served])
    assert np.max(np.abs(spacing)) < 0.015
    exps = prepare_all(rec, rig)
    assert sum(e.k1 - e.k0 for e in exps) > 0.85 * len(rec)


def test_the_printed_rms_is_the_rms_of_pred_csv(rig, tmp_path, capsys):
    """A course-format swing beyond 80 degrees (where the x axis alone is not compared):
    the rms and the sample count ``replay`` prints are those of pred.csv's columns."""
    import re

    import pandas as pd

    from pendulum_twin.cli import main
    from pendulum_twin.data.synthetic import course_recording

    text, _ = course_recording(rig, 10.0, x0=[0, 0, 1.9, 0], rng=np.random.default_rng(1))
    f = tmp_path / "course.csv"
    f.write_text(text)
    assert main(["replay", "--preset", "rig", str(f), "--out", str(tmp_path / "pred.csv")]) == 0
    m = re.search(r"angle rms ([0-9.]+) rad over (\d+) samples", capsys.readouterr().out)
    d = pd.read_csv(tmp_path / "pred.csv", comment="#")
    both = d.theta_pred.notna() & d.theta_meas.notna()
    err = np.angle(np.exp(1j * (d.theta_pred[both] - d.theta_meas[both])))
    assert int(m.group(2)) == int(both.sum())
    assert float(m.group(1)) == pytest.approx(np.sqrt(np.mean(err ** 2)), abs=6e-5)


@pytest.mark.parametrize("factor, dry, cut_with", [(2.0, 0.0, "rig"), (0.5, 3.0, "true"), (1.0, 3.0, "rig"),
                                                   (0.5, 1.0, "lab1")])
def test_releases_of_rigs_unlike_the_preset_are_free_swings(rig, factor, dry, cut_with):
    """A pendulum half or twice as long as the preset's, with up to three times its pivot's
    dry friction (relative to m g l), cut with another rig's parameters: each release is a
    swing from its hold, dated within a sample period, free through its decay (the energy
    test's window is the recording's own swing period; a dry-friction stop is not a catch)."""
    from pendulum_twin.device.clock import SAMPLE_PERIOD

    true = _stretched(rig, factor).replace({"pendulum.dry": rig.pendulum.dry * dry * factor})
    params = {"rig": rig, "true": true, "lab1": preset("lab1")}[cut_with]
    plan = [("rest", 1.0), ("lift", 1.0, -1.0), ("hold", 0.6), ("swing", 6.0), ("lift", 1.0, 0.4), ("hold", 0.4),
            ("swing", 6.0)]
    text, truth = handled_recording(true, plan, rng=np.random.default_rng(3))
    rec = read_text_recording(text)
    segs = segment(rec, params)
    swings = [s for s in segs if s.kind == "swing"]
    assert len(swings) == 2, summary(rec, segs)
    for s, (t_release, _), (_, a, b) in zip(swings, truth["releases"], [st for st in truth["steps"] if st[0] == "swing"]):
        assert s.start == "hold" and abs(s.release - t_release) < SAMPLE_PERIOD, summary(rec, segs)
        assert rec.t[s.i1 - 1] - rec.t[s.i0] > 0.8 * (b - a), summary(rec, segs)


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_the_segmenters_swing_frequency_is_the_recordings(rig, factor):
    """The w0^2 the segmenter works with is the recording's own, whatever the parameters
    handed to it: within 2 % of the true pendulum's small-swing value."""
    true = _stretched(rig, factor)
    text, _ = handled_recording(true, [("rest", 1.0), ("lift", 1.0, 1.2), ("hold", 0.6), ("swing", 10.0)],
                                rng=np.random.default_rng(5))
    rec = read_text_recording(text)
    w2 = true.pendulum.mass * true.world.g * true.pendulum.length / true.J_p
    for params in (rig, preset("lab1")):
        assert segments.signals(rec, params).w2 == pytest.approx(w2, rel=0.02)
