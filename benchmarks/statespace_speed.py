"""python-control on the twin: 10 s of an LQR balancing the rig, through
``control.input_output_response``, on each form of ``nonlinear_system`` (issue 28).

``python benchmarks/statespace_speed.py``: wall times (the best of ``--repeat``) and their
ratios to the baseline run in the same process: the old continuous system (the engine's
non-smooth dry friction as a vector field, issue 28's 1.9 s for 1 s of motion) for 1 s.
Prints the load average before and after.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import control as ct
import numpy as np

from pendulum_twin import preset
from pendulum_twin.control.statespace import nonlinear_system, to_statespace
from pendulum_twin.physics import dynamics

EQ = np.array([0.0, 0.0, math.pi, 0.0, 0.0])
X0 = [0.0, 0.0, math.pi - 0.1, 0.0, 0.0]


def closed_loop(plant, K5):
    lqr = ct.nlsys(None, lambda t, x, u, params: np.array([-K5 @ (np.asarray(u) - EQ)]),
                   inputs=plant.output_labels, outputs=["voltage"], dt=plant.dt, name="lqr")
    return ct.interconnect([plant, lqr], inplist=[], outlist=plant.output_labels)


def old_system(p):
    """The form issue 28 measured: dynamics.derivatives (contact modes, sign of the
    velocity) as a continuous vector field."""
    return ct.nlsys(lambda t, x, u, params: dynamics.derivatives(np.asarray(x, float), float(u[0]), p),
                    None, states=5, inputs=["voltage"], outputs=["x", "x_dot", "theta", "theta_dot", "current"],
                    name="old")


def timed(loop, T, repeat, **kw):
    best, res = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = ct.input_output_response(loop, T, 0, X0, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--preset", default="rig")
    args = ap.parse_args(argv)
    p = preset(args.preset)
    K, _, _ = ct.lqr(to_statespace(p), np.diag([10, 0, 10, 0]), 0.1)
    K5 = np.append(K[0], 0.0)
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} cores; "
          f"python-control {ct.__version__}; preset {args.preset}")

    rows = []
    base_t, _ = timed(closed_loop(old_system(p), K5), np.linspace(0, 1, 101), 1)
    rows.append(("old continuous (exact law), 1 s, RK45", base_t, None))
    for dt in (0.025, 0.01, 0.001):
        plant = nonlinear_system(p, "exact", dt=dt, outputs="states")
        T = np.arange(0, 10 + dt / 2, dt)
        t, r = timed(closed_loop(plant, K5), T, args.repeat)
        rows.append((f"exact, dt {dt * 1e3:g} ms, 10 s ({len(T)} periods)", t, r))
    for method in ("LSODA", "RK45"):
        plant = nonlinear_system(p, "smooth", outputs="states")
        t, r = timed(closed_loop(plant, K5), np.arange(0, 10.005, 0.01), 1, solve_ivp_method=method)
        rows.append((f"smooth, {method}, 10 s", t, r))

    print(f"{'system':44s} {'wall [s]':>9s} {'/ baseline':>10s}  max |theta - pi| [rad]; at 10 s: x [m], theta - pi [rad]")
    for name, t, r in rows:
        tail = "" if r is None else f"  {np.abs(r.outputs[2] - math.pi).max():.3f}, {r.outputs[0, -1]:+.3f}, {r.outputs[2, -1] - math.pi:+.4f}"
        print(f"{name:44s} {t:9.3f} {t / base_t:10.3f}{tail}")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
