"""The CSVs the twin writes: ``#`` metadata, a ``drive`` column, float numbers, and the
earlier ``command`` schema (inf / nan sentinels) still read."""

from __future__ import annotations

import math

import numpy as np
import pytest

import pendulum_twin
from pendulum_twin.cli import main
from pendulum_twin.errors import RecordingError
from pendulum_twin.physics.param_files import preset
from pendulum_twin.sim.rollout import simulate
from pendulum_twin.sim.schedule import parse_keys, parse_voltage
from pendulum_twin.sim.trajectory import (
    CSV_COLUMNS,
    DRIVE_STATES,
    LEGACY_COLUMNS,
    commands_from_drive,
    params_from_line,
    read_csv,
    read_metadata,
)

pd = pytest.importorskip("pandas")


def _read_back(path, inputs_word: str):
    """pandas' view of a twin CSV, checked: metadata parsed, every number float64, drive words."""
    meta = read_metadata(path)
    assert meta["package_version"] == pendulum_twin.__version__
    assert inputs_word in meta["inputs"] and meta["dt"].endswith(" s") and "theta=rad" in meta["units"]
    params_from_line(meta["params"])  # every value there, and valid
    df = pd.read_csv(path, comment="#")
    assert tuple(df.columns) == CSV_COLUMNS
    bad = {c: str(df[c].dtype) for c in df.columns if c != "drive" and df[c].dtype != np.float64}
    assert not bad, bad
    assert set(df["drive"]) <= set(DRIVE_STATES)
    assert np.isfinite(df.drop(columns="drive").to_numpy()).all()  # no inf / nan sentinels
    return df


@pytest.mark.parametrize("idle", ["brake", "coast"])
def test_simulate_csv_is_floats_and_drive_words_for_either_idle(tmp_path, idle):
    # at rest with no input every number but the energy is a whole 0: spelt 0.0, so that
    # pandas makes it float64 (it made int64 of voltage in brake runs, float64 in coast runs)
    out = tmp_path / "run.csv"
    assert main(["-q", "simulate", "--preset", "lab1", "--idle", idle, "--duration", "0.05", "--out", str(out),
                 "--plot", "none"]) == 0
    df = _read_back(out, f"idle {idle}")
    assert (df["drive"] == idle).all() and (df["voltage"] == 0.0).all() and (df["x"] == 0.0).all()
    assert np.isnan(read_csv(out).commands).all() == (idle == "coast")


def test_simulate_csv_voltage_is_the_applied_one(tmp_path):
    out = tmp_path / "run.csv"
    assert main(["-q", "simulate", "--preset", "lab1", "--set", "drive.bridge_drop=1.5", "--idle", "coast",
                 "--voltage", "0:6,0.02:12,0.04:0", "--duration", "0.06", "--out", str(out), "--plot", "none"]) == 0
    df = _read_back(out, "--voltage 0:6,0.02:12,0.04:0")
    full = 12.0 - 1.5
    by_time = df.set_index("t")
    assert by_time.loc[0.01, "drive"] == "drive" and by_time.loc[0.01, "voltage"] == pytest.approx(full / 2)
    assert by_time.loc[0.03, "voltage"] == pytest.approx(full)
    assert by_time.loc[0.05, "drive"] == "brake" and by_time.loc[0.05, "voltage"] == 0.0
    back = read_csv(out)  # the commands rebuilt under the file's own parameters (bridge drop 1.5 V)
    assert back.params.drive.bridge_drop == 1.5
    u = back.commands[np.searchsorted(back.t, [0.01, 0.03, 0.05])]
    assert u[0] == pytest.approx(6.0) and u[1] == math.inf and u[2] == 0.0


@pytest.mark.parametrize("argv,word", [
    (["control", "balance", "--preset", "lab1", "--duration", "0.5", "--init", "theta=3.1"], "LQR"),
    (["control", "pulse-balance", "--preset", "lab1", "--duration", "0.5"], "pulse balance"),
])
def test_control_csvs_have_metadata_and_floats(tmp_path, argv, word):
    out = tmp_path / "c.csv"
    main(["-q"] + argv + ["--out", str(out)])  # the exit code says whether it balanced in 0.5 s
    df = _read_back(out, word)
    assert len(df) == 501


def test_a_file_of_the_earlier_command_schema_still_reads(tmp_path):
    # written as version 0.1 did: np.savetxt of the numeric table, inf / 0 / nan commands,
    # an empty voltage (nan) while coasting, no metadata
    p = preset("lab1")
    tr = simulate(p, [0.0, 0.0, 0.3, 0.0], parse_keys("0.02:a", idle="coast"), duration=0.1, dt=1e-3, idle="coast")
    legacy = {c: tr.column(c) for c in LEGACY_COLUMNS}
    legacy["voltage"] = np.where(np.isnan(tr.commands), np.nan, tr.voltage)
    old = tmp_path / "old.csv"
    np.savetxt(old, np.column_stack([legacy[c] for c in LEGACY_COLUMNS]), delimiter=",",
               header=",".join(LEGACY_COLUMNS), comments="", fmt="%.9g")
    text = old.read_text()
    assert ",inf\n" in text.replace("-inf", "inf") and ",nan\n" in text  # the sentinels are there
    back = read_csv(old, p)
    np.testing.assert_array_equal(back.commands, tr.commands)
    assert set(back.drive) == {"drive", "coast"}
    # ... and maps to the new schema when written again
    new = tmp_path / "new.csv"
    back.to_csv(new, inputs="re-written")
    df = _read_back(new, "re-written")
    np.testing.assert_array_equal(df["drive"].to_numpy(), tr.drive)
    np.testing.assert_allclose(df["theta"], tr.theta, rtol=1e-8)


def test_drive_words_and_commands_invert(tmp_path):
    p = preset("lab1").replace({"drive.bridge_drop": 2.0})
    u = np.array([np.inf, -np.inf, 6.0, -3.0, 0.0, np.nan, 1e3])
    tr = simulate(p, None, u, duration=0.007, dt=1e-3)
    assert tr.drive.tolist()[:7] == ["drive", "drive", "drive", "drive", "brake", "coast", "drive"]
    back = commands_from_drive(tr.drive[:7], tr.voltage[:7], p)
    # a command above the supply is a full pulse (the bridge clips it): it reads back as one
    np.testing.assert_allclose(back, [np.inf, -np.inf, 6.0, -3.0, 0.0, np.nan, np.inf])


def test_a_bad_drive_word_is_a_clear_error(tmp_path):
    tr = simulate(preset("lab1"), None, parse_voltage("0:6"), duration=0.003, dt=1e-3)
    path = tmp_path / "r.csv"
    tr.to_csv(path)
    head, sep, rows = path.read_text().partition("momentum,drive\n")
    path.write_text(head + sep + rows.replace(",drive\n", ",drivex\n", 1))
    with pytest.raises(RecordingError, match="drive 'drivex' is not one of drive, brake, coast"):
        read_csv(path)


def test_dataframe_round_trips_through_the_csv(tmp_path):
    tr = simulate(preset("rig"), [0.0, 0.0, 0.2, 0.0], parse_keys("0.01:;"), duration=0.05, dt=1e-3)
    path = tmp_path / "r.csv"
    tr.to_csv(path)
    df = pd.read_csv(path, comment="#", dtype={"drive": pd.CategoricalDtype(DRIVE_STATES)})
    pd.testing.assert_frame_equal(df, tr.to_dataframe(), rtol=1e-8)


def test_npz_has_drive_codes_and_no_sentinels(tmp_path):
    tr = simulate(preset("lab1"), None, parse_keys("0.01:a", idle="coast"), duration=0.05, dt=1e-3, idle="coast")
    tr.to_npz(tmp_path / "r.npz")
    z = np.load(tmp_path / "r.npz")
    assert "drive" not in z["columns"].tolist() and np.isfinite(z["data"]).all()
    assert z["drive_states"][z["drive"]].tolist() == tr.drive.tolist()
    assert set(tr.drive) == {"drive", "coast"}


def test_an_unknown_parameter_in_the_params_line_warns_and_the_data_still_read(tmp_path, caplog):
    tr = simulate(preset("lab1"), None, parse_voltage("0:6"), duration=0.003, dt=1e-3)
    path = tmp_path / "r.csv"
    tr.to_csv(path)
    path.write_text(path.read_text().replace("# params: ", "# params: cart.colour=1.0 ", 1))
    with caplog.at_level("WARNING", logger="pendulum_twin"):
        back = read_csv(path)
    assert "cart.colour" in caplog.text and "default parameters" in caplog.text
    np.testing.assert_allclose(back.theta, tr.theta, rtol=1e-8)


def test_recordings_replays_and_estimates_to_dataframe():
    """to_dataframe on a recording, its replay and its smoothed estimate: the same samples,
    int64 time stamps, float64 numbers, units for every column."""
    from pathlib import Path

    from pendulum_twin.data.recording import load_recording
    from pendulum_twin.estimate.kalman import process_data
    from pendulum_twin.identify.replay import replay

    path = Path(__file__).parent / "fixtures" / "rig" / "pulse_L50_2.3cm.csv"
    rig = preset("rig")
    rec = load_recording(path)
    frames = {"recording": rec.to_dataframe(), "replay": replay(rig, path).to_dataframe(),
              "estimate": process_data(rec, rig).to_dataframe()}
    for name, df in frames.items():
        assert len(df) == len(rec), name
        np.testing.assert_array_equal(df["time_us"].to_numpy(), rec.time_us)
        assert df["time_us"].dtype == np.int64, name
        assert all(df[c].dtype == np.float64 for c in df.columns if c != "time_us"), name
        assert set(df.attrs["units"]) == set(df.columns), name
    assert frames["recording"].attrs["pulses"][0]["ms"] == -50  # the file's one pulse, 50 ms to the left
    np.testing.assert_array_equal(frames["recording"]["encoder"].to_numpy(), rec.encoder)
    assert frames["replay"].attrs["angle_rms"] > 0 and frames["replay"]["theta_pred"].notna().any()
    assert frames["estimate"]["sd_theta"].gt(0).all() and frames["estimate"].attrs["units"]["sd_theta"] == "rad"
