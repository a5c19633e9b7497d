"""Calibration that starts anywhere (issue 24, items 1 and 5): the fit's starting point
from the recording alone, checked against the twin's own rigs far from ours and on the
real 180-degree swing.

* the start's pieces against the truth of synthetic rigs (the rod 0.5-2x as long, its
  pivot's dry friction 0-3x): the small-swing period, the decay's split between dry
  friction and air drag, the sensor's place on the rod;
* those rigs fitted from no parameters (the lab1 preset with the built-in guesses), from
  ``--preset rig`` and from ``--preset lab1`` (its values kept: no dry friction on its
  cart, its sensors uncalibrated): each converges and predicts the swing's second half
  from its first; the first two recover the truth;
* the measured frequency of a recording is one number whatever parameters are given;
* ``fit`` on one half of the real 180-degree swing converges from any preset and predicts
  the other half to 0.03 rad;
* a fit that runs out of evaluations says which limit and how to raise it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin import cli
from pendulum_twin.data.recording import load_recording, read_text_recording
from pendulum_twin.data.synthetic import handled_recording, synthetic_recording
from pendulum_twin.identify import fit as F
from pendulum_twin.identify import guess as G
from pendulum_twin.identify.free import EQ_LENGTH, PENDULUM_FREE, apply_values, get_value
from pendulum_twin.identify.replay import replay
from pendulum_twin.physics.param_files import preset
from pendulum_twin.sim.param_file import load_params

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"
RIG = preset("rig")
LAB1 = preset("lab1")
QUIET = dict(progress=False, log=lambda *a, **k: None)
#: (rod length, pivot dry friction) as multiples of the rig's.  A rod of 0.5x with 1-3x
#: the friction, or ours with 3x, stops in a few seconds losing more than
#: data.segments.ENERGY_LOSS of its energy a second: the segmentation takes the swing
#: for a hand's and nothing is fitted (data/segments.py, not this start); not here.
FAR = [(0.5, 0.0), (1.0, 1.0), (2.0, 0.0), (2.0, 3.0)]


def far_rig(length: float, dry: float):
    return RIG.replace({"pendulum.length": RIG.pendulum.length * length,
                        "pendulum.inertia": RIG.pendulum.inertia * length ** 2,
                        "pendulum.dry": RIG.pendulum.dry * dry})


def released(truth, tmp_path, name="release.csv", seconds=30.0):
    """A synthetic recording of ``truth``'s rod released from 2.5 rad (the cart held by
    its dry friction), and the files of its first and second half."""
    text, _ = synthetic_recording(truth, seconds, x0=[0.0, 0.0, 2.5, 0.0], rng=np.random.default_rng(1))
    path = tmp_path / name
    path.write_text(text)
    return (path, *halves(path, tmp_path))


def halves(path, out_dir):
    lines = path.read_text().splitlines(keepends=True)
    k = (len(lines) - 1) // 2
    first, second = out_dir / f"{path.stem}_first.csv", out_dir / f"{path.stem}_second.csv"
    first.write_text(lines[0] + "".join(lines[1:k + 1]))
    second.write_text(lines[0] + "".join(lines[k + 1:]))
    return first, second


@pytest.mark.parametrize("length,dry", FAR + [(1.0, 0.0), (2.0, 1.0)])
def test_the_start_reads_the_rod_its_friction_and_the_sensor_from_the_swing(length, dry, tmp_path):
    """The equivalent length from the small-swing period (the amplitude's lengthening
    taken out), the pivot's dry friction and drag per m l from the decay's shape, the
    sensor's place from the reading's centripetal part: from the recording alone,
    whatever the base holds for them (the lab1 preset's rod is 1.9x ours, its sensor at
    0.3 m inverts a 0.25 m rod's reading).  Both bases have the recording's calibration:
    an x axis's gain ratio off by 1 % (the lab1 preset's 1 for the rig's 1.0096) moves
    the decay's dry friction by up to 5 %."""
    truth = far_rig(length, dry)
    path, _, _ = released(truth, tmp_path)
    rec = load_recording(path)
    ml = truth.pendulum.mass * truth.pendulum.length
    calibration = {f"sensors.{k}": v for k, v in RIG.to_dict()["sensors"].items() if k != "accel_radius"}
    for base in (RIG, LAB1.replace({"pendulum.viscous": 0.0, **calibration})):
        p = G.starting_point([rec], base, PENDULUM_FREE).params
        # none of these releases shrinks into 0.08-0.4 rad for three periods within 30 s:
        # the wider bands' fit (data.swing.RECORDING_BANDS), worst on the long rod without
        # dry friction, which swings above 1.5 rad throughout (1.2 % in the frequency)
        assert p.equivalent_length == pytest.approx(truth.equivalent_length, rel=0.025)
        pml = p.pendulum.mass * p.pendulum.length
        assert p.pendulum.dry / pml == pytest.approx(truth.pendulum.dry / ml, rel=0.02, abs=0.002)
        assert p.pendulum.drag / pml == pytest.approx(truth.pendulum.drag / ml, rel=0.05)
        assert p.sensors.accel_radius == pytest.approx(truth.sensors.accel_radius, abs=0.002)


def _fitted_within(res, truth, leq_rel, friction_rel):
    """Each fitted value within 3 sigma of the truth plus a tolerance: the starts keep
    different values the swing does not determine (plain: the lab1 sensor delay 0 s, the
    recording's own offsets; rig: its 2 ms; the truth's are the rig's), which move the
    optimum by more than the sigmas, 1e-5 of the length: ``leq_rel`` of the length,
    ``friction_rel`` of the friction per m l (and 2 % of the rig's dry friction where
    the truth has none), 1 mm on the sensor's place."""
    floors = {EQ_LENGTH: leq_rel * truth.equivalent_length,
              "pendulum.dry": friction_rel * truth.pendulum.dry + 0.02 * RIG.pendulum.dry,
              "pendulum.drag": friction_rel * truth.pendulum.drag,
              "sensors.accel_radius": 0.001}
    ml, ml_fit = truth.pendulum.mass * truth.pendulum.length, res.params.pendulum.mass * res.params.pendulum.length
    for name, value, sd in zip(res.free, res.values, res.sd):
        true = get_value(truth, name)
        if name.startswith("pendulum.") and name != EQ_LENGTH:  # compared per m l (what the swing fixes)
            value, sd, true = value / ml_fit, sd / ml_fit, true / ml
            floor = floors[name] / ml
        else:
            floor = floors[name]
        assert abs(value - true) <= 3.0 * sd + floor, f"{name}: {value:.6g} vs true {true:.6g} (sd {sd:.2g})"


@pytest.mark.slow
@pytest.mark.parametrize("length,dry", FAR)
def test_rigs_far_from_ours_fitted_from_any_preset(length, dry, tmp_path):
    truth = far_rig(length, dry)
    path, first, second = released(truth, tmp_path)
    for label, base in (("plain", None), ("--preset rig", RIG), ("--preset lab1", LAB1)):
        res = F.fit_paths([path], base=base, base_label=label if base is not None else None, **QUIET)
        assert res.success, (label, res.message)
        if base is LAB1:
            # its pivot's viscous term is freed (not kept at 1e-3 N m s: the decay decides)
            assert "pendulum.viscous" in res.free
            # its sensors are kept uncalibrated (x gain ratio 1 where the truth's is
            # 1.0096, no offsets where the truth's are -16.8 and 6.9 counts, no delay):
            # the reading's swing is off by up to 1 % of it; the length within 1 %, and
            # the decay split between three friction terms as that bias asks (the
            # prediction below is what is checked)
            assert res.params.equivalent_length == pytest.approx(truth.equivalent_length, rel=0.01)
        else:
            _fitted_within(res, truth, leq_rel=1e-3, friction_rel=0.02)
        half = F.fit_paths([first], base=base, base_label=label if base is not None else None, **QUIET)
        assert half.success, (label, half.message)
        # the noise is 3 counts (0.003 rad); the lab1 sensors' bias adds up to 0.01 rad
        assert replay(half.params, second).angle_rms <= (0.015 if base is LAB1 else 0.008), label


def test_the_measured_frequency_is_the_recordings_whatever_the_parameters():
    """Replay's "measured" small-swing frequency and the fit's start read the recording
    alone: a release from a hold at the file's start (the segmentation, which takes the
    parameters, cuts it where each set's rod says) gives one number for the rig preset,
    the lab1 preset and a rod twice as long with another sensor calibration."""
    plan = [("lift", 0.8, 1.1), ("hold", 0.6), ("swing", 25.0)]
    text, _ = handled_recording(RIG, plan, rng=np.random.default_rng(4))
    rec = read_text_recording(text, "held_start.csv")
    other = far_rig(2.0, 1.0).replace({"sensors.accel_x_offset": 35.0, "sensors.accel_x_gain_ratio": 1.04,
                                       "sensors.accel_z_offset": -20.0})
    measured = {replay(p, rec).swing_fits()[0].small_swing_frequency for p in (RIG, LAB1, other)}
    assert len(measured) == 1
    (f,) = measured
    assert f == pytest.approx(1.0 / G.small_swing_period(rec), rel=1e-12)
    assert f == pytest.approx(1.0 / RIG.small_swing_period, rel=0.003)


def test_a_swing_the_encoder_shows_still_is_fitted_and_replayed_on_a_held_cart():
    """The lab1 preset's cart has no dry friction: under a swinging rod it would roll.
    The recording shows it still, so the twin holds it (data.experiment.cart_held): the
    rig's rod on the lab1 cart replays the rig's swing, the cart where the encoder says."""
    text, _ = synthetic_recording(RIG, 12.0, x0=[0.0, 0.0, 1.5, 0.0], rng=np.random.default_rng(2))
    rec = read_text_recording(text, "swing.csv")
    rod = {n: RIG.get(n) for n in ("pendulum.length", "pendulum.inertia", "pendulum.dry", "pendulum.drag",
                                   "pendulum.viscous", "sensors.accel_radius")}
    sensors = {f"sensors.{k}": v for k, v in RIG.to_dict()["sensors"].items()}
    on_lab1_cart = LAB1.replace({**rod, **sensors})
    assert on_lab1_cart.cart.dry == 0.0
    res = replay(on_lab1_cart, rec)
    assert np.nanmax(np.abs(res.encoder_pred - res.encoder_meas)) == 0.0
    assert res.angle_rms < 0.01


@pytest.mark.parametrize("preset_args", [[], ["--preset", "rig"], ["--preset", "lab1"]])
def test_fit_on_half_the_real_180_degree_swing_predicts_the_other_half(preset_args, tmp_path, capsys):
    """``pendulum-twin fit`` on the first half of the shared 180-degree release (2.7 ->
    0.55 rad: no stretch of three periods below 0.4 rad, where the start once fell back on
    the lab1 rod's 0.81 m and did not converge) converges from any preset; the second
    half replays within 0.03 rad."""
    first, second = halves(FIX / "swing_180deg_b.csv", tmp_path)
    out = tmp_path / "half.toml"
    code = cli.main(["fit", str(first), "--out", str(out), "--no-progress", *preset_args])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "fit converged" in printed
    assert "the small-swing period" in printed and "the free decay of" in printed
    params = load_params(out)
    assert params.equivalent_length == pytest.approx(0.2456, rel=0.01)  # the shipped preset's
    assert replay(params, second).angle_rms <= 0.03


def test_a_fit_that_runs_out_says_which_limit_and_how_to_raise_it():
    text, _ = synthetic_recording(RIG, 10.0, x0=[0.0, 0.0, 1.0, 0.0], rng=np.random.default_rng(3))
    rec = read_text_recording(text, "swing.csv")
    start = apply_values(RIG, PENDULUM_FREE, [0.30, 1.0e-3, 1.0e-4, 0.05])
    res = F.fit([rec], free=PENDULUM_FREE, base=start, progress=False, max_nfev=2, stages=(None,))
    assert not res.success
    assert "limit of 2 least-squares evaluations per stage" in res.message
    assert "--max-nfev 4" in res.message
    summary = res.summary()
    assert f"{res.n_evaluations} rig simulations" in summary
    assert "saytape" not in summary and "say; sensors.accel_delay" in res.fixed
    assert not math.isnan(res.cost)


def test_fit_of_a_folder_glob_leaves_its_manifest_out_and_says_so(tmp_path, capsys):
    """`fit ../shared/data/rig/*.csv` picks up manifest.csv (issue 28): it is not tried as
    a recording (no 'skipped ... unknown format'), even with --strict, and one line says
    why; the recordings beside it are fitted as before."""
    from pathlib import Path

    from pendulum_twin.cli import main
    fix = Path(__file__).parent / "fixtures" / "rig"
    argv = ["fit", str(fix / "swing_90deg_b.csv"), str(fix / "manifest.csv"), "--free", "pendulum.dry",
            "--start", "params", "--preset", "rig", "--max-nfev", "1", "--write-failed", "--strict",
            "--no-progress", "--out", str(tmp_path / "f.toml")]
    assert main(argv) in (0, 1)
    err = capsys.readouterr().err
    assert f"{fix / 'manifest.csv'}: the manifest of the recordings beside it" in err
    assert "skipped" not in err and "unknown format" not in err
    assert (tmp_path / "f.toml").is_file()
