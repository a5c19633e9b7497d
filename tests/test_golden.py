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

#: key -> (rtol, why): runs a deliberate fix changed
CHANGED: dict[str, tuple[float, str]] = {
    # issue "Calibration that works on any rig's recordings", item 6: a base given to the
    # fit keeps every value not freed (the rig's pivot friction, sensors and length were
    # replaced by built-in guesses before): another start, so another optimum
    "fit_swing": (math.inf, "fit --params keeps the values it does not free"),
}


@pytest.mark.slow
def test_public_paths_unchanged_by_the_move():
    before = np.load(HERE / "runs.npz")
    after = runs()
    assert sorted(after) == sorted(before.files)
    for key in before.files:
        if key in CHANGED:
            assert after[key].shape == before[key].shape and np.all(np.isfinite(after[key])), key
        else:
            np.testing.assert_array_equal(after[key], before[key], err_msg=key)
