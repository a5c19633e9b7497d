"""Sweeps (issue 16): one specification, the same table in-process, on a local cluster of
worker processes and on a scheduler and workers started as separate processes; a worker
killed mid-sweep loses nothing; an interrupted sweep computes only its missing chunks.

Real parts throughout: real ``dask scheduler`` / ``dask worker`` processes on localhost,
the compiled engine, files on disk.  The sweeps are small (a few thousand runs of 2 s).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
distributed = pytest.importorskip("distributed")

from pendulum_twin import sweep  # noqa: E402
from pendulum_twin.errors import LinkError, OutputError, ParameterError, ScheduleError  # noqa: E402
from pendulum_twin.physics.param_files import preset  # noqa: E402

#: A swing-up found by `control swingup` on the rig preset: upright at 1.39 s nominally,
#: so a 3 % spread gives a mix of successes and failures.
SWINGUP = "0:s,0.34:l,0.49:l,0.64:l,0.79:s,0.94:a,1.14:l"

SPEC = {
    "preset": "rig", "duration": 2.0, "init": "theta=0", "keys": SWINGUP, "samples": 750, "seed": 1,
    "vary": {"pendulum.length": {"dist": "normal", "rel": 0.03},
             "motor.k": {"dist": "uniform", "low": 0.26, "high": 0.275},
             "cart.dry": {"grid": [3.0, 3.2, 3.4, 3.6]}},
}
N_RUNS = 3000


def _toml(d: dict) -> str:
    lines = []
    for k, v in d.items():
        if k != "vary":
            lines.append(f"{k} = {json.dumps(v)}")
    lines.append("[vary]")
    for name, entry in d["vary"].items():
        inner = ", ".join(f"{k} = {json.dumps(v)}" for k, v in entry.items())
        lines.append(f'"{name}" = {{ {inner} }}')
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def reference():
    """The table in-process, with the automatic chunks."""
    return sweep.run(SPEC)


def test_the_table_has_one_row_per_run_with_the_varied_values_and_metrics(reference):
    df = reference
    assert len(df) == N_RUNS and list(df["run"]) == list(range(N_RUNS))
    assert list(df.columns) == ["run", "pendulum.length", "motor.k", "cart.dry", *sweep.METRICS]
    # the grid: 750 draws at each cart.dry, the last grid entry varying fastest over blocks of samples
    assert (df["cart.dry"].to_numpy() == np.repeat([3.0, 3.2, 3.4, 3.6], 750)).all()
    k = df["motor.k"].to_numpy()
    assert k.min() >= 0.26 and k.max() <= 0.275 and abs(k.mean() - 0.2675) < 0.0005
    rel = df["pendulum.length"].to_numpy() / preset("rig").pendulum.length - 1
    assert abs(rel.std() - 0.03) < 0.003 and abs(rel.mean()) < 0.003
    # a mix of outcomes: the study means something
    assert 0.02 < df["success"].mean() < 0.98
    ok = df["success"].to_numpy()
    assert np.isfinite(df["time_to_upright"][ok]).all() and np.isinf(df["time_to_upright"][~ok]).all()


def test_a_run_of_the_sweep_is_the_run_simulate_gives():
    """No vary: one run; its metrics from the trajectory of the ordinary simulate path."""
    from pendulum_twin.sim.metrics import first_upright
    from pendulum_twin.sim.rollout import simulate
    from pendulum_twin.sim.schedule import parse_keys

    spec = {k: v for k, v in SPEC.items() if k not in ("vary", "samples")}
    row = sweep.run(spec).iloc[0]
    p = preset("rig")
    tr = simulate(p, None, parse_keys(SWINGUP), duration=2.0, dt=1e-3)
    assert row["time_to_upright"] == pytest.approx(first_upright(tr.t, tr.states), abs=1e-12)
    assert math.isfinite(row["time_to_upright"]) and bool(row["success"])
    assert row["max_abs_x"] == np.abs(tr.x).max()
    assert row["final_energy"] == pytest.approx(tr.energy[-1], rel=1e-12, abs=1e-14)
    assert bool(row["hit_stop"]) == bool(np.abs(tr.x).max() >= p.track.half_length)


def test_a_cart_driven_into_the_stop_reports_it():
    spec = {"preset": "rig", "duration": 2.0, "voltage": "0:12", "metrics": ["hit_stop", "max_abs_x"]}
    row = sweep.run(spec).iloc[0]
    assert bool(row["hit_stop"]) and row["max_abs_x"] == pytest.approx(preset("rig").track.half_length)
    assert list(sweep.run(spec).columns) == ["run", "hit_stop", "max_abs_x"]


def test_draws_depend_only_on_the_seed_and_the_index():
    s = sweep.from_mapping(SPEC)
    whole = s.values(0, N_RUNS)
    part = s.values(1234, 1300)
    for name in whole:
        assert (part[name] == whole[name][1234:1300]).all()
    other = sweep.from_mapping({**SPEC, "seed": 2}).values(0, 100)
    assert not np.array_equal(other["pendulum.length"], whole["pendulum.length"][:100])
    # adding a varied parameter leaves the others' draws as they were
    more = sweep.from_mapping({**SPEC, "vary": {**SPEC["vary"], "cart.mass": {"dist": "normal", "rel": 0.01}}})
    assert (more.values(0, 100)["motor.k"] == whole["motor.k"][:100]).all()


def test_the_chunking_does_not_change_the_table(reference):
    pd.testing.assert_frame_equal(sweep.run(SPEC, chunk_size=97), reference)


@pytest.mark.slow
def test_a_local_cluster_of_two_worker_processes_gives_the_identical_table(reference):
    with sweep.cluster(workers=2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        df = sweep.run(SPEC, client, chunk_size=250)
    pd.testing.assert_frame_equal(df, reference)
    assert df.attrs["sweep"]["computed"] == 12


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args) -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "dask", *args]


@pytest.fixture
def separate_cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on localhost (one thread each)."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = open(tmp_path / "dask.log", "w")
    procs = [subprocess.Popen(_dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"),
                              stdout=logs, stderr=subprocess.STDOUT)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen(_dask("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                                "--death-timeout", "30"),
                                          stdout=logs, stderr=subprocess.STDOUT))
        client = distributed.Client(address, timeout="30s")
        client.wait_for_workers(2, timeout=60)
        yield client
        client.close()
    finally:
        # the workers first, then the scheduler (a worker told to stop while its scheduler
        # goes away may hang on its goodbye)
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        logs.close()


@pytest.mark.slow
def test_a_scheduler_and_workers_as_separate_processes_give_the_identical_table(reference, separate_cluster):
    df = sweep.run(SPEC, separate_cluster, chunk_size=300)
    pd.testing.assert_frame_equal(df, reference)
    # the chunks ran on both workers, in other processes
    pids = set(separate_cluster.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_nothing(reference):
    with sweep.cluster(workers=2) as client:
        pids = client.run(os.getpid)  # worker address -> pid
        victim = sorted(pids.values())[0]
        seen = []

        def kill_one(k, done):
            seen.append(k)
            if done == 3:
                os.kill(victim, signal.SIGKILL)

        df = sweep.run(SPEC, client, chunk_size=100, on_chunk=kill_one)
        # the nanny started a new worker in its place: the old process is gone
        alive = set(client.run(os.getpid).values())
    assert victim not in alive
    assert sorted(seen) == list(range(30))  # every chunk came back exactly once
    pd.testing.assert_frame_equal(df, reference)


def test_an_interrupted_sweep_resumed_computes_only_the_missing_chunks(reference, tmp_path):
    out = tmp_path / "results.parquet"

    def stop_after_4(k, done):
        if done == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run(SPEC, out=out, chunk_size=200, on_chunk=stop_after_4)
    parts = sorted((tmp_path / "results.parquet.parts").glob("chunk-*.npz"))
    assert not out.exists() and len(parts) == 4
    parts[0].write_bytes(b"half a file")  # a damaged part is computed again
    computed = []
    # resumed with another chunk size asked: the chunks it started with are kept
    df = sweep.run(SPEC, out=out, chunk_size=333, on_chunk=lambda k, done: computed.append(k))
    assert len(computed) == 15 - 3 and df.attrs["sweep"]["computed"] == 12 and df.attrs["sweep"]["chunks"] == 15
    assert int(parts[0].stem.split("-")[1]) in computed
    pd.testing.assert_frame_equal(df, reference)
    pd.testing.assert_frame_equal(pd.read_parquet(out), reference)
    assert not (tmp_path / "results.parquet.parts").exists()
    # finished: started again it computes nothing and returns the table
    again = sweep.run(SPEC, out=out)
    assert again.attrs["sweep"]["computed"] == 0
    pd.testing.assert_frame_equal(again, reference)


def test_a_results_file_of_another_specification_is_refused(tmp_path):
    small = {**SPEC, "samples": 10, "duration": 0.5}
    out = tmp_path / "r.csv"
    sweep.run(small, out=out)
    before = out.read_text()
    with pytest.raises(OutputError, match="another sweep specification"):
        sweep.run({**small, "seed": 2}, out=out)
    assert out.read_text() == before
    # partial results of another specification are refused too
    out2 = tmp_path / "p.parquet"
    with pytest.raises(KeyboardInterrupt):
        sweep.run(small, out=out2, chunk_size=5, on_chunk=lambda k, d: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(OutputError, match="partial results of another"):
        sweep.run({**small, "vary": {**small["vary"], "cart.dry": {"grid": [3.0]}}}, out=out2)
    # a file the sweep did not write
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(OutputError, match="not written by this sweep"):
        sweep.run(small, out=tmp_path / "x.csv")
    with pytest.raises(OutputError, match=r"unsupported file type '\.xlsx'; expected one of \.parquet, \.pq, \.csv"):
        sweep.run(small, out=tmp_path / "r.xlsx")


@pytest.mark.parametrize("change, kind, words", [
    ({"vary": {"pendulum.lenght": {"dist": "normal", "rel": 0.03}}}, ParameterError,
     ["pendulum.lenght", "did you mean pendulum.length"]),
    ({"metrics": ["sucess"]}, ParameterError, ["sucess", "did you mean success"]),
    ({"vary": {"motor.k": {"dist": "uniform", "low": 0.2}}}, ParameterError, ["vary.motor.k", "'high'"]),
    ({"vary": {"motor.k": {"dist": "normal"}}}, ParameterError, ["vary.motor.k", "'rel'", "'std'"]),
    ({"vary": {"motor.k": {"dist": "normal", "rel": 0.1, "trunc": 3}}}, ParameterError,
     ["vary.motor.k.trunc", "did you mean truncate"]),
    ({"vary": {"motor.k": {"dist": "gauss", "rel": 0.1}}}, ParameterError, ["vary.motor.k.dist", "normal, uniform"]),
    ({"vary": {"motor.k": {"rel": 0.1}}}, ParameterError, ["vary.motor.k", "'dist'"]),
    ({"vary": {"cart.dry": {"grid": [3.0, -1.0]}}}, ParameterError, ["vary.cart.dry", "-1.0", "allowed range"]),
    ({"samples": 0}, ParameterError, ["samples = 0", ">= 1"]),
    ({"duraton": 3}, ParameterError, ["duraton", "did you mean duration"]),
    ({"keys": "0:q"}, ScheduleError, ["keys: token 1", "unknown key 'q'"]),
    ({"controller": "swingup-balanse"}, ParameterError, ["swingup-balanse", "did you mean swingup-balance"]),
])
def test_bad_specifications_name_the_field_the_value_and_what_was_expected(change, kind, words):
    spec = {k: v for k, v in SPEC.items() if not (k == "keys" and "controller" in change)}
    with pytest.raises(kind) as err:
        sweep.run({**spec, **change})
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_a_random_entry_needs_a_number_of_samples():
    spec = {k: v for k, v in SPEC.items() if k != "samples"}
    with pytest.raises(ParameterError, match=r"missing field 'samples'.*pendulum\.length, motor\.k"):
        sweep.run(spec)


def test_a_draw_outside_the_allowed_range_names_the_run():
    spec = {"preset": "rig", "duration": 0.1, "samples": 200, "vary": {"cart.dry": {"dist": "normal", "rel": 1.0}}}
    with pytest.raises(ParameterError, match=r"vary\.cart\.dry: value -.* \(run \d+\) is outside the allowed range"):
        sweep.run(spec)


def test_an_unreachable_scheduler_is_one_line_with_the_address():
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(LinkError) as err:
        sweep.connect(address, timeout=1.0)
    text = str(err.value)
    assert address in text and "\n" not in text and text.startswith("scheduler: ")


def test_the_command_line_starts_without_dask():
    code = ("import sys; from pendulum_twin.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pyarrow') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_command_line_writes_the_table_and_names_bad_input(tmp_path, capsys):
    from pendulum_twin.cli import main

    spec = tmp_path / "spec.toml"
    spec.write_text(_toml({**SPEC, "samples": 25}))
    out = tmp_path / "results.csv"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    df = pd.read_csv(out, comment="#")  # the metadata lines first
    assert len(df) == 100 and list(df.columns) == ["run", "pendulum.length", "motor.k", "cart.dry", *sweep.METRICS]
    pd.testing.assert_frame_equal(df, sweep.run({**SPEC, "samples": 25}), check_dtype=False, rtol=1e-15)
    assert "100 runs" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text(_toml({**SPEC, "vary": {"motor.kk": {"dist": "normal", "rel": 0.1}}}))
    assert main(["sweep", str(bad), "--out", str(tmp_path / "b.csv"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "motor.kk" in err and "did you mean motor.k" in err
    assert main(["sweep", str(spec), "--out", str(tmp_path / "w.csv"), "--workers", "-1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--workers = -1: expected a number of worker processes >= 0 (0: in-process)")


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_the_table_carries_the_spec_version_parameters_and_units(tmp_path, suffix):
    """The metadata round trip (issue 28): Parquet through pandas (df.attrs, which pandas
    writes into the schema metadata as PANDAS_ATTRS) and pyarrow's schema metadata;
    CSV through its '#' lines."""
    from pendulum_twin import __version__
    from pendulum_twin.physics.params import field_of
    from pendulum_twin.sim.trajectory import params_from_line
    from pendulum_twin.sweep.store import read_table
    text = _toml({**SPEC, "samples": 2, "set": ["cart.mass=0.45"]}) + "# a comment   kept  as written\n"
    path = tmp_path / "spec.toml"
    path.write_text(text)
    out = tmp_path / f"results{suffix}"
    df = sweep.run(str(path), out=out)
    if suffix == ".parquet":
        back = pd.read_parquet(out)
        pa_meta = pytest.importorskip("pyarrow.parquet").read_schema(out).metadata
        assert json.loads(pa_meta[b"PANDAS_ATTRS"]) == back.attrs
    else:
        back = read_table(out)
        pd.testing.assert_frame_equal(pd.read_csv(out, comment="#"), back)
    attrs = back.attrs
    assert "sweep" not in attrs  # the run's timing stays in memory, the file is the same whoever ran it
    assert attrs == {k: v for k, v in df.attrs.items() if k != "sweep"}
    assert attrs["spec"] == text and attrs["spec_file"] == str(path)
    assert attrs["package_version"] == __version__
    assert attrs["params_from"] == "preset 'rig' with set cart.mass=0.45"
    assert attrs["params_source"] == preset("rig").meta.source
    assert np.array_equal(params_from_line(attrs["params"]).to_array(),
                          preset("rig").replace({"cart.mass": 0.45}).to_array())
    units = attrs["units"]
    assert list(units) == list(back.columns)
    assert units["pendulum.length"] == field_of("pendulum.length").metadata["unit"] == "m"
    assert units["cart.dry"] == "N" and units["time_to_upright"] == "s" and units["final_energy"] == "J"
    assert attrs["fingerprint"] == sweep.load_spec(path).fingerprint()
    pd.testing.assert_frame_equal(back, sweep.run(str(path)), check_dtype=False)


def test_a_local_cluster_opens_no_dashboard_unless_asked(recwarn, caplog):
    """No dashboard pages unless asked, and no warning even with Dask's default port 8787
    taken (as by another user's cluster on a shared machine)."""
    import logging
    import urllib.error
    import urllib.request
    caplog.set_level(logging.WARNING)
    squat = socket.socket()
    try:
        squat.bind(("127.0.0.1", 8787))
        squat.listen()
    except OSError:
        pass  # taken already: the same situation
    try:
        with sweep.cluster(workers=1) as client:
            link = client.dashboard_link
            assert ":8787/" not in link
            with pytest.raises(urllib.error.HTTPError) as exc:
                urllib.request.urlopen(link, timeout=30)
            assert exc.value.code == 404  # the scheduler's HTTP server answers, with no dashboard
    finally:
        squat.close()
    with sweep.cluster(workers=1, dashboard=True) as client:
        link = client.dashboard_link
        assert link.startswith("http://") and link.endswith("/status")
        with urllib.request.urlopen(link, timeout=30) as page:  # a real page from bokeh's server
            assert page.status == 200 and b"Dask" in page.read()
    assert not [str(w.message) for w in recwarn.list]
    assert not [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    with pytest.raises(ParameterError, match="in-process sweep .* has no Dask dashboard"):
        with sweep.cluster(workers=0, dashboard=True):
            pass


@pytest.mark.slow
def test_the_command_line_prints_the_dashboard_and_warns_of_nothing(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(_toml({**SPEC, "samples": 2}))
    res = subprocess.run([sys.executable, "-W", "default", "-m", "pendulum_twin", "sweep", str(spec),
                          "--out", str(tmp_path / "r.parquet"), "--workers", "1", "--dashboard", "--no-progress"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("dashboard: http://127.0.0.1:") and lines[0].endswith("/status"), lines
    assert "8 runs" in lines[1]
    # stderr: the size it stated before starting (issue 27), and no warning
    assert [line for line in res.stderr.splitlines() if not line.startswith("sweep: 8 runs of ")] == [], res.stderr


def test_the_sequence_file_and_its_start_are_read_relative_to_the_spec(tmp_path):
    (tmp_path / "seq.json").write_text(json.dumps({"keys": [[0.0, "s"], [0.34, "l"]], "x0": {"theta": 0.2}}))
    spec = tmp_path / "spec.toml"
    spec.write_text('preset = "rig"\nduration = 0.5\nsequence = "seq.json"\n')
    s = sweep.load_spec(spec)
    assert s.x0[2] == 0.2 and s.u[0] == -np.inf and s.u[345] == np.inf


# -- control swingup --robust through the same machinery ---------------------------------

def _swingup_problem():
    from pendulum_twin.control import search as S
    rig = preset("rig")
    problem = S.PulseProblem(rig, max_presses=7, horizon=2.0)
    # the SWINGUP presses as a genome: gap to the previous press [s], signed level (50 ms units)
    genome = np.array([0.0, -3, 0.34, 3, 0.15, 3, 0.15, 3, 0.15, -3, 0.15, -4, 0.2, 3], dtype=float)
    sets = S.sample_params(rig, 60, 0.03, seed=10_000)
    return S, problem, genome, sets


def test_the_robustness_replay_is_unchanged_through_the_sweep_chunks():
    S, problem, genome, sets = _swingup_problem()
    direct = S.replay(problem, genome, sets)
    assert 0.0 < direct.rate < 1.0  # a mix: the comparison can fail
    chunked = S.replay(problem, genome, sets, executor=sweep.executor(None, chunk_size=7))
    assert (chunked.success == direct.success).all() and chunked.rate == direct.rate
    assert np.array_equal(chunked.time_to_upright, direct.time_to_upright)
    assert np.array_equal(chunked.cost, direct.cost)
    # the nominal set reaches upright when the search says so
    assert S.replay(problem, genome, [preset("rig")]).time_to_upright[0] == pytest.approx(1.395, abs=0.006)


@pytest.mark.slow
def test_control_swingup_robust_gives_the_same_figures_on_a_local_cluster(tmp_path):
    from pendulum_twin.cli import main

    S, problem, genome, sets = _swingup_problem()
    direct = S.replay(problem, genome, sets)
    with sweep.cluster(workers=2) as client:
        remote = S.replay(problem, genome, sets, executor=sweep.executor(client, chunk_size=10))
    assert np.array_equal(remote.cost, direct.cost) and np.array_equal(remote.success, direct.success)
    outs = []
    for workers in ("0", "2"):
        out = tmp_path / f"seq{workers}.json"
        assert main(["control", "swingup", "--evaluations", "200", "--pop-size", "20", "--robust", "3",
                     "--robust-evaluations", "200", "--test-sets", "30", "--horizon", "2", "--seed", "3",
                     "--workers", workers, "--out", str(out)]) in (0, 1)
        data = json.loads(out.read_text())
        outs.append({k: data[k] for k in ("keys", "robust_success", "method", "time_to_upright")})
    assert outs[0] == outs[1]


def test_a_controller_sweep_counts_success_only_when_held():
    """swing-up + LQR: success when upright at the end (held); the rows as control.base.run gives them."""
    from pendulum_twin.control.base import run as run_controller
    from pendulum_twin.control.catalog import make_controller
    from pendulum_twin.sim.metrics import upright_box

    spec = {"preset": "rig", "duration": 8.0, "controller": "swingup-balance", "samples": 2, "seed": 4,
            "vary": {"pendulum.length": {"dist": "normal", "rel": 0.02}}}
    df = sweep.run(spec)
    short = sweep.run({**spec, "duration": 1.0})  # not yet up after 1 s: no success
    assert not short["success"].any()
    rig = preset("rig")
    for row in df.itertuples(index=False):
        p = rig.replace({"pendulum.length": row[1]})
        tr = run_controller(make_controller("swingup-balance", p), p, None, duration=8.0)
        up = upright_box(tr.states)
        assert row.success == bool(up[-1] and up.any())
        assert row.max_abs_x == np.abs(tr.x).max()
    assert df["success"].all()


def test_the_success_map_is_drawn_from_the_table(tmp_path):
    from pendulum_twin.sweep.figures import success_map

    df = pd.DataFrame({"a": np.repeat([1.0, 2.0, 3.0], 40), "b": np.tile(np.linspace(0, 1, 40), 3),
                       "success": np.repeat([True, False, True], 40)})
    path = success_map(df, "a", "b", tmp_path / "map.png")
    assert path.stat().st_size > 5000
    with pytest.raises(ParameterError, match="'sucess' is not a column.*did you mean success"):
        success_map(df, "a", "b", tmp_path / "x.png", metric="sucess")


def test_a_sweep_against_a_recording_reports_the_replay_angle_rms(tmp_path):
    from pendulum_twin.identify.replay import replay

    rec = tmp_path / "pulse_R100_7.1cm.csv"  # beside the spec: its files are relative to it, inside its folder
    rec.write_bytes((Path(__file__).resolve().parent / "fixtures" / "rig" / rec.name).read_bytes())
    rig = preset("rig")
    spec = tmp_path / "spec.toml"
    spec.write_text(f'preset = "rig"\nrecording = "{rec.name}"\n[vary]\n'
                    f'"pendulum.length" = {{ grid = [{rig.pendulum.length!r}, {1.2 * rig.pendulum.length!r}] }}\n')
    df = sweep.run(spec)
    assert list(df.columns) == ["run", "pendulum.length", "angle_rms", "max_abs_x", "hit_stop"]
    nominal = replay(rig, rec)
    assert df["angle_rms"][0] == nominal.angle_rms
    assert df["max_abs_x"][0] == np.nanmax(np.abs(nominal.x_pred))
    assert df["angle_rms"][1] != df["angle_rms"][0]  # the length reaches the replay
    with pytest.raises(ParameterError, match="unknown metric 'success' for a sweep against a recording"):
        sweep.run({"preset": "rig", "recording": str(rec), "metrics": ["success"]})
    with pytest.raises(ParameterError, match="give no keys"):
        sweep.run({"preset": "rig", "recording": str(rec), "keys": "0:a"})


def test_chunks_are_about_two_seconds_of_one_core_and_several_per_worker():
    from pendulum_twin.sweep.execute import TARGET_STEPS, auto_chunk_size, plan

    assert auto_chunk_size(10**6, 6000, workers=2) == TARGET_STEPS // 6000 == 2000
    assert auto_chunk_size(10**6, 6000, workers=200) == 1250  # 4 chunks per worker at least
    assert auto_chunk_size(10, 6000, workers=1) == 3
    chunks = plan(10, 3)
    assert chunks == [(0, 0, 3), (1, 3, 6), (2, 6, 9), (3, 9, 10)]
