"""The SIMD batch engine (integrate/simd.py) against the scalar reference, and the
threading policy (integrate/parallel.py): same numbers whatever the lanes and threads."""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_twin import preset, simulate_batch
from pendulum_twin.errors import ParameterError
from pendulum_twin.integrate import batch, fixed_step, parallel, simd
from pendulum_twin.physics import trig
from pendulum_twin.physics.equations import constants
from pendulum_twin.physics.params import stack


def _random_batch(n, seed, dry=True):
    """n parameter sets and states: dry friction (static above kinetic), end stops close,
    restitution, some rigs at rest (held), some on a stop, some fast."""
    rng = np.random.default_rng(seed)
    base = preset("lab1")
    sets = []
    for _ in range(n):
        sets.append(base.replace({
            "pendulum.length": rng.uniform(0.2, 0.5), "cart.viscous": rng.uniform(0.0, 0.3),
            "cart.dry": rng.uniform(0.0, 0.6) if dry else 0.0,
            "pendulum.dry": rng.uniform(0.0, 1e-2) if dry else 0.0,
            "cart.static_ratio": rng.uniform(1.0, 1.6), "pendulum.static_ratio": rng.uniform(1.0, 1.6),
            "track.half_length": rng.uniform(0.05, 0.3), "track.restitution": rng.uniform(0.0, 0.6),
            "motor.resistance": rng.uniform(4.0, 10.0), "drive.pulley_radius": rng.uniform(0.005, 0.02),
            "motor.inductance": rng.choice([0.0, 0.0, 0.03]),
        }))
    p = stack(sets)
    x0 = np.zeros((n, 5))
    xmax = np.array([s.track.half_length for s in sets])
    x0[:, 0] = rng.uniform(-1, 1, n) * xmax
    x0[:, 1] = rng.normal(0, 0.3, n)
    x0[:, 2] = rng.uniform(-3.5, 3.5, n)
    x0[:, 3] = rng.normal(0, 4.0, n)
    x0[rng.random(n) < 0.15, 1] = 0.0           # held carts
    rod = rng.random(n) < 0.15                  # held rods, near hanging: they stay held a while
    x0[rod, 2], x0[rod, 3] = rng.uniform(-0.005, 0.005, rod.sum()), 0.0
    on = rng.random(n) < 0.1                    # on an end stop, at rest
    x0[on, 0], x0[on, 1] = xmax[on], 0.0
    u = rng.uniform(-12, 12, (n, 40))
    u[rng.random((n, 40)) < 0.1] = np.nan      # coasting
    return p, x0, u


def _scalar_reference(p, x0, u, substeps, dt, method):
    """The scalar engine, rig by rig (fixed_step.step_c in rollout_one)."""
    n = p.shape[0]
    out = np.empty((n, u.shape[1] + 1, 5))
    status = np.empty(n, dtype=np.int64)
    for k in range(n):
        status[k] = batch.rollout_one(p[k], x0[k], u[k], substeps, dt, method, out[k])
    return out, status


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_simd_batch_equals_the_scalar_path_through_friction_stops_and_impacts(seed, method):
    n = 203  # three SIMD blocks and a partial one
    p, x0, u = _random_batch(n, seed)
    code = fixed_step.METHODS[method]
    ref, ref_status = _scalar_reference(p, x0, u, 5, 1e-3, code)
    got = simulate_batch(p, x0, u, dt=1e-3, substeps=5, method=method)
    # the events really happened on the way: stops, impacts, held bodies breaking away
    xmax = np.array([constants(q)[simd.C_XMAX] for q in p])[:, None]
    assert np.sum(np.abs(ref[:, 1:, 0]) >= xmax) > 10  # carts on the stops (after impacts)
    assert np.any(ref[:, 1:, 1] == 0.0) and np.any(ref[:, 1:, 3] == 0.0)
    assert (ref_status < 0).all()
    scale = np.maximum(np.abs(ref), 1.0)
    assert np.max(np.abs(got - ref) / scale) <= 1e-12
    assert np.array_equal(got, ref)  # in fact bit for bit: the same arithmetic, in the same order


def _ulps(value, exact):
    """|value - exact| in units of the last place of float64 at the exact value."""
    exact64 = exact.astype(float)
    return np.abs(value - exact) / np.spacing(np.maximum(np.abs(exact64), np.finfo(float).tiny))


@pytest.mark.skipif(np.finfo(np.longdouble).nmant < 63, reason="needs an 80-bit long double for the reference")
def test_sincos_poly_within_one_ulp_of_the_true_values():
    """Against sin and cos in long double (64-bit mantissa): over the angles a rod sees,
    far round, and next to the multiples of pi/2 where the reduction cancels most."""
    rng = np.random.default_rng(0)
    k = rng.integers(-60000, 60000, 4000).astype(float)
    th = np.concatenate([rng.uniform(-4, 4, 20000), rng.uniform(-trig.POLY_MAX, trig.POLY_MAX, 20000),
                         k * (np.pi / 2) + rng.normal(0, 1e-6, k.size), [0.0, -0.0, 5e-324, np.pi / 4]])
    got = np.array([trig.sincos(t) for t in th])
    exact = th.astype(np.longdouble)
    # measured 0.75 ulp at most (libm 0.51); without the reduction's tail y it was 1.4,
    # without its third round 4000 next to the multiples of pi/2
    assert np.max(_ulps(got[:, 0], np.sin(exact))) <= 0.8
    assert np.max(_ulps(got[:, 1], np.cos(exact))) <= 0.8
    assert np.array_equal(got[:4], np.array([trig.sincos_poly(t) for t in th[:4]]))


def test_sincos_is_libm_beyond_the_polynomials_range():
    for th in (trig.POLY_MAX, -3.0 * trig.POLY_MAX, 1e300):
        assert trig.sincos(th) == (np.sin(th), np.cos(th))
    for th in (np.inf, -np.inf, np.nan):
        assert all(np.isnan(v) for v in trig.sincos(th))


def test_simd_lanes_far_round_take_libm_as_the_scalar_path():
    """Lanes with |theta| beyond POLY_MAX (libm in both paths) beside ordinary ones."""
    p, x0, u = _random_batch(16, 5)
    x0[::3, 2] += 2 * np.pi * 20000  # beyond POLY_MAX: 1.26e5 rad
    out = np.empty((16, u.shape[1] + 1, 5))
    status = np.empty(16, dtype=np.int64)
    batch.rollout_batch(p, x0, u, 4, 1e-3, fixed_step.RK4, out, status, 1)
    ref, ref_status = _scalar_reference(p, x0, u, 4, 1e-3, fixed_step.RK4)
    np.testing.assert_array_equal(out, ref)
    np.testing.assert_array_equal(status, ref_status)


def test_simd_lanes_are_the_smooth_path():
    """Most lanes of a batch take the vectorised pass (no event: both bodies sliding, or
    a body held that stays held), the lanes with an event are left to the scalar step:
    the split is real, and a vectorised lane equals the scalar step bit for bit."""
    p, x0, u = _random_batch(64, 5, dry=True)
    W = simd.scratch()
    simd._load(p, x0, 0, 64, W)
    W[simd.R_U * simd.L:(simd.R_U + 1) * simd.L] = u[:, 0]
    simd._sincos_pass(64, W)
    simd._smooth_pass(64, W, 1e-3)
    simd._margin_pass(64, W)
    slow = W[simd.R_SLOW * simd.L:(simd.R_SLOW + 1) * simd.L]
    resting = (x0[:, 1] == 0.0) | (x0[:, 3] == 0.0)
    # held bodies that stay held are vectorised too; some lanes had events
    assert 0 < (slow[resting] == 0.0).sum() and 32 < (slow == 0.0).sum() < 64
    for j in np.flatnonzero(slow == 0.0):  # a fast lane equals the scalar step
        c = constants(p[j])
        ref = fixed_step.step_c(*x0[j], u[j, 0], c, 1e-3, fixed_step.RK4)
        got = [W[(simd.R_X + q) * simd.L + j] for q in range(5)]
        assert np.array_equal(got, ref), j


def test_sliding_modes_are_those_of_the_contact_law():
    """The SIMD pass's modes for two moving bodies equal contact.modes_c's."""
    from pendulum_twin.physics.contact import modes_c

    p, x0, _ = _random_batch(300, 11)
    rng = np.random.default_rng(2)
    for k in range(300):
        c = constants(p[k])
        xd, thd = rng.normal(0, 1, 2) * rng.choice([1e-12, 1e-3, 1.0])
        if xd == 0.0 or thd == 0.0:
            continue
        want = modes_c(x0[k, 0], xd, x0[k, 2], thd, rng.normal(), c)
        assert simd._sliding_modes(xd, thd, c) == tuple(float(m) for m in want)


def test_batched_equals_looped_and_any_thread_count(monkeypatch):
    p, x0, u = _random_batch(150, 7)
    one = simulate_batch(p, x0, u, dt=1e-3, substeps=3, num_threads=1)
    monkeypatch.setattr(batch, "SERIAL_BELOW_STEPS", 0)  # thread even this small batch
    if parallel.cores() >= 2:
        two = simulate_batch(p, x0, u, dt=1e-3, substeps=3, num_threads=2)
        assert np.array_equal(one, two)
    looped = np.stack([simulate_batch(p[k], x0[k], u[k], dt=1e-3, substeps=3)[0] for k in range(0, 150, 7)])
    assert np.array_equal(one[::7], looped)
    final = simulate_batch(p, x0, u, dt=1e-3, substeps=3, record=False)
    assert np.array_equal(final, one[:, -1])


def test_a_rig_turning_non_finite_is_reported_and_the_others_are_unharmed():
    p, x0, u = _random_batch(70, 3)
    bad = p.copy()
    bad[66] = np.nan  # one rig of the second block
    out = np.empty((70, u.shape[1] + 1, 5))
    status = np.empty(70, dtype=np.int64)
    batch.rollout_batch(bad, x0, u, 2, 1e-3, fixed_step.RK4, out, status)
    ref, ref_status = _scalar_reference(bad, x0, u, 2, 1e-3, fixed_step.RK4)
    assert status[66] == ref_status[66] == 0 and np.isnan(out[66, 1:]).all()
    assert np.array_equal(np.delete(out, 66, 0), np.delete(ref, 66, 0))
    assert (np.delete(status, 66) == -1).all()


@pytest.mark.parametrize("bad", [0, -1, 3, 2.0, True, "1"])
def test_num_threads_outside_the_cores_is_an_error_naming_the_range(bad, monkeypatch):
    monkeypatch.setattr(parallel, "cores", lambda: 2)
    with pytest.raises(ParameterError, match=r"num_threads=.*expected an integer from 1 to 2") as info:
        simulate_batch(preset("lab1"), [0, 0, 0.1, 0, 0], np.zeros((3, 4)), num_threads=bad)
    assert info.value.argument == "num_threads"
    with pytest.raises(ParameterError, match="from 1 to 2"):
        parallel.set_default_threads(bad)


def test_default_thread_count_and_its_context():
    assert parallel.check_num_threads(None) == parallel.cores()
    with parallel.use_threads(1):
        assert parallel.check_num_threads(None) == 1
    assert parallel.check_num_threads(None) == parallel.cores()


def test_a_kernel_that_loses_blocks_is_reported(monkeypatch):
    """The runner checks that every item was done (a kernel that skips some fails loudly)."""
    import numba as nb

    @nb.njit(nogil=True)
    def lazy(counter, block, n):
        lo = parallel.claim(counter, block)
        if lo < n:
            parallel.finished(counter, min(block, n - lo))  # one block only, then stops

    monkeypatch.setattr(parallel, "check_num_threads", lambda n: 2)
    with pytest.raises(RuntimeError, match="were not done"):
        parallel.run(lazy, 100, 10, 1.0, 0.0, 2, 100)


def test_a_forked_child_runs_its_own_threads(monkeypatch):
    """After fork the child has none of the parent's helper threads: it starts its own and
    gets the same numbers."""
    import multiprocessing as mp

    if parallel.cores() < 2 or "fork" not in mp.get_all_start_methods():
        pytest.skip("needs fork and 2 cores")
    monkeypatch.setattr(batch, "SERIAL_BELOW_STEPS", 0)
    p, x0, u = _random_batch(40, 9)
    here = simulate_batch(p, x0, u, dt=1e-3, substeps=2, num_threads=2)
    with mp.get_context("fork").Pool(1) as pool:
        there = pool.apply(simulate_batch, (p, x0, u), {"dt": 1e-3, "substeps": 2, "num_threads": 2})
    assert np.array_equal(here, there)


@pytest.mark.slow
def test_no_literal_specialisations_of_the_engine_functions(tmp_path):
    """A Python literal passed by compiled code (a 0, a True) is typed Literal[...] and
    numba compiles the callee, and all it calls, once more for it: the at-rest signs,
    stop_body's flag and _locate's coordinate are numpy scalars (physics.layout.AT_REST).
    In a fresh process on a cold cache (signatures of callees are only seen when they are
    compiled), after a simulate and a batch, none of those functions has a Literal
    signature.  (rk4_sc's ``small`` stays a literal on purpose: it prunes the branch to
    libm in the SIMD lanes.)"""
    import os
    import subprocess
    import sys
    code = """
import sys, numpy as np, numba
from pendulum_twin import preset, simulate, simulate_batch
simulate(preset('rig'), [0.0, 0.0, 1.0, 0.0], None, duration=0.05)
simulate_batch(preset('rig'), [0.0, 0.0, 1.0, 0.0, 0.0], np.full((3, 4), 6.0), record=False)
from pendulum_twin.physics import contact, equations, friction
from pendulum_twin.integrate import fixed_step
for f in (equations.rhs_sc, equations.accel_sc, friction.cart_dry, friction.rod_dry, contact.stop_body,
          fixed_step._locate):
    assert f.signatures, f
    for sig in f.signatures:
        if any(type(a).__name__.startswith(("IntegerLiteral", "BooleanLiteral")) for a in sig):
            print(f.py_func.__name__, sig)
"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert out.strip() == "", out
