"""Seeded runs through every public path of the twin, for the refactoring check.

``python tests/golden/runs.py`` writes ``tests/golden/runs.npz`` (``--compare`` prints how far
today's runs are from it instead) (done once, before the
layout of issue "One house" moved any code); ``tests/test_golden.py`` runs the same
function after the move and compares.  Only public entry points are used, so the runs
survive a move of the modules behind them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURES = HERE.parent / "fixtures" / "rig"


def runs() -> dict[str, np.ndarray]:
    import pendulum_twin as pt

    out: dict[str, np.ndarray] = {}
    rig, lab1 = pt.preset("rig"), pt.preset("lab1")
    keys = pt.parse_keys("0.1:a,0.6:l,1.1:;,1.5:s")
    for name, p in (("rig", rig), ("lab1", lab1)):
        for method in ("rk4", "euler"):
            tr = pt.simulate(p, [0.0, 0.0, 0.4, 0.0, 0.0], keys, duration=2.5, dt=1e-3, method=method)
            out[f"simulate_{name}_{method}_states"] = tr.states
    # a run into the end stop (the impact, held on the stop)
    wall = lab1.replace({"track.half_length": 0.05})
    tr = pt.simulate(wall, [0.0, 0.0, 0.2, 0.0, 0.0], pt.parse_keys("0.05:;,0.3:;"), duration=1.0, dt=1e-3)
    out["simulate_wall_states"] = tr.states
    # a batch of rigs with different parameters
    rng = np.random.default_rng(7)
    plist = [rig.replace({"pendulum.length": float(rig.pendulum.length * f)}) for f in rng.uniform(0.9, 1.1, 16)]
    u = rng.choice([0.0, 12.0, -12.0], size=(16, 200))
    out["simulate_batch"] = pt.simulate_batch(plist, [0.0, 0.0, 0.3, 0.0, 0.0], u, dt=1e-3, substeps=5)
    # the Lab-1 class
    from pendulum_twin.lab import DigitalTwin

    twin = DigitalTwin(pt.preset("lab1"))
    seq = []
    for k in range(400):
        if k in (10, 150, 260):
            twin.perform_action_index(k % 9 or 3)
        twin.step()
        seq.append([twin.x_pivot, twin.theta, twin.theta_dot])
    out["lab_digital_twin"] = np.array(seq)
    # the environments (seeded: domain randomisation and noise)
    import gymnasium as gym

    import pendulum_twin.envs  # noqa: F401

    for env_id, kwargs in (("pendulum_twin/RigPulses-v0", {"obs_mode": "sensors"}),
                           ("pendulum_twin/Voltage-v0", {"normalized_action": True})):
        env = gym.make(env_id, **kwargs)
        obs, _ = env.reset(seed=3)
        arng = np.random.default_rng(11)
        rows = [np.asarray(obs, dtype=float)]
        for _ in range(120):
            obs, rew, term, trunc, _ = env.step(env.action_space.sample() if False else
                                                (int(arng.integers(9)) if "Rig" in env_id
                                                 else arng.uniform(-1, 1, size=1).astype(np.float32)))
            rows.append(np.append(np.asarray(obs, dtype=float), [rew, term, trunc]))
            if term or trunc:
                obs, _ = env.reset(seed=4)
        out["env_" + env_id.split("/")[1]] = np.array([np.resize(r, rows[-1].shape) for r in rows])
        env.close()
    # the calibration's smoother on a fixture
    from pendulum_twin.estimate.kalman import process_data

    est = process_data(FIXTURES / "swing_90deg_b.csv", rig)
    out["ekf_swing"] = np.column_stack([est.x, est.x_dot, est.theta, est.theta_dot])
    # a short fit on a fixture
    from pendulum_twin.identify.fit import fit_paths

    res = fit_paths([FIXTURES / "swing_90deg_b.csv"], free=("pendulum.dry", "pendulum.drag"),
                    base=rig, progress=False, max_nfev=3, log=lambda *a, **k: None)
    out["fit_swing"] = np.array([res.params.pendulum.dry, res.params.pendulum.drag])
    return out


def compare() -> None:
    """Print, per run, how far today's numbers are from runs.npz: the largest difference
    and, for a table of a few columns, the largest and the median nonzero difference of each
    column that differs (what tests/test_golden.py's CHANGED entries quote)."""
    before, after = np.load(HERE / "runs.npz"), runs()
    for key in before.files:
        d = np.abs(np.asarray(after[key], float) - before[key])
        if not d.any():
            print(f"{key}: identical")
            continue
        line = f"{key}: largest {d.max():.4g}"
        if d.ndim == 2 and d.shape[1] <= 10:
            line += "; by column " + ", ".join(
                f"{c}: {d[:, c].max():.4g} (median {np.median(d[d[:, c] > 0, c]):.4g})"
                for c in range(d.shape[1]) if d[:, c].any())
        print(line)


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--compare"]:
        compare()
    else:
        np.savez_compressed(HERE / "runs.npz", **runs())
        print("wrote", HERE / "runs.npz")
