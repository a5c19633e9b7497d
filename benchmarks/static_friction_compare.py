"""Does the shared rig ask for static friction above the kinetic one?  (Issue "Calibration
that works on any rig's recordings", item 11: a model term is kept only if it improves
held-out scores.)

    python benchmarks/static_friction_compare.py [DATA_DIR]

Fits shared/data/rig without the six-press file, with the default free set and with
``cart.static_ratio`` freed too, and replays the six-press file held out (plain and with
``--adapt 2``).  Prints the cost, the fitted ratio and the held-out scores side by side.
"""

from __future__ import annotations

import glob
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin.identify import fit as F  # noqa: E402
from pendulum_twin.identify.free import DEFAULT_FREE  # noqa: E402
from pendulum_twin.identify.replay import replay  # noqa: E402


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    data = Path(argv[0]) if argv else ROOT.parent / "shared" / "data" / "rig"
    six = data / "pulses_L200_R150_L150_R100_L100_R50.csv"
    files = [f for f in sorted(glob.glob(str(data / "*.csv"))) if Path(f) != six and "manifest" not in f]
    for extra in ((), ("cart.static_ratio",)):
        res = F.fit_paths(files, free=DEFAULT_FREE + extra, progress=False, log=lambda *a, **k: None)
        plain, adapted = replay(res.params, six), replay(res.params, six, adapt=2)
        print(f"{'+'.join(extra) or 'Coulomb (default)':20s} cost {res.cost:.4g}  static_ratio "
              f"{res.params.cart.static_ratio:.3f}  six-press held out: angle {plain.angle_rms:.4f} rad, travel rms "
              f"{100 * plain.travel_rms:.1f} %  | adapt 2: angle {adapted.angle_rms:.4f} rad, travel rms "
              f"{100 * adapted.travel_rms:.1f} %", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
