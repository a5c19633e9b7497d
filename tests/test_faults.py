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
from pendulum_twin.sim.schedule import parse_voltage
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


# == round two (issue 27): nothing overwritten, nothing unbounded, nothing left behind ==========
# Each class with its cases; the kill, SIGTERM and pty cases on real subprocesses and a real pty.

def _copy(src: Path, dst: Path) -> Path:
    dst.write_bytes(src.read_bytes())
    return dst


def _refused_unchanged(capsys, rc, files, *needles):
    """One clear line, and every input file as it was (same bytes)."""
    line = one_line_error(capsys, rc, *needles)
    for f, before in files.items():
        assert f.read_bytes() == before, f"{f} was changed"
    return line


# -- class 1: an input is never an output of the same run; an output's suffix is its format -----

@pytest.mark.parametrize("case", ["same-path", "dot-dot", "hard-link", "symlink"])
def test_replay_never_writes_over_its_recording(case, tmp_path, capsys, no_work):
    rec = _copy(PULSE, tmp_path / "in.csv")
    name = {"same-path": rec, "dot-dot": tmp_path / "sub" / ".." / "in.csv"}.get(case)
    (tmp_path / "sub").mkdir()
    read = rec
    if case == "hard-link":
        os.link(rec, tmp_path / "again.csv")
        read, name = tmp_path / "again.csv", rec
    elif case == "symlink":
        (tmp_path / "link.csv").symlink_to(rec)
        read, name = tmp_path / "link.csv", rec
    rc = main(["replay", "--preset", "rig", str(read), "--out", str(name)])
    _refused_unchanged(capsys, rc, {rec: PULSE.read_bytes()}, "--out", "an input of this run", "overwrite")


@pytest.mark.parametrize("argv,flag", [
    (["fit", "{rec}", "--params", "{toml}", "--out", "{toml}"], "--out"),
    (["simulate", "--params", "{toml}", "--duration", "0.1", "--plot", "none", "--out", "{rec}"], "--out"),
    (["simulate", "--sequence", "{seq}", "--duration", "0.1", "--plot", "none", "--out", "{rec}"], "--out"),
    (["play", "--headless", "--replay", "{rec}", "--record", "{rec}", "--duration", "0.1"], "--record"),
], ids=["fit-params", "simulate-params", "simulate-sequence", "play-replay"])
def test_no_command_writes_over_an_input(argv, flag, tmp_path, capsys, no_work):
    rec = _copy(PULSE, tmp_path / "in.csv")
    toml = tmp_path / "p.toml"
    save(preset("rig"), toml)
    seq = tmp_path / "s.json"
    seq.write_text('{"keys": [[0.05, "a"]]}')
    # the same file through a second name for the outputs where the suffix would differ
    if argv[0] == "simulate":
        alias = tmp_path / "alias.csv"
        os.link(toml if "--params" in argv else seq, alias)
        rec = alias
    before = {f: f.read_bytes() for f in (rec, toml, seq)}
    argv = [a.format(rec=rec, toml=toml, seq=seq) for a in argv]
    rc = main(argv)
    _refused_unchanged(capsys, rc, before, flag, "an input of this run")


@pytest.mark.parametrize("argv,flag,suffix", [
    (["simulate", "--duration", "0.1", "--plot", "none", "--out", "{tmp}/s.png"], "--out", "'.png'"),
    (["simulate", "--duration", "0.1", "--out", "{tmp}/x.png", "--plot", "{tmp}/x.png"], "--out", "'.png'"),
    (["simulate", "--duration", "0.1", "--out", "{tmp}/x.csv", "--plot", "{tmp}/x.csv"], "--plot", "'.csv'"),
    (["replay", str(PULSE), "--out", "{tmp}/p.png"], "--out", "'.png'"),
    (["fit", str(SWING), "--out", "{tmp}/f.csv"], "--out", "'.csv'"),
    (["control", "balance", "--out", "{tmp}/b.json"], "--out", "'.json'"),
    (["control", "swingup", "--out", "{tmp}/s.csv"], "--out", "'.csv'"),
], ids=["simulate-out-png", "simulate-out-plot-same", "simulate-plot-csv", "replay", "fit", "balance", "swingup"])
def test_an_output_suffix_must_be_the_format_written(argv, flag, suffix, tmp_path, capsys, no_work):
    rc = main([a.format(tmp=tmp_path) for a in argv])
    one_line_error(capsys, rc, flag, f"unsupported file type {suffix}")
    assert not list(tmp_path.iterdir())


def test_check_distinct_compares_files_not_names(tmp_path):
    from pendulum_twin.outputs import check_distinct, same_file
    a = tmp_path / "a.png"
    a.write_bytes(b"x")
    os.link(a, tmp_path / "b.png")
    assert same_file(a, tmp_path / "b.png") and same_file(tmp_path / "n.png", tmp_path / "." / "n.png")
    assert not same_file(a, tmp_path / "n.png")
    with pytest.raises(OutputError, match=r"^plot .*b.png: is the same file as out") as info:
        check_distinct([("out", a), ("plot", tmp_path / "b.png")])
    assert info.value.argument == "plot"
    check_distinct([("out", a), ("plot", None), ("x", "none")], [("the recording", tmp_path / "r.csv")])


# -- class 2: every file a user names goes through the one checked reader ------------------------

def _bounded(fn, seconds=20):
    t0 = time.monotonic()
    out = fn()
    assert time.monotonic() - t0 < seconds
    return out


@pytest.mark.parametrize("argv,needle", [
    (["fit", "/dev/zero", "--out", "{tmp}/f.toml"], "character device"),
    (["replay", "/dev/zero", "--out", "{tmp}/p.csv"], "character device"),
    (["simulate", "--params", "/dev/zero", "--out", "{tmp}/a.csv", "--plot", "none"], "character device"),
    (["simulate", "--sequence", "/dev/zero", "--out", "{tmp}/a.csv", "--plot", "none"], "character device"),
    (["sweep", "/dev/zero", "--out", "{tmp}/r.csv"], "character device"),
    (["play", "--headless", "--replay", "/dev/zero"], "character device"),
    (["live", "--virtual", "--rig-params", "/dev/zero", "--duration", "1"], "character device"),
    (["sweep", "{tmp}/spec.toml", "--out", "{tmp}/r.csv"], "named pipe"),
], ids=["fit", "replay", "params", "sequence", "sweep", "play-replay", "rig-params", "spec-recording-fifo"])
def test_dev_zero_and_pipes_are_refused_at_once(argv, needle, tmp_path, capsys):
    """/dev/zero never ends and a FIFO blocks: every reader refuses them from stat, before
    reading a byte (the fit that reached 20 GB in 106 s)."""
    os.mkfifo(tmp_path / "rec.csv")
    (tmp_path / "spec.toml").write_text('recording = "rec.csv"\n')
    rc = _bounded(lambda: main([a.format(tmp=tmp_path) for a in argv]))
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and rc in (1, 2), err


def test_the_source_opens_no_user_file_but_through_inputs():
    """Every read of a file in the source is the checked reader's, or one of a short list of
    the package's own files (what each is, beside it): a new ``open(``/``read_text`` of a
    user's file fails here until it goes through ``inputs``."""
    import re
    src = Path(__file__).parents[1] / "src" / "pendulum_twin"
    own = {  # file -> the reads of the package's own files there
        "cli.py": 1,                 # --out -: the temporary file it wrote itself
        "physics/param_files.py": 1,  # a preset the package ships
        "_numba_cache.py": 1, "device/sil.py": 1,  # hashes of the package's source
        "sweep/spec.py": 1,          # the recording's bytes for the fingerprint, after load_recording checked it
        "sweep/store.py": 3,         # the sweep's own manifest and table (damaged ones refused, parts recomputed)
        "data/tracks.py": 1,         # sim.trajectory.read_csv, which reads through inputs.read_text
        "validation/report.py": 1,   # the figures it wrote
    }
    pattern = re.compile(r"(?<![\w.])open\([^)]*['\"]r|\.read_text\(|\.read_bytes\(|np\.loadtxt\(|read_csv\(|"
                         r"read_parquet\(|json\.load\(|tomllib\.load\(")
    found = {}
    for f in src.rglob("*.py"):
        rel = f.relative_to(src).as_posix()
        if rel in ("inputs.py",) or rel.startswith(("web/",)):
            continue
        text = "\n".join(re.sub(r"\s+#.*$", "", ln) for ln in f.read_text().splitlines()
                         if not ln.lstrip().startswith(("#", "\"", "'")))
        n = len([m for m in pattern.finditer(text) if "def read_csv" not in text[max(0, m.start() - 4):m.end()]])
        if n:
            found[rel] = n
    extra = {k: v for k, v in found.items() if v > own.get(k, 0) and k not in ("sim/trajectory.py", "data/reader.py")}
    assert not extra, f"reads of files not through pendulum_twin.inputs: {extra}"


# -- class 3: a physical value is checked for the formula it enters ------------------------------

@pytest.mark.parametrize("zero", ["world.g=0", "pendulum.mass=0"])
@pytest.mark.parametrize("argv", [
    ["replay", str(PULSE), "--out", "{tmp}/p.csv"],
    ["fit", str(SWING), "--out", "{tmp}/f.toml"],
    ["simulate", "--controller", "lqr", "--out", "{tmp}/a.csv", "--plot", "none"],
    ["control", "balance"],
    ["control", "pulse-balance"],
    ["validate", "--quick", "--out", "{tmp}/v"],
], ids=["replay", "fit", "simulate-lqr", "balance", "pulse-balance", "validate"])
def test_a_zero_that_a_formula_divides_by_is_refused_naming_it(zero, argv, tmp_path, capsys, no_work):
    rc = main([a.format(tmp=tmp_path) for a in argv] + ["--set", zero])
    one_line_error(capsys, rc, f"{zero.replace('=', ' = ')}", "[0, inf)", "m g l > 0")


@pytest.mark.parametrize("zero", [{"world.g": 0.0}, {"pendulum.mass": 0.0}])
def test_a_zero_g_or_massless_rod_is_simulated_without_a_division(zero):
    """Allowed by the ranges, so handled: the period is inf (no restoring torque) and a
    rod at rest with no input stays at rest, its energy constant (theory, not a number)."""
    from pendulum_twin.control.lqr import LQRBalance
    p = preset("lab1").replace(zero)
    assert p.small_swing_period == math.inf
    tr = simulate(p, [0.0, 0.0, 1.0, 0.0], None, duration=1.0)
    assert np.all(tr.theta == 1.0) and np.ptp(tr.energy) == 0.0
    with pytest.raises(ParameterError, match="m g l > 0"):
        LQRBalance(p)


# -- class 4: sweeps estimate their size first; their outputs as every command's ------------------

def _spec(tmp_path, text: str) -> Path:
    f = tmp_path / "spec.toml"
    f.write_text(text)
    return f


GRID_5000 = ('preset = "rig"\nduration = 1\n[vary]\n"cart.dry" = { grid = [%s] }\n"motor.k" = { grid = [%s] }\n'
             % (",".join(f"{3 + i * 1e-4:.4f}" for i in range(5000)), ",".join(f"{0.26 + i * 1e-6:.6f}" for i in range(5000))))


@pytest.mark.parametrize("text,needles", [
    ('preset = "rig"\nduration = 1e9\nkeys = "0:a"\n', ["duration = 1e+09 s", "steps per run", "8 TB",
                                                        "at most 10,000,000"]),
    ('preset = "rig"\nduration = 1\nsamples = 1000000000\n[vary]\n"cart.dry" = { dist = "uniform", low = 3, high = 4 }\n',
     ["1,000,000,000 runs", "GB", "of one core", "at most 10,000,000 runs", "--max-runs"]),
    (GRID_5000, ["25,000,000 runs", "5000 x 5000 grid", "at most 10,000,000 runs"]),
], ids=["duration-1e9", "samples-1e9", "grid-5000x5000"])
def test_a_sweep_states_its_size_and_is_refused_before_it_starts(text, needles, tmp_path, capsys):
    import tracemalloc
    spec = _spec(tmp_path, text)
    tracemalloc.start()
    try:
        rc = _bounded(lambda: main(["sweep", str(spec), "--out", str(tmp_path / "r.csv")]), 30)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    one_line_error(capsys, rc, *needles)
    assert peak < 200e6 and not (tmp_path / "r.csv.parts").exists()


def test_max_runs_raises_the_sweep_limit(tmp_path, capsys):
    spec = _spec(tmp_path, 'preset = "rig"\nduration = 0.05\n[vary]\n"cart.dry" = { grid = [3.0, 3.1, 3.2] }\n')
    rc = main(["sweep", str(spec), "--out", str(tmp_path / "r.csv"), "--max-runs", "2"])
    one_line_error(capsys, rc, "3 runs", "at most 2 runs")


@pytest.mark.parametrize("out,needle", [("nodir/x/r.parquet", "does not exist"), ("{tmp}", "is a folder"),
                                        ("r.toml", "unsupported file type '.toml'")])
def test_a_sweep_out_is_checked_as_every_command_checks_one(out, needle, tmp_path, capsys):
    spec = _spec(tmp_path, 'preset = "rig"\nduration = 0.05\n')
    out = out.format(tmp=tmp_path) if out.startswith("{") else str(tmp_path / out)
    rc = main(["sweep", str(spec), "--out", out])
    line = one_line_error(capsys, rc, "--out", needle)
    assert "remove the file" not in line and not (tmp_path / "nodir").exists()


@pytest.mark.parametrize("field,value,needle", [
    ("recording", "/etc/passwd", "an absolute path"),
    ("recording", "../outside.csv", "climbs out"),
    ("params", "../../etc/shadow", "climbs out"),
    ("sequence", "sub/../../s.json", "climbs out"),
])
def test_a_spec_names_files_inside_its_own_folder_only(field, value, needle, tmp_path, capsys):
    rest = {"recording": "", "params": "duration = 1\n", "sequence": 'duration = 1\npreset = "rig"\n'}[field]
    spec = _spec(tmp_path, f'{field} = "{value}"\n{rest}')
    rc = main(["sweep", str(spec), "--out", str(tmp_path / "r.csv")])
    line = one_line_error(capsys, rc, f"{field} = '{value}'", needle)
    assert "root:x:" not in line and "/bin/" not in line  # nothing of the file itself


def test_a_damaged_chunk_is_computed_again(tmp_path):
    from pendulum_twin import sweep
    spec = sweep.from_mapping({"preset": "rig", "duration": 0.05, "vary": {"cart.dry": {"grid": [3.0, 3.2, 3.4]}}})
    whole = sweep.run(spec, chunk_size=1)
    out = tmp_path / "r.csv"

    class Stop(Exception):
        pass

    def stop_after_two(k, done):
        if done == 2:
            raise Stop
    with pytest.raises(Stop):
        sweep.run(spec, out=out, chunk_size=1, on_chunk=stop_after_two)
    parts = sorted((tmp_path / "r.csv.parts").glob("chunk-*.npz"))
    assert len(parts) == 2
    parts[0].write_bytes(parts[0].read_bytes()[:40])   # a truncated zip
    parts[1].write_bytes(b"PK\x03\x04" + os.urandom(200))  # junk behind a zip's signature
    df = sweep.run(spec, out=out, chunk_size=1)
    assert df.attrs["sweep"]["computed"] == 3
    for c in whole.columns:
        assert np.array_equal(df[c].to_numpy(), whole[c].to_numpy(), equal_nan=True), c


# -- class 5: the virtual rig's queue is bounded and SIGTERM is honoured within a second ---------

def _virtual_rig(*args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin.cli", "virtual-rig", "--preset", "lab1", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return proc, proc.stdout.readline().strip()


def _sigterm_exit(flood: bytes) -> tuple[float, str]:
    """Seconds from SIGTERM to the exit of a virtual rig sent ``flood`` on its socket."""
    import socket
    proc, url = _virtual_rig("--transport", "socket")
    try:
        host, port = url[len("socket://"):].rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=10) as s:
            s.sendall(flood)
            time.sleep(0.5)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    return took, proc.stderr.read()


def test_sigterm_ends_a_virtual_rig_with_a_full_queue_within_a_second():
    """2000 key bytes (400 s of pulses) on its socket: the board keeps its 256-byte receive
    buffer, drops and counts the rest, and a SIGTERM ends it within 1 s of what an idle
    rig's exit takes on the same machine now (the baseline: the interpreter's teardown
    alone is seconds on a loaded 2-core machine; it ran 40 s past SIGTERM before)."""
    from pendulum_twin.device.firmware import RX_BUFFER
    idle, _ = _sigterm_exit(b"")
    took, err = _sigterm_exit(b"a" * 2000)
    assert took < idle + 1.0, (took, idle, err)
    assert f"{2000 - RX_BUFFER} command bytes dropped" in err, err


def test_firmware_inbox_is_bounded_and_counts_what_it_drops():
    from pendulum_twin.device.firmware import RX_BUFFER, make_firmware
    from pendulum_twin.device.rig import RigModel
    fw = make_firmware(RigModel(preset("lab1")), 0.0, None)
    fw.receive(b"a" * (RX_BUFFER + 10), 0.0)
    fw.receive(b"l", 1.0)
    assert len(fw._inbox) == RX_BUFFER and fw.dropped_input == 11


def test_listen_on_every_interface_says_so_and_warns():
    proc, url = _virtual_rig("--listen", "0.0.0.0:0", "--duration", "0.3")
    try:
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    port = url.rsplit(":", 1)[1]
    assert url.startswith("socket://127.0.0.1:") and f"listening on 0.0.0.0:{port}" in err
    assert "reachable from other machines" in err and "warning" in err, err


# -- class 6: one reader of a serial port -------------------------------------------------------

def test_a_second_live_session_on_one_pty_is_refused(tmp_path, capsys):
    """A real pty: the first session holds it (pyserial's exclusive lock), the second one
    is refused with one line saying why, instead of each getting half the lines."""
    pytest.importorskip("serial")
    import tty

    from pendulum_twin.errors import LinkError
    from pendulum_twin.rig.link import SerialLink
    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    first = SerialLink(port).open()
    try:
        with pytest.raises(LinkError, match="another program has it open"):
            SerialLink(port).open()
        rc = main(["live", "--port", port, "--headless", "--duration", "0.5", "--preset", "lab1",
                   "--status-every", "0"])
        one_line_error(capsys, rc, port, "another program has it open", "one reader at a time")
    finally:
        first.close()
    SerialLink(port).open().close()  # free again once the first has gone
    os.close(master)
    os.close(slave)


# -- class 7: a killed write leaves nothing the next run does not remove -------------------------

def test_the_next_run_removes_the_temporaries_of_a_killed_one(tmp_path):
    """A real simulate SIGKILLed while it writes leaves its hidden temporary file; the next
    run of the same output removes it (and leaves no other)."""
    out = tmp_path / "run.csv"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(sys.path))
    cmd = [sys.executable, "-m", "pendulum_twin.cli", "simulate", "--dt", "1e-4", "--out", str(out), "--plot", "none"]
    proc = subprocess.Popen(cmd + ["--duration", "100"], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        partial = []
        while time.monotonic() < deadline and proc.poll() is None and not partial:
            partial = [p for p in tmp_path.iterdir() if p.name.startswith(".run.csv.") and p.stat().st_size > 1e5]
            time.sleep(0.05)
        assert partial and proc.poll() is None, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    left = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert left, "the kill left no temporary file: the test did not test anything"
    subprocess.run(cmd + ["--duration", "0.1"], cwd=tmp_path, env=env, check=True, capture_output=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]


def test_a_running_writers_temporary_is_kept(tmp_path):
    from pendulum_twin.outputs import atomic_write, stale_temporaries
    out = tmp_path / "a.csv"
    dead = tmp_path / ".a.csv.999999999.x.tmp.csv"  # no such process
    dead.write_text("half")
    with atomic_write(out) as tmp:
        assert not dead.exists() and stale_temporaries(out) == []  # ours is alive: kept
        tmp.write_text("whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


# -- class 8: the Python API checks its arguments as the command line does ----------------------

def _gym_reset(seed):
    gym = pytest.importorskip("gymnasium")
    import pendulum_twin.envs  # noqa: F401  (registers the environments)
    return gym.make("pendulum_twin/RigPulses-v0").reset(seed=seed)


def _twin(**kw):
    from pendulum_twin.lab.digital_twin import DigitalTwin
    return DigitalTwin(**kw)


@pytest.mark.parametrize("call,argument", [
    (lambda: _twin(params={"cart.mass": 1.0}), "params"),
    (lambda: _twin(params=3), "params"),
    (lambda: _twin().perform_action("left", 1e12), "duration"),
    (lambda: _twin().perform_action("left", "x"), "duration"),
    (lambda: simulate(preset("lab1"), None, [(0.5, "a")], duration=1.0), "inputs"),
    (lambda: simulate(preset("lab1"), None, parse_voltage("0:1e9"), duration=1.0), "inputs"),
    (lambda: simulate_batch(preset("lab1"), np.zeros((3, 5)), np.zeros((2, 10))), "commands"),
    (lambda: simulate_batch([preset("lab1")] * 2, np.zeros((3, 5)), np.zeros(10)), "params"),
    (lambda: simulate_batch([], None, np.zeros(10)), "params"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros(0)), "commands"),
    (lambda: simulate_batch(preset("lab1"), None, np.zeros((2, 2, 2))), "commands"),
    (lambda: parse_keys(None), "keys"),
    (lambda: parse_keys(b"0.5:a"), "keys"),
    (lambda: _gym_reset(2 ** 200), "seed"),
    (lambda: _gym_reset(-1), "seed"),
    (lambda: simulate(preset("lab1"), "current=1e6", None, duration=0.1), "x0"),
    (lambda: simulate(preset("lab1"), None, None, duration=0.01, dt=0.02), "duration"),
], ids=["twin-dict", "twin-number", "action-1e12", "action-text", "simulate-list", "simulate-1e9-volts",
        "batch-shapes", "batch-params-x0", "batch-empty-params", "batch-empty-commands", "batch-3d",
        "keys-none", "keys-bytes", "seed-2**200", "seed-negative", "current-with-L0", "duration-under-dt"])
def test_api_arguments_raise_the_projects_errors(call, argument):
    with pytest.raises(PendulumTwinError) as info:
        call()
    assert info.value.argument == argument, (info.value.argument, str(info.value))


def test_api_accepts_what_the_command_line_accepts():
    from pendulum_twin.lab.digital_twin import DigitalTwin
    assert DigitalTwin(params="lab1")._params == preset("lab1")
    out = simulate_batch(["lab1", preset("rig")], None, np.zeros(4))
    assert out.shape == (2, 5, 5)
    _gym_reset(2 ** 64 - 1)


# -- class 9: nothing changed silently --------------------------------------------------------

@pytest.mark.parametrize("argv,needles", [
    (["--voltage", "0:1e9"], ["--voltage", "1e+09 V", "beyond the supply", "12 V"]),
    (["--voltage", "0:6,0.5:-12.5"], ["--voltage", "-12.5 V from t = 0.5 s", "beyond the supply"]),
    (["--init", "current=1e6"], ["--init", "current = 1e+06 A", "motor.inductance = 0", "dropped"]),
    (["--duration", "0.01", "--dt", "0.02"], ["--duration 0.01 s is shorter than --dt 0.02 s"]),
    (["--keys", "-1:a"], ["--keys", "'-1:a'", "must be finite and >= 0"]),
    (["--keys", ""], ["--keys", "token 1 is empty"]),
    (["--keys", ",,,"], ["--keys", "token 1 is empty"]),
    (["--actions", ""], ["--actions", "token 1 is empty"]),
], ids=["volts-1e9", "volts-negative", "current", "duration-under-dt", "negative-time", "empty-keys",
        "commas", "empty-actions"])
def test_values_the_rig_cannot_take_are_refused_not_changed(argv, needles, tmp_path, capsys, no_work):
    rc = main(["simulate", *argv, "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    one_line_error(capsys, rc, *needles)


def test_a_press_after_the_end_and_a_rounded_duration_are_warned(tmp_path, capsys):
    rc = main(["simulate", "--keys", "0.1:a,5:l", "--duration", "1.0005", "--out", str(tmp_path / "a.csv"),
               "--plot", "none"])
    cap = capsys.readouterr()
    assert rc == 0
    assert "1 press(es) at or after the run's end" in cap.err and "the first at 5 s: not simulated" in cap.err
    assert "not a whole number of --dt" in cap.err and "simulated 1 s" in cap.out


# -- class 10: pipes, empty sessions, none, echoes ------------------------------------------------

def test_out_to_a_closed_pipe_ends_without_a_traceback():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin.cli", "simulate", "--duration", "20", "--out", "-",
                             "--plot", "none"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    first = proc.stdout.readline()
    proc.stdout.close()  # as `| head -1` does
    err = proc.stderr.read().decode()
    proc.wait(60)
    assert first.startswith(b"# package_version") and "Traceback" not in err and "BrokenPipe" not in err, err
    assert proc.returncode == 141


def test_live_that_received_nothing_exits_non_zero_saying_so(capsys):
    pytest.importorskip("serial")
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        rc = main(["live", "--port", os.ttyname(slave), "--headless", "--duration", "0.6", "--silence", "0.3",
                   "--preset", "lab1", "--status-every", "0"])
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert rc == 1 and "received no data at all" in err, err


def test_replay_plot_none_is_no_figure_as_for_simulate(tmp_path, capsys):
    rc = main(["replay", "--preset", "rig", str(PULSE), "--plot", "none", "--out", str(tmp_path / "p.csv")])
    assert rc == 0 and sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]
    assert not (Path.cwd() / "none").exists()


def test_an_unknown_files_content_is_shown_escaped_and_short(tmp_path, capsys):
    f = tmp_path / "odd.csv"
    f.write_bytes(b"root:$6$s3cr3t\x1b[31m\x07" + b"x" * 200 + b"\n1,2,3\n")
    rc = main(["replay", str(f), "--out", str(tmp_path / "p.csv")])
    line = one_line_error(capsys, rc, "unknown format")
    assert line.isprintable() and "\\x1b" in line and "x" * 41 not in line
