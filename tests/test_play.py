"""The interactive twin (``pendulum-twin play``) under SDL's dummy video driver, real pygame.

What is checked against what:
* key events posted to the real event queue move the rig exactly as
  :func:`simulate` does for presses at the same times (bit for bit at the end);
* the pendulum's tip in a screenshot sits at the angle theta says, measured from the
  pivot's pixel, and the cart's pivot between the drawn end stops where x says;
* restart returns to the initial state; recordings round-trip through read_csv and
  match simulate's own CSV byte for byte (apart from the added action column);
* a recorder killed with SIGKILL leaves a readable file.
"""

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

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
pygame = pytest.importorskip("pygame")

from pendulum_twin.cli import main  # noqa: E402
from pendulum_twin.data.tracks import ReplayTrack, load_replay  # noqa: E402
from pendulum_twin.device.commands import KEY_PULSES  # noqa: E402
from pendulum_twin.errors import ScheduleError  # noqa: E402
from pendulum_twin.physics.param_files import preset  # noqa: E402
from pendulum_twin.sim.live import RECORD_COLUMNS, LiveTwin  # noqa: E402
from pendulum_twin.sim.rollout import simulate  # noqa: E402
from pendulum_twin.sim.schedule import from_pulses  # noqa: E402
from pendulum_twin.sim.trajectory import read_csv  # noqa: E402
from pendulum_twin.viz import play_keys, play_loop, scene, screen  # noqa: E402
from pendulum_twin.viz import viewer as V  # noqa: E402

SRC = Path(__file__).resolve().parents[1] / "src"
FIXTURES = Path(__file__).resolve().parent / "fixtures"
PARAMS = preset("lab1")
FPS = 60.0


def post_at(frames: dict[int, list[str]]):
    """An on_frame callback posting KEYDOWN events (as a keyboard does) after given frames."""
    def on_frame(viewer):
        for key in frames.get(viewer.stats.frames, []):
            pygame.event.post(play_keys.key_event(key))
    return on_frame


def assert_same_run(rec, ref, k0=0):
    """A recording (read back) against simulate's trajectory from step k0 on.

    The CSV's current column is the current under each row's own command (as simulate
    --out writes it), so it is compared with ``ref.current``, not the state slot."""
    n = len(rec)
    np.testing.assert_allclose(rec.t, ref.t[k0:k0 + n], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rec.states[:, :4], ref.states[k0:k0 + n, :4], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(rec.states[:, 4], ref.current[k0:k0 + n], rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(rec.commands, ref.commands[k0:k0 + n])


def run(twin, **kw):
    kw.setdefault("fps", FPS)
    return play_loop.run_play(twin, headless=True, fast=True, **kw)


def test_posted_keys_move_the_cart_as_simulate_does(tmp_path):
    x0 = [0.0, 0.0, 0.3, 0.0, 0.0]
    twin = LiveTwin(PARAMS, x0, dt=1e-3)
    # 'l' arrives while the 200 ms pulse of 'a' still drives: it must wait for it
    summary = run(twin, duration=2.0, record=tmp_path / "keys.csv",
                  on_frame=post_at({10: ["a"], 12: ["l"], 60: ["k"], 90: ["3"], 100: ["0"]}))
    presses = twin.presses
    assert [p.ms for p in presses] == [KEY_PULSES["a"], KEY_PULSES["l"], KEY_PULSES["k"], -150, 0]
    # each press lands at the start of the frame after the one it was posted in
    for p, frame in zip(presses, (10, 12, 60, 90, 100)):
        assert abs(p.time - frame / FPS) <= 0.5e-3 + 1e-12
    assert presses[1].start == pytest.approx(presses[0].start + 0.2)  # queued like the firmware
    ref = simulate(PARAMS, x0, from_pulses([(p.time, p.ms) for p in presses]), duration=2.0, dt=1e-3)
    np.testing.assert_array_equal(summary.final_state, ref.states[-1])  # same steps, same bits
    rec = read_csv(tmp_path / "keys.csv")
    assert_same_run(rec, ref)
    end_of_a = int(round((presses[0].start + 0.2) / 1e-3))
    free = simulate(PARAMS, x0, None, duration=2.0, dt=1e-3)
    assert rec.x[end_of_a] < free.x[end_of_a] - 0.01  # 'a' drove it left (-x)


def test_scripted_keys_equal_simulate_and_the_cli_prints_a_summary(tmp_path, capsys):
    seq = tmp_path / "seq.json"
    seq.write_text('{"keys": [[0.25, "s"], [0.3, ";"], [1.1, "j"]]}')
    out = tmp_path / "sim.csv"
    assert main(["simulate", "--preset", "lab1", "--sequence", str(seq), "--init", "theta=0.2",
                 "--duration", "1.5", "--out", str(out), "--plot", "none"]) == 0
    rec = tmp_path / "play.csv"
    assert main(["play", "--preset", "lab1", "--headless", "--fast", "--sequence", str(seq), "--init", "theta=0.2",
                 "--duration", "1.5", "--record", str(rec)]) == 0
    text = capsys.readouterr().out
    assert "played 1.500 s of sim time" in text and "3 presses" in text
    sim_lines = [ln for ln in out.read_text().splitlines() if not ln.startswith("#")]  # past its metadata
    play_lines = [ln for ln in rec.read_text().splitlines() if not ln.startswith("#")]  # past its metadata
    assert play_lines[0] == sim_lines[0] + ",action"
    # the same numbers, formatted the same: the recorder is simulate's CSV plus a column
    assert [ln.rsplit(",", 1)[0] for ln in play_lines[1:]] == sim_lines[1:]
    actions = read_csv(rec).action
    starts = np.flatnonzero(actions >= 0)
    np.testing.assert_array_equal(starts, [250, 400, 1100])  # 's' 150 ms; ';' waits until 0.4 s
    np.testing.assert_array_equal(actions[starts], [3, 8, 5])


def _centroid(img: np.ndarray, colour, rect) -> np.ndarray:
    x, y, w, h = rect
    sub = img[x:x + w, y:y + h]
    xs, ys = np.nonzero(np.all(sub == np.array(colour), axis=-1))
    assert len(xs) > 5, f"colour {colour} not found in the scene"
    return np.array([xs.mean() + x, ys.mean() + y])


@pytest.mark.parametrize("x_init,theta_init", [(0.12, 2.4), (-0.2, -0.9)])
def test_screenshot_shows_the_tip_where_theta_says(tmp_path, x_init, theta_init):
    twin = LiveTwin(PARAMS, [x_init, 0.0, theta_init, 0.0, 0.0], dt=1e-3)
    shot = tmp_path / "shot.png"
    summary = run(twin, duration=0.1, screenshot=shot)
    x, theta = summary.final_state[0], summary.final_state[2]
    assert abs(theta - theta_init) > 1e-3  # it has moved: the drawing follows the state
    img = pygame.surfarray.array3d(pygame.image.load(str(shot)))  # (w, h, 3)
    assert img.shape[:2] == V.WINDOW_SIZE
    # not blank: many colours, much drawn, the strip charts have their lines
    packed = (img[..., 0].astype(np.int64) << 16) | (img[..., 1].astype(np.int64) << 8) | img[..., 2]
    assert len(np.unique(packed)) > 50
    assert np.mean(np.any(img != np.array(screen.BG), axis=-1)) > 0.3
    for colour in (screen.THETA_LINE, screen.X_LINE, scene.ROD, scene.CART):
        assert np.any(np.all(img == np.array(colour), axis=-1)), colour
    scene_rect = V.Layout(V.WINDOW_SIZE).scene
    tip = _centroid(img, scene.TIP, scene_rect)
    pivot = _centroid(img, scene.PIVOT, scene_rect)
    # the angle measured on screen (y grows downwards): tip - pivot = s L (sin th, cos th)
    dx, dy = tip - pivot
    assert math.degrees(abs(math.remainder(math.atan2(dx, dy) - theta, 2 * math.pi))) < 1.0
    # the cart between the end stops: the posts are at +/- (x_max + half the drawn cart)
    stops = np.flatnonzero(np.any(np.all(img[:, :scene_rect[3]] == np.array(scene.STOP), axis=-1), axis=1))
    left, right = stops[stops < stops.mean()].mean(), stops[stops > stops.mean()].mean()
    half_px = (right - left) / 2
    x_screen = (pivot[0] - (left + right) / 2) / half_px * (PARAMS.track.half_length + scene.CART_WIDTH / 2)
    assert x_screen == pytest.approx(x, abs=0.004)
    # and to scale: the rod's length on screen over the stops' distance
    assert math.hypot(dx, dy) / half_px == pytest.approx(
        scene.rod_extent(PARAMS)[1] / (PARAMS.track.half_length + scene.CART_WIDTH / 2), rel=0.02)
    # the transform agrees with the independent measurement
    w = screen.WorldToScreen(PARAMS, scene_rect)
    np.testing.assert_allclose(tip, w(*screen.pendulum_tip(PARAMS, x, theta)), atol=1.0)


def test_restart_resets_the_state(tmp_path):
    x0 = [0.05, 0.0, 0.4, 0.0, 0.0]
    twin = LiveTwin(PARAMS, x0, dt=1e-3)
    seen = {}

    def on_frame(viewer):
        post_at({5: ["a", "l"], 20: ["r"], 30: ["j"]})(viewer)
        if viewer.restarts and "after" not in seen:
            seen["after"] = (viewer.twin.t, viewer.twin.state.copy(), len(viewer.twin.presses),
                             viewer.strip.n)

    summary = run(twin, duration=0.8, on_frame=on_frame)
    t, state, n_presses, strip_n = seen["after"]
    assert summary.restarts == 1
    # the first frame after the restart has run one frame from the initial state
    ref_frame = simulate(PARAMS, x0, None, duration=t, dt=1e-3)
    np.testing.assert_array_equal(state, ref_frame.states[-1])
    assert n_presses == 0 and t <= 1 / FPS + 1e-3 and strip_n <= 5
    # and the run after the restart is the run from x0 with the press after it
    assert len(twin.presses) == 1
    ref = simulate(PARAMS, x0, from_pulses([(p.time, p.ms) for p in twin.presses]), duration=0.8, dt=1e-3)
    np.testing.assert_array_equal(summary.final_state, ref.states[-1])


def test_restart_while_recording_starts_a_new_file(tmp_path):
    twin = LiveTwin(PARAMS, [0.0, 0.0, 0.5, 0.0, 0.0])
    summary = run(twin, duration=0.5, record=tmp_path / "run.csv", on_frame=post_at({20: ["r"]}))
    assert [p.name for p in summary.written] == ["run.csv", "run-2.csv"]
    first, second = read_csv(tmp_path / "run.csv"), read_csv(tmp_path / "run-2.csv")
    assert first.t[0] == 0.0 and second.t[0] == 0.0 and second.t[-1] == pytest.approx(0.5)
    np.testing.assert_array_equal(first.states[0], second.states[0])


def test_recording_key_toggles_and_round_trips(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    twin = LiveTwin(PARAMS, [0.0, 0.0, 1.0, 0.0, 0.0])
    summary = run(twin, duration=1.0, scripted=[(0.4, "f")], on_frame=post_at({15: ["c"], 45: ["c"]}))
    assert len(summary.written) == 1 and summary.written[0].name.startswith("play-")
    rec = read_csv(summary.written[0])
    assert rec.t[0] == pytest.approx(15 / FPS, abs=1e-3) and rec.t[-1] == pytest.approx(45 / FPS, abs=1e-3)
    ref = simulate(PARAMS, [0.0, 0.0, 1.0, 0.0, 0.0], from_pulses([(0.4, -50)]), duration=1.0)
    k0 = int(round(rec.t[0] / 1e-3))
    assert_same_run(rec, ref, k0)
    assert list(np.flatnonzero(rec.action >= 0) + k0) == [400]


def test_a_killed_recorder_leaves_a_readable_file(tmp_path):
    rec = tmp_path / "f.csv"
    env = dict(os.environ, PYTHONPATH=str(SRC), SDL_VIDEODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin", "play", "--preset", "lab1", "--headless",
                             "--record", str(rec), "--duration", "30", "--init", "theta=1.0", "--keys", "0.3:a"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90  # a cold numba cache compiles first
        while time.monotonic() < deadline and proc.poll() is None:
            if rec.exists() and rec.stat().st_size > 20_000:
                break
            time.sleep(0.1)
        time.sleep(1.0)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    lines = [ln for ln in rec.read_text().split("\n") if not ln.startswith("#")]  # past its metadata
    assert lines[0] == ",".join(RECORD_COLUMNS)
    complete = lines[1:-1]  # the text after the last newline is the only possibly partial row
    assert all(ln.count(",") == len(RECORD_COLUMNS) - 1 for ln in complete)
    tr = read_csv(rec)
    assert len(tr) == len(complete) > 1000  # real time: more than a second was written
    np.testing.assert_allclose(tr.t, np.arange(len(tr)) * 1e-3, atol=1e-12)
    # one step more than the file holds: row k of the file carries the command of step k
    ref = simulate(PARAMS, [0.0, 0.0, 1.0, 0.0, 0.0], from_pulses([(0.3, -200)]), duration=len(tr) * 1e-3)
    assert_same_run(tr, ref)


def test_read_csv_drops_a_partial_last_row(tmp_path):
    twin = LiveTwin(PARAMS, [0.0, 0.0, 0.5, 0.0, 0.0])
    run(twin, duration=0.2, scripted=[(0.05, ";")], record=tmp_path / "r.csv")
    text = (tmp_path / "r.csv").read_text()
    full = read_csv(tmp_path / "r.csv")
    last_row = text.rstrip("\n").rsplit("\n", 1)[1]
    body = text.rstrip("\n").rsplit("\n", 1)[0] + "\n"
    for cut in (1, len(last_row) // 2, len(last_row) - 1):  # killed in the middle of a row
        (tmp_path / "cut.csv").write_text(body + last_row[:cut])
        tr = read_csv(tmp_path / "cut.csv")
        assert len(tr) == len(full) - 1
        np.testing.assert_array_equal(tr.states, full.states[:-1])


def test_replay_ghost_follows_the_recording(tmp_path):
    twin = LiveTwin(PARAMS, [0.0, 0.0, 1.2, 0.0, 0.0])
    run(twin, duration=1.0, scripted=[(0.1, "a")], record=tmp_path / "ghost.csv")
    ghost = load_replay(tmp_path / "ghost.csv")
    assert ghost.kind == "twin" and ghost.duration == pytest.approx(1.0)
    tr = read_csv(tmp_path / "ghost.csv")
    assert ghost.at(0.5) == pytest.approx((tr.x[500], tr.theta[500]))
    seen = []
    live = LiveTwin(PARAMS, [0.0, 0.0, 0.0, 0.0, 0.0])
    shot = tmp_path / "ghost.png"
    run(live, duration=0.6, ghost=ghost, screenshot=shot, on_frame=lambda v: seen.append(v.twin.t))
    img = pygame.surfarray.array3d(pygame.image.load(str(shot)))
    chart = V.Layout(V.WINDOW_SIZE).chart_theta
    # the ghost's theta trace is drawn in the chart (the live one hangs still at 0)
    x, y, w, h = chart
    assert np.sum(np.all(img[x:x + w, y:y + h] == np.array(scene.GHOST), axis=-1)) > 50


@pytest.mark.parametrize("name", ["swing_90deg_b.csv", "course_format_recording.csv"])
def test_play_replays_a_real_rig_recording_as_a_ghost(tmp_path, name):
    """``play --headless --replay`` of a real recording (raw counts) runs and draws the ghost."""
    rec = FIXTURES / "rig" / name
    track = load_replay(rec)
    assert isinstance(track, ReplayTrack) and track.kind == "rig"
    assert np.all(np.isfinite(track.theta)) and np.all(np.isfinite(track.x))
    shot = tmp_path / "ghost.png"
    assert main(["play", "--headless", "--replay", str(rec), "--duration", "1.5", "--screenshot", str(shot)]) == 0
    img = pygame.surfarray.array3d(pygame.image.load(str(shot)))
    x, y, w, h = V.Layout(V.WINDOW_SIZE).chart_theta
    assert np.sum(np.all(img[x:x + w, y:y + h] == np.array(scene.GHOST), axis=-1)) > 20


def test_bad_inputs_name_the_problem(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:  # play sends pulses: it has no --voltage
        main(["play", "--headless", "--voltage", "0:6"])
    assert exc.value.code == 2 and "unrecognized arguments: --voltage" in capsys.readouterr().err
    assert main(["play", "--headless", "--fps", "1e6", "--duration", "1"]) == 2
    assert "--fps 1e+06: at most 1000" in capsys.readouterr().err
    assert main(["play", "--headless", "--init", "x=5"]) == 2
    assert "beyond the end stops" in capsys.readouterr().err
    assert main(["play", "--headless", "--replay", str(tmp_path / "nope.csv")]) == 2
    assert "nope.csv: not found" in capsys.readouterr().err
    (tmp_path / "odd.csv").write_text("a,b,c\n1,2,3\n")
    assert main(["play", "--headless", "--replay", str(tmp_path / "odd.csv")]) == 2
    assert "unknown recording format" in capsys.readouterr().err
    assert main(["play", "--headless", "--duration", "-1"]) == 2
    assert "--duration -1" in capsys.readouterr().err
    with pytest.raises(ScheduleError, match="not one of the rig's keys"):
        LiveTwin(PARAMS).press_key("x")


def test_no_display_says_what_to_do(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    env["PYTHONPATH"] = str(SRC)
    res = subprocess.run([sys.executable, "-m", "pendulum_twin", "play", "--keys", "0.5:a"], cwd=tmp_path,
                         env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "no display" in res.stderr and "--headless" in res.stderr
    assert "Traceback" not in res.stderr


def test_bare_play_without_display_runs_the_headless_demo(tmp_path):
    """The README's first command must do the main job on a fresh machine with no screen."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    env["PYTHONPATH"] = str(SRC)
    res = subprocess.run([sys.executable, "-m", "pendulum_twin", "play", "--fast"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "no display" in res.stderr and "headless demo" in res.stderr
    tr = read_csv(tmp_path / "play.csv")
    assert tr.t[-1] == pytest.approx(6.0, abs=0.05) and np.ptp(tr.x) > 0.01  # the presses moved the cart
    assert (tmp_path / "play.png").stat().st_size > 10000


def test_pause_holds_the_sim_time_and_changes_nothing_else():
    x0 = [0.0, 0.0, 0.7, 0.0, 0.0]
    twin = LiveTwin(PARAMS, x0)
    times = {}

    def on_frame(viewer):
        post_at({10: ["p"], 25: ["p"]})(viewer)
        times[viewer.stats.frames] = (viewer.twin.t, viewer.paused)

    summary = run(twin, duration=0.5, scripted=[(0.1, "d")], on_frame=on_frame)
    paused = [t for t, p in times.values() if p]
    assert len(paused) == 15 and len(set(paused)) == 1  # 15 frames drawn, the sim stood still
    assert summary.frames == 30 + 15
    ref = simulate(PARAMS, x0, from_pulses([(0.1, -100)]), duration=0.5)
    np.testing.assert_array_equal(summary.final_state, ref.states[-1])


def test_queued_presses_and_no_action_mark_the_action_column():
    twin = LiveTwin(PARAMS)
    twin.press_key("a", 0.0)      # drives 0 .. 0.2 s
    twin.press_key("l", 0.05)     # waits: 0.2 .. 0.35 s
    twin.press_action(0, 0.1)     # "no action" at 0.1 s, while 'l' still waits
    assert [p.start for p in twin.presses] == [0.0, 0.2, 0.1]
    actions = np.concatenate([twin.advance(n).actions for n in (150, 17, 17, 100)])
    np.testing.assert_array_equal(np.flatnonzero(actions >= 0), [0, 100, 200])
    np.testing.assert_array_equal(actions[[0, 100, 200]], [4, 0, 7])
    ref = simulate(PARAMS, None, from_pulses([(0.0, -200), (0.05, 150)]), duration=0.284)
    np.testing.assert_array_equal(twin.state, ref.states[-1])


def test_the_window_path_runs_on_the_dummy_driver(tmp_path):
    # headless=False: the loop flips a real display surface (SDL's dummy driver here)
    twin = LiveTwin(PARAMS, [0.0, 0.0, 0.5, 0.0, 0.0])
    summary = play_loop.run_play(twin, headless=False, fast=True, duration=0.2, scripted=[(0.05, "j")],
                         screenshot=tmp_path / "w.png")
    assert summary.frames == 12 and summary.presses == 1 and (tmp_path / "w.png").stat().st_size > 10_000


def test_the_g_key_hands_the_rig_to_the_controller_and_back(tmp_path):
    """g: the pulse controller swings the rod up with the rig's own keys and holds it; g
    again (at 6 s): the student has it back, and the controller presses nothing more (the
    rod may fall, or rest upright on the pivot's dry friction: the twin has no vibration)."""
    from pendulum_twin.physics.param_files import preset
    rig = preset("rig")
    twin = LiveTwin(rig, dt=1e-3)
    run(twin, duration=9.0, on_frame=post_at({2: ["g"], int(6 * FPS): ["g"]}), record=tmp_path / "g.csv")
    rec = read_csv(tmp_path / "g.csv")
    dev = np.abs(np.remainder(rec.theta, 2 * np.pi) - np.pi)
    assert np.max(dev[(rec.t > 3.0) & (rec.t < 6.0)]) < 0.5  # held up from 3 to 6 s
    assert len(twin.presses) > 6 and {abs(p.ms) for p in twin.presses} <= {50, 100, 150, 200}
    assert all(p.time < 6.05 for p in twin.presses)  # none after it was taken back
