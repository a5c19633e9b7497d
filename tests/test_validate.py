"""``pendulum-twin validate``: passes on the core, fails when the simulated physics is wrong."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import pendulum_twin
from pendulum_twin import preset
from pendulum_twin import validation as v
from pendulum_twin.cli import main
from pendulum_twin.lab import compare


@pytest.fixture(scope="module")
def quick_rows():
    rows, figures = v.run_checks(quick=True, figures=False)
    return rows


def test_validate_quick_passes_and_writes_the_report(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["validate", "--out", str(out), "--quick"]) == 0
    md = (out / "report.md").read_text()
    assert "| # | check | theory | simulated | error | tolerance | pass |" in md
    assert "FAIL" not in md
    for name in ("energy, rk4", "convergence order, euler", "stiction band edge", "braking (L = 0)",
                 "period, cart free, small swing", "viscous decay", "dry friction", "cart time constant"):
        assert name in md
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5 and "<table>" in html
    assert (out / "convergence.png").stat().st_size > 1000
    assert "checks pass" in capsys.readouterr().out


def test_every_required_check_is_there(quick_rows):
    names = " / ".join(r.name for r in quick_rows)
    for method in ("euler", "rk4", "reference"):
        assert f"energy, {method}" in names and f"momentum, {method}" in names
    for case in ("cart held, small", "cart held, large", "cart free, small", "cart free, large"):
        assert f"period, {case}" in names
    assert all(r.passed for r in quick_rows), [r.name for r in quick_rows if not r.passed]


def failing(sim_params) -> set[str]:
    rows, _ = v.run_checks(quick=True, sim_params=sim_params, figures=False)
    return {r.name for r in rows if not r.passed}


def test_a_longer_simulated_pendulum_fails_the_period_checks():
    bad = failing(lambda p: p.replace({"pendulum.length": 1.01 * p.pendulum.length}))
    assert {"period, cart held, small swing (0.02 rad)", "period, cart free, large swing (2.5 rad)"} <= bad


def test_hidden_friction_fails_the_conservation_checks():
    bad = failing(lambda p: p.replace({"pendulum.viscous": p.pendulum.viscous + 1e-5}))
    assert "energy, rk4, cart free (dt = 0.001 s, 5 s coasting)" in bad
    assert any(name.startswith("braking") for name in bad)


def test_a_wrong_back_emf_fails_the_motor_checks():
    # a motor constant 5 % off in the simulation: steady speed and time constant must notice
    bad = failing(lambda p: p.replace({"motor.k": 1.05 * p.motor.k}))
    assert {"cart steady speed under 6 V (m = 0)", "cart time constant under 6 V (m = 0)"} <= bad


def test_a_failing_check_makes_the_command_exit_nonzero(tmp_path, monkeypatch):
    real = v.run_checks
    monkeypatch.setattr(v, "run_checks", lambda base=None, quick=False, **kw: real(
        base, quick, sim_params=lambda p: p.replace({"world.g": 1.02 * p.world.g}), figures=False))
    assert main(["validate", "--out", str(tmp_path), "--quick"]) == 1
    assert "**FAIL**" in (tmp_path / "report.md").read_text()


def test_out_pointing_at_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "report.txt"
    f.write_text("not a folder")
    assert main(["validate", "--out", str(f), "--quick"]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "not a folder" in err


def test_theory_formulas_agree_with_their_limits():
    p = v.frictionless(preset("lab1"))
    # the free-cart period tends to the small-swing formula, and to the held one as M -> inf
    assert v.period_free(p, 1e-4) == pytest.approx(v.period_free_small(p), rel=1e-8)
    held = p.replace({"cart.mass": 1e12})
    assert v.period_free(held, 2.0) == pytest.approx(v.period_held(held, 2.0), rel=1e-10)
    assert v.period_held(p, 1e-4) == pytest.approx(p.small_swing_period, rel=1e-8)
    # a pendulum with the cart free swings faster: (m l)^2 / M_eq comes off J_p
    assert v.period_free_small(p) < p.small_swing_period
    v_ss, tau = v.cart_response(p.replace({"pendulum.mass": 0.0}), 6.0)
    k, r = p.motor.k, p.drive.pulley_radius
    assert v_ss == pytest.approx(6.0 / k * r)  # no friction: the back-EMF balances the supply
    assert v.stiction_edge(p.replace({"pendulum.dry": 0.0})) == 0.0
    assert math.isclose(v.dry_loss_per_period(p.replace({"pendulum.dry": 0.01})),
                        0.04 / (p.pendulum.mass * p.world.g * p.pendulum.length))
    # the linearised cart-free rod: its angular frequency and its small-swing period agree
    assert v.theory.free_swing_rate(p) == pytest.approx(2 * math.pi / v.period_free_small(p), rel=1e-12)
    assert v.theory.period_held_small(p) == p.small_swing_period


def test_importing_the_checks_leaves_matplotlib_out():
    """Only writing a report draws figures: the checks and the theory need no matplotlib."""
    code = ("import sys, pendulum_twin.validation as v; rows, figs = v.run_checks(quick=True, figures=False); "
            "assert figs == {}; print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_table1_numbers_for_one_key():
    rows = compare.table1(keys=(("k", 100),))
    by = {r["model"].split(":")[0].split(" (")[0]: r for r in rows}
    refined = rows[2]
    assert refined["model"].startswith("refined: coupled core")
    assert abs(refined["energy_error"]) < 1e-8  # RK4: the work-energy balance closes
    assert refined["travel"] > 0 and refined["swing_deg"] > 0.5
    # sub-stepped, the refined model does not depend on the Lab's step
    assert refined["swing_deg@0.02"] == pytest.approx(refined["swing_deg"], rel=1e-3)
    lab = by["Lab refined profile"]
    # the skeleton's cumulative position exaggerates the travel, and its forward Euler makes energy
    assert lab["skeleton_travel"] > 5 * lab["travel"] > 0
    assert lab["energy_error"] > 0.1
    # the bare-motor listing (T_q = 0) drives the cart an order of magnitude faster than the coupled core
    assert lab["peak_speed"] > 10 * refined["peak_speed"]


@pytest.mark.slow
def test_the_documents_eq1_sign_slip_is_caught(tmp_path):
    """A deliberately wrong sign in a test-only copy of the core: the Lab document's Eq. (1)
    centripetal term, - m l theta_dot^2 sin(theta), instead of MODEL.md's +."""
    src = Path(pendulum_twin.__file__).resolve().parent
    copy = tmp_path / "src" / "pendulum_twin"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    engine_py = copy / "physics" / "equations.py"
    text = engine_py.read_text()
    right = "+ ml * s * thd * thd"
    assert text.count(right) == 1
    engine_py.write_text(text.replace(right, "- ml * s * thd * thd"))
    env = dict(os.environ, PYTHONPATH=str(copy.parent))
    out = subprocess.run([sys.executable, "-m", "pendulum_twin", "validate", "--quick", "--out", str(tmp_path / "r")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 1, out.stderr
    failed = [line for line in out.stdout.splitlines() if line.startswith("FAIL")]
    assert any("momentum, rk4" in f for f in failed)
    assert any("period, cart free, large swing" in f for f in failed)
    assert any("braking (L = 0)" in f for f in failed)
    # the held-cart and motor-only checks do not involve the term and still pass
    assert not any("cart held" in f or "steady speed" in f for f in failed)
