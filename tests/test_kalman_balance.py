"""The batch smoother (``estimate.kalman.process_data``) on balancing recordings, against
the truth, and on the real hanging and swinging recordings, against the reading (issue 23,
item 6: on a balancing recording it read more than 0.5 rad off upright).

A balancing recording is the pulse controller balancing a virtual rig in process
(:func:`~pendulum_twin.rig.closed_loop.run_in_process`); the presses it made, written to
the same board offline (:func:`~pendulum_twin.data.synthetic.synthetic_recording`), give
the recording and the rig's true state at each sample.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.control.base import Actuation
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.data.recording import load_recording, read_text_recording
from pendulum_twin.data.synthetic import synthetic_recording
from pendulum_twin.device.rig import RigModel
from pendulum_twin.estimate.kalman import SIGMA_THETA, process_data
from pendulum_twin.physics import sensors
from pendulum_twin.physics.conventions import wrap_angle
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process
from pendulum_twin.sim.metrics import UPRIGHT_BAND, upright_stats

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"
RIG = preset("rig")
#: A quarter of the rig's pivot friction: the rig's own holds the rod up with no pulse at
#: all (within 0.2 degrees, issue 23), this one does not, so the loop balances throughout.
LOOSE = RIG.replace({"pendulum.dry": RIG.pendulum.dry / 4})
#: The loop answers a sample after taking it; a press written offline at that very tick,
#: the end of the pulse before, would be driven in the same gap (the letters firmware's
#: ``while (Serial.available())``): 1 us later it is driven as the loop's was.
AFTER = 1e-6
#: How far [rad] the smoothed angle may be from the truth anywhere: three standard
#: deviations of one reading as the filter takes it (SIGMA_THETA, the real rig's
#: vibration and sample-time jitter; the synthetic sensor's own noise, 3 counts, is about
#: 0.003 rad).  With every reading and the model, the smoother must do no worse than one
#: reading at 3 sigma; before the fix it ended up to 3 rad off, as if hanging.
BOUND = 3 * SIGMA_THETA


def balancing_recording(mode: str, x0, duration: float, seed: int):
    """(Recording, truth, served pulses) of the pulse controller's run on LOOSE."""
    ctrl = PulseSwingUp(LOOSE, Actuation("letters"), mode=mode)
    run = run_in_process(ctrl, RigModel(LOOSE, firmware="letters", seed=seed, state=np.r_[x0, 0.0]), LOOSE,
                         duration)
    text, truth = synthetic_recording(LOOSE, duration, x0=x0, pulses=[(s + AFTER, ms) for s, ms in run.driven],
                                      rng=np.random.default_rng(seed))
    n = min(len(run.t), len(truth["t"]))
    assert n > 0.9 * len(run.t) and np.array_equal(truth["states"][:n], run.states[:n])  # the loop's run
    return read_text_recording(text, "balancing.csv"), truth


@pytest.mark.parametrize("mode, x0, seed", [
    ("balance", [0.0, 0.0, math.pi + 0.05, 0.0], 3),  # held up from the start
    ("swingup-balance", [0.0, 0.0, 0.0, 0.0], 5),     # swung up from rest, then held
])
def test_the_smoothed_angle_stays_with_the_truth_on_a_balancing_recording(mode, x0, seed):
    rec, truth = balancing_recording(mode, x0, 12.0, seed)
    theta = truth["states"][:, 2]
    # the premise: a rod balanced by pulses, whose raw reading is far off at the pulses
    up = upright_stats(truth["t"], theta)
    assert up["hold"] > 8.0 and up["hold_from"] + up["hold"] >= truth["t"][-1] - 0.05
    assert len(truth["pulses"]) > 3 * up["hold"]
    raw = sensors.angle_from_counts(rec.ax, rec.az, LOOSE)
    assert np.nanmax(np.abs(wrap_angle(raw - theta))) > 3 * BOUND

    est = process_data(rec, LOOSE)
    err = np.abs(wrap_angle(est.theta - theta))
    assert err.max() < BOUND, (rec.t[np.argmax(err)], err.max())
    assert np.mean(err < 2 * est.sd[:, 2]) > 0.9  # its uncertainty says so
    held = np.abs(wrap_angle(theta - math.pi)) < UPRIGHT_BAND
    assert np.abs(wrap_angle(est.filtered[held, 2] - theta[held])).max() < 2 * BOUND  # the causal pass, too


@pytest.mark.parametrize("name", ["swing_90deg_b", "swing_180deg_b", "pulses_L200_R150_L150_R100_L100_R50",
                                  "pulse_L200_17.7cm", "pulse_R100_7.1cm", "pulse_L50_2.3cm"])
def test_on_the_real_recordings_the_smoothed_angle_stays_with_the_reading_away_from_pulses(name):
    """Hanging and swinging on the real rig, which has no truth: from 50 ms before each
    pulse to 300 ms after its end (the cart braking, the strap ringing) the reading is not
    the angle; elsewhere it is, within its noise (SIGMA_THETA) and the rod's own
    tangential acceleration at the sensor, |d| theta_ddot / g (at most 0.016 m x 30
    rad/s^2 / g, 0.05 rad, in a swing from upright).  Its rms distance from the smoothed
    angle there stays within that 0.05 rad (the sliding cart taken from the reading alone
    put it at 0.1 on the six presses)."""
    rec = load_recording(FIX / f"{name}.csv")
    est = process_data(rec, RIG)
    raw = sensors.angle_from_counts(rec.ax, rec.az, RIG) - est.zero
    away = np.isfinite(raw)
    for p in rec.pulses:
        away &= ~((rec.t > p.start - 0.05) & (rec.t < p.end + 0.3))
    assert away.sum() > 200
    err = wrap_angle(est.theta - raw)[away]
    assert np.sqrt(np.mean(err ** 2)) < 0.05
