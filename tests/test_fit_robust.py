"""A fit that works on any rig's recordings and cannot fail silently.

Synthetic recordings made by the twin with a known drive: a drive 2.4x weaker than the
parameters the fit is given is recovered (the recording's own starting guess, several
starts); a fit started from a drive that makes the cart stick is caught as degenerate
(``success`` False; the command exits 1 and writes nothing); ``--params FILE`` keeps every
value not freed, bit for bit; a drive cannot be freed on a swing alone; the reader's
notes on each file are printed; the identifiability text judges singular values against
a scale."""

from __future__ import annotations

import types

import numpy as np
import pytest

from pendulum_twin import cli
from pendulum_twin.data.recording import read_text_recording
from pendulum_twin.data.synthetic import synthetic_recording
from pendulum_twin.identify import fit as F
from pendulum_twin.identify import drive_start
from pendulum_twin.identify import guess as G
from pendulum_twin.identify.free import DRIVE_FREE, _typical, get_value
from pendulum_twin.identify.identifiability import _identifiability
from pendulum_twin.physics.param_files import preset, save
from pendulum_twin.physics.params import all_names
from pendulum_twin.sim.param_file import load_params

RIG = preset("rig")
PULSES = [(0.8, -200), (3.5, 100)]
#: A drive 2.4x weaker than the rig preset's (motor.k / 2.4: stall force / 2.4, back-EMF
#: damping / 5.8), on a cart with less dry friction so that it still breaks away.
WEAK = RIG.replace({"motor.k": RIG.motor.k / 2.4, "cart.dry": 1.0})
FREE = ",".join(DRIVE_FREE)


def _stall_force(p):
    return p.motor.k * (p.drive.supply_voltage - p.drive.bridge_drop) / (p.motor.resistance * p.drive.pulley_radius)


def _write(tmp_path, truth, name, duration=7.0, pulses=PULSES, seed=5, **kw):
    text, _ = synthetic_recording(truth, duration, pulses=pulses, rng=np.random.default_rng(seed), noise=4.0, **kw)
    path = tmp_path / name
    path.write_text(text)
    return path


def _within(res, truth, k=3.0, floor=0.01):
    for name, v, s in zip(res.free, res.values, res.sd):
        true = get_value(truth, name)
        assert np.isfinite(s) and s > 0, f"{name}: no uncertainty"
        assert abs(v - true) <= k * s + floor * abs(true), f"{name}: {v} vs true {true} (sd {s})"


def test_a_drive_weaker_than_the_given_one_is_recovered(tmp_path):
    path = _write(tmp_path, WEAK, "weak.csv")
    res = F.fit_paths([path], free=DRIVE_FREE, base=RIG, progress=False, log=lambda *a, **k: None,
                      base_label="--preset rig")
    assert res.success, res.message
    _within(res, WEAK)
    for ms, m, q in res.per_recording[0].travel:
        assert abs(q - m) <= 2.0
    # the recording's own guess (its first pulse from rest: the travel and the stop),
    # before any fit of the twin: within 25 % of the truth (the guess linearises the
    # rod's reaction and sees the cart only every 25 ms)
    start = G.starting_point([read_text_recording(path.read_text(), "weak.csv")], RIG, DRIVE_FREE)
    assert start.drive is not None
    for n in DRIVE_FREE:
        assert abs(start.params.get(n) / WEAK.get(n) - 1) < 0.25, (n, start.params.get(n), WEAK.get(n))
    assert any("the recording's pulses" in s for s in res.sources)
    assert any("kept" in s for s in res.starts)


def test_a_start_where_the_cart_sticks_is_a_failed_fit(tmp_path, capsys):
    # an eighth of the rig's motor constant: the stall force is 70 % short of the cart's
    # dry friction, the cart cannot break away (nor can any finite-difference probe, even
    # with the rod's swing pulling on it: at a quarter, 40 % short, a probe can)
    sticky = RIG.replace({"motor.k": RIG.motor.k / 8})
    assert _stall_force(sticky) < 0.7 * sticky.cart.dry * sticky.cart.static_ratio
    path = _write(tmp_path, RIG, "pulses.csv")
    rec = read_text_recording(path.read_text(), "pulses.csv")
    # from that start alone: the solver stops at once (nothing moves, nothing changes)
    res = F.fit([rec], free=DRIVE_FREE, base=sticky, progress=False)
    assert not res.success
    assert "degenerate" in res.message and "moves 0.0" in res.message
    text = "\n".join(res.identifiable)
    assert "every free parameter is determined" not in text and "NOT determined" in text
    # the command: exit 1, the reason on stderr, no file
    pfile = tmp_path / "sticky.toml"
    save(sticky, pfile)
    out = tmp_path / "out.toml"
    args = ["fit", str(path), "--params", str(pfile), "--free", FREE, "--out", str(out), "--no-progress"]
    assert cli.main(args + ["--start", "params"]) == 1
    err = capsys.readouterr().err
    assert "degenerate" in err and "no parameter file written" in err
    assert not out.exists()
    # with the recording's guess and the other starts the same file fits the truth
    assert cli.main(args) == 0
    fitted = load_params(out)
    for n in DRIVE_FREE:
        assert abs(fitted.get(n) / RIG.get(n) - 1) < 0.05, (n, fitted.get(n), RIG.get(n))


def test_params_file_values_not_freed_are_kept_exactly(tmp_path, capsys):
    given = RIG.replace({"pendulum.dry": 1.234567e-3, "pendulum.drag": 6.54321e-5, "cart.viscous": 0.2345678,
                         "sensors.accel_x_offset": -12.345678, "sensors.accel_radius": -0.0123456,
                         "sensors.accel_delay": 0.0035, "pendulum.length": 0.1877777, "track.half_length": 0.61,
                         "pendulum.viscous": 3.3e-6})
    truth = given.replace({"motor.k": given.motor.k / 2.4, "cart.dry": 1.0})
    path = _write(tmp_path, truth, "pulses.csv")
    pfile = tmp_path / "given.toml"
    save(given, pfile)
    out = tmp_path / "out.toml"
    assert cli.main(["fit", str(path), "--params", str(pfile), "--free", FREE, "--out", str(out),
                     "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"every other value: --params {pfile} (kept as given)" in printed
    fitted = load_params(out)
    for n in all_names():
        if n not in DRIVE_FREE:
            assert fitted.get(n) == given.get(n), f"{n}: {fitted.get(n)!r} written, {given.get(n)!r} given"
    assert any(fitted.get(n) != given.get(n) for n in DRIVE_FREE)


def test_bad_free_lists_and_max_nfev_are_one_line_errors(tmp_path, capsys):
    swing = _write(tmp_path, RIG, "swing.csv", duration=9.0, pulses=(), x0=[0, 0, 1.4, 0])
    out = tmp_path / "out.toml"
    base = ["fit", str(swing), "--out", str(out), "--no-progress"]
    for extra, expect in ((["--free", "motor.k"], "--free: motor.k needs a recording with a pulse"),
                          (["--free", "motor.k", "--preset", "rig"], "--free: motor.k needs a recording with a pulse"),
                          (["--free", ",,"], "--free: no parameter to fit"),
                          (["--max-nfev", "0"], "--max-nfev: must be a whole number of at least 1")):
        assert cli.main(base + extra) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expect in err[0], (extra, err)
        assert not out.exists()


def test_the_readers_notes_are_printed(tmp_path, capsys):
    path = _write(tmp_path, RIG, "quirks.csv", duration=9.0, pulses=(), x0=[0, 0, 1.4, 0], spikes=3,
                  garbage_row=True, truncate_last=True)
    from pendulum_twin.data.recording import load_recording
    notes = [f"quirks.csv: {n}" for n in load_recording(path).report]
    assert len(notes) >= 2
    cli.main(["fit", str(path), "--free", "pendulum.dry", "--max-nfev", "2", "--no-progress", "--preset", "rig",
              "--out", str(tmp_path / "out.toml")])
    printed = capsys.readouterr().out
    for note in notes:
        assert note in printed


def _problem(names, values):
    return types.SimpleNamespace(free=tuple(names), scale_g=np.array([_typical(n) for n in names]),
                                 base=None), np.asarray(values, dtype=float)


def test_identifiability_judges_singular_values_against_a_scale():
    rng = np.random.default_rng(0)
    names = ("motor.k", "cart.mass", "cart.dry")
    prob, vals = _problem(names, [0.27, 0.31, 3.3])
    J = rng.normal(size=(400, 3)) * 50.0
    r = rng.normal(size=400)
    lines, problems = _identifiability(prob, J, vals, r)
    assert not problems and "every free parameter is determined" in lines[-1]
    # all zero: nothing is determined, and it is said
    lines, problems = _identifiability(prob, np.zeros((400, 3)), vals, r)
    assert problems and not any("every free parameter" in t for t in lines)
    # two columns proportional: one combination not determined
    Jc = J.copy()
    Jc[:, 2] = 2.0 * Jc[:, 1]
    lines, problems = _identifiability(prob, Jc, vals, r)
    assert problems and any("NOT determined" in t for t in lines)
    # a column too weak for its value: 1 sigma moves cart.dry by more than the value
    Jw = J.copy()
    Jw[:, 2] *= 1e-4
    lines, problems = _identifiability(prob, Jw, vals, r)
    assert not problems and any("poorly determined" in t and "cart.dry" in t for t in lines)


@pytest.mark.parametrize("T", [0.05, 0.2])
def test_cart_model_of_the_guess_matches_the_twin(T):
    """The guess's linear cart-and-rod model against the compiled twin (a rig at rest, one
    pulse): the travel agrees within 3 % plus half a count; also for a drive whose bridge
    adds a series resistance while it drives (braked through R alone: drive.bridge_resistance,
    the twin at the value the shared pulses ask for, docs/calibration.md)."""
    from pendulum_twin.sim.rollout import simulate
    from pendulum_twin.sim.schedule import from_pulses
    split = RIG.replace({"drive.bridge_resistance": 9.0, "motor.k": 0.31, "cart.mass": 0.2, "cart.dry": 1.2})
    for p in (RIG, WEAK, split):
        tr = simulate(p, None, from_pulses([(0.0, -int(T * 1000))]), duration=1.5, dt=1e-3)
        t = np.arange(T, 1.4, 0.025)
        sim = np.interp(t, tr.t, np.abs(tr.states[:, 0]))
        model = drive_start.cart_travel(drive_start._cart_values(p), T, t)
        tol = 0.03 * sim + 0.5 * p.sensors.encoder_metres_per_count
        assert np.all(np.abs(model - sim) <= tol), (p.motor.k, np.abs(model - sim).max())


def test_another_rigs_offsets_come_from_its_own_rest_and_the_encoder_default_is_a_warning():
    """Without a hand rotation or a manifest, the accelerometer's offsets come from the
    file's own rest (another rig's offsets, 60 counts off ours, recovered within the
    stiction band), and the encoder scale is said to be ours, as a warning."""
    from pendulum_twin import preset
    from pendulum_twin.data.recording import read_text_recording
    from pendulum_twin.data.synthetic import synthetic_recording
    from pendulum_twin.identify.guess import starting_point

    rig = preset("rig")
    other = rig.replace({"sensors.accel_x_offset": rig.sensors.accel_x_offset + 60.0,
                         "sensors.accel_z_offset": rig.sensors.accel_z_offset - 25.0})
    text, _ = synthetic_recording(other, 6.0, pulses=[(2.0, -150)], rng=np.random.default_rng(9))
    rec = read_text_recording(text, "other_rig.csv")
    start = starting_point([rec], None, ("motor.k", "cart.mass", "cart.dry"))
    assert start.params.sensors.accel_x_offset == pytest.approx(other.sensors.accel_x_offset, abs=6.0)
    assert start.params.sensors.accel_z_offset == pytest.approx(other.sensors.accel_z_offset, abs=6.0)
    text = "\n".join(start.sources)
    assert "rest segments of other_rig.csv" in text and "WARNING: our rig's" in text


@pytest.mark.slow
def test_the_sigma_covers_the_spread_of_releases_fitted_one_by_one():
    """Four releases of one rig in one file: the joint fit's sigma of the pivot's dry
    friction is at least the spread of the four one-by-one fits over sqrt(4) (the sigma of
    their mean), and the report says it was checked."""
    from pendulum_twin.data.experiment import prepare_all
    from pendulum_twin.data.synthetic import handled_recording
    from pendulum_twin.identify import identifiability

    rig = preset("rig")
    plan = [("rest", 2.0)]
    for angle in (1.2, -0.9, 0.7, -1.4):
        plan += [("lift", 1.5, angle), ("hold", 1.0), ("swing", 20.0)]
    text, _ = handled_recording(rig, plan, rng=np.random.default_rng(12))
    rec = read_text_recording(text, "four.csv")
    joint = F.fit([rec], free=("pendulum.dry",), base=rig, progress=False, scan_delay=False)
    assert joint.success, joint.message
    assert any("checked against 4 free swings" in line for line in joint.identifiable)
    singles = [F.fit([rec], free=("pendulum.dry",), base=joint.params, progress=False, scan_delay=False,
                     experiments=[e]).params.pendulum.dry
               for e in prepare_all(rec, rig) if e.kind == "swing"]
    assert len(singles) == 4
    of_mean = np.std(singles, ddof=1) / 2.0
    assert joint.sd[0] >= 0.95 * of_mean
    # the check only ever raises a sigma (and without enough releases it is not made)
    monkey = pytest.MonkeyPatch()
    monkey.setattr(identifiability, "SPREAD_MIN_RELEASES", 99)
    try:
        unchecked = F.fit([rec], free=("pendulum.dry",), base=rig, progress=False, scan_delay=False)
    finally:
        monkey.undo()
    assert not any("checked against" in line for line in unchecked.identifiable)
    assert joint.sd[0] >= unchecked.sd[0]


def test_session_factors_take_up_a_drift_between_recordings():
    """Two recordings of one rig from two sessions, the drive 20 % stronger in the second:
    fitted with per-recording factors, the factors' ratio is the drift (within 5 %) and both
    recordings' travels are met; without them the shared drive misfits both."""
    rig = preset("rig")
    pulses = [(1.0, -200), (3.5, 150), (6.0, -150)]
    recs = []
    for k, f in enumerate((1.0, 1.2)):
        truth = rig.replace({"motor.k": rig.motor.k * f})
        text, _ = synthetic_recording(truth, 9.0, pulses=pulses, rng=np.random.default_rng(20 + k))
        recs.append(read_text_recording(text, f"session{k}.csv"))
    free = ("motor.k", "cart.dry")
    plain = F.fit(recs, free=free, base=rig, progress=False, scan_delay=False, starts=[("rig", rig)])
    drift = F.fit(recs, free=free, base=rig, progress=False, scan_delay=False, starts=[("rig", rig)], drift=True)
    factors = [r.local["drive_factor"] for r in drift.per_recording if "drive_factor" in r.local]
    assert len(factors) == 2
    assert factors[1] / factors[0] == pytest.approx(1.2, rel=0.05)

    def worst(res):
        return max(abs(q / m - 1) for r in res.per_recording for _, m, q in r.travel)

    assert worst(drift) < 0.05 < worst(plain)
    assert "session: drive_factor" in drift.summary()
