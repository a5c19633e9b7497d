"""Synthetic recordings in the ESP32 format, made by the twin (for tests and examples).

:func:`synthetic_recording` simulates the twin (compiled core) under key presses and
samples it as the firmware does: a sample every 25 ms, none while a pulse drives (the
firmware blocks), the first sample after a pulse ``PULSE_END_LAG`` after it ends; the
accelerometer through the measurement model (noise, 12-bit quantisation, clipping), the
encoder quantised.  Quirks can be added: single-sample spikes, an I2C garbage row, a
truncated last line.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics import sensors
from ..physics.params import Params
from ..sim.rollout import simulate
from ..sim.schedule import from_pulses
from .formats import SAMPLE_PERIOD
from .pulses import PULSE_END_LAG


def sample_times(duration: float, pulses, t_first: float = 0.3465) -> tuple[np.ndarray, list]:
    """Firmware sample times [s] and the actual (start, signed ms) of every pulse.

    A press is served right after the sample that precedes it (the firmware checks the
    serial port once per loop); the pulse then blocks the loop.
    """
    times, served = [], []
    t = t_first
    queue = sorted(pulses)
    while t < t_first + duration:
        times.append(t)
        nxt = t + SAMPLE_PERIOD
        if queue and queue[0][0] < nxt:
            press, ms = queue.pop(0)
            start = max(press, t + 1e-4)
            served.append((start, ms))
            nxt = start + abs(ms) / 1000.0 + PULSE_END_LAG
        t = nxt
    return np.array(times), served


def synthetic_recording(params: Params, duration: float, pulses=(), x0=None, rng=None,
                        noise: float | None = None, spikes: int = 0, garbage_row: bool = False,
                        truncate_last: bool = False, dt: float = 1e-3):
    """(csv text, truth dict) of a synthetic ESP32 recording.

    pulses : [(press time [s] from the recording's first sample, signed ms), ...].
    x0 : initial state (x, x_dot, theta, theta_dot); default rest.
    noise : accelerometer noise [counts] (default params.sensors.accel_noise).
    truth : t (sample times from 0), states at the samples, the served pulses.
    """
    rng = rng or np.random.default_rng(0)
    ts, served = sample_times(duration, [(p + 0.3465, ms) for p, ms in pulses])
    ts0 = ts - ts[0]
    served0 = [(s - ts[0], ms) for s, ms in served]
    sched = from_pulses(served0)
    tr = simulate(params, x0, sched, duration=float(ts0[-1]) + 2 * dt, dt=dt)
    idx = np.minimum(np.round(ts0 / dt).astype(int), len(tr.t) - 1)
    states = tr.states[idx]
    sp = params.sensors
    # the reading is sensors.accel_delay old at its time stamp
    ida = sensors.delayed_rows(ts0, sp.accel_delay, dt, len(tr.t) - 1)
    sigma = sp.accel_noise if noise is None else noise
    ax, az = sensors.accelerometer_from_states(tr.states[ida], tr.commands[ida],
                                               params.replace({"sensors.accel_noise": sigma}), rng, quantize=True)
    ax, az = ax.astype(int), az.astype(int)
    ay = np.round(rng.normal(90, sigma, len(ax))).astype(int)
    enc = (-np.round(states[:, 0] / sp.encoder_metres_per_count)).astype(int)
    spike_rows = []
    if spikes:
        spike_rows = rng.choice(np.arange(5, len(ts) - 5), size=spikes, replace=False)
        for k in spike_rows:
            ax[k] = np.clip(ax[k] + rng.choice([-1, 1]) * 600, -2048, 2047)
    micros = np.round(ts * 1e6).astype(np.int64)
    lines = ["xAccl,yAccl,zAccl,newPosition,time"]
    for k in range(len(ts)):
        lines.append(f"{ax[k]},{ay[k]},{az[k]},{enc[k]},{micros[k]}")
    if garbage_row:
        k = len(lines) // 2
        parts = lines[k].split(",")
        parts[0] = "67110626"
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
        shake) or ``("swing", seconds)`` (released: the twin runs free from the hand's
        last angle, at rest).  ``"rest"`` and ``"swing"`` differ only in what the truth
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
        ts = np.arange(math.ceil((t0 + phase) / SAMPLE_PERIOD), math.floor((t0 + seconds + phase) / SAMPLE_PERIOD)) \
            * SAMPLE_PERIOD - phase
        ts = ts[(ts >= t0) & (ts < t0 + seconds)]
        if kind in ("lift", "hold"):
            a = state[2]
            b = float(step[2]) if kind == "lift" else a
            s = (ts - t0) / seconds
            th = a + (b - a) * 0.5 * (1 - np.cos(np.pi * s))
            thd = (b - a) * 0.5 * np.pi / seconds * np.sin(np.pi * s)
            thdd = (b - a) * 0.5 * (np.pi / seconds) ** 2 * np.cos(np.pi * s)
            if kind == "hold":
                th = th + rng.normal(0.0, tremor, len(ts))
            ax, az = sensors.accelerometer_counts(th, thd, thdd, np.zeros_like(th), noisy, rng)
            state = np.array([state[0], 0.0, b, 0.0, 0.0])
        else:
            if kind == "swing":
                releases.append((t0, float(state[2])))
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
    micros = np.round((ts + 0.3465) * 1e6).astype(np.int64)
    ay = np.round(rng.normal(90, sigma, len(ts))).astype(int)
    lines = ["xAccl,yAccl,zAccl,newPosition,time"]
    lines += [f"{ax[k]},{ay[k]},{az[k]},0,{micros[k]}" for k in range(len(ts))]
    truth = {"t": ts - ts[0], "theta": th, "steps": [(k, a - ts[0], b - ts[0]) for k, a, b in steps],
             "releases": [(t - ts[0], a) for t, a in releases]}
    return "\n".join(lines) + "\n", truth


def course_recording(params: Params, duration: float, x0=None, rng=None, poll: float = 0.0085,
                     latency: float = 0.09, dt: float = 1e-3, pulses=()):
    """(csv text, truth) of the course software's log: ``time,theta,x_pivot[,action]``.

    The board samples every 25 ms (none while a pulse drives); the PC polls every ``poll``
    s (with jitter) and logs the latest sample it has, ``latency`` s after the board took
    it: PC time [ms] from the log's start, the raw x counts, the negated encoder count.
    pulses : [(press time [s], signed ms)] of Lab pulses (ACTION_PULSES); the PC logs the
        action index on the row it sends the key with (an ``action`` column), as Lab 2 asks.
    truth: "t" board sample times [s], "theta" the true angle there, "pulses" served.
    """
    from ..sim.schedule import ACTION_PULSES

    rng = rng or np.random.default_rng(0)
    ts, served = sample_times(duration, list(pulses), t_first=0.0)
    tr = simulate(params, x0, from_pulses(served), duration=duration + 2 * dt, dt=dt)
    idx = np.minimum(np.round(ts / dt).astype(int), len(tr.t) - 1)
    ax, _ = sensors.accelerometer_from_states(tr.states[idx], tr.commands[idx], params, rng, quantize=True)
    enc = (-np.round(tr.x[idx] / params.sensors.encoder_metres_per_count)).astype(int)
    with_action = bool(pulses)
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
    return "\n".join(lines) + "\n", {"t": ts, "theta": tr.theta[idx], "pulses": served}
