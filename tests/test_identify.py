"""Parameter recovery: recordings made by the twin with known parameters (sensor noise,
quantisation, spikes, an I2C garbage row, the firmware's sampling gaps) are fitted back
within the uncertainty the fit reports.  And the fit's contract (success flag, bad names)."""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_twin.data.experiment import cart_held, predict, prepare_all
from pendulum_twin.data.recording import read_text_recording
from pendulum_twin.data.synthetic import synthetic_recording
from pendulum_twin.errors import ParameterError
from pendulum_twin.identify import fit as F
from pendulum_twin.identify.free import (
    DRIVE_FREE,
    EQ_LENGTH,
    PENDULUM_FREE,
    apply_values,
    check_free,
    get_value,
)
from pendulum_twin.identify.problem import Problem
from pendulum_twin.physics.param_files import preset

TRUE = preset("rig")


def _within(res, truth, k=3.0, floor=0.0):
    for name, v, s in zip(res.free, res.values, res.sd):
        true = get_value(truth, name)
        assert np.isfinite(s) and s > 0, f"{name}: no uncertainty"
        assert abs(v - true) <= k * s + floor * abs(true), f"{name}: {v} vs true {true} (sd {s})"


@pytest.fixture(scope="module")
def swing():
    text, truth = synthetic_recording(TRUE, 9.0, x0=[0, 0, 1.4, 0], rng=np.random.default_rng(3),
                                      noise=4.0, spikes=4, garbage_row=True, truncate_last=True)
    return read_text_recording(text, "synthetic_swing.csv"), truth


def test_synthetic_swing_is_cleaned(swing):
    rec, truth = swing
    text = " | ".join(str(n) for n in rec.report)
    assert "12-bit" in text and "spike" in text and "wrong number of fields" in text
    assert not rec.pulses


@pytest.mark.slow
def test_pendulum_parameters_recovered_within_uncertainty(swing):
    rec, _ = swing
    start = apply_values(TRUE, PENDULUM_FREE, [0.26, 1.0e-3, 1.0e-4, 0.01])  # off by 6 %, 40 %, 40 %
    res = F.fit([rec], free=PENDULUM_FREE, base=start, progress=False)
    assert res.success, res.message
    _within(res, TRUE)
    # the equivalent length is pinned far better than a percent
    assert res.sd[0] < 0.002 * res.values[0]
    assert "J_p/(m l) [m]" in res.ratios()


def test_drive_parameters_recovered_from_pulses():
    text, truth = synthetic_recording(TRUE, 7.0, pulses=[(0.8, -200), (3.5, 100)], rng=np.random.default_rng(5),
                                      noise=4.0)
    rec = read_text_recording(text, "synthetic_pulses.csv")
    assert [p.ms for p in rec.pulses] == [-200, 100]
    served = [ms for _, ms in truth["pulses"]]
    assert served == [-200, 100]
    free = DRIVE_FREE  # motor.k, cart.mass, cart.dry: the three ratios the pulses fix
    start = TRUE.replace({"motor.k": 0.8 * TRUE.motor.k, "cart.mass": 1.3 * TRUE.cart.mass,
                          "cart.dry": 1.5 * TRUE.cart.dry})
    res = F.fit([rec], free=free, base=start, progress=False)
    assert res.success, res.message
    _within(res, TRUE, floor=0.01)
    # final travel reproduced
    for ms, m, q in res.per_recording[0].travel:
        assert abs(q - m) <= 2.0


def _rows_by_predict(problem, j, g, loc):
    """Experiment j's residual rows through data.experiment.predict (one Params per rig)."""
    e = problem.exps[j]
    s0, zero = e.initial_state(loc)
    th, enc, _ = predict(e, [problem.params_for(j, g, loc)], s0[None, :])
    return problem._residual_rows(j, th, enc, np.array([zero]))[0]


def test_the_batched_problem_is_the_per_recording_prediction(swing):
    # every recording's candidates in one compiled batch, the parameter vectors set by
    # column, a motion shared by the candidates that only read it differently (a sensor
    # constant, the sensor zero), the residuals at the point reused: bit for bit the
    # residuals and forward differences of predict(), one recording and one rig at a time
    text, _ = synthetic_recording(TRUE, 7.0, pulses=[(0.8, -200), (3.5, 100)], rng=np.random.default_rng(5),
                                  noise=4.0)
    base = TRUE.replace({"sensors.accel_delay": 0.002})  # the reading's rows shifted
    exps = prepare_all(read_text_recording(text, "pulses.csv"), base) + prepare_all(swing[0], base)
    assert {e.kind for e in exps} == {"pulses", "swing"} and {e.n_steps for e in exps} != 1
    free = (EQ_LENGTH, "pendulum.dry", "sensors.accel_radius", "motor.k", "cart.dry")
    problem = Problem(exps, base, free)
    z = problem.x0() * 1.01
    r = problem.residuals(z)
    g, locs = problem.unpack(z)
    rows = [_rows_by_predict(problem, j, g, locs[j]) for j in range(len(exps))]
    np.testing.assert_array_equal(r, np.concatenate(rows))
    n_eval = problem.n_eval
    J = problem.jacobian(z)
    # a simulation per column that moves the motion: not the sensor's radius, not the zeros,
    # not the dry friction of a cart the recording shows still (held: data.experiment.cart_held)
    n_zero = sum("zero" in e.local_names for e in exps)
    n_held = sum(cart_held(e) for e in exps)
    assert n_held == 1  # the swing
    assert problem.n_eval - n_eval == sum(len(free) - 1 + len(e.local_names) for e in exps) - n_zero - n_held
    hi = problem.bounds()[1]
    last = len(exps) - 1
    for i in [0, 2, 3, len(free), J.shape[1] - 1]:  # globals, the first and the last local
        dz = 1e-3 * max(abs(z[i]), 1.0)
        dz = -dz if z[i] + dz > hi[i] else dz
        gi, li = g.copy(), [loc.copy() for loc in locs]
        if i < len(free):
            gi[i] += dz * problem.scale_g[i]
        else:
            j, k = (0, 0) if i == len(free) else (last, len(locs[last]) - 1)
            li[j][k] += dz * problem._lscale(j)[k]
        col = np.concatenate([_rows_by_predict(problem, j, gi, li[j]) for j in range(len(exps))])
        np.testing.assert_array_equal(J[:, i], (col - r) / dz)


def test_unknown_free_name_is_an_error():
    with pytest.raises(ParameterError, match="unknown parameter 'pendulum.lenght'"):
        check_free(["pendulum.lenght"])
    with pytest.raises(ParameterError, match="equivalent_length"):
        check_free([EQ_LENGTH, "pendulum.length"])


def test_a_fit_cut_short_reports_failure(swing):
    rec, _ = swing
    start = apply_values(TRUE, PENDULUM_FREE, [0.30, 1.0e-3, 1.0e-4, 0.05])
    res = F.fit([rec], free=PENDULUM_FREE, base=start, progress=False, max_nfev=1, stages=(None,))
    assert not res.success
    assert "did not converge" in res.message and "limit of 1 least-squares evaluations" in res.message


@pytest.mark.slow
def test_fit_command_that_does_not_converge_writes_no_file(tmp_path):
    """Exit status 1, the reason on stderr, no parameter file (unless --write-failed)."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "rig.toml"
    cmd = [sys.executable, "-m", "pendulum_twin", "fit", str(root / "tests" / "fixtures" / "rig" / "swing_90deg_b.csv"),
           "--out", str(out), "--no-progress", "--max-nfev", "1", "--preset", "lab1"]
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "did not converge" in proc.stderr and "no parameter file written" in proc.stderr
    assert not out.exists()
    proc = subprocess.run(cmd + ["--write-failed"], capture_output=True, text=True, env=env)
    assert proc.returncode == 1 and out.exists()
