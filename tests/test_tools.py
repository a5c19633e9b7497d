"""At home in its users' tools (issue 15): packaging, the command line's global flags,
figures without pyplot state, BLAS threads given back, python-control and pandas."""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
import textwrap
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest

import pendulum_twin
from pendulum_twin import cli
from pendulum_twin.errors import ParameterError

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


# --- packaging ---------------------------------------------------------------------------

def test_license_is_an_spdx_expression_with_its_file():
    project = _pyproject()["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "the pendulum-twin developers" in text
    requires = _pyproject()["build-system"]["requires"]
    assert any(r.replace(" ", "").startswith("setuptools>=") and
               int(r.split(">=")[1].split(".")[0]) >= 77 for r in requires), requires


def test_the_version_is_written_in_one_place():
    data = _pyproject()
    assert "version" not in data["project"] and "version" in data["project"]["dynamic"]
    assert data["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "pendulum_twin._version.__version__"}
    from pendulum_twin._version import __version__
    assert __version__ == pendulum_twin.__version__


def test_dependency_floors():
    data = _pyproject()
    deps = data["project"]["dependencies"]
    extras = data["project"]["optional-dependencies"]
    assert "scipy>=1.15" in deps and "threadpoolctl>=3" in deps
    for extra in ("rl", "all", "test", "sb3"):
        gym = [d for d in extras[extra] if d.startswith("gymnasium")]
        assert gym == ["gymnasium>=1.1"], (extra, gym)
    assert "control>=0.10" in extras["control"] and "control>=0.10" in extras["test"]
    assert any(d.startswith("pandas") for d in extras["pandas"]) and any(d.startswith("pandas") for d in extras["test"])
    assert not any(d.startswith(("torch", "stable-baselines3")) for d in extras["test"])


def _names(reqs) -> set[str]:
    """Distribution names (lower case, extras kept: ``dask[distributed]``) of requirement strings."""
    import re
    return {re.split(r"[<>=!~ ;]", r, maxsplit=1)[0].lower().replace("_", "-") for r in reqs}


#: the test tools, in the test extra and not in all
TEST_TOOLS = {"pytest", "hypothesis", "mypy", "playwright"}  # playwright: the browser tests' driver


def test_all_is_every_users_extra_and_test_every_extra_the_tests_need():
    extras = _pyproject()["project"]["optional-dependencies"]
    users = set(extras) - {"all", "test", "docs"}
    assert users == {"viewer", "rl", "rig", "progress", "control", "pandas", "sb3", "sweep", "video",
                     "completion", "notebooks", "web"}
    every = set().union(*(_names(extras[e]) for e in users))
    assert _names(extras["all"]) == every  # everything, and nothing else (no test tools)
    # test: every extra (docs included) but torch's stable-baselines3 and the notebook server,
    # plus the test tools; the README says so
    needed = set().union(*(_names(extras[e]) for e in set(extras) - {"all", "test"}))
    assert _names(extras["test"]) == (needed - {"stable-baselines3", "notebook"}) | TEST_TOOLS
    readme = (ROOT / "README.md").read_text()
    assert "every extra but `sb3` (torch) and Jupyter's `notebook` server" in readme


#: the module a test skips without -> the distribution of the test extra that installs it
TEST_MODULES = {"control": "control", "distributed": "dask[distributed]", "gymnasium": "gymnasium",
                "hypothesis": "hypothesis", "ipykernel": "ipykernel", "mkdocs": "mkdocs",
                "mkdocstrings": "mkdocstrings", "mypy": "mypy", "nbclient": "nbclient",
                "nbformat": "nbformat", "pandas": "pandas", "pyarrow": "pyarrow", "pygame": "pygame",
                "serial": "pyserial", "shtab": "shtab", "threadpoolctl": "threadpoolctl", "tqdm": "tqdm",
                "moviepy": "moviepy", "bokeh": "bokeh"}


def test_the_test_extra_installs_every_module_a_test_skips_without():
    """Every ``pytest.importorskip`` of the tests is installed by ``.[test]`` (or the core),
    but Stable-Baselines3 (torch): a skip in CI means a missing install line, not a pass."""
    import re
    data = _pyproject()["project"]
    have = _names(data["optional-dependencies"]["test"]) | _names(data["dependencies"])
    skipped = set()
    for path in (ROOT / "tests").glob("test_*.py"):
        skipped |= {m.split(".")[0] for m in re.findall(r'importorskip\("([\w.]+)"', path.read_text())}
    skipped -= {"stable_baselines3"}
    assert skipped <= set(TEST_MODULES), skipped - set(TEST_MODULES)
    assert {TEST_MODULES[m] for m in skipped} <= have


def test_package_metadata():
    project = _pyproject()["project"]
    assert project["authors"] == [{"name": "the pendulum-twin developers"}]  # as LICENSE says
    classifiers = project["classifiers"]
    assert "Typing :: Typed" in classifiers  # py.typed ships
    # the SPDX license expression says the license; a License :: classifier beside it is an error
    assert not any(c.startswith("License ::") for c in classifiers)
    floor = int(project["requires-python"].removeprefix(">=3."))
    versions = [int(c.rsplit(".", 1)[1]) for c in classifiers if c.startswith("Programming Language :: Python :: 3.")]
    assert versions and min(versions) == floor
    try:
        from trove_classifiers import classifiers as known
    except ImportError:
        known = None
    if known is not None:
        assert set(classifiers) <= known, set(classifiers) - known
    assert project["keywords"]


def test_record_video_writes_the_episode_with_the_video_extra(tmp_path):
    """gymnasium.wrappers.RecordVideo (moviepy, the `video` extra) on Voltage-v0's
    rgb_array frames: an mp4 of the episode's frames, read back."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("moviepy")
    pytest.importorskip("pygame")
    import pendulum_twin.envs  # noqa: F401
    from gymnasium.wrappers import RecordVideo
    from moviepy import VideoFileClip
    env = gym.make("pendulum_twin/Voltage-v0", task="balance", render_mode="rgb_array", max_episode_steps=20)
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    frame = env.render()
    steps = 0
    while True:
        steps += 1
        _, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        if term or trunc:
            break
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = VideoFileClip(str(video))
    try:
        assert clip.fps == env.metadata["render_fps"]  # the env's control rate: real time
        assert tuple(clip.size) == (frame.shape[1], frame.shape[0])
        assert round(clip.duration * clip.fps) == steps + 1  # the reset frame and one a step
    finally:
        clip.close()


# --- the command line --------------------------------------------------------------------

def test_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"pendulum-twin {pendulum_twin.__version__}"


@pytest.fixture
def probe_command(monkeypatch):
    """A subcommand that logs one message at each level through a library logger."""
    mod = types.ModuleType("pendulum_twin_probe_command")
    seen = {}

    def run(args):
        log = logging.getLogger("pendulum_twin.probe")
        seen["level"] = logging.getLogger("pendulum_twin").level
        log.debug("a debug line")
        log.info("an info line")
        log.warning("a warning line")
        return 0

    mod.add_arguments = lambda parser: None
    mod.run = run
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setitem(cli.COMMANDS, "probe", (mod.__name__, "a test probe"))
    return seen


@pytest.mark.parametrize("flags,shown,level", [
    ([], ("info", "warning"), logging.INFO),
    (["-q"], (), logging.ERROR),
    (["--verbose"], ("debug", "info", "warning"), logging.DEBUG),
])
def test_quiet_and_verbose_set_the_library_logger(probe_command, capsys, flags, shown, level):
    before = logging.getLogger("pendulum_twin").level
    assert cli.main(flags + ["probe"]) == 0
    err = capsys.readouterr().err
    assert probe_command["level"] == level
    for name in ("debug", "info", "warning"):
        assert (f"pendulum-twin: a{'n' if name == 'info' else ''} {name} line" in err) == (name in shown), (name, err)
    assert logging.getLogger("pendulum_twin").level == before  # restored for the caller
    assert not logging.getLogger("pendulum_twin").handlers


def test_quiet_shows_errors_only(probe_command, capsys, monkeypatch):
    """-q: an error record still reaches stderr; a command's own prints do not."""
    mod = sys.modules["pendulum_twin_probe_command"]

    def run(args):
        print("a summary")
        print("a message", file=sys.stderr)
        logging.getLogger("pendulum_twin.probe").error("an error line")
        return 0

    monkeypatch.setattr(mod, "run", run)
    assert cli.main(["-q", "probe"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == "pendulum-twin: an error line\n"
    assert cli.main(["probe"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "a summary\n" and "a message" in cap.err


def _simulate(tmp_path, *flags):
    """pendulum-twin as a user runs it: a real process, its own stdout and stderr."""
    return subprocess.run([sys.executable, "-m", "pendulum_twin", *flags], capture_output=True, text=True,
                          cwd=tmp_path, timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))


def test_quiet_simulate_prints_nothing_and_verbose_shows_the_steps(tmp_path):
    run = ["simulate", "--preset", "lab1", "--keys", "0.1:a", "--duration", "0.3", "--out", "q.csv"]
    quiet = _simulate(tmp_path, "-q", *run)
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == "", quiet
    assert (tmp_path / "q.csv").is_file() and (tmp_path / "q.png").is_file()
    normal = _simulate(tmp_path, *run)
    assert normal.stdout.startswith("simulated 0.3 s") and "pendulum-twin:" not in normal.stderr
    verbose = _simulate(tmp_path, "-v", *run)
    assert verbose.stdout == normal.stdout
    detail = verbose.stderr.splitlines()
    assert "pendulum-twin: parameters: preset lab1 (" in detail[0]
    assert "pendulum-twin: inputs: --keys 0.1:a; idle brake; from rest; 1 pulses" in detail
    assert any(ln.startswith("pendulum-twin: ran 300 steps (rk4) in ") for ln in detail), detail
    bad = _simulate(tmp_path, "-q", *run[:-2], "--out", "q.txt", "--dt", "-1")
    assert bad.returncode == 2 and bad.stdout == "" and len(bad.stderr.splitlines()) == 1
    assert bad.stderr.startswith("pendulum-twin simulate: error: ")
    # -q keeps a command's output on stdout
    toml = _simulate(tmp_path, "-q", "params", "--preset", "lab1")
    assert toml.returncode == 0 and "[pendulum]" in toml.stdout and toml.stderr == ""
    csv = _simulate(tmp_path, "-q", *run[:-2], "--out", "-")
    assert csv.stdout.splitlines()[0].startswith("# ") and csv.stderr == ""


def test_simulate_writes_its_figures_beside_its_csv(tmp_path, capsys, monkeypatch):
    """--plot follows --out (issue 28: `--out X.csv` overwrote simulation.png unasked)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "simulation.png").write_bytes(b"another run's figure")
    argv = ["simulate", "--preset", "lab1", "--init", "theta=0.3", "--duration", "0.05"]
    assert cli.main(argv + ["--out", "sub_run.csv"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "wrote sub_run.csv, sub_run.png, sub_run_motor.png"
    assert (tmp_path / "simulation.png").read_bytes() == b"another run's figure"
    assert cli.main(argv + ["--out", "-"]) == 0  # the CSV on stdout, no figure unless --plot
    assert sorted(p.name for p in tmp_path.iterdir()) == ["simulation.png", "sub_run.csv", "sub_run.png",
                                                         "sub_run_motor.png"]
    capsys.readouterr()
    assert cli.main(argv) == 0  # the defaults: simulation.csv and simulation.png
    assert capsys.readouterr().out.splitlines()[-1] == "wrote simulation.csv, simulation.png, simulation_motor.png"


def test_quiet_and_verbose_together_are_refused(probe_command, capsys):
    with pytest.raises(SystemExit):
        cli.main(["-q", "-v", "probe"])
    assert "not allowed with" in capsys.readouterr().err


def test_out_dash_writes_the_csv_to_stdout(tmp_path, capsys, monkeypatch):
    from pendulum_twin.sim.trajectory import CSV_COLUMNS, read_csv
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", "--preset", "lab1", "--init", "theta=0.3", "--duration", "0.05",
                     "--out", "-", "--plot", "none"]) == 0
    cap = capsys.readouterr()
    lines = [ln for ln in cap.out.splitlines() if not ln.startswith("#")]  # the metadata lines
    assert lines[0] == ",".join(CSV_COLUMNS)
    assert "wrote -" in cap.err and "simulated" in cap.err and "simulated" not in cap.out
    (tmp_path / "back.csv").write_text(cap.out)
    tr = read_csv(tmp_path / "back.csv")
    assert len(tr) == 51 and tr.theta[0] == pytest.approx(0.3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["back.csv"]  # no file called '-'


def test_out_dash_is_refused_where_the_output_is_a_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["validate", "--out", "-"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("pendulum-twin validate: error: --out -:")
    assert list(tmp_path.iterdir()) == []


# --- figures: no backend chosen, no pyplot state ---------------------------------------------

def test_importing_every_module_leaves_the_backend_alone():
    """Every module of the package imported after the user chose the svg backend: still
    svg (a module calling matplotlib.use('Agg') at import would switch it)."""
    code = textwrap.dedent("""
        import importlib, pkgutil, matplotlib
        matplotlib.use("svg")
        import pendulum_twin
        names = [m.name for m in pkgutil.walk_packages(pendulum_twin.__path__, "pendulum_twin.")
                 if not m.name.endswith("__main__")]
        for name in names:
            try:
                importlib.import_module(name)
            except ImportError as exc:  # an optional extra that is not installed
                if getattr(exc, "name", "") and exc.name.startswith("pendulum_twin"):
                    raise
        assert len(names) > 50, names
        print(matplotlib.get_backend())
    """)
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    env.pop("MPLBACKEND", None)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "svg"


def test_figures_are_figure_objects_outside_pyplot(tmp_path):
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    from pendulum_twin import preset, simulate
    from pendulum_twin.sim.schedule import parse_keys
    from pendulum_twin.viz.control_figures import control_figure
    from pendulum_twin.viz.figures import figure_motor, figure_pendulum, save_figures
    backend = matplotlib.get_backend()
    open_before = plt.get_fignums()
    tr = simulate(preset("lab1"), None, parse_keys("0.02:a"), duration=0.2, dt=1e-3)
    figs = [figure_pendulum(tr), figure_motor(tr), control_figure(tr)]
    assert all(type(f) is Figure for f in figs)
    assert plt.get_fignums() == open_before  # pyplot knows nothing of them
    paths = save_figures(tr, tmp_path / "run.svg")
    assert [p.name for p in paths] == ["run.svg", "run_motor.svg"]
    assert all(p.read_text().lstrip().startswith("<?xml") for p in paths)
    figs[0].savefig(tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    assert matplotlib.get_backend() == backend and plt.get_fignums() == open_before


# --- BLAS threads --------------------------------------------------------------------------

def _blas_counts() -> list[int]:
    from threadpoolctl import threadpool_info
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_the_fit_gives_the_blas_threads_back(monkeypatch):
    pytest.importorskip("threadpoolctl")
    import scipy.linalg  # noqa: F401  (scipy's BLAS loaded before the count is taken)
    from threadpoolctl import threadpool_limits

    from pendulum_twin.identify import fit as fit_module
    inside = []

    class Stop(Exception):
        pass

    def probe(max_nfev):  # the fit's first step: look at the threads, then stop the fit
        inside.append(_blas_counts())
        np.linalg.svd(np.random.default_rng(0).normal(size=(200, 20)), full_matrices=False)
        raise Stop

    monkeypatch.setattr(fit_module, "_check_max_nfev", probe)
    with threadpool_limits(limits=2, user_api="blas"):  # a caller's own setting
        before = _blas_counts()
        if not before or max(before) < 2:
            pytest.skip("no BLAS that runs two threads here")
        with pytest.raises(Stop):
            fit_module.fit([])
        assert inside and all(n == 1 for n in inside[0]), inside
        assert _blas_counts() == before  # given back, after an exception too


def test_blas_threads_checks_its_argument():
    from pendulum_twin.identify._blas import blas_threads
    with pytest.raises(ParameterError, match=r"n = 0: expected a whole number of BLAS threads >= 1"):
        with blas_threads(0):
            pass


# --- python-control ----------------------------------------------------------------------

@pytest.mark.parametrize("name", ["lab1", "rig"])
@pytest.mark.parametrize("theta_eq", [math.pi, 0.0])
def test_statespace_poles_are_the_linearization_eigenvalues(name, theta_eq):
    ct = pytest.importorskip("control")
    from pendulum_twin import linearize, preset
    from pendulum_twin.control.statespace import to_statespace
    p = preset(name)
    sys_ = to_statespace(p, theta_eq=theta_eq)
    assert isinstance(sys_, ct.StateSpace)
    A, B = linearize(p, theta_eq)
    assert sys_.state_labels == ["x", "x_dot", "theta", "theta_dot"][:A.shape[0]]
    assert sys_.input_labels == ["voltage"] and sys_.output_labels == ["encoder", "accel_x"]
    assert np.allclose(np.sort_complex(sys_.poles()), np.sort_complex(np.linalg.eigvals(A)), atol=1e-8)
    # upright is unstable (a pole in the right half-plane), hanging is not
    assert (max(sys_.poles().real) > 0.5) == (theta_eq == math.pi)


@pytest.mark.parametrize("theta_eq", [math.pi, 0.0])
def test_statespace_outputs_match_the_nonlinear_measurement_model(theta_eq):
    """C and D derived by hand equal the linearization of the compiled core and the
    sensors' model (through nonlinear_system), dry friction set to 0 as linearize does."""
    pytest.importorskip("control")
    from pendulum_twin import preset
    from pendulum_twin.control.statespace import nonlinear_system, to_statespace
    p = preset("rig").replace({"cart.dry": 0.0, "pendulum.dry": 0.0})
    lin = to_statespace(p, theta_eq=theta_eq)
    nl = nonlinear_system(p)
    num = nl.linearize(np.array([0.0, 0.0, theta_eq, 0.0, 0.0]), [0.0])
    n = lin.nstates
    assert np.allclose(num.A[:n, :n], lin.A, rtol=1e-4, atol=1e-5)
    assert np.allclose(num.C[:, :n], lin.C, rtol=1e-4, atol=1e-3)
    assert np.allclose(num.D, lin.D, rtol=1e-4, atol=1e-3)
    assert abs(lin.D[1, 0]) > 1.0 and lin.C[0, 0] == pytest.approx(-1 / p.sensors.encoder_metres_per_count)


def test_nonlinear_system_is_the_compiled_core():
    """Sliding faster than ~3 velocity scales, the smooth law is the engine's dry friction:
    the smooth system's field is the compiled core's (to rounding)."""
    pytest.importorskip("control")
    from pendulum_twin import preset
    from pendulum_twin.control.statespace import CART_VELOCITY_SCALE, ROD_VELOCITY_SCALE, nonlinear_system
    from pendulum_twin.physics.dynamics import derivatives
    p = preset("rig")
    nl = nonlinear_system(p)
    for x in ([0.05, -0.2, 2.5, 1.3, 0.0], [0.0, 3.2 * CART_VELOCITY_SCALE, 1.0, -3.2 * ROD_VELOCITY_SCALE, 0.0]):
        x = np.array(x)
        assert np.allclose(nl.dynamics(0.0, x, np.array([3.0])), derivatives(x, 3.0, p), rtol=1e-11, atol=1e-12)
    assert nl.state_labels == ["x", "x_dot", "theta", "theta_dot", "current"]
    # without dry friction it is the core with the friction set to 0
    q = p.replace({"cart.dry": 0.0, "pendulum.dry": 0.0})
    x = np.array([0.1, 0.0, 3.0, 0.0, 0.0])
    assert np.allclose(nonlinear_system(p, "none").dynamics(0.0, x, [2.0]), derivatives(x, 2.0, q),
                       rtol=1e-12, atol=1e-14)


def test_smooth_sign_is_flat_at_rest_and_the_sign_beyond_three_scales():
    from pendulum_twin.physics.friction import smooth_sign
    v = np.arange(-2000, 2001) / 200.0  # symmetric exactly
    f = np.array([smooth_sign(a, 1.0) for a in v])
    assert np.array_equal(f, -f[::-1]) and np.all(np.diff(f) >= 0)  # odd, monotone
    far = np.abs(v) > 3.1
    assert np.allclose(f[far], np.sign(v[far]), rtol=0, atol=1e-12)
    assert smooth_sign(0.0, 1.0) == 0.0 and abs(smooth_sign(1e-3, 1.0)) < 1.1e-9  # flat: ~ (v/s)^3
    slope = np.diff(f) / np.diff(v)
    assert 1.5 < slope.max() < 1.55 and 0.8 < abs(v[:-1] + 0.0025)[np.argmax(slope)] < 0.9  # the docstring's stiffness


@pytest.mark.parametrize("name", ["rig", "lab1"])
@pytest.mark.parametrize("friction", ["smooth", "none"])
@pytest.mark.parametrize("theta_eq", [math.pi, 0.0])
def test_control_linearize_is_the_projects_linearize(name, friction, theta_eq):
    """python-control's own linearize (its forward differences, default eps) of the
    continuous systems at rest gives pendulum_twin.linearize's A and B to 1e-6: not the
    dry friction's slope (issue 28: A[1,1] = -9.8e6 with the exact law)."""
    ct = pytest.importorskip("control")
    from pendulum_twin import linearize, preset
    from pendulum_twin.control.statespace import nonlinear_system
    p = preset(name)
    A, B = linearize(p, theta_eq)
    n = A.shape[0]
    lin = ct.linearize(nonlinear_system(p, friction), np.array([0.0, 0.0, theta_eq, 0.0, 0.0]), [0.0])
    assert np.abs(lin.A[:n, :n] - A).max() < 1e-6, lin.A[:n, :n] - A
    assert np.abs(lin.B[:n] - B).max() < 1e-6
    assert abs(lin.A[1, 1]) < 100 and abs(lin.A[3, 1]) < 1000  # the scale: ~ -10.8 and -43.9 for rig


def _exact_run(ct, p, U, x0, dt):
    from pendulum_twin.control.statespace import nonlinear_system
    ex = nonlinear_system(p, "exact", dt=dt, outputs="states")
    T = np.arange(len(U)) * dt
    return ex, ct.input_output_response(ex, T, U, x0).outputs


def test_exact_system_is_the_twin_bit_for_bit():
    """The discrete-time system is the engine: python-control's response equals
    pendulum_twin.simulate's rows at the period (the command held over each period)."""
    ct = pytest.importorskip("control")
    from pendulum_twin import preset, simulate
    p = preset("rig")
    rng = np.random.default_rng(3)
    U = np.repeat(rng.uniform(-12, 12, 30), 4)  # volts, changing every 4 periods of 10 ms
    x0 = np.array([0.0, 0.0, 2.8, 0.5, 0.0])
    ex, Y = _exact_run(ct, p, U, x0, 0.01)
    assert ex.isdtime() and ex.dt == 0.01
    tr = simulate(p, x0, np.repeat(U, 10), duration=len(U) * 0.01, dt=1e-3)
    states = np.column_stack([tr.x, tr.x_dot, tr.theta, tr.theta_dot])
    assert np.array_equal(Y[:4].T, states[:-1:10][:len(U)])
    # the engine's dry friction holds: a cart at rest under a voltage below its
    # break-away force stays exactly put there, and creeps with the smooth approximation
    V = 0.5 * p.cart.dry * p.drive.pulley_radius * p.motor.resistance / p.motor.k  # half the break-away
    hang = np.zeros(5)
    _, Yh = _exact_run(ct, p, np.full(100, V), hang, 0.01)
    assert np.all(Yh[0] == 0.0) and np.all(Yh[1] == 0.0)
    from pendulum_twin.control.statespace import nonlinear_system
    sm = ct.input_output_response(nonlinear_system(p, outputs="states"), np.arange(100) * 0.01,
                                  np.full(100, V), hang)
    assert sm.outputs[0, -1] > 1e-4  # the approximation's creep [m]


def test_exact_closed_loop_of_10_s_runs_in_under_2_s():
    """Issue 28's target: an LQR (designed on to_statespace) balancing the exact twin for
    10 s through control.input_output_response, held upright, in under 2 s (measured in
    benchmarks/statespace_speed.py)."""
    ct = pytest.importorskip("control")
    import time
    from pendulum_twin import preset
    from pendulum_twin.control.statespace import nonlinear_system, to_statespace
    p = preset("rig")
    K, _, _ = ct.lqr(to_statespace(p), np.diag([10, 0, 10, 0]), 0.1)
    plant = nonlinear_system(p, "exact", outputs="states")
    plant.updfcn(0.0, np.zeros(5), np.zeros(1), {})  # compiled code loaded before the clock
    K5, eq = np.append(K[0], 0.0), np.array([0.0, 0.0, math.pi, 0.0, 0.0])
    lqr = ct.nlsys(None, lambda t, x, u, params: np.array([-K5 @ (np.asarray(u) - eq)]),
                   inputs=plant.output_labels, outputs=["voltage"], dt=plant.dt, name="lqr")
    loop = ct.interconnect([plant, lqr], inplist=[], outlist=plant.output_labels)
    T = np.arange(0, 10 + 1e-9, plant.dt)
    t0 = time.perf_counter()
    r = ct.input_output_response(loop, T, 0, [0.0, 0.0, math.pi - 0.1, 0.0, 0.0])
    elapsed = time.perf_counter() - t0
    assert len(T) == 1001 and elapsed < 2.0, elapsed
    assert np.abs(r.outputs[2] - math.pi).max() < 0.2 and abs(r.outputs[2, -1] - math.pi) < 0.05


def test_statespace_refuses_bad_arguments():
    pytest.importorskip("control")
    from pendulum_twin import preset
    from pendulum_twin.control.statespace import to_statespace
    with pytest.raises(ParameterError, match=r"params = 'lab1': expected a pendulum_twin Params"):
        to_statespace("lab1")
    with pytest.raises(ParameterError, match=r"theta_eq = nan: expected a finite angle"):
        to_statespace(preset("lab1"), theta_eq=math.nan)
    from pendulum_twin.control.statespace import nonlinear_system
    with pytest.raises(ParameterError, match=r"friction = 'coulomb': expected one of 'smooth', 'none', 'exact'"):
        nonlinear_system(preset("lab1"), "coulomb")
    with pytest.raises(ParameterError, match=r"outputs = 'all': expected 'sensors' or 'states'"):
        nonlinear_system(preset("lab1"), outputs="all")
    with pytest.raises(ParameterError, match=r"dt"):
        nonlinear_system(preset("lab1"), "exact", dt=0.0)


# --- pandas ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run():
    from pendulum_twin import preset, simulate
    from pendulum_twin.sim.schedule import parse_keys
    return simulate(preset("rig"), np.array([0.0, 0.0, 0.4, 0.0, 0.0]), parse_keys("0.05:a"),
                    duration=0.3, dt=2e-3)


def test_to_dataframe_has_float_columns_a_drive_category_and_units(run):
    pd = pytest.importorskip("pandas")
    from pendulum_twin.sim.trajectory import CSV_COLUMNS, DRIVE_STATES
    df = run.to_dataframe()
    assert tuple(df.columns) == CSV_COLUMNS and len(df) == len(run)
    assert all(df[c].dtype == np.float64 for c in CSV_COLUMNS if c != "drive")
    assert isinstance(df["drive"].dtype, pd.CategoricalDtype)
    assert tuple(df["drive"].cat.categories) == DRIVE_STATES
    assert set(df["drive"]) == {"drive", "brake"}  # one 0.05 s press, then the firmware's brake
    assert df.attrs["units"]["theta"] == "rad" and df.attrs["units"]["x_dot"] == "m/s"
    assert df.attrs["package_version"] == pendulum_twin.__version__
    assert df.attrs["dt"] == pytest.approx(2e-3) and "fit" in df.attrs["params_source"]
    np.testing.assert_array_equal(df["theta"].to_numpy(), run.theta)
    np.testing.assert_array_equal(df["energy"].to_numpy(), run.energy)
    driven = df["drive"].to_numpy() == "drive"
    full = run.params.drive.supply_voltage - run.params.drive.bridge_drop
    np.testing.assert_allclose(df["voltage"][driven], -full)  # key a: a full pulse towards -x
    assert (df["voltage"][~driven] == 0.0).all()


def test_csv_metadata_header_reads_in_pandas_and_our_reader(run, tmp_path):
    pd = pytest.importorskip("pandas")
    from pendulum_twin.sim.trajectory import params_from_line, read_csv, read_metadata
    path = tmp_path / "run.csv"
    run.to_csv(path, inputs="--keys 0.05:a")
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# package_version: ") and all(ln.startswith("#") for ln in lines[:6])
    meta = read_metadata(path)
    assert meta["package_version"] == pendulum_twin.__version__ and meta["inputs"] == "--keys 0.05:a"
    assert meta["dt"] == "0.002 s" and "theta=rad" in meta["units"] and "fit" in meta["params_source"]
    assert params_from_line(meta["params"]).to_dict() == run.params.to_dict()  # every value, exact
    df = pd.read_csv(path, comment="#")
    expected = run.to_dataframe()
    assert list(df.columns) == list(expected.columns)
    numeric = [c for c in df.columns if c != "drive"]
    assert all(df[c].dtype == np.float64 for c in numeric)
    np.testing.assert_allclose(df[numeric].to_numpy(), expected[numeric].to_numpy(), rtol=1e-8)
    assert (df["drive"].to_numpy() == expected["drive"].to_numpy()).all()
    back = read_csv(path)
    # (the CSV's current is the core's under each row's command, Trajectory.__getattr__)
    np.testing.assert_allclose(back.states[:, :4], run.states[:, :4], rtol=1e-8)
    np.testing.assert_array_equal(back.commands, run.commands)  # +/-inf and 0 rebuilt exactly
    assert back.params.to_dict() == run.params.to_dict()  # from the params line
    # without metadata the header row is the first line, as before
    run.to_csv(tmp_path / "plain.csv", metadata=False)
    assert read_metadata(tmp_path / "plain.csv") == {}
    assert (tmp_path / "plain.csv").read_text().startswith("t,x,")


# --- Stable-Baselines3 -------------------------------------------------------------------

def _voltage_vec(n=3, **kw):
    """Short balance episodes that end at different steps (a tight angle limit)."""
    pytest.importorskip("gymnasium")
    from pendulum_twin.envs.vector import VoltageVectorEnv
    return VoltageVectorEnv(num_envs=n, task="balance", max_time=0.3, theta_limit=0.05, **kw)


def test_same_step_adapter_is_the_next_step_env_without_its_reset_steps():
    """SAME_STEP over NEXT_STEP: each sub-environment sees, action for action, what the
    raw vector env gives it with its autoreset steps taken out; the last observation of
    an episode is in info["terminal_observation"], the new episode's first is returned."""
    from pendulum_twin.envs.sb3 import SameStepVecEnv
    n, steps = 3, 60
    acts = np.random.default_rng(1).uniform(-6, 6, size=(steps, n))  # acts[k, i]: env i's k-th action
    ada = SameStepVecEnv(_voltage_vec(n))
    ada.seed(7)
    first = ada.reset()
    seen_a = [[("start", first[i])] for i in range(n)]
    for k in range(steps):
        obs, rew, done, infos = ada.step(acts[k][:, None])
        assert done.dtype == bool and rew.dtype == np.float32 and len(infos) == n
        for i in range(n):
            if done[i]:
                seen_a[i] += [("step", infos[i]["terminal_observation"], rew[i], True,
                               infos[i]["TimeLimit.truncated"]), ("start", obs[i])]
            else:
                assert "terminal_observation" not in infos[i]
                seen_a[i].append(("step", obs[i], rew[i], False, False))
    raw = _voltage_vec(n)
    obs, _ = raw.reset(seed=7)
    seen_r = [[("start", obs[i])] for i in range(n)]
    used, pending = np.zeros(n, dtype=int), np.zeros(n, dtype=bool)
    while (used < steps).any() or pending.any():
        a = np.where(pending, 0.0, acts[np.minimum(used, steps - 1), np.arange(n)])
        obs, rew, term, trunc, _ = raw.step(a[:, None])
        for i in range(n):
            if pending[i]:
                assert rew[i] == 0 and not term[i] and not trunc[i]
                seen_r[i].append(("start", obs[i]))
            elif used[i] < steps:
                seen_r[i].append(("step", obs[i], np.float32(rew[i]), bool(term[i] or trunc[i]),
                                  bool(trunc[i] and not term[i])))
        used += ~pending  # an env on its reset step ignored its action
        pending = (term | trunc) & ~pending
    ends = terminated = 0
    for i in range(n):
        ra, rr = seen_a[i], seen_r[i][:len(seen_a[i])]
        assert [e[0] for e in ra] == [e[0] for e in rr], i
        for ea, er in zip(ra, rr):
            np.testing.assert_array_equal(ea[1], er[1])
            assert ea[2:] == er[2:]
        ends += sum(e[0] == "start" for e in ra) - 1
        terminated += sum(e[0] == "step" and e[3] and not e[4] for e in ra)
    assert ends >= 2 * n and terminated >= n, "too few episodes ended: the test saw no reset"


def test_same_step_adapter_needs_a_vector_env():
    from pendulum_twin.envs.sb3 import SameStepVecEnv
    with pytest.raises(ParameterError, match=r"venv = 3: expected a Gymnasium VectorEnv"):
        SameStepVecEnv(3)


def test_to_sb3_is_a_vecenv_that_ppo_trains_on():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor

    from pendulum_twin.envs.sb3 import to_sb3
    env = to_sb3(_voltage_vec(4))
    assert isinstance(env, VecEnv)
    env.seed(3)
    obs = env.reset()
    assert obs.shape == (4,) + env.observation_space.shape
    model = PPO("MlpPolicy", VecMonitor(env), n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,) + env.action_space.shape


#: Library modules that still print, owned elsewhere (issue 15: they move to logging):
#: rig/session.py's _stderr, identify/fit.py's ``log=print`` defaults; and what ``live``
#: prints as its output, moved out of commands/live.py (issue 22): the end-of-run report
#: (rig/live_report.py) and the --headless status lines (viz/live_display.py).
PRINTING_MODULES = {"rig/session.py", "identify/fit.py", "rig/live_report.py", "viz/live_display.py"}


def test_library_modules_log_instead_of_printing():
    # the command line (cli.py, commands/) prints its results; the library logs through
    # logging.getLogger(__name__), whose level -q / -v set
    import ast
    root = Path(pendulum_twin.__file__).parent
    printing = set()
    for path in root.rglob("*.py"):
        rel = path.relative_to(root).as_posix()
        if rel == "cli.py" or rel.startswith("commands/"):
            continue
        for node in ast.walk(ast.parse(path.read_text(), rel)):
            if isinstance(node, ast.Name) and node.id == "print":  # a call, or print as a default
                printing.add(rel)
    assert printing <= PRINTING_MODULES, sorted(printing - PRINTING_MODULES)
