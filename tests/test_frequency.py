"""The swing frequency replay reports (data.swing: swing_stretch, fit_swing,
swing_frequency; identify.replay: ReplayResult.swing_fits), against the pendulum's closed form.

The rig preset's rod released at rest from 0.5 rad with the cart held by its dry friction
(far from the stops): its small-swing frequency is sqrt(m g l / J_p) / (2 pi); at amplitude
A the period is longer by 2 K(sin^2(A/2)) / pi (K the complete elliptic integral).  The
angle is sampled every 25 ms as the firmware does, with the sensor's noise, then spoilt
with outliers, masked samples and 15-25 Hz vibration of 0.05 rad.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from scipy.special import ellipk

from pendulum_twin import preset, simulate
from pendulum_twin.cli import main as cli_main
from pendulum_twin.data.recording import load_recording
from pendulum_twin.data.synthetic import synthetic_recording
from pendulum_twin.data.swing import (
    MIN_PERIODS,
    SWING_BAND,
    SWING_SETTLE,
    fit_swing,
    swing_fit,
    swing_frequency,
    swing_stretch,
)
from pendulum_twin.identify.replay import replay

RIG = preset("rig")
SAMPLE = 0.025      # s, the firmware's sampling period
NOISE = 0.003       # rad, about the accelerometer's 3 counts at 1 g
VIBRATION = 0.05    # rad


def small_swing_frequency(p) -> float:
    """sqrt(m g l / J_p) / (2 pi) [Hz], J_p = I + m l^2 (the pivot's inertia), from the fields."""
    pend = p.pendulum
    j_p = pend.inertia + pend.mass * pend.length ** 2
    return math.sqrt(pend.mass * p.world.g * pend.length / j_p) / (2 * math.pi)


F0 = small_swing_frequency(RIG)


def amplitude_factor(a: float) -> float:
    """Frequency at amplitude a over the small-swing one: pi / (2 K(sin^2(a/2)))."""
    return math.pi / (2 * ellipk(math.sin(a / 2) ** 2))


def test_closed_form_is_the_params_small_swing_period():
    assert RIG.small_swing_period == pytest.approx(1 / F0, rel=1e-12)


@pytest.fixture(scope="module")
def free_swing():
    """(t, true angle) every 25 ms of the rig's rod released from 0.5 rad."""
    duration = 20.0
    tr = simulate(RIG, [0.0, 0.0, 0.5, 0.0], None, duration=duration, dt=1e-3)
    # the cart never moves: the closed form with the cart held applies
    assert np.ptp(tr.states[:, 0]) < 1e-9
    t = np.arange(0.0, duration, SAMPLE)
    return t, tr.states[np.round(t / 1e-3).astype(int), 2]


def noisy(theta, seed=0):
    return theta + np.random.default_rng(seed).normal(0.0, NOISE, theta.shape)


def with_spikes(theta, seed=1, share=0.03, masked=0.02):
    """``share`` of the samples replaced by +/-0.5 rad outliers, ``masked`` NaN (masked spikes)."""
    rng = np.random.default_rng(seed)
    out = theta.copy()
    k = rng.choice(len(out), int(share * len(out)), replace=False)
    out[k] = rng.choice([-0.5, 0.5], len(k))
    out[rng.choice(len(out), int(masked * len(out)), replace=False)] = np.nan
    return out


def with_vibration(t, theta, hz):
    return theta + VIBRATION * np.sin(2 * np.pi * hz * t + 0.7)


def peaks(t, theta, fit):
    """The true swing's amplitude [rad] over the stretch's first and over its last period."""
    period = 1 / F0
    first = (t >= fit.t0) & (t <= fit.t0 + period)
    last = (t >= fit.t1 - period) & (t <= fit.t1)
    return float(np.max(np.abs(theta[first]))), float(np.max(np.abs(theta[last])))


def check_stretch(fit, t, theta):
    """The stretch is a free swing after the release, in the band, of at least 3 periods."""
    assert fit.t0 >= t[0] + SWING_SETTLE
    assert fit.t1 - fit.t0 >= MIN_PERIODS / F0
    lo, hi = SWING_BAND
    # the fitted envelope's ends and the true swing's amplitude there: within the band, to
    # the rolling amplitude's accuracy (its window is a period; vibration locked to the
    # sampling moves it by ~10 %); the release at 0.5 rad and the rest are left out
    for a in (*fit.amplitude, *peaks(t, theta, fit)):
        assert 0.7 * lo <= a <= 1.2 * hi


def test_clean_free_swing_within_0p2_percent_of_theory(free_swing):
    t, theta = free_swing
    fit = swing_fit(t, noisy(theta))
    assert fit is not None
    check_stretch(fit, t, theta)
    assert abs(fit.small_swing_frequency / F0 - 1) < 0.002
    # the damped sinusoid's own frequency is the swing's at the stretch's amplitudes: between
    # the pendulum's at the largest and at the smallest (elliptic integral)
    largest, smallest = peaks(t, theta, fit)
    slow, fast = F0 * amplitude_factor(largest), F0 * amplitude_factor(smallest)
    assert slow < fit.frequency < fast
    assert swing_frequency(t, noisy(theta), "mean") == fit.frequency


def test_outliers_and_masked_samples_within_0p5_percent(free_swing):
    t, theta = free_swing
    fit = swing_fit(t, with_spikes(noisy(theta)))
    assert fit is not None
    check_stretch(fit, t, theta)
    assert abs(fit.small_swing_frequency / F0 - 1) < 0.005


@pytest.mark.parametrize("hz", [15.0, 19.3, 25.0])
def test_vibration_within_0p5_percent(free_swing, hz):
    t, theta = free_swing
    fit = swing_fit(t, with_vibration(t, noisy(theta), hz))
    assert fit is not None
    check_stretch(fit, t, theta)
    assert abs(fit.small_swing_frequency / F0 - 1) < 0.005


def test_outliers_and_vibration_together_within_0p5_percent(free_swing):
    t, theta = free_swing
    fit = swing_fit(t, with_vibration(t, with_spikes(noisy(theta)), 17.0))
    assert fit is not None
    assert abs(fit.small_swing_frequency / F0 - 1) < 0.005


def test_damped_sinusoid_frequency_is_exact_through_outliers_and_vibration():
    """Where the model is exact (a decaying sinusoid, no pendulum), only noise is left."""
    t = np.arange(0.0, 30.0, SAMPLE)
    f = 0.8123
    theta = 0.45 * np.exp(-t / 9.0) * np.cos(2 * np.pi * f * t + 1.1) + 0.02
    spoilt = with_vibration(t, with_spikes(noisy(theta)), 21.0)
    got = swing_frequency(t, spoilt, "mean")
    assert got == pytest.approx(f, rel=5e-4)


def test_the_stretch_starts_after_the_last_pulse(free_swing):
    t, theta = free_swing
    pulse = types.SimpleNamespace(end=4.0)
    fit = swing_fit(t, noisy(theta), pulses=[pulse])
    assert fit.t0 >= pulse.end + SWING_SETTLE


def test_too_short_or_no_swing_gives_none():
    t = np.arange(0.0, 20.0, SAMPLE)
    rng = np.random.default_rng(2)
    # through the band in 2 periods
    short = 0.5 * np.exp(-t / 1.3) * np.cos(2 * np.pi * t) + rng.normal(0, NOISE, t.shape)
    assert swing_stretch(t, short) is None
    assert swing_frequency(t, short, "mean") is None
    # at rest, noise and vibration only
    rest = with_vibration(t, rng.normal(0, NOISE, t.shape), 20.0)
    assert swing_frequency(t, rest, "mean") is None
    assert swing_frequency(t[:5], short[:5], "mean") is None
    assert swing_frequency(t, np.full(t.shape, np.nan), "mean") is None
    # a flat series over a given stretch: no swing to fit
    assert fit_swing(t, np.zeros_like(t), (2.0, 10.0)) is None


@pytest.fixture(scope="module")
def vibrating_recording(tmp_path_factory):
    """A recording by the twin itself: the rod released by hand from 1.2 rad, 50 counts of
    20 Hz vibration on the tangential axis (0.05 rad at 1 g)."""
    text, _ = synthetic_recording(RIG, 22.0, x0=[0.0, 0.0, 1.2, 0.0], rng=np.random.default_rng(3))
    lines = text.splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        ax, ay, az, enc, us = line.split(",")
        vib = 50 * math.sin(2 * math.pi * 20.0 * int(us) * 1e-6)
        out.append(f"{round(int(ax) + vib)},{ay},{az},{enc},{us}")
    path = tmp_path_factory.mktemp("freq") / "vibrating_swing.csv"
    path.write_text("\n".join(out) + "\n")
    return path


def test_replay_fits_measured_and_predicted_over_one_stretch(vibrating_recording):
    res = replay(RIG, load_recording(vibrating_recording))
    meas, pred = res.swing_fits()
    assert meas.stretch == pred.stretch
    assert meas.t0 >= res.exp.rec.t[res.exp.k0] + SWING_SETTLE  # away from the release
    # the twin replays its own recording: the same frequency, and the closed form's
    m_f, p_f = res.frequencies()
    assert (m_f, p_f) == (meas.small_swing_frequency, pred.small_swing_frequency)
    assert abs(p_f / m_f - 1) < 0.002
    assert abs(m_f / F0 - 1) < 0.005


def test_replay_cli_prints_the_frequencies_and_their_stretch(vibrating_recording, tmp_path, capsys):
    assert cli_main(["replay", "--preset", "rig", str(vibrating_recording), "--out", str(tmp_path / "p.csv")]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "small-swing frequency" in ln)
    err = float(line.rsplit("(", 1)[1].split("%")[0])
    assert abs(err) < 0.2
    assert "both over t =" in out


def test_a_recordings_small_swing_period_is_the_theory_from_the_recording_alone():
    """The fit's starting point measures a recording's period with the one estimate
    (identify.swing_start.small_swing_period -> data.swing.swing_frequency "small-swing"): on a
    synthetic free swing (the rig's rod released from 0.5 rad, the cart held by its dry
    friction) it is Params.small_swing_period, the amplitude's elliptic lengthening taken
    out; it takes no parameters, and the equivalent length the starting point derives
    from it is the same whatever sensor calibration and pendulum the base holds."""
    import inspect

    from pendulum_twin.data.recording import read_text_recording
    from pendulum_twin.identify.free import EQ_LENGTH
    from pendulum_twin.identify.guess import starting_point
    from pendulum_twin.identify.swing_start import small_swing_period

    text, _ = synthetic_recording(RIG, 25.0, x0=[0.0, 0.0, 0.5, 0.0], rng=np.random.default_rng(5))
    rec = read_text_recording(text, "free_swing.csv")
    period = small_swing_period(rec)
    assert period == pytest.approx(RIG.small_swing_period, rel=0.005)
    # the swing's own period at its amplitude is longer, by more than the tolerance above
    theta = np.arctan2(rec.ax.astype(float), rec.az.astype(float))
    at_amplitude = 1.0 / swing_frequency(rec.t, theta, "mean", pulses=rec.pulses)
    assert at_amplitude > period * 1.002
    # from the recording alone: no parameter goes in ...
    assert list(inspect.signature(small_swing_period).parameters) == ["rec"]
    # ... and the starting point's equivalent length does not follow the base's calibration
    other = RIG.replace({"sensors.accel_x_offset": RIG.sensors.accel_x_offset + 40.0,
                         "sensors.accel_z_offset": RIG.sensors.accel_z_offset - 30.0,
                         "sensors.accel_x_gain_ratio": 1.05 * RIG.sensors.accel_x_gain_ratio,
                         "pendulum.length": 1.3 * RIG.pendulum.length})
    free = (EQ_LENGTH, "pendulum.dry")
    lengths = [starting_point([rec], base, free).params.equivalent_length for base in (RIG, other)]
    assert lengths[0] == lengths[1]
    assert lengths[0] == pytest.approx(RIG.world.g * (period / (2 * math.pi)) ** 2, rel=1e-9)
    assert lengths[0] == pytest.approx(RIG.equivalent_length, rel=0.01)


def test_swing_frequency_names_the_measure_it_does_not_know():
    from pendulum_twin.errors import ParameterError
    t = np.arange(0.0, 10.0, SAMPLE)
    with pytest.raises(ParameterError, match=r"measure 'zero': expected one of 'crossings', 'small-swing', 'mean'"):
        swing_frequency(t, np.sin(t), "zero")
