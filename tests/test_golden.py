"""The layout of issue "One house" moved the code, not the arithmetic.

``tests/golden/runs.npz`` was written by ``tests/golden/runs.py`` on the code before the
move; the same seeded runs through every public path (simulate, simulate_batch, the Lab
class, both environments, the EKF smoother, a fit) must give the same numbers.  Runs whose
arithmetic a fix of this issue changed on purpose are listed in ``CHANGED`` with why.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pytest.importorskip("gymnasium")

from golden.runs import HERE, runs  # noqa: E402

#: key -> (tol, why): runs a deliberate fix changed; their largest difference must stay
#: within tol times the run's largest value (inf: only the shape and finiteness are kept)
CHANGED: dict[str, tuple[float, str]] = {
    # issue "Calibration that works on any rig's recordings", item 6: a base given to the
    # fit keeps every value not freed (the rig's pivot friction, sensors and length were
    # replaced by built-in guesses before): another start, so another optimum
    "fit_swing": (math.inf, "fit --params keeps the values it does not free"),
    # issue 14: sin and cos of theta from physics.trig (vectorisable, within 1 ulp of
    # libm's): the RK4 runs move by rounding; the EKF smoother of a noisy swing by 2e-10
    **{key: (1e-12, "physics.trig's sin and cos") for key in
       ("simulate_rig_rk4_states", "simulate_lab1_rk4_states", "simulate_batch")},
    "ekf_swing": (1e-8, "physics.trig's sin and cos, through the smoother"),
    # issue 22: the "sensors" observation's accelerometer shows the state accel_delay
    # (2 ms) before the sample, as the device reads it (it read the sample instant): its
    # xAccl, zAccl columns move (median 18 and 16 counts, up to 821 and 863 where the cart
    # comes to rest within the 2 ms); the encoder and the flags do not, the reward only by
    # the trig entry's rounding (`python tests/golden/runs.py --compare` prints these)
    "env_RigPulses-v0": (math.inf, "the accelerometer's delay in the sensors observation"),
}


@pytest.mark.slow
def test_public_paths_unchanged_by_the_move():
    before = np.load(HERE / "runs.npz")
    after = runs()
    assert sorted(after) == sorted(before.files)
    for key in before.files:
        if key in CHANGED:
            tol = CHANGED[key][0]
            assert after[key].shape == before[key].shape and np.all(np.isfinite(after[key])), key
            if math.isfinite(tol):
                worst = np.max(np.abs(after[key] - before[key]))
                assert worst <= tol * np.max(np.abs(before[key])), (key, worst)
        else:
            np.testing.assert_array_equal(after[key], before[key], err_msg=key)
