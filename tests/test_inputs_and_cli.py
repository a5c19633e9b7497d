"""Parameters, schedules, the CSV schema and the CLI: good and bad input."""

import csv
import math

import numpy as np
import pytest

from pendulum_twin import (
    ParameterError,
    ScheduleError,
    SimulationError,
    preset,
    simulate,
)
from pendulum_twin.cli import main
from pendulum_twin.errors import PendulumTwinError
from pendulum_twin.physics.param_files import parse_assignments, save
from pendulum_twin.physics.params import Params
from pendulum_twin.sim.param_file import load_params
from pendulum_twin.sim.rollout import parse_state
from pendulum_twin.sim.schedule import parse_actions, parse_keys, parse_voltage
from pendulum_twin.sim.trajectory import CSV_COLUMNS, read_csv


def test_toml_round_trip(tmp_path):
    p = preset("lab1").replace({"pendulum.length": 0.31, "cart.dry": 0.2})
    f = tmp_path / "p.toml"
    save(p, f)
    assert load_params(f) == p


def test_derived_values():
    p = preset("lab1")
    assert p.J_p == pytest.approx(p.pendulum.inertia + p.pendulum.mass * p.pendulum.length ** 2)
    assert p.M_eq == pytest.approx(p.cart.mass + p.pendulum.mass + p.motor.inertia / p.drive.pulley_radius ** 2)


@pytest.mark.parametrize("bad,match", [
    ({"pendulum.length": -0.1}, r"pendulum.length = -0.1 .*\(0, inf\)"),
    ({"cart.mass": math.nan}, r"cart.mass = nan"),
    ({"track.restitution": 1.5}, r"track.restitution = 1.5 .*\[0, 1\]"),
    ({"drive.bridge_drop": 13.0}, r"bridge_drop"),
])
def test_nonphysical_values_rejected(bad, match):
    with pytest.raises(ParameterError, match=match):
        preset("lab1").replace(bad)


def test_unknown_names_suggest_closest(tmp_path):
    with pytest.raises(ParameterError, match=r"unknown parameter 'pendulum.lenght'.*pendulum.length"):
        parse_assignments(["pendulum.lenght=0.3"])
    f = tmp_path / "bad.toml"
    f.write_text("[motor]\nresistence = 3.0\n")
    with pytest.raises(ParameterError, match=r"bad.toml: unknown parameter 'motor.resistence'.*motor.resistance"):
        load_params(f)
    f.write_text("[motor\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_params(f)


@pytest.mark.parametrize("parser,text,match", [
    (parse_keys, "0.5:a,1.2:x", r"token 2 '1.2:x': unknown key 'x'"),
    (parse_keys, "0.5a", r"token 1 '0.5a': expected TIME:KEY"),
    (parse_keys, "zz:a", r"time 'zz' is not a number"),
    (parse_keys, "-1:a", r"must be finite and >= 0"),
    (parse_voltage, "0:6,0.5:volts", r"token 2 '0.5:volts'"),
    (parse_voltage, "0.5:6,0.2:0", r"times must increase"),
    (lambda t: parse_actions(t, 0.2), "0,3,9", r"token 3 '9': expected an action index 0-8"),
    (parse_keys, "0.5:a,,1:l", r"token 2 is empty"),
])
def test_bad_schedules_point_at_the_token(parser, text, match):
    with pytest.raises(ScheduleError, match=match):
        parser(text)


def test_actions_and_keys_agree():
    by_keys = parse_keys("0:f,0.2:;")
    by_actions = parse_actions("1,8", 0.2)
    assert np.array_equal(by_keys.commands(500, 1e-3), by_actions.commands(500, 1e-3))


def test_overlapping_presses_queue_like_the_firmware():
    s = parse_keys("0.0:a,0.05:l")  # the second press arrives while the first drives
    assert s.pulses == [(0.0, -200), (0.2, 150)]
    u = s.commands(400, 1e-3)
    assert np.all(u[:200] == -np.inf) and np.all(u[200:350] == np.inf) and np.all(u[350:] == 0)


def test_nonfinite_run_is_an_error_naming_time_and_state():
    p = preset("lab1").replace({"motor.inductance": 1e-6})  # dt >> L/R: explicit RK4 blows up
    with pytest.raises(SimulationError, match=r"non-finite after t = .* s \(last finite state: x="):
        simulate(p, None, parse_keys("0:a"), duration=0.2, dt=1e-3)


def test_simulate_cli_writes_csv_and_figures(tmp_path, capsys):
    out, plot = tmp_path / "run.csv", tmp_path / "run.png"
    rc = main(["simulate", "--preset", "lab1", "--keys", "0.2:a,0.8:l", "--init", "theta=0.3",
               "--duration", "2", "--set", "pendulum.length=0.3", "--out", str(out), "--plot", str(plot)])
    assert rc == 0
    with open(out) as fh:
        lines = fh.read().splitlines()
    meta = [ln for ln in lines if ln.startswith("#")]
    assert any(ln.startswith("# package_version:") for ln in meta) and any("dt: 0.001" in ln for ln in meta)
    header = next(csv.reader([lines[len(meta)]]))
    assert tuple(header) == CSV_COLUMNS
    assert {"t", "x", "x_dot", "theta", "theta_dot", "current", "voltage", "energy"} <= set(header)
    tr = read_csv(out)
    assert len(tr) == 2001 and tr.theta[0] == pytest.approx(0.3)
    assert tr.x.min() < -0.001  # the left press moved the cart towards -x
    assert plot.stat().st_size > 20000 and (tmp_path / "run_motor.png").stat().st_size > 20000


@pytest.mark.parametrize("argv,match", [
    (["simulate", "--set", "cart.mas=1"], "did you mean cart.mass"),
    (["simulate", "--keys", "1:q"], "unknown key 'q'"),
    (["simulate", "--init", "omega=1"], "expected NAME=VALUE"),
    (["simulate", "--preset", "nope"], "unknown preset 'nope'"),
    (["simulate", "--duration", "-1"], "--duration"),
])
def test_cli_bad_input_is_one_clear_line(argv, match, capsys, tmp_path):
    rc = main(argv + ["--out", str(tmp_path / "x.csv"), "--plot", "none"])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err


def test_params_cli_prints_every_settable_name(capsys):
    assert main(["params", "--preset", "lab1"]) == 0
    text = capsys.readouterr().out
    import tomllib
    data = tomllib.loads(text)
    names = [f"{s}.{k}" for s, t in data.items() for k in t]
    assert parse_assignments([f"{n}={Params().get(n)}" for n in names])  # all accepted by --set
    assert "pendulum.length" in names and "motor.k" in names


def test_numba_cache_folder_is_keyed_by_the_source(tmp_path):
    """The compiled core is cached under a folder named by a hash of the package's source
    (numba alone would keep stale inlined code of other files); NUMBA_CACHE_DIR wins."""
    import os
    import shutil
    import subprocess
    import sys
    import time

    from pendulum_twin import _numba_cache

    code = "import pendulum_twin, numba; print(numba.config.CACHE_DIR)"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.check_output([sys.executable, "-c", code], env=dict(env, XDG_CACHE_HOME=str(tmp_path)),
                                  text=True).strip()
    assert out == str(tmp_path / "pendulum-twin" / f"numba-{_numba_cache.source_key()}")
    # another checkout's folder (used today) is left alone; one unused for STALE_DAYS goes
    other, stale = tmp_path / "pendulum-twin" / "numba-0000other", tmp_path / "pendulum-twin" / "numba-0000stale"
    other.mkdir()
    stale.mkdir()
    old = time.time() - (_numba_cache.STALE_DAYS + 1) * 86400
    os.utime(stale, (old, old))
    shutil.rmtree(tmp_path / "pendulum-twin" / f"numba-{_numba_cache.source_key()}")
    subprocess.check_call([sys.executable, "-c", code], env=dict(env, XDG_CACHE_HOME=str(tmp_path)))
    assert other.exists() and not stale.exists()
    mine = str(tmp_path / "mine")
    out = subprocess.check_output([sys.executable, "-c", code], env=dict(env, NUMBA_CACHE_DIR=mine), text=True)
    assert out.strip() == mine


@pytest.mark.parametrize("call, library_text, argv, flag_text", [
    (lambda: parse_keys("1:q"), "keys: token 1 '1:q': unknown key", ["--keys", "1:q"], "error: --keys: token 1"),
    (lambda: parse_actions("0,9", 0.2), "actions: token 2", ["--actions", "0,9"], "error: --actions: token 2"),
    (lambda: simulate(preset("lab1"), parse_state("omega=1")), "x0: token 1", ["--init", "omega=1"],
     "error: --init: token 1"),
    (lambda: parse_assignments(["cart.mas=1"]), "assignments: 'cart.mas=1'", ["--set", "cart.mas=1"],
     "error: --set: 'cart.mas=1'"),
    (lambda: simulate(preset("lab1"), None, None, duration=1, method="rk5"), "method 'rk5'",
     ["--method", "rk5"], None),
])
def test_library_errors_use_library_words_and_the_cli_shows_flags(call, library_text, argv, flag_text,
                                                                   capsys, tmp_path):
    """The library names its own arguments ("keys", "x0"); the CLI maps them to its flags."""
    with pytest.raises(PendulumTwinError) as info:
        call()
    assert str(info.value).startswith(library_text) and "--" not in str(info.value)
    if flag_text is None:  # argparse refuses it before the library sees it
        return
    rc = main(["simulate", *argv, "--duration", "0.1", "--out", str(tmp_path / "x.csv"), "--plot", "none"])
    err = capsys.readouterr().err
    assert rc == 2 and flag_text in err, err


def test_the_one_positive_check_names_the_argument_value_and_expectation():
    from pendulum_twin.checks import positive
    from pendulum_twin.errors import LinkError

    assert positive("dt", 1e-3, unit="s") == 1e-3 and positive("latency", 0, allow_zero=True) == 0.0
    with pytest.raises(ParameterError, match=r"^dt = 0\.0 s: expected a positive number$") as info:
        positive("dt", 0.0, unit="s", argument="dt")
    assert info.value.argument == "dt"
    with pytest.raises(LinkError, match=r"^--duration -1\.0 s: expected a non-negative number$"):
        positive("--duration", -1.0, unit="s", allow_zero=True, error=LinkError)
    for bad in (math.nan, math.inf, True, "x", None):
        with pytest.raises(ParameterError, match="expected a positive number"):
            positive("max_time", bad)
