"""The metrics of a run (sim/metrics.py) on hand-built trajectories, the sweep's compiled
batch (sweep/kernel.py) against the scalar loop it replaced, and the layout rules: one
module defines the thresholds, sweep/ runs no numba parallel loop of its own."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numba as nb
import numpy as np
import pytest

from pendulum_twin.errors import ParameterError
from pendulum_twin.integrate.fixed_step import METHODS, step_c
from pendulum_twin.physics.conventions import wrap_scalar
from pendulum_twin.physics.equations import constants, energy_c
from pendulum_twin.physics.layout import N_STATE, P_L, P_XMAX
from pendulum_twin.physics.param_files import preset
from pendulum_twin.physics.params import stack
from pendulum_twin.sim import metrics as M
from pendulum_twin.sweep.kernel import KERNEL_COLUMNS, run_open_loop

SRC = Path(__file__).resolve().parents[1] / "src" / "pendulum_twin"


def _states(theta, theta_dot=0.0, x=0.0):
    theta = np.asarray(theta, dtype=float)
    s = np.zeros(theta.shape + (N_STATE,))
    s[..., 0], s[..., 2], s[..., 3] = x, theta, theta_dot
    return s


# --- hand-built trajectories ---------------------------------------------------------------

def test_a_stretch_of_known_length_and_its_start():
    t = np.arange(0, 10, 0.025)
    up = (t >= 2.0 - 1e-9) & (t < 7.0 - 1e-9)  # samples 80 .. 279
    length, start = M.longest_stretch(t, up)
    assert start == t[80] and length == t[279] - t[80]
    assert M.first_time(t, up) == t[80]


def test_a_gap_breaks_the_stretch_and_the_longer_piece_wins():
    t = np.arange(0, 10, 0.5)
    up = np.zeros(t.size, dtype=bool)
    up[2:8] = True   # 1.0 .. 3.5 s: 2.5 s
    up[8] = False    # the gap (already False: one sample)
    up[9:16] = True  # 4.5 .. 7.5 s: 3.0 s
    assert M.longest_stretch(t, up) == (3.0, 4.5)
    up[8] = True     # no gap: one stretch 1.0 .. 7.5 s
    assert M.longest_stretch(t, up) == (6.5, 1.0)
    # equal stretches: the first; a single sample lasts 0 s (no stretch)
    eq = np.zeros(t.size, dtype=bool)
    eq[[1, 2, 5, 6]] = True
    assert M.longest_stretch(t, eq) == (0.5, 0.5)
    one = np.zeros(t.size, dtype=bool)
    one[4] = True
    assert M.longest_stretch(t, one) == (0.0, None) and M.first_time(t, one) == 2.0
    # a stretch running to the last sample, and none at all
    end = t >= 8.0
    assert M.longest_stretch(t, end) == (1.5, 8.0)
    assert M.longest_stretch(t, np.zeros(t.size, bool)) == (0.0, None)
    assert M.first_time(t, np.zeros(t.size, bool)) == math.inf


def test_the_stretch_is_the_scan_it_replaced_on_random_masks():
    """The loop of rig/closed_loop.upright_stats before, sample by sample, as the reference."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 60))
        t = np.cumsum(rng.uniform(0.001, 0.05, n))  # an uneven time base (a rig's samples)
        up = rng.uniform(size=n) < rng.uniform(0.2, 0.9)
        best, best_from, start = 0.0, None, None
        for k in range(n):
            if up[k] and start is None:
                start = k
            if start is not None and (not up[k] or k == n - 1):
                last = k if up[k] else k - 1
                if t[last] - t[start] > best:
                    best, best_from = float(t[last] - t[start]), float(t[start])
                start = None
        assert M.longest_stretch(t, up) == (best, best_from)


def test_upright_wraps_around_plus_minus_pi():
    # pi + 0.05 in any turn, and -pi + 0.05 (the same place, the other way round), are upright
    for theta in (math.pi + 0.05, -math.pi + 0.05, 3 * math.pi - 0.05, -5 * math.pi + 0.05, 41 * math.pi):
        assert M.from_upright(theta) == pytest.approx(0.05 if theta != 41 * math.pi else 0.0, abs=1e-9)
        assert M.in_upright_band(theta) is True
        assert bool(M.upright_box(_states(theta))) is True
        assert M.from_upright_c(theta) == M.from_upright(theta)
    for theta in (0.0, 2 * math.pi, -2 * math.pi, math.pi + 0.35, -math.pi - 0.35):
        assert not M.in_upright_band(theta)
    assert M.from_upright(0.0) == pytest.approx(math.pi)
    # the box also wants the rod slow there
    s = _states([math.pi, math.pi, math.pi + 0.15], [0.5, -1.5, 0.0])
    assert M.upright_box(s).tolist() == [True, False, False]
    assert M.box_distance(s) == pytest.approx([0.5, 1.5, 1.5])
    for th, thd in ((math.pi, 0.5), (math.pi, -1.5), (-math.pi + 0.05, 0.0), (0.2, 0.0)):
        assert M.in_upright_box_c(th, thd, M.UPRIGHT_ANGLE, M.UPRIGHT_RATE) == bool(M.upright_box(_states(th, thd)))


def test_first_upright_and_upright_for_good_in_the_given_time_base():
    t = np.array([0.0, 0.1, 0.3, 0.35, 0.8, 1.0])
    theta = np.array([0.0, math.pi - 0.05, 2.0, -math.pi + 0.02, math.pi + 0.01, 3 * math.pi])
    s = _states(theta)
    assert M.first_upright(t, s) == 0.1
    assert M.upright_for_good(t, s) == (0.35, 0.65)  # in the box from 0.35 s to the end (1.0 s)
    s[-1, 3] = 2.0  # the last sample turning fast: not held at the end
    assert M.upright_for_good(t, s) == (math.inf, 0.0)
    stats = M.upright_stats(t, theta)  # near upright: angle only
    assert stats == {"time_to_upright": 0.1, "hold": 0.65, "hold_from": 0.35}
    assert M.upright_stats(t, np.zeros(6)) == {"time_to_upright": None, "hold": 0.0, "hold_from": None}
    assert M.upright_stats(np.array([]), np.array([]))["time_to_upright"] is None


def test_track_clearance_stops_and_balanced():
    p = preset("rig")
    L = p.track.half_length
    t = np.arange(0, 5, 0.025)
    theta = math.pi + 0.1 * np.sin(t)  # within 0.1 rad: balanced
    x = 0.5 * L * np.sin(3 * t)
    s = _states(theta, x=x)
    assert M.track_clearance(s, p) == pytest.approx(L - np.abs(x).max())
    assert M.balanced(t, s, p)
    s2 = s.copy()
    s2[t > 3, 2] = math.pi + 0.25  # beyond BALANCED_ANGLE after the settling time
    assert not M.balanced(t, s2, p)
    s3 = s.copy()
    s3[t < 1.5, 2] = 0.0  # hanging, but before the settling time: not judged
    assert M.balanced(t, s3, p)
    s4 = _states(theta, x=np.full(t.size, L - 0.5 * M.STOP_MARGIN))  # too close to a stop
    assert not M.balanced(t, s4, p)
    assert M.hit_stop(L, L) and not M.hit_stop(L - 1e-6, L)
    assert M.hit_stop(L - 0.5e-3, L, sampled=True) and not M.hit_stop(L - 2e-3, L, sampled=True)
    assert M.hit_stop(np.array([L, 0.0]), L).tolist() == [True, False]


def test_a_mask_of_another_length_is_refused_naming_it():
    with pytest.raises(ParameterError, match=r"mask: shape \(3,\); expected the shape of t, \(4,\)"):
        M.first_time(np.arange(4.0), np.ones(3, bool))
    with pytest.raises(ParameterError, match="states: shape"):
        M.upright_box(np.zeros((5, 2)))


# --- the sweep's batch against the scalar loop it replaced -----------------------------------

@nb.njit(cache=False)
def _scalar_reference(p, s0, u, dt, method, upright_angle, upright_rate, out):
    """sweep/kernel.py's loop before issue 22, one rig after the other (no threads)."""
    for r in range(p.shape[0]):
        c = constants(p[r])
        x, xd, th, thd, i = s0[0], s0[1], s0[2], s0[3], s0[4]
        t_up = math.inf
        max_x = abs(x)
        bad = False
        inside = abs(wrap_scalar(th - math.pi)) < upright_angle and abs(thd) < upright_rate
        if inside:
            t_up = 0.0
        for k in range(u.shape[0]):
            x, xd, th, thd, i = step_c(x, xd, th, thd, i, u[k], c, dt, method)
            if not (math.isfinite(x) and math.isfinite(xd) and math.isfinite(th) and math.isfinite(thd)):
                bad = True
                break
            if abs(x) > max_x:
                max_x = abs(x)
            inside = abs(wrap_scalar(th - math.pi)) < upright_angle and abs(thd) < upright_rate
            if inside and t_up == math.inf:
                t_up = (k + 1) * dt
        if bad:
            out[r, :] = math.nan
            continue
        out[r, 0] = t_up
        out[r, 1] = max_x
        out[r, 2] = 1.0 if max_x >= p[r, P_XMAX] * (1.0 - 1e-12) else 0.0
        out[r, 3] = energy_c(xd, th, thd, c)
        out[r, 4] = 1.0 if inside else 0.0


def _grid():
    """A small grid: lengths x cart friction x track lengths (some rigs reach a stop), a
    rig with a nan parameter (its run turns non-finite), 70 rigs (a block and a part)."""
    base = preset("rig")
    sets = [base.replace({"pendulum.length": L, "cart.dry": d, "track.half_length": h})
            for L in np.linspace(0.9, 1.1, 5) * base.pendulum.length for d in (0.0, 3.2)
            for h in (0.08, 0.2, base.track.half_length)]
    p = stack(sets * 3)[:70].copy()
    p[7, P_L] = np.nan  # no length: the run turns non-finite at once
    return p


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_the_sweep_batch_is_the_scalar_loop_bit_for_bit(method):
    from pendulum_twin.sim.schedule import parse_keys
    from pendulum_twin.sim.rollout import simulate

    p = _grid()
    dt, n = 1e-3, 2000
    # the commands of the swing-up of tests/test_sweep.py, one a step, and a push to a stop
    tr = simulate(preset("rig"), None, parse_keys("0:s,0.34:l,0.49:l,0.64:l,0.79:s,0.94:a,1.14:l"), duration=2.0,
                  dt=dt)
    for u in (np.ascontiguousarray(tr.commands[:n], dtype=float), np.full(250, 12.0)):
        s0 = np.zeros(N_STATE)
        ref = np.empty((p.shape[0], len(KERNEL_COLUMNS)))
        _scalar_reference(p, s0, u, dt, METHODS[method], M.UPRIGHT_ANGLE, M.UPRIGHT_RATE, ref)
        for threads in (1, None):
            got = run_open_loop(p, s0, u, dt, METHODS[method], M.UPRIGHT_ANGLE, M.UPRIGHT_RATE, M.STOP_REL,
                                num_threads=threads)
            assert got.tobytes() == ref.tobytes()
        assert np.isnan(ref[7]).all() and np.isfinite(ref[np.arange(70) != 7, 1:]).all()
        assert (ref[:, 2] == 1.0).any() and (ref[:, 2] == 0.0).any()  # the grid has both outcomes
    assert np.isfinite(ref[:, 0]).sum() == 0  # the push: never upright


def test_the_swingup_grid_reaches_upright_for_some_rigs():
    """The grid of the bit-for-bit test means something: some rigs swing up, some do not."""
    from pendulum_twin.sim.rollout import simulate
    from pendulum_twin.sim.schedule import parse_keys

    p = _grid()
    tr = simulate(preset("rig"), None, parse_keys("0:s,0.34:l,0.49:l,0.64:l,0.79:s,0.94:a,1.14:l"), duration=2.0,
                  dt=1e-3)
    got = run_open_loop(p, np.zeros(N_STATE), np.asarray(tr.commands[:2000], float), 1e-3, METHODS["rk4"],
                        M.UPRIGHT_ANGLE, M.UPRIGHT_RATE, M.STOP_REL)
    reached = np.isfinite(got[:, 0])
    assert reached.any() and (~reached & ~np.isnan(got[:, 0])).any()


# --- layout ----------------------------------------------------------------------------------

def test_sweep_runs_no_numba_parallel_loop_of_its_own():
    for path in sorted((SRC / "sweep").glob("*.py")):
        text = path.read_text()
        assert "prange" not in text and "parallel=True" not in text, path.name


def test_the_thresholds_are_defined_in_the_metrics_module_only():
    """No other module names an upright, balanced or stop threshold of its own."""
    pattern = re.compile(r"^\s*(UPRIGHT\w*|UPRIGHT_BAND|BALANCED_ANGLE|FALL_ANGLE|STOP_MARGIN|STOP_REL)\s*=",
                         re.MULTILINE)
    found = [str(p.relative_to(SRC)) for p in SRC.rglob("*.py") if pattern.search(p.read_text())]
    assert found == ["sim/metrics.py"]
    for gone in ("def upright_mask", "def hold_time", "def upright_stats", "def first_upright",
                 "def track_clearance", "def balanced", "def largest_kick"):
        where = [str(p.relative_to(SRC)) for p in SRC.rglob("*.py") if gone in p.read_text()]
        assert where in ([], ["sim/metrics.py"], ["control/kick.py"]), (gone, where)


def test_a_small_kick_is_rejected_and_a_large_one_is_not():
    """control/kick.py on the metrics: LQR alone brings a 0.5 rad/s kick back into the box,
    not a 15 rad/s one (it falls: FALL_ANGLE), unless a fall is allowed and it is still
    not back for good (LQR alone does not swing up)."""
    from pendulum_twin.control.kick import kick_rejected
    from pendulum_twin.control.lqr import LQRBalance

    rig = preset("rig")
    make = lambda: LQRBalance(rig)  # noqa: E731
    assert kick_rejected(rig, make, 0.5, 6.0, 0.005)
    assert kick_rejected(rig, make, -0.5, 6.0, 0.005)
    assert not kick_rejected(rig, make, 15.0, 6.0, 0.005)
    assert not kick_rejected(rig, make, 15.0, 6.0, 0.005, allow_fall=True)
