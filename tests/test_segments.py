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
