"""The virtual rig vibrates: a band-limited random torque at the pivot (``RigModel(disturbance=)``),
so that a rod kept up is kept up by control and not by the pivot's dry friction; the
accelerometer's noise as a rig option; the truth file of ``virtual-rig --truth``."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, signal as sps

from pendulum_twin.cli import main
from pendulum_twin.device.clock import BOOT_MICROS
from pendulum_twin.device.firmware import Firmware, run_offline
from pendulum_twin.device.plant import Plant
from pendulum_twin.device.rig import PivotDisturbance, RigModel, torque_kick
from pendulum_twin.device.wire import format_pulse
from pendulum_twin.errors import OutputError, ParameterError
from pendulum_twin.physics.dynamics import energy_of, momentum_of
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process
from pendulum_twin.rig.virtual import TRUTH_COLUMNS, VirtualRig, start_in_thread
from pendulum_twin.sim.metrics import UPRIGHT_BAND

RIG = preset("rig")
DRY = RIG.pendulum.dry  # the pivot's dry friction [N m]
SRC = Path(__file__).resolve().parents[1] / "src"


def mass_matrix(params, theta):
    """MODEL.md's mass matrix from the parameters themselves (not the engine's constants)."""
    m, l = params.pendulum.mass, params.pendulum.length
    m_eq = params.cart.mass + m + params.motor.inertia / params.drive.pulley_radius ** 2
    j_p = params.pendulum.inertia + m * l * l
    a12 = m * l * math.cos(theta)
    return np.array([[m_eq, a12], [a12, j_p]])


def kinetic(params, state):
    q = np.array([state[1], state[3]])
    return 0.5 * q @ mass_matrix(params, state[2]) @ q


# --- the impulse -------------------------------------------------------------------------------

def test_a_free_cart_takes_the_mass_matrix_solution_and_keeps_the_momentum():
    """A pure couple on the rod is no force: M dq_dot = [0, J], so the horizontal momentum
    M_eq x_dot + m l cos(theta) theta_dot is kept, and the kinetic energy changes by the
    impulse's work at the mean velocity, J (theta_dot + d theta_dot / 2)."""
    free = RIG.replace({"cart.dry": 0.0})
    p = free.to_array()
    for state, torque, dt in (([0.1, 0.3, 2.0, -1.5, 0.0], 0.01, 0.002),
                              ([-0.2, -0.8, 4.0, 3.0, 0.0], -0.004, 0.001),
                              ([0.0, 0.0, math.pi, 0.0, 0.0], 0.002, 0.005)):  # at rest: it moves too
        J = torque * dt
        dxd, dthd = torque_kick(np.array(state), torque, dt, free)
        want = np.linalg.solve(mass_matrix(free, state[2]), [0.0, J])
        assert dxd == pytest.approx(want[0], rel=1e-12) and dthd == pytest.approx(want[1], rel=1e-12)
        after = np.array(state)
        after[1] += dxd
        after[3] += dthd
        p0 = momentum_of(state[1], state[2], state[3], p)
        assert momentum_of(after[1], after[2], after[3], p) == pytest.approx(p0, abs=1e-15)
        de = energy_of(after[1], after[2], after[3], p) - energy_of(state[1], state[2], state[3], p)
        assert de == pytest.approx(J * (state[3] + 0.5 * dthd), rel=1e-9)
        assert kinetic(free, after) - kinetic(free, state) == pytest.approx(de, rel=1e-9)


def test_a_cart_held_by_its_friction_stays_and_the_rod_alone_turns():
    """Braked against its dry friction (x_dot == 0 exactly), the cart stays: d theta_dot =
    J / J_p; the friction takes the horizontal impulse m l cos(theta) J / J_p."""
    p = RIG.to_array()
    state = np.array([0.05, 0.0, 2.5, 0.7, 0.0])
    torque, dt = 0.003, 0.002
    J = torque * dt
    j_p = mass_matrix(RIG, 0.0)[1, 1]
    dxd, dthd = torque_kick(state, torque, dt, RIG, u=0.0)
    assert dxd == 0.0 and dthd == pytest.approx(J / j_p, rel=1e-12)
    a12 = mass_matrix(RIG, state[2])[0, 1]
    dp = momentum_of(0.0, state[2], state[3] + dthd, p) - momentum_of(0.0, state[2], state[3], p)
    assert dp == pytest.approx(a12 * J / j_p, rel=1e-9)
    de = energy_of(0.0, state[2], state[3] + dthd, p) - energy_of(0.0, state[2], state[3], p)
    assert de == pytest.approx(J * (state[3] + 0.5 * dthd), rel=1e-9)
    # the same cart driven (a pulse breaks it away): it is not held, both move
    dxd, dthd = torque_kick(state, torque, dt, RIG, u=math.inf)
    want = np.linalg.solve(mass_matrix(RIG, state[2]), [0.0, J])
    assert dxd == pytest.approx(want[0], rel=1e-12) and dthd == pytest.approx(want[1], rel=1e-12)


def test_a_rod_held_by_the_pivot_friction_stays_while_the_torque_is_within_it():
    """At rest, the rod is held while gravity's torque plus the disturbance's is within the
    pivot's static limit (pendulum.dry x static_ratio); beyond it, the whole impulse turns it."""
    rig = RIG.replace({"pendulum.static_ratio": 1.5})
    limit = rig.pendulum.dry * 1.5
    j_p = mass_matrix(rig, 0.0)[1, 1]
    delta = 0.002  # rad past upright: gravity pulls it on with m g l sin(delta)
    state = np.array([0.0, 0.0, math.pi + delta, 0.0, 0.0])
    gravity = rig.pendulum.mass * rig.world.g * rig.pendulum.length * math.sin(delta)
    dt = 0.002
    for torque, held in ((limit - gravity - 1e-6, True), (limit - gravity + 1e-6, False),
                         (-limit - gravity + 1e-6, True), (-limit - gravity - 1e-6, False)):
        dxd, dthd = torque_kick(state, torque, dt, rig)
        assert dxd == 0.0
        assert dthd == (0.0 if held else pytest.approx(torque * dt / j_p, rel=1e-12)), torque


# --- the torque sequence -----------------------------------------------------------------------

def test_the_torque_has_its_rms_and_is_band_limited():
    """Over 1000 s the rms is the asked one within 3 %; the spectrum is the Butterworth's
    |H|^2 = 1 / (1 + (f/fc)^4): 78 % of the power below the corner, 1.1 % above 3x it (a
    white sequence at this rate would have 99 % above)."""
    nm = 2 * DRY
    model = RigModel(RIG, disturbance=nm, seed=5)
    d = model.disturber
    fc, h = model.disturbance_corner, d.step
    tau = d.torques(int(round(1000.0 / h)))
    assert np.sqrt(np.mean(tau ** 2)) == pytest.approx(nm, rel=0.03)
    assert abs(np.mean(tau)) < 0.05 * nm
    f, pxx = sps.welch(tau, fs=1.0 / h, nperseg=2 ** 14)
    total = np.sum(pxx)
    norm = math.pi / (2 * math.sqrt(2))  # integral of 1 / (1 + u^4) over u >= 0
    below = integrate.quad(lambda u: 1 / (1 + u ** 4), 0, 1)[0] / norm
    above = integrate.quad(lambda u: 1 / (1 + u ** 4), 3, np.inf)[0] / norm
    assert np.sum(pxx[f <= fc]) / total == pytest.approx(below, abs=0.04)
    assert np.sum(pxx[f >= 3 * fc]) / total == pytest.approx(above, rel=0.25)


def test_the_disturbance_is_a_function_of_rig_time_alone():
    """However the rollout is split (the firmware's samples, pulses), the same seed gives the
    same torques and the same states, bit for bit."""
    a = RigModel(RIG, disturbance=0.003, seed=8, state=np.array([0.0, 0.0, 0.5, 0.0, 0.0]))
    b = RigModel(RIG, disturbance=0.003, seed=8, state=np.array([0.0, 0.0, 0.5, 0.0, 0.0]))
    a.advance_to(2001)
    for tick in (7, 8, 25, 26, 333, 1000, 1999, 2001):
        b.advance_to(tick)
    assert np.array_equal(a.s, b.s) and a.torque == b.torque
    c = PivotDisturbance(0.003, 3.0, 0.002, np.random.default_rng(1))
    e = PivotDisturbance(0.003, 3.0, 0.002, np.random.default_rng(1))
    assert np.array_equal(np.concatenate([c.torques(3), c.torques(0), c.torques(2)]), e.torques(5))


def test_a_hanging_rod_swings_as_the_linear_theory_says():
    """The rod hanging, the cart braked (held), no dry friction at the pivot but viscous
    damping (ratio 0.5): J_p theta'' + c theta' + m g l theta = tau.  The angle's variance is
    the integral of the torque's spectrum through |1 / (m g l - J_p w^2 + i c w)|^2."""
    j_p = mass_matrix(RIG, 0.0)[1, 1]
    mgl = RIG.pendulum.mass * RIG.world.g * RIG.pendulum.length
    c = 2 * 0.5 * math.sqrt(j_p * mgl)
    rig = RIG.replace({"pendulum.dry": 0.0, "pendulum.drag": 0.0, "pendulum.viscous": c})
    nm, fc = 0.004, 3.0
    model = RigModel(rig, disturbance=nm, disturbance_corner=fc, seed=2)
    theta, xd = [], []
    for tick in range(5000, 305_000, 25):
        model.advance_to(tick)
        theta.append(model.s[2])
        xd.append(model.s[1])
    assert np.all(np.array(xd) == 0.0)  # the cart stayed held
    norm = fc * math.pi / (2 * math.sqrt(2))

    def density(f):  # the angle's one-sided spectrum [rad^2/Hz]
        w = 2 * math.pi * f
        return nm ** 2 / norm / (1 + (f / fc) ** 4) / ((mgl - j_p * w * w) ** 2 + (c * w) ** 2)

    var = integrate.quad(density, 0, 50 * fc, points=[1.0], limit=200)[0]
    assert np.var(theta) == pytest.approx(var, rel=0.15)


# --- control, not luck ---------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_upright_rod_rests_on_friction_and_falls_when_the_rig_vibrates(seed):
    """Exactly upright at rest (and 0.15 deg off it), no pulses: without a disturbance the
    pivot's friction holds the rod there for good; at twice that friction it falls within
    a few seconds."""
    for start in (math.pi, math.pi + math.radians(0.15)):
        state = np.array([0.0, 0.0, start, 0.0, 0.0])
        still = run_offline(Firmware(RigModel(RIG, state=state, seed=seed)), 10_000)
        assert all(s[2] == start and s[3] == 0.0 for _, _, _, s in still)
        lines = run_offline(Firmware(RigModel(RIG, state=state, seed=seed, disturbance=2 * DRY)), 5_000)
        fell = [tick for tick, _, _, s in lines if abs(s[2] - math.pi) > UPRIGHT_BAND]
        assert fell and fell[0] <= 4_000, (start, seed)


# --- nothing changes without it ---------------------------------------------------------------------

def test_no_disturbance_is_the_rig_as_before_and_the_sensor_stream_is_its_own():
    """disturbance = 0: the rollout is the engine's in one piece per call (the states at the
    lines equal one Plant run of the same commands, bit for bit).  With a disturbance the
    noise and faults draw what they drew without it (the same lines are glitches or garbled).
    (The lines themselves as before the option: tests/test_one_loop.py runs seeded rigs with
    glitches and garbled lines against tests/golden/loops.npz, written before it.)"""
    kw = dict(firmware="letters", glitch_rate=0.05, noise_rate=0.05, seed=4,
              state=np.array([0.0, 0.0, 0.4, 0.0, 0.0]))
    writes = [(300.0, format_pulse(-100, "letters")), (1200.0, format_pulse(150, "letters"))]
    model = RigModel(RIG, disturbance=0.0, **kw)
    lines = run_offline(Firmware(model), 3000, writes)
    assert model.disturber is None
    again = run_offline(Firmware(RigModel(RIG, **kw)), 3000, writes)
    assert [(t, ln, k) for t, ln, k, _ in lines] == [(t, ln, k) for t, ln, k, _ in again]
    end = lines[-1][0]
    u = np.zeros(end)
    for start, ms in model.pulses:
        u[start:start + abs(ms)] = math.inf if ms > 0 else -math.inf
    plant = Plant(RIG, kw["state"])
    states = plant.advance(u)
    for tick, _, _, s in lines:
        assert np.array_equal(s, states[tick]), tick
    shaken = run_offline(Firmware(RigModel(RIG, disturbance=2 * DRY, **kw)), 3000, writes)
    assert [(t, k) for t, _, k, _ in shaken] == [(t, k) for t, _, k, _ in lines]
    assert not np.array_equal(shaken[-1][3], lines[-1][3])


def test_the_accelerometer_noise_is_a_rig_option():
    """accel_noise replaces sensors.accel_noise: 0 reads a rod at rest without a count of
    scatter; 20 counts scatters the y axis (no force across the swing) by 20."""
    quiet = RigModel(RIG, accel_noise=0.0, seed=1)
    assert quiet.params.sensors.accel_noise == 0.0 and RIG.sensors.accel_noise > 0
    q = [line for _, line, _, _ in run_offline(Firmware(quiet), 2000)]
    assert len({ln.split(b",")[0] for ln in q}) == 1 and len({ln.split(b",")[1] for ln in q}) == 1
    loud = run_offline(Firmware(RigModel(RIG, accel_noise=20.0, seed=1)), 100_000)
    ay = np.array([int(ln.split(b",")[1]) for _, ln, _, _ in loud])
    assert np.std(ay) == pytest.approx(math.sqrt(20.0 ** 2 + 1 / 12), rel=0.05)


@pytest.mark.parametrize("kw, name", [({"disturbance": -0.001}, "disturbance"),
                                      ({"disturbance": math.nan}, "disturbance"),
                                      ({"accel_noise": -1.0}, "accel_noise"),
                                      ({"accel_noise": math.inf}, "accel_noise"),
                                      ({"disturbance": 0.001, "disturbance_corner": 0.0}, "disturbance_corner"),
                                      ({"disturbance_chunk_ms": 0}, "disturbance_chunk_ms")])
def test_bad_rig_options_are_refused_by_name(kw, name):
    with pytest.raises(ParameterError, match=f"^{name} = ") as exc:
        RigModel(RIG, **kw)
    assert exc.value.argument == name


# --- the truth file ---------------------------------------------------------------------------------

def read_truth(path):
    """(metadata lines, rows as an (n, 5) array); every line a whole row."""
    text = Path(path).read_text()
    assert text.endswith("\n")
    lines = text.splitlines()
    meta = [ln for ln in lines if ln.startswith("#")]
    body = [ln for ln in lines if not ln.startswith("#")]
    assert tuple(body[0].split(",")) == TRUTH_COLUMNS
    rows = [[float(v) for v in r] for r in csv.reader(body[1:])]
    assert all(len(r) == len(TRUTH_COLUMNS) for r in rows)
    return meta, np.array(rows)


class Never:
    """A controller that never sends a pulse."""

    name = "never"

    def reset(self):
        pass

    def __call__(self, obs):
        return None


def test_the_truth_file_holds_the_states_the_in_process_run_records(tmp_path):
    """The rig served on a pty (nobody reading: every line still emitted) writes a row per
    line, garbled ones too; at the ticks of the in-process run's samples the rows are its
    true states exactly."""
    path = tmp_path / "truth.csv"
    kw = dict(glitch_rate=0.05, noise_rate=0.05, seed=9, disturbance=2 * DRY,
              state=np.array([0.0, 0.0, 0.3, 0.0, 0.0]))
    rig = VirtualRig(RigModel(RIG, **kw), speed=20.0, truth=path)
    start_in_thread(rig)
    end = time.monotonic() + 60  # a bound for a stuck rig, not a timing
    while rig.truth.rows < 200 and time.monotonic() < end:
        time.sleep(0.02)
    rig.close()
    meta, rows = read_truth(path)
    assert any(m.startswith("# units: t=s x=m") for m in meta) and any(f"disturbance {2 * DRY:g} N m rms" in m for m in meta)
    assert len(rows) == sum(rig.counts[k] for k in ("sample", "glitch", "noise")) + rig.dropped > 100
    ticks = np.round(rows[:, 0] * 1000 - BOOT_MICROS / 1000).astype(int)  # t: micros / 1e6
    assert np.array_equal(ticks, 25 * np.arange(len(rows)))  # no pulses: one line every 25 ms
    # (the in-process run emits lines while its tick is before the end: up to ticks[-1])
    run = run_in_process(Never(), RigModel(RIG, **kw), RIG, ticks[-1] / 1000.0 - 0.001)
    by_tick = {int(t): r for t, r in zip(ticks, rows)}
    sampled = np.round(run.t * 1000).astype(int)
    assert len(sampled) + run.stats.garbled == len(rows) and run.stats.garbled > 0
    for t, s in zip(sampled, run.states):
        assert np.array_equal(by_tick[int(t)][1:], s[[0, 1, 2, 3]]), t


def test_the_truth_file_survives_a_kill(tmp_path):
    """``virtual-rig --truth`` read over its pty, then killed with SIGKILL: every line the
    client got has its row (a row is written and flushed before its line goes out; nothing
    waits in a buffer), at the line's board time (its ``micros`` / 1e6); every
    row is whole, and the rows are the rig's states (the same board run offline)."""
    serial = pytest.importorskip("serial")
    from pendulum_twin.device.wire import Sample, parse_line

    path = tmp_path / "truth.csv"
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen([sys.executable, "-m", "pendulum_twin", "virtual-rig", "--preset", "rig",
                             "--speed", "5", "--seed", "2", "--disturbance", "0.004", "--init", "theta=3.0",
                             "--accel-noise", "7", "--truth", str(path), "--duration", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    got = []  # the samples' micros the client read
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), port
        ser = serial.serial_for_url(port, 115200, timeout=0.5)
        ser.readline()  # (the first may be the tail of a line pyserial's open cut)
        end = time.monotonic() + 60  # a bound for a stuck rig, not a timing
        while len(got) < 40 and time.monotonic() < end:
            sample = parse_line(ser.readline(), "letters")
            if isinstance(sample, Sample):
                got.append(sample.micros)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        ser.close()
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL and len(got) == 40
    meta, rows = read_truth(path)
    assert any("accel_noise 7 counts" in m for m in meta) and len(rows) >= len(got)
    assert set(np.array(got) * 1e-6) <= set(rows[:, 0].tolist())  # each line's micros, a row's t
    ticks = np.round(rows[:, 0] * 1000 - BOOT_MICROS / 1000).astype(int)
    model = RigModel(RIG, seed=2, disturbance=0.004, accel_noise=7.0, state=np.array([0.0, 0.0, 3.0, 0.0, 0.0]))
    lines = run_offline(Firmware(model), ticks[-1])
    assert [t for t, _, _, _ in lines] == ticks.tolist()
    assert np.array_equal(rows[:, 1:], np.array([s[:4] for _, _, _, s in lines]))


def test_an_existing_truth_file_is_refused_before_the_port_opens(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("kept\n")
    with pytest.raises(OutputError, match="the file exists"):
        VirtualRig(RigModel(RIG), truth=path)
    assert path.read_text() == "kept\n"
    rig = VirtualRig(RigModel(RIG), truth=path, overwrite=True)
    rig.close()
    assert read_truth(path)[1].size == 0


# --- the flags --------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--disturbance", "-0.001"], "--disturbance -0.001 N m: expected a non-negative number"),
    (["--disturbance", "nan"], "--disturbance nan N m: expected a non-negative number"),
    (["--accel-noise", "-3"], "--accel-noise -3.0 counts: expected a non-negative number"),
    (["--accel-noise", "inf"], "--accel-noise inf counts: expected a non-negative number"),
    (["--truth", "{tmp}/truth.txt"], "--truth {tmp}/truth.txt: unsupported file type '.txt'"),
    (["--truth", "{tmp}/none/truth.csv"], "--truth {tmp}/none/truth.csv: the folder"),
    (["--truth", "{tmp}/old.csv"], "--truth {tmp}/old.csv: the file exists"),
])
@pytest.mark.parametrize("command", [["virtual-rig"], ["live", "--virtual", "--headless"]])
def test_the_flags_are_checked_before_anything_starts(tmp_path, capsys, command, argv, message):
    (tmp_path / "old.csv").write_text("kept\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main([*command, *argv, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"error: {message.replace('{tmp}', str(tmp_path))}" in err, err
    assert (tmp_path / "old.csv").read_text() == "kept\n"


def test_the_virtual_rigs_flags_are_refused_on_a_real_rig(capsys):
    assert main(["live", "--port", "/dev/null", "--headless", "--disturbance", "0.003",
                 "--truth", "t.csv"]) == 2
    assert "error: --disturbance, --truth: are for a virtual rig (--virtual)" in capsys.readouterr().err
