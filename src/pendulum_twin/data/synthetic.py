"""Synthetic recordings in the ESP32 format, made by the twin (for tests and examples).

:func:`synthetic_recording` simulates the twin (compiled core) under key presses and
samples it as the firmware does: a sample every 25 ms, none while a pulse drives (the
firmware blocks), the first sample after a pulse ``PULSE_END_LAG`` after it ends; the
accelerometer through the measurement model (noise, 12-bit quantisation, clipping), the
encoder quantised.  Quirks can be added: single-sample spikes, an I2C garbage row, a
truncated last line.
"""

from __future__ import annotations

import numpy as np

from ..physics import sensors
from ..physics.params import Params
from ..sim.rollout import simulate
from ..sim.schedule import from_pulses
from .recording import PULSE_END_LAG, SAMPLE_PERIOD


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
