"""Whether this scipy's 1-D ``ndimage.median_filter`` is sound: against the twin's
``data.segments.rolling_median`` (a window-by-window median, tests/test_segments.py) on
300 random series of a swing's 800 samples, window 40.  scipy 1.15.0-1.15.2 disagree at
random (scipy issues 22333, 22250), which is why the twin does not use it.
``python benchmarks/check_median_filter.py`` (in the minimum-versions environment too)."""

from __future__ import annotations

import numpy as np
import scipy
from scipy.ndimage import median_filter

from pendulum_twin.data.segments import rolling_median


def main() -> None:
    rng = np.random.default_rng(0)
    bad = sum(not np.array_equal(median_filter(x, size=40, mode="nearest"), rolling_median(x, 40))
              for x in (np.abs(rng.normal(size=800)) for _ in range(300)))
    print(f"scipy {scipy.__version__}: median_filter differs from the window median in {bad} of 300 series")


if __name__ == "__main__":
    main()
