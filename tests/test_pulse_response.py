"""The pulse response on the shared rig's recordings (issue 24, item 3; docs/calibration.md,
"The pulse response held out"): what the recordings show that the model leaves out.

A drive fitted on one session's 100 and 200 ms presses over-predicts that session's 50 ms
press, and the six-press file (another session) travels further than it predicts on every
press.  If a model change explains either (a dead time before the torque, a session's
friction), these fail: then the page's comparison is out of date.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pendulum_twin.data.recording import load_recording
from pendulum_twin.identify import fit as F
from pendulum_twin.identify.free import DRIVE_FREE
from pendulum_twin.identify.guess import guess_params
from pendulum_twin.identify.replay import replay
from pendulum_twin.physics.param_files import preset

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"


@pytest.mark.slow
def test_a_drive_fitted_on_longer_presses_over_predicts_the_short_one_and_misses_the_other_session():
    train = [load_recording(FIX / n) for n in ("pulse_L200_17.7cm.csv", "pulse_R100_7.1cm.csv")]
    res = F.fit(train, free=DRIVE_FREE, base=guess_params(train, preset("rig"), DRIVE_FREE), progress=False)
    assert res.success, res.message
    for rec in train:  # what it was fitted on, it follows
        (err,) = replay(res.params, rec).travel_errors()
        assert abs(err) < 0.05, (rec.name, err)
    (short,) = replay(res.params, FIX / "pulse_L50_2.3cm.csv").travel_errors()
    assert short > 0.05, short  # the 50 ms press travels less than the longer ones say
    six = replay(res.params, FIX / "pulses_L200_R150_L150_R100_L100_R50.csv").travel_errors()
    assert len(six) == 6 and max(six) < 0.0 and min(six) < -0.15, six  # every press further than predicted
