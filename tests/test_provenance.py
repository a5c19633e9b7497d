"""Provenance and defaults (issue "Calibration that works on any rig's recordings", item 10).

A parameter file's [meta] table (physics.params.Provenance; physics.param_files reads and writes it) round-trips and is validated
naming the field; "(a guess)" marks only real guesses and fitted values show their sigma;
the calibrated preset is the default of DigitalTwin(); simulate starts at rest; a key
sequence file's x0 is where simulate and play --sequence start.
"""

from __future__ import annotations

import json
import math
import re
import tomllib

import numpy as np
import pytest

from pendulum_twin.cli import main
from pendulum_twin.errors import ParameterError, ScheduleError
from pendulum_twin.physics.layout import N_STATE, STATE_NAMES
from pendulum_twin.physics.param_files import default_preset, from_mapping, preset, save
from pendulum_twin.physics.params import SCHEMA_VERSIONS, Params, Provenance
from pendulum_twin.sim.param_file import load_params
from pendulum_twin.sim.rollout import simulate
from pendulum_twin.sim.schedule import Schedule, load_sequence
from pendulum_twin.sim.trajectory import read_csv

RIG = preset("rig")

META = Provenance(
    schema=1, source='a test "fit"\nover two lines', date="2026-12-15", package_version="0.1.0",
    recordings=("swing_a.csv", "pulse_L200_17.7cm.csv", "pulses.csv"),
    fitted=("pendulum.equivalent_length", "cart.mass", "motor.k"),
    sigma={"pendulum.equivalent_length": 3.3e-4, "cart.mass": 0.057, "motor.k": 0.023})


# -- [meta]: round trip, validation, equality ------------------------------------------

@pytest.mark.parametrize("params", [
    RIG, RIG.replace({"cart.viscous": 0.4}).with_meta(META),
    preset("lab1").with_meta(Provenance(fitted=("cart.mass",), sigma={"cart.mass": math.nan})),
], ids=["rig", "custom", "nan-sigma"])
def test_meta_round_trips_through_toml(params, tmp_path):
    assert params.meta is not None
    f = tmp_path / "p.toml"
    save(params, f, header="a header\nof two lines")
    back = load_params(f)
    assert back.meta == params.meta  # field by field
    assert back == params and np.array_equal(back.to_array(), params.to_array())
    assert back.to_dict() == params.to_dict()
    # and again: load -> write -> load is a fixed point
    f2 = tmp_path / "p2.toml"
    save(back, f2, header="a header\nof two lines")
    assert f2.read_text() == f.read_text()


def test_rig_preset_carries_its_fit_in_meta():
    m = RIG.meta
    assert m.schema in SCHEMA_VERSIONS and m.date and m.package_version
    assert "cart.mass" in m.fitted and m.sigma_of("cart.mass") == 0.057
    assert len(m.recordings) == 11 and all(r.endswith(".csv") for r in m.recordings)
    assert {"pendulum.length", "pendulum.inertia"} <= set(m.fitted_fields())  # through J_p/(m l)
    assert preset("lab1").meta is None  # built-in: no provenance table


def test_a_toml_date_is_accepted(tmp_path):
    f = tmp_path / "d.toml"
    f.write_text("[meta]\nschema = 1\ndate = 2026-12-15\n\n[cart]\nmass = 0.4\n")
    p = load_params(f)
    assert p.meta.date == "2026-12-15" and p.cart.mass == 0.4


BAD_META = [
    ('schema = "1"', r"meta\.schema = '1' \(str\): expected an integer"),
    ("schema = 2", r"meta\.schema = 2: unsupported parameter-file schema version; supported: 1"),
    ('source = "x"', r"meta\.schema: missing"),
    ('schema = 1\nsource = 3', r"meta\.source = 3 \(int\): expected a string"),
    ('schema = 1\nrecordings = "a.csv"', r"meta\.recordings = 'a\.csv' \(str\): expected an array of strings"),
    ('schema = 1\nrecordings = [1, 2]', r"meta\.recordings = \[1, 2\]"),
    ('schema = 1\nfitted = ["cart.mas"]', r"meta\.fitted: unknown parameter 'cart\.mas'; did you mean cart\.mass"),
    ('schema = 1\ndate = "yesterday"', r"meta\.date = 'yesterday' \(str\): expected an ISO 8601 date"),
    ('schema = 1\nautor = "me"', r"meta\.autor: unknown field"),
    ('schema = 1\nfitted = ["cart.mass"]\n[meta.sigma]\n"cart.mass" = "small"',
     r"meta\.sigma\.cart\.mass = 'small' \(str\): expected a number >= 0"),
    ('schema = 1\nfitted = ["cart.mass"]\n[meta.sigma]\n"cart.mass" = -0.1', r"meta\.sigma\.cart\.mass = -0\.1"),
    ('schema = 1\nfitted = ["cart.mass"]\n[meta.sigma]\n"cart.dry" = 0.1',
     r"meta\.sigma: 'cart\.dry' is not listed in meta\.fitted"),
]


@pytest.mark.parametrize("body, match", BAD_META)
def test_a_bad_meta_field_is_an_error_naming_the_file_and_the_field(body, match, tmp_path):
    f = tmp_path / "bad_meta.toml"
    f.write_text(f"[meta]\n{body}\n\n[cart]\nmass = 0.4\n")
    with pytest.raises(ParameterError, match=match) as info:
        load_params(f)
    assert str(info.value).startswith(f"{f}: ")


def test_meta_does_not_enter_equality_and_follows_replace():
    plain = RIG.with_meta(None)
    assert plain == RIG and hash(plain) == hash(RIG) and plain.meta is None
    assert RIG.replace({"cart.viscous": 0.1}).meta == RIG.meta  # same value: still the fit's
    changed = RIG.replace({"cart.mass": 0.4, "pendulum.length": 0.2})
    assert changed.meta.fitted_fields() == tuple(n for n in RIG.meta.fitted_fields()
                                                 if n not in ("cart.mass", "pendulum.length", "pendulum.inertia"))
    assert changed.meta.sigma_of("cart.mass") is None and changed.meta.sigma_of("motor.k") == 0.023
    with pytest.raises(ParameterError, match="Params.meta must be a Provenance"):
        Params(meta={"schema": 1})


# -- params: "(a guess)" only for guesses, fitted values with their sigma ----------------

def _lines(text: str) -> dict[str, str]:
    """section.key -> its line in `pendulum-twin params` output."""
    out, section = {}, None
    for line in text.splitlines():
        m = re.match(r"\[(\w+)\]$", line.split("#")[0].strip())
        if m:
            section = m.group(1)
        elif section and "=" in line and not line.startswith("#"):
            out[f"{section}.{line.split('=')[0].strip()}"] = line
    return out


def test_params_rig_marks_fitted_values_with_sigma_and_no_guess(capsys):
    assert main(["params", "--preset", "rig"]) == 0
    text = capsys.readouterr().out
    lines = _lines(text)
    meta = RIG.meta
    for name in meta.fitted_fields():
        line = lines[name]
        assert "(a guess)" not in line, line
        sd = meta.sigma_of(meta.fitted_through(name))
        assert f"+/- {sd:.2g})" in line and "(fitted" in line, line
    assert lines["cart.mass"].endswith("(fitted, +/- 0.057)")
    # what the fit did not determine and is still the built-in guess stays marked
    for name in ("pendulum.mass", "cart.viscous", "track.half_length"):
        assert lines[name].endswith("(a guess)"), lines[name]
    # and the printed set reads back with its provenance
    back = from_mapping(tomllib.loads(text))
    assert back == RIG and back.meta == RIG.meta


def test_params_lab1_still_marks_its_guesses(capsys):
    assert main(["params", "--preset", "lab1", "--set", "cart.mass=0.7"]) == 0
    lines = _lines(capsys.readouterr().out)
    assert lines["pendulum.mass"].endswith("(a guess)")
    assert "(a guess)" not in lines["cart.mass"]  # the user set it
    assert not any("fitted" in line for line in lines.values())


# -- defaults --------------------------------------------------------------------------

def test_digital_twin_starts_on_the_calibrated_preset():
    from pendulum_twin.lab import DigitalTwin
    assert default_preset() == "rig"
    twin = DigitalTwin()
    assert twin.params == RIG and twin.params.meta == RIG.meta
    # the rig's cart stops soon after a press (lab1's rolls on for tens of cm)
    twin.perform_action("left", 200)
    for _ in range(int(0.4 / twin.delta_t)):
        twin.step()
    assert twin.x_pivot < -0.05 and twin.x_dot == 0.0


def _run_simulate(tmp_path, *argv):
    out = tmp_path / "sim.csv"
    assert main(["simulate", *argv, "--duration", "0.3", "--out", str(out), "--plot", "none"]) == 0
    return read_csv(out)


def test_simulate_without_init_starts_at_rest(tmp_path):
    tr = _run_simulate(tmp_path)
    assert np.array_equal(tr.states[0], np.zeros(N_STATE))
    assert np.all(tr.states == 0.0)  # nothing drives it: it stays at rest
    tr = _run_simulate(tmp_path, "--init", "theta=0.5")
    assert tr.theta[0] == 0.5


# -- key sequence files with x0 ----------------------------------------------------------

def _seq(tmp_path, x0=None):
    data = {"keys": [[0.05, "k"], [0.2, "f"]]}
    if x0 is not None:
        data["x0"] = x0
    f = tmp_path / "seq.json"
    f.write_text(json.dumps(data))
    return f


def test_sequence_x0_is_the_initial_state_of_simulate(tmp_path):
    x0 = {"theta": 0.3, "theta_dot": -0.2, "x": 0.01}
    seq = _seq(tmp_path, x0)
    sched, state = load_sequence(seq, with_x0=True)
    assert state.tolist() == [x0.get(n, 0.0) for n in STATE_NAMES]
    assert isinstance(load_sequence(seq), Schedule)  # the old call is unchanged
    tr = _run_simulate(tmp_path, "--sequence", str(seq))
    assert np.array_equal(tr.states[0], state)
    ref = simulate(RIG, state, sched, duration=0.3, dt=1e-3)
    # the same run (the CSV keeps 9 significant digits; its current column is the output's)
    np.testing.assert_allclose(tr.states[:, :4], ref.states[:, :4], rtol=1e-8, atol=1e-9)
    # --init wins over the file's x0
    assert _run_simulate(tmp_path, "--sequence", str(seq), "--init", "theta=0.1").theta[0] == 0.1
    # a file without x0 starts at rest, as before
    assert np.array_equal(_run_simulate(tmp_path, "--sequence", str(_seq(tmp_path))).states[0], np.zeros(N_STATE))
    assert load_sequence(_seq(tmp_path), with_x0=True)[1] is None


def test_sequence_x0_is_the_initial_state_of_play(tmp_path):
    pytest.importorskip("pygame")
    seq = _seq(tmp_path, {"theta": 0.3, "theta_dot": -0.2})
    rec = tmp_path / "play.csv"
    assert main(["play", "--headless", "--fast", "--sequence", str(seq), "--duration", "0.3",
                 "--record", str(rec)]) == 0
    tr = read_csv(rec)
    assert tr.theta[0] == 0.3 and tr.theta_dot[0] == -0.2


@pytest.mark.parametrize("x0, match", [
    ({"omega": 1.0}, r"x0\.omega: unknown state variable"),
    ({"theta": "0.3"}, r"x0\.theta = '0\.3': expected a finite number"),
    ([0.0, 0.3], r"x0 = \[0\.0, 0\.3\]: expected an object by state name"),
])
def test_a_bad_x0_names_the_file_and_the_entry(x0, match, tmp_path):
    seq = _seq(tmp_path, x0)
    with pytest.raises(ScheduleError, match=match) as info:
        load_sequence(seq, with_x0=True)
    assert str(info.value).startswith(str(seq))


def test_swingup_writes_the_state_it_searched_from(tmp_path):
    seq = tmp_path / "seq.json"
    main(["control", "swingup", "--evaluations", "40", "--pop-size", "20", "--test-sets", "1",
          "--max-presses", "2", "--horizon", "1", "--out", str(seq)])  # 1: not upright, written anyway
    data = json.loads(seq.read_text())
    assert data["x0"] == {n: 0.0 for n in STATE_NAMES}
    _, x0 = load_sequence(seq, with_x0=True)
    assert np.array_equal(x0, np.zeros(N_STATE))
