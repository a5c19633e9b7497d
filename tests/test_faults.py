"""Bad input and faults (issue 17): one clear line, no hang, nothing lost, nothing half-written.

Every case runs the command line in-process (``cli.main``) and checks: exit code 2, one
line on stderr naming the flag, no traceback, and that no work was done before the
check (the expensive call is patched to fail the test if reached).  Damaged inputs are
built here from the fixtures."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin import ParameterError, parse_keys, preset, simulate, simulate_batch
from pendulum_twin.cli import main
from pendulum_twin.errors import OutputError, PendulumTwinError
from pendulum_twin.outputs import atomic_write, check_output
from pendulum_twin.physics.param_files import save
from pendulum_twin.sim.param_file import load_params

FIXTURES = Path(__file__).parent / "fixtures" / "rig"
SWING = FIXTURES / "swing_90deg_b.csv"
PULSE = FIXTURES / "pulse_L50_2.3cm.csv"


def one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert "Traceback" not in err and len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    """Every expensive entry point fails the test if reached: the checks come first."""
    def boom(*a, **k):
        raise AssertionError("the work started before the outputs were checked")
    import pendulum_twin.control.base as cb
    import pendulum_twin.data.recording as rec
    import pendulum_twin.data.tracks  # noqa: F401  (modules that bind load_recording at import:
    import pendulum_twin.estimate.calibration  # noqa: F401  imported first, so that the patch
    import pendulum_twin.identify.fit as F
    import pendulum_twin.identify.replay  # noqa: F401  does not outlive the test in them)
    import pendulum_twin.sim.rollout as R
    monkeypatch.setattr(R, "simulate", boom)
    monkeypatch.setattr(F, "fit_paths", boom)
    monkeypatch.setattr(rec, "load_recording", boom)
    monkeypatch.setattr(cb, "run", boom)
    try:
        import pendulum_twin.control.search as S
        monkeypatch.setattr(S, "search", boom)
        import pendulum_twin.control.lqr as L
        monkeypatch.setattr(L, "design_lqr", boom)
    except ImportError:  # pragma: no cover
        pass


# -- 1. outputs checked before the work ------------------------------------------------------

BAD_OUTPUTS = [
    ("/no/such/dir/out.csv", "does not exist"),
    ("/dev/full", "not a regular file"),
    ("{tmp}", "is a folder"),
]


@pytest.mark.parametrize("path,why", BAD_OUTPUTS)
@pytest.mark.parametrize("argv", [
    ["simulate", "--duration", "1", "--plot", "none"],
    ["replay", str(PULSE)],
    ["fit", str(SWING)],
    ["control", "swingup", "--evaluations", "10"],
    ["control", "balance"],
    ["control", "pulse-balance"],
], ids=["simulate", "replay", "fit", "swingup", "balance", "pulse-balance"])
def test_bad_out_is_refused_before_any_work(argv, path, why, tmp_path, capsys, no_work):
    path = path.format(tmp=tmp_path)
    rc = main(argv + ["--out", path])
    one_line_error(capsys, rc, "--out", path, why)


@pytest.mark.parametrize("argv", [
    ["simulate", "--duration", "1", "--out", "{tmp}/a.csv"],
    ["replay", str(PULSE), "--out", "{tmp}/a.csv"],
    ["control", "swingup", "--out", "{tmp}/a.json"],
    ["control", "balance", "--out", "{tmp}/a.csv"],
], ids=["simulate", "replay", "swingup", "balance"])
@pytest.mark.parametrize("plot,why", [("x.txt", "unsupported file type '.txt'"),
                                      ("/no/such/dir/p.png", "does not exist")])
def test_bad_plot_is_refused_before_any_work(argv, plot, why, tmp_path, capsys, no_work):
    argv = [a.format(tmp=tmp_path) for a in argv]
    plot = plot if plot.startswith("/") else str(tmp_path / plot)
    rc = main(argv + ["--plot", plot])
    one_line_error(capsys, rc, "--plot", why)
    assert not list(tmp_path.iterdir())  # nothing written, no half result


def test_check_output_accepts_a_writable_file_and_leaves_nothing(tmp_path):
    assert check_output(tmp_path / "a.png", "plot", (".png",)) == tmp_path / "a.png"
    assert not list(tmp_path.iterdir())
    with pytest.raises(OutputError, match=r"^plot .*b.PNG.*unsupported") as info:
        check_output(tmp_path / "b.PNG", "plot", (".pdf",))
    assert info.value.argument == "plot"


def test_atomic_write_keeps_the_old_file_when_the_writer_fails(tmp_path):
    f = tmp_path / "run.csv"
    f.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_write(f) as tmp:
            tmp.write_text("half a ")
            raise RuntimeError("killed")
    assert f.read_text() == "old\n" and os.listdir(tmp_path) == ["run.csv"]
    with atomic_write(f) as tmp:
        tmp.write_text("new\n")
    assert f.read_text() == "new\n" and os.listdir(tmp_path) == ["run.csv"]
    assert (f.stat().st_mode & 0o777) == 0o666 & ~_umask()


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_a_write_error_is_an_output_error_naming_the_flag(tmp_path):
    f = tmp_path / "p.toml"
    with pytest.raises(OutputError, match=r"^out .*p.toml: writing failed \(No space left on device\)"):
        with atomic_write(f, "out"):
            raise OSError(28, "No space left on device")
    assert not f.exists() and not list(tmp_path.iterdir())


def test_kill_9_of_simulate_mid_write_leaves_the_old_file(tmp_path):
    """simulate killed while it writes its CSV: the old file is intact (the new rows went
    to a temporary file beside it)."""
    out = tmp_path / "run.csv"
    out.write_text("the old run\n")
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin.cli", "simulate", "--duration", "100",
                             "--dt", "1e-4", "--out", str(out), "--plot", "none"],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            partial = [p for p in tmp_path.iterdir() if p.name.startswith(".run.") and p.stat().st_size > 1e6]
            if partial:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        assert partial, "no temporary file was being written"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert out.read_text() == "the old run\n"


# -- 2. sizes stated and enforced up front ----------------------------------------------------

@pytest.mark.parametrize("argv,needles", [
    (["--duration", "1e9"], ["--duration 1e+09 s", "rows", "--max-rows"]),
    (["--duration", "1e5"], ["100,000,001 rows", "GB"]),
    (["--dt", "1e-9"], ["--dt 1e-09 s", "10,000,000,001 rows"]),
    (["--dt", "1.0"], ["--dt 1", "does not resolve the swing"]),
    (["--duration", "nan"], ["--duration nan"]),
    (["--max-rows", "0"], ["--max-rows 0"]),
])
def test_simulate_sizes_are_checked_before_the_run(argv, needles, tmp_path, capsys, no_work):
    rc = main(["simulate", *argv, "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    one_line_error(capsys, rc, *needles)


def test_library_simulate_refuses_a_run_larger_than_memory():
    with pytest.raises(ParameterError, match=r"^duration: the run would be .* rows, about .* in memory") as info:
        simulate(preset("lab1"), None, None, duration=1e9, dt=1e-3)
    assert info.value.argument == "duration"


def test_a_passive_run_at_the_largest_allowed_dt_does_not_gain_energy():
    from pendulum_twin.commands.simulate import DT_PER_PERIOD
    for name in ("lab1", "rig"):
        p = preset(name)
        for method in ("rk4", "euler"):
            tr = simulate(p, [0, 0, 2.5, 0, 0], None, duration=20, dt=DT_PER_PERIOD[method] * p.small_swing_period,
                          method=method, idle="coast")
            assert tr.energy.max() <= tr.energy[0] + 1e-9, (name, method)
    # and above it, the reason for the limit: euler gains energy
    p = preset("lab1")
    tr = simulate(p, [0, 0, 2.5, 0, 0], None, duration=20, dt=0.1, method="euler", idle="coast")
    assert tr.energy.max() > tr.energy[0] * 1.1


# -- 3. parameter files -----------------------------------------------------------------------

@pytest.mark.parametrize("content,needles", [
    (b"\x00\xff\xfe\x01junk\x80", ["not a text file"]),
    (b"[pendulum]\nlength = 1e300\n", ["pendulum.length = 1e+300", "physical range", "<= 100 m"]),
    (b"[pendulum]\nlength = true\n", ["pendulum.length = True (bool) is not a number"]),
    (b"[pendulum]\nlength = \"0.3\"\n", ["pendulum.length = '0.3' (str) is not a number"]),
    (b"[pendulum]\nlength = 1979-05-27\n", ["pendulum.length = datetime.date"]),
    (b"[pendulum]\nlength = [0.3]\n", ["is not a number"]),
    (b"[pendulum.length]\nx = 1\n", ["is not a number"]),
    (b"[cart]\nmass = -1\n", ["cart.mass = -1.0", "allowed range"]),
    (b"[motor\n", ["not valid TOML"]),
], ids=["binary", "1e300", "bool", "string", "date", "array", "table", "negative", "syntax"])
def test_bad_parameter_files_are_one_line(content, needles, tmp_path, capsys, no_work):
    f = tmp_path / "p.toml"
    f.write_bytes(content)
    rc = main(["simulate", "--params", str(f), "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    one_line_error(capsys, rc, str(f), *needles)
    with pytest.raises(ParameterError):
        load_params(f)


def test_params_folder_is_one_line(tmp_path, capsys, no_work):
    rc = main(["params", "--params", str(tmp_path)])
    one_line_error(capsys, rc, str(tmp_path), "is a folder")


@pytest.mark.parametrize("content", ["", "[pendulum]\nlength = 0.3\n"], ids=["empty", "partial"])
@pytest.mark.parametrize("chosen", [None, "lab1"])
def test_a_partial_file_is_completed_from_the_chosen_preset_and_says_so(content, chosen, tmp_path, capsys):
    import tomllib
    f = tmp_path / "p.toml"
    f.write_text(content)
    rc = main(["params", "--params", str(f)] + (["--preset", chosen] if chosen else []))
    cap = capsys.readouterr()
    assert rc == 0
    base = preset(chosen or "rig")
    got = tomllib.loads(cap.out)
    assert got["cart"]["mass"] == base.cart.mass and got["motor"]["k"] == base.motor.k
    assert got["pendulum"]["length"] == (0.3 if content else base.pendulum.length)
    assert f"taken from preset {chosen or 'rig'}" in cap.err and len(cap.err.strip().splitlines()) == 1


def test_a_complete_file_says_nothing(tmp_path, capsys):
    f = tmp_path / "p.toml"
    save(preset("lab1"), f)
    assert main(["params", "--params", str(f)]) == 0
    assert capsys.readouterr().err == ""


# -- 4. initial states and the API ------------------------------------------------------------

@pytest.mark.parametrize("init", ["x=5", "x=-0.51", "theta=1,theta=2"])
def test_init_beyond_the_stops_or_repeated_is_refused(init, tmp_path, capsys, no_work):
    rc = main(["simulate", "--init", init, "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    one_line_error(capsys, rc, "--init")


def test_simulate_accepts_a_preset_name_and_a_state_by_name():
    p = preset("lab1")
    ref = simulate(p, [0, 0, 0.3, 0, 0], parse_keys("0.1:a"), duration=0.5)
    for x0 in ({"theta": 0.3}, "theta=0.3"):
        tr = simulate("lab1", x0, parse_keys("0.1:a"), duration=0.5)
        assert np.array_equal(tr.states, ref.states)


@pytest.mark.parametrize("call,argument", [
    (lambda: simulate(12, None, None, duration=0.1), "params"),
    (lambda: simulate("nope", None, None, duration=0.1), "preset"),
    (lambda: simulate(preset("lab1"), np.zeros((2, 5)), None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), [0.0, 0.0, "a", 0.0], None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), 3.0, None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), {"omega": 1.0}, None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), [0.7, 0, 0, 0], None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), None, None, duration="10"), "duration"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(10), dt=0.0), "dt"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(10), dt=-1e-3), "dt"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(10), dt=math.nan), "dt"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(10), substeps=0), "substeps"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(10), substeps=1.5), "substeps"),
], ids=["number", "unknown-preset", "2d-state", "text-in-state", "scalar-state", "unknown-name",
        "beyond-stop", "duration-text", "batch-dt0", "batch-dt-neg", "batch-dt-nan", "batch-substeps0",
        "batch-substeps-frac"])
def test_api_raises_one_project_error_naming_the_argument(call, argument):
    with pytest.raises(PendulumTwinError) as info:
        call()
    assert info.value.argument == argument and str(info.value).startswith(argument), str(info.value)


def test_idle_is_honoured_with_a_schedule():
    p = preset("lab1")
    coast = simulate(p, None, parse_keys("0.1:a", "coast"), duration=1.0)
    brake = simulate(p, None, parse_keys("0.1:a"), duration=1.0)
    given = simulate(p, None, parse_keys("0.1:a"), duration=1.0, idle="coast")
    assert np.array_equal(given.states, coast.states) and not np.array_equal(given.states, brake.states)


# -- 6. the rest --------------------------------------------------------------------------------

@pytest.mark.parametrize("argv,needles", [
    (["fit", str(SWING), "--free", ",,"], ["--free", "no parameter to fit"]),
    (["fit", str(SWING), "--max-nfev", "0"], ["--max-nfev", "at least 1"]),
    (["control", "pulse-balance", "--robust", "-3"], ["--robust -3"]),
    (["control", "pulse-balance", "--max-pulse", "10"], ["--max-pulse 10", "at most 0.2 s"]),
    (["control", "pulse-balance", "--spread", "-1"], ["--spread -1"]),
    (["control", "balance", "--u-max", "1e6"], ["--u-max 1e+06", "supply"]),
    (["control", "balance", "--init", "x=2"], ["--init", "end stops"]),
], ids=["free-empty", "max-nfev", "robust", "max-pulse", "spread", "u-max", "balance-init"])
def test_bad_arguments_are_one_line_before_the_run(argv, needles, tmp_path, capsys, no_work):
    rc = main(argv + ["--out", str(tmp_path / ("a.toml" if argv[0] == "fit" else "a.csv"))])
    one_line_error(capsys, rc, *needles)


def test_the_same_recording_twice_is_read_once(tmp_path, capsys):
    from pendulum_twin.identify.fit import unique_recordings
    link = tmp_path / "again.csv"
    link.symlink_to(SWING)
    assert unique_recordings([str(SWING), str(SWING), str(link), str(PULSE)]) == [str(SWING), str(PULSE)]
    err = capsys.readouterr().err
    assert err.count("read once") == 2


def test_help_builds_the_parser_without_the_compiled_core():
    """Building the parser (every --help) imports no command's heavy dependency: numba
    comes only through the package's own __init__ (see the lead's note), never scipy,
    matplotlib or pygame."""
    code = ("import sys, pendulum_twin.cli as c; before = set(sys.modules); c.build_parser(); "
            "new = set(sys.modules) - before; "
            "print(sorted(m for m in new if m.split('.')[0] in ('numba', 'numpy', 'scipy', 'matplotlib', "
            "'pygame', 'serial', 'gymnasium')))")
    out = subprocess.check_output([sys.executable, "-c", code], text=True).strip()
    assert out == "[]", out


# -- recordings: time-stamp jumps and long files ----------------------------------------------

def _with_jump(src: Path, dst: Path, jump_us: int) -> int:
    """``src`` with every time stamp from the middle row on moved ``jump_us`` later; returns
    the line number of the first moved row."""
    lines = src.read_text().splitlines()
    head = [h.strip() for h in lines[0].split(",")]
    ti = head.index("time")
    mid = len(lines) // 2
    out = lines[:mid]
    for ln in lines[mid:]:
        f = ln.split(",")
        f[ti] = str(int(f[ti]) + jump_us)
        out.append(",".join(f))
    dst.write_text("\n".join(out) + "\n")
    return mid + 1


def test_a_time_stamp_jump_keeps_the_longest_stretch_and_says_so(tmp_path):
    from pendulum_twin.data.recording import load_recording
    src = FIXTURES / "pulse_L200_17.7cm.csv"
    f = tmp_path / "jump.csv"
    first_moved = _with_jump(src, f, 10 ** 12)
    rec = load_recording(f)
    whole = load_recording(src)
    assert rec.t[-1] < 60 and len(rec) < len(whole)
    note = next(n for n in rec.report if "break(s) in the time stamps" in str(n))
    assert note.action == "dropped" and (first_moved in note.rows or first_moved - 1 in note.rows) \
        and "1e+06 s" in str(note)


def test_a_time_stamp_jump_allocates_no_gap(tmp_path):
    """The jump that hung replay at 4-10 GB: its experiments (commands on a 1 ms grid)
    cover the kept stretch only."""
    from pendulum_twin.data.experiment import prepare_all
    from pendulum_twin.data.recording import load_recording
    f = tmp_path / "jump.csv"
    _with_jump(FIXTURES / "pulse_L200_17.7cm.csv", f, 10 ** 12)
    rec = load_recording(f)
    exps = prepare_all(rec, preset("rig"))
    assert exps and sum(e.n_steps for e in exps) * exps[0].dt <= rec.t[-1] + 1.0


@pytest.mark.slow
def test_replay_of_a_time_stamp_jump_finishes(tmp_path, capsys):
    """The command line end to end on the same file: exit 0, the break reported."""
    f = tmp_path / "jump.csv"
    _with_jump(FIXTURES / "pulse_L200_17.7cm.csv", f, 10 ** 12)
    t0 = time.perf_counter()
    rc = main(["replay", "--preset", "rig", str(f), "--out", str(tmp_path / "pred.csv")])
    assert rc == 0 and time.perf_counter() - t0 < 120
    assert "break(s) in the time stamps longer than 60 s" in capsys.readouterr().out


def _tiled(src: Path, dst: Path, copies: int) -> int:
    """``copies`` copies of ``src`` one after another (2 s apart) on the board's clock."""
    lines = src.read_text().splitlines()
    head = [h.strip() for h in lines[0].split(",")]
    ti = head.index("time")
    body = [ln.split(",") for ln in lines[1:] if ln.strip()]
    t0, span = int(body[0][ti]), int(body[-1][ti]) - int(body[0][ti])
    with open(dst, "w") as fh:
        fh.write(lines[0] + "\n")
        for c in range(copies):
            off = c * (span + 2_000_000) + 1_000_000
            fh.write("\n".join(",".join(f[:ti] + [str((int(f[ti]) - t0 + off) % 2 ** 32)]) for f in body) + "\n")
    return copies * len(body)


def test_a_long_recording_is_read_in_bounded_memory(tmp_path):
    """A ~10 MB recording (400 k rows) is read within 250 bytes of Python/numpy memory per
    row at the peak (the table itself is 48-72; the reader that held the text and a list
    per row took about 500)."""
    import tracemalloc

    from pendulum_twin.data.recording import load_recording
    f = tmp_path / "long.csv"
    rows = _tiled(SWING, f, 350)
    assert f.stat().st_size > 9e6
    tracemalloc.start()
    try:
        rec = load_recording(f)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(rec) > 0.9 * rows
    assert peak < 250 * rows, f"peak {peak / 1e6:.0f} MB for {rows} rows ({peak / rows:.0f} B/row)"


def test_the_chunked_reader_equals_one_chunk(tmp_path, monkeypatch):
    """Chunks (parsed by numpy, or line by line where a line is odd) give the recording that
    one pass over the whole file gives."""
    import pendulum_twin.data.reader as reader
    import pendulum_twin.data.recording as R
    f = tmp_path / "odd.csv"
    lines = (FIXTURES / "pulses_L200_R150_L150_R100_L100_R50.csv").read_text().splitlines()
    lines[40] = lines[40] + ",7"      # a surplus field
    lines[90] = "1,2,3"               # too few
    lines[130] = lines[130].replace(",", ",x", 1)  # not a number
    lines.insert(200, "")             # blank
    f.write_text("\n".join(lines) + "\n")
    whole = R.load_recording(f)
    monkeypatch.setattr(reader, "CHUNK_LINES", 7)
    chunked = R.load_recording(f)
    for name in ("t", "time_us", "ax", "ay", "az", "encoder", "line_numbers"):
        assert np.array_equal(getattr(whole, name), getattr(chunked, name), equal_nan=True), name
    assert [str(n) for n in whole.report] == [str(n) for n in chunked.report]
    assert [p.ms for p in whole.pulses] == [p.ms for p in chunked.pulses]


def test_fit_paths_reads_a_file_named_twice_once(tmp_path, monkeypatch):
    import pendulum_twin.identify.fit as F
    from pendulum_twin.errors import RecordingError
    calls = []

    def fake(path):
        calls.append(path)
        raise RecordingError(f"{path}: stop here")
    monkeypatch.setattr(F, "load_recording", fake)
    link = tmp_path / "same.csv"
    link.symlink_to(SWING)
    logged = []
    with pytest.raises(RecordingError, match="no usable"):
        F.fit_paths([SWING, str(SWING), link], log=lambda *a, **k: logged.append(a[0]))
    assert calls == [SWING] and sum("read once" in m for m in logged) == 2



@pytest.mark.parametrize("content,needles", [
    (None, ["is a folder"]),
    ('{"keys": [[1e999, "a"]]}', ["must be finite"]),
    ('{"keys": [], "x0": {"x": ' + "9" * 400 + "}}", ["x0.x", "expected a finite number"]),
    ('{"keys": [[0.5, "a"]], "x0": {"x": 2.0}}', ["--init", "end stops"]),
], ids=["folder", "inf-time", "huge-int", "beyond-stop"])
def test_bad_sequence_files_are_one_line(content, needles, tmp_path, capsys, no_work):
    f = tmp_path / "seq.json"
    if content is None:
        f.mkdir()
    else:
        f.write_text(content)
    rc = main(["simulate", "--sequence", str(f), "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    one_line_error(capsys, rc, *needles)


def test_replay_api_takes_a_preset_name_and_refuses_other_things():
    from pendulum_twin.identify.replay import replay
    with pytest.raises(PendulumTwinError) as info:
        replay(3.0, PULSE)
    assert info.value.argument == "params"
    with pytest.raises(PendulumTwinError) as info:
        replay("rig", 42)
    assert info.value.argument == "recording"
    with pytest.raises(PendulumTwinError) as info:
        replay("nope", PULSE)
    assert info.value.argument == "preset"
