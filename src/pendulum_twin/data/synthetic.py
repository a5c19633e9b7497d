"""Synthetic recordings in the ESP32 format, made by the twin (for tests and examples).

:func:`synthetic_recording` and :func:`course_recording` are the virtual rig run offline
(:func:`board_run`: the device's rig model under its firmware loop, the very code
``virtual-rig`` serves), so there is one rule for when a press is driven and when a
sample is taken: a sample every 25 ms, none while a pulse drives, the first at its end;
the accelerometer through the measurement model (its delay, noise, 12-bit quantisation,
clipping), the encoder quantised.  Quirks can be added: single-sample spikes, an I2C
garbage row, a truncated last line.  :func:`handled_recording` (a hand moving the rod)
has no pulses and samples the twin on the same 25 ms clock.
"""

from __future__ import annotations

import math

import numpy as np

from ..device.clock import BOOT_MICROS, SAMPLE_PERIOD
from ..device.firmware import make_firmware, run_offline
from ..device.rig import RigModel
from ..device.wire import I2C_GLITCH, STREAM_COLUMNS, format_pulse, parse_line
from ..errors import ParameterError
from ..physics import sensors
from ..physics.layout import N_STATE, S_TH, S_X
from ..physics.sensors import COUNT_MAX, COUNT_MIN
from ..physics.params import Params
from ..sim.rollout import as_state, simulate


def board_run(params: Params, duration: float, pulses=(), x0=None, rng=None, noise: float | None = None,
              dt: float = 1e-3, firmware: str = "letters", accel_y_offset: float = 90.0,
              disturbance: float = 0.0):
    """The virtual rig run offline: the board's samples and the true state at each.

    The rig (:class:`~pendulum_twin.device.rig.RigModel`: physics, the sensors with the
    accelerometer's delay, noise and quantisation) under its firmware loop
    (:func:`pendulum_twin.device.firmware.run_offline`), the keys of ``pulses`` written at
    their press times: the very code the virtual rig serves on a port, so a synthetic
    recording is what ``virtual-rig`` streams for the same presses and seed.

    pulses : [(press time [s] from the first sample, signed ms)];
    x0 : initial state (x, x_dot, theta, theta_dot[, current]); default rest;
    rng : the generator of the sensor noise (default seeded 0); noise : accelerometer
        noise [counts] (default ``params.sensors.accel_noise``); disturbance : rms [N m]
        of the rig's random pivot torque (``RigModel(disturbance=...)``; default 0: none).
    Returns (samples, t [s] of each sample from the first, states (n, N_STATE) at the
    samples, served [(start [s] from the first sample, signed ms)]).
    """
    steps_per_ms = int(round(1e-3 / dt))
    if steps_per_ms < 1 or abs(steps_per_ms * dt - 1e-3) > 1e-12:
        raise ParameterError(f"dt = {dt!r} s: expected 1 ms divided by a whole number", argument="dt")
    sigma = params.sensors.accel_noise if noise is None else noise
    model = RigModel(params.replace({"sensors.accel_noise": sigma}), firmware=firmware,
                     seed=rng or np.random.default_rng(0), state=as_state(x0), steps_per_ms=steps_per_ms,
                     accel_y_offset=accel_y_offset, disturbance=disturbance)
    writes = [(1000.0 * t, format_pulse(ms, firmware)) for t, ms in pulses if ms]
    lines = [ln for ln in run_offline(make_firmware(model), 1000.0 * duration, writes) if ln[2] != "event"]
    samples = [parse_line(line, firmware) for _, line, _, _ in lines]
    ticks = np.array([tick for tick, _, _, _ in lines], dtype=float)
    states = np.array([s for _, _, _, s in lines])
    t0 = ticks[0]
    served = [(float(start - t0) / 1000.0, ms) for start, ms in model.pulses]
    return samples, (ticks - t0) / 1000.0, states, served


def synthetic_recording(params: Params, duration: float, pulses=(), x0=None, rng=None,
                        noise: float | None = None, spikes: int = 0, garbage_row: bool = False,
                        truncate_last: bool = False, dt: float = 1e-3):
    """(csv text, truth dict) of a synthetic ESP32 recording (the ``letters`` firmware):
    :func:`board_run`'s samples in the recorder's columns, with quirks added.

    pulses : [(press time [s] from the recording's first sample, signed ms), ...].
    x0 : initial state (x, x_dot, theta, theta_dot); default rest.
    noise : accelerometer noise [counts] (default params.sensors.accel_noise).
    spikes : single-sample spikes of 600 counts in xAccl; garbage_row : an I2C failure's
        value in one row; truncate_last : a last line cut in half.
    truth : t (sample times from 0), states at the samples, the served pulses, spike_rows.
    """
    rng = rng or np.random.default_rng(0)
    samples, ts0, states, served0 = board_run(params, duration, pulses, x0, rng, noise, dt)
    ax = np.array([smp.ax for smp in samples])
    spike_rows = []
    if spikes:
        spike_rows = rng.choice(np.arange(5, len(ax) - 5), size=spikes, replace=False)
        for k in spike_rows:
            ax[k] = np.clip(ax[k] + rng.choice([-1, 1]) * 600, COUNT_MIN, COUNT_MAX)
    lines = [",".join(STREAM_COLUMNS)]
    for k, smp in enumerate(samples):
        lines.append(",".join(map(str, (ax[k], smp.ay, smp.az, smp.encoder, smp.micros))))
    if garbage_row:
        k = len(lines) // 2
        parts = lines[k].split(",")
        parts[0] = str(I2C_GLITCH)
        lines[k] = ",".join(parts)
    if truncate_last:
        lines.append(lines[-1][: len(lines[-1]) // 2])
    truth = {"t": ts0, "states": states, "pulses": served0, "spike_rows": sorted(int(k) for k in spike_rows)}
    return "\n".join(lines) + "\n", truth


def handled_recording(params: Params, plan, rng=None, noise: float | None = None, dt: float = 1e-3,
                      tremor: float = 0.002):
    """(csv text, truth) of a free-swing file as teams record them: the rod lifted slowly
    by hand, held, released, left to swing down and rest, any number of times.

    plan : steps in order, each ``("rest", seconds)`` (the twin runs free: a swing decays,
        a rod at rest stays), ``("lift", seconds, angle)`` (the hand moves the rod from
        where it is to ``angle`` [rad] along a smooth cosine ramp, the cart still),
        ``("hold", seconds)`` (the hand holds it there, with a ``tremor`` [rad] of hand
        shake; ``("hold", seconds, angle)`` holds it at ``angle`` from the step's start: a
        file that starts with the rod held) or ``("swing", seconds)`` (released: the twin
        runs free from the hand's last angle, at rest).  ``"rest"`` and ``"swing"`` differ only in what the truth
        calls them.
    truth : "t" sample times from 0 [s], "theta" (n,) the true angle at the samples,
        "steps" [(kind, t0, t1)], "releases" [(t [s], angle [rad])].
    """
    rng = rng or np.random.default_rng(0)
    sp = params.sensors
    sigma = sp.accel_noise if noise is None else noise
    noisy = params.replace({"sensors.accel_noise": sigma})
    ts_all, th_all, ax_all, az_all, steps, releases = [], [], [], [], [], []
    state = np.zeros(5)
    t0 = 0.0
    phase = rng.uniform(0.0, SAMPLE_PERIOD)
    for step in plan:
        kind, seconds = step[0], float(step[1])
        # the samples of one 25 ms clock that fall in [t0, t0 + seconds): none lost at a step's edge
        ts = np.arange(math.floor((t0 + phase) / SAMPLE_PERIOD), math.ceil((t0 + seconds + phase) / SAMPLE_PERIOD) + 1) \
            * SAMPLE_PERIOD - phase
        ts = ts[(ts >= t0) & (ts < t0 + seconds)]
        if kind in ("lift", "hold"):
            a = float(step[2]) if kind == "hold" and len(step) > 2 else state[S_TH]
            b = float(step[2]) if len(step) > 2 else a
            s = (ts - t0) / seconds
            th = a + (b - a) * 0.5 * (1 - np.cos(np.pi * s))
            thd = (b - a) * 0.5 * np.pi / seconds * np.sin(np.pi * s)
            thdd = (b - a) * 0.5 * (np.pi / seconds) ** 2 * np.cos(np.pi * s)
            if kind == "hold":
                th = th + rng.normal(0.0, tremor, len(ts))
            ax, az = sensors.accelerometer_counts(th, thd, thdd, np.zeros_like(th), noisy, rng)
            held = np.zeros(N_STATE)  # set down at rest at b, the cart where it was
            held[S_X], held[S_TH] = state[S_X], b
            state = held
        else:
            if kind == "swing":
                releases.append((t0, float(state[S_TH])))
            tr = simulate(params, state, None, duration=seconds + 2 * dt, dt=dt)
            idx = np.minimum(np.round((ts - t0) / dt).astype(int), len(tr.t) - 1)
            th = tr.theta[idx]
            ax, az = sensors.accelerometer_from_states(tr.states[idx], tr.commands[idx], noisy, rng, quantize=True)
            state = tr.states[int(round(seconds / dt))].copy()
        steps.append((kind, t0, t0 + seconds))
        ts_all.append(ts)
        th_all.append(th)
        ax_all.append(np.clip(np.round(ax), -2048, 2047))
        az_all.append(np.clip(np.round(az), -2048, 2047))
        t0 += seconds
    ts, th = np.concatenate(ts_all), np.concatenate(th_all)
    ax, az = np.concatenate(ax_all).astype(int), np.concatenate(az_all).astype(int)
    micros = np.round(ts * 1e6 + BOOT_MICROS).astype(np.int64)
    ay = np.round(rng.normal(90, sigma, len(ts))).astype(int)
    lines = ["xAccl,yAccl,zAccl,newPosition,time"]
    lines += [f"{ax[k]},{ay[k]},{az[k]},0,{micros[k]}" for k in range(len(ts))]
    truth = {"t": ts - ts[0], "theta": th, "steps": [(k, a - ts[0], b - ts[0]) for k, a, b in steps],
             "releases": [(t - ts[0], a) for t, a in releases]}
    return "\n".join(lines) + "\n", truth


def course_recording(params: Params, duration: float, x0=None, rng=None, poll: float = 0.0085,
                     latency: float = 0.09, dt: float = 1e-3, pulses=(), action: bool | None = None):
    """(csv text, truth) of the course software's log: ``time,theta,x_pivot[,action]``.

    The board samples every 25 ms (none while a pulse drives); the PC polls every ``poll``
    s (with jitter) and logs the latest sample it has, ``latency`` s after the board took
    it: PC time [ms] from the log's start, the raw x counts, the negated encoder count.
    pulses : [(press time [s], signed ms)] of Lab pulses (ACTION_PULSES); the PC logs the
        action index on the row it sends the key with (an ``action`` column), as Lab 2 asks;
    action : whether the log has that column (default: when there are pulses; False: a
        log of pulses without it, whose pulses only the cart's motion shows).
    truth: "t" board sample times [s], "theta" the true angle there, "pulses" served.
    """
    from ..device.commands import ACTION_PULSES

    rng = rng or np.random.default_rng(0)
    samples, ts, states, served = board_run(params, duration, list(pulses), x0, rng, dt=dt)
    ax = np.array([smp.ax for smp in samples])
    enc = np.array([smp.encoder for smp in samples])
    with_action = bool(pulses) if action is None else bool(action)
    lines = ["time,theta,x_pivot" + (",action" if with_action else "")]
    # the PC sends each key at its press time on its own clock: latency after the board's
    presses = sorted((s + latency, ACTION_PULSES.index(ms)) for s, ms in served)
    pc = 0.0
    while pc < duration:
        k = int(np.searchsorted(ts, pc - latency, side="right")) - 1
        action = ""
        if presses and presses[0][0] <= pc:
            action = str(presses.pop(0)[1])
        if k >= 0:
            row = f"{int(round(pc * 1000))},{int(ax[k])},{-int(enc[k])}"
            lines.append(row + (f",{action}" if with_action else ""))
        pc += poll * rng.uniform(0.8, 1.2)
    return "\n".join(lines) + "\n", {"t": ts, "theta": states[:, S_TH], "pulses": served}
