"""Two design choices of the pulse controller (control/pulse_mpc.py, control/estimator.py),
each measured against its alternative in one run.

1. ``balance_min_ms``: on the twin's idealised firmware (any length, no latency,
   ``control.base.run``) from rest on the nominal ``rig``, the fraction of 3-10 s spent
   within 0.3 rad of upright with the balance allowed pulses of 10-200 ms against 40-200 ms.
2. The tracker's weights (control/estimator.py ``drive_error``, ``brake_error``): on RIGS
   virtual rigs drawn as ``rig/robustness.py`` draws them (+/-5 %, 1 % glitches and
   garbled lines, 0-60 ms latency, a pivot disturbance of twice its dry friction), 8 s of
   the controller each, letters and millis firmware: how far the accelerometer's reading
   is from the twin's measurement model at the rig's true state (rms, by the sample's
   place after a pulse, and as a share of the tilt the cart's acceleration gives it), and
   the tracker's rms error against the true state, near upright (< 0.1 rad), in the catch
   (0.1-0.5 rad) and in the swing, with the defaults and with all readings at the
   sensor's noise (``drive_error = brake_error = 0``) or the brake's as the drive's
   (``brake_error = drive_error``), every setting on the same readings (the runs'
   streams replayed).

    python benchmarks/pulse_controller_choices.py [--rigs 8]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from pendulum_twin.control.base import Actuation, run
from pendulum_twin.control.estimator import PulseTracker
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.commands import pulse_value
from pendulum_twin.device.rig import RigModel
from pendulum_twin.estimate.kalman import _reading, likeliest_cart_mode
from pendulum_twin.physics import sensors
from pendulum_twin.physics.conventions import wrap_scalar
from pendulum_twin.physics.layout import S_TH, S_THD
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process
from pendulum_twin.rig.robustness import true_rig


def up_fraction(twin, lengths, balance_min_ms):
    c = PulseSwingUp(twin, Actuation("twin", lengths), balance_min_ms=balance_min_ms)
    tr = run(c, twin, duration=10.0)
    dev = np.abs(np.remainder(tr.states[:, 2], 2 * np.pi) - np.pi)
    return float(np.mean(dev[tr.t > 3.0] < 0.3))


def streams(twin, firmware, rigs):
    """The tracker's calls in 8 s of the controller on each rig: [(name, args, true state)]."""
    out = []
    for seed in range(rigs):
        rng = np.random.default_rng(seed)
        rig = true_rig(twin, 0.05, rng)
        latency = rng.uniform(0.0, 0.06)
        c = PulseSwingUp(twin, Actuation(firmware, latency=0.03))
        model = RigModel(rig, firmware=firmware, glitch_rate=0.01, noise_rate=0.01, seed=seed,
                         disturbance=2 * twin.pendulum.dry)
        calls, tr = [], c.tracker
        for name in ("observe", "asked", "cancel"):
            def call(*args, _f=getattr(tr, name), _name=name):
                calls.append((_name, args, model.s[:4].copy()))
                return _f(*args)
            setattr(tr, name, call)
        run_in_process(c, model, twin, 8.0, latency=latency)
        out.append(calls)
    return out


def replay(twin, firmware, runs, **settings):
    """Each run's calls into a fresh tracker: (its errors against the true state (n, 4),
    the true angle from upright (n,), the reading's misfit at the true state (n,), the
    tilt there (n,), the sample's place after a pulse's end (n,) [ms])."""
    sa, p, delay = sensors.sensor_array(twin), twin.to_array(), twin.sensors.accel_delay
    rows = []
    for calls in runs:
        tr = PulseTracker(twin, Actuation(firmware, latency=0.03), **settings)
        for name, args, truth in calls:
            if name != "observe":
                getattr(tr, name)(*args)
                continue
            ran = tr.observe(*args)
            err = tr.x - truth
            err[S_TH] = wrap_scalar(err[S_TH])
            z, since = tr.angle(args[0]), args[0].t - tr._pulse_end
            u = pulse_value(ran) if ran and abs(since) < 1e-6 else 0.0
            sx, sth = likeliest_cart_mode(truth, z, u, p, sa, delay, tr.ekf.hold) if np.isfinite(z) else (0, 0)
            h, _ = _reading(truth, u, p, sa, delay, sx, sth)
            level, _ = _reading(truth, 0.0, p, sa, delay, 0, sth)  # the cart held: no acceleration
            rows.append((*err, abs(wrap_scalar(truth[S_TH] - np.pi)), wrap_scalar(z - h), wrap_scalar(h - level),
                         round(1000 * since) if np.isfinite(since) else -1))
    r = np.array(rows)
    return r[:, :4], r[:, 4], r[:, 5], r[:, 6], r[:, 7]


def rms(a):
    return float(np.sqrt(np.nanmean(np.square(a)))) if len(a) else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=8)
    args = ap.parse_args()
    twin = preset("rig")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    ladder = (10, 15, 20, 25, 30, 40, 50, 60, 80, 100, 130, 160, 200)
    for label, minimum in (("10-200 ms", 0), ("40-200 ms", 40)):
        print(f"balance with pulses of {label}: upright {100 * up_fraction(twin, ladder, minimum):.0f} % of 3-10 s")
    for firmware in ("letters", "millis"):
        runs = streams(twin, firmware, args.rigs)
        _, _, miss, tilt, since = replay(twin, firmware, runs)
        print(f"{firmware}: the reading less the twin's at the true state, rms [rad] (tilt rms [rad]):")
        for label, sel in (("the sample that ends a pulse (driving)", since == 0),
                           ("25 ms after (braking)", since == 25), ("50 ms after", since == 50),
                           ("later", since > 50)):
            print(f"  {label}: {rms(miss[sel]):.4f} ({rms(tilt[sel]):.3f}), n {int(np.sum(np.isfinite(miss[sel])))}")
        tr = PulseTracker(twin)
        for label, settings in (("defaults", {}), ("all at the sensor's noise", dict(drive_error=0.0, brake_error=0.0)),
                                ("brake_error = drive_error", dict(brake_error=tr.drive_error))):
            err, dev, *_ = replay(twin, firmware, runs, **settings)
            parts = [f"{name} {rms(err[sel, S_TH]):.4f} rad {rms(err[sel, S_THD]):.3f} rad/s" for name, sel in
                     (("upright", dev < 0.1), ("catch", (dev >= 0.1) & (dev < 0.5)), ("swing", dev >= 0.5))]
            print(f"  tracker, {label}: {'; '.join(parts)}")

if __name__ == "__main__":
    main()
