"""Seeded runs through the three closed loops, for the "one loop" refactoring check (issue 22).

``python tests/golden/loops.py`` wrote ``tests/golden/loops.npz`` on the code before the
loops became one (commit 23ca4c3: ``control.base.run``, ``control.autopilot.Autopilot``
and ``rig.closed_loop.run_in_process`` each with its own sample -> decide -> act);
``tests/test_one_loop.py`` runs the same function on the code after and compares bit for
bit.  Only public entry points are used.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def loop_runs() -> dict[str, np.ndarray]:
    from pendulum_twin.control.autopilot import Autopilot
    from pendulum_twin.control.base import Actuation, StateFeedback, run
    from pendulum_twin.control.lqr import LQRBalance
    from pendulum_twin.control.pulse_mpc import PulseSwingUp
    from pendulum_twin.control.pump import EnergyPump
    from pendulum_twin.device.rig import RigModel
    from pendulum_twin.physics.param_files import preset
    from pendulum_twin.rig.closed_loop import run_in_process
    from pendulum_twin.sim.live import LiveTwin

    out: dict[str, np.ndarray] = {}
    rig = preset("rig")
    # control.base.run: pulses from noisy counts; a state feedback on voltages
    tr = run(EnergyPump(rig, math.radians(60)), rig, [0, 0, 0.3, 0, 0], duration=3.0, noise_seed=1)
    out["run_pump_states"], out["run_pump_commands"] = tr.states, tr.commands
    tr = run(StateFeedback(LQRBalance(rig)), rig, [0.02, 0, math.pi - 0.1, 0, 0], duration=1.0, sample_period=0.005)
    out["run_lqr_states"] = tr.states
    tr = run(PulseSwingUp(rig, Actuation("twin")), rig, duration=2.0, idle="coast")
    out["run_swingup_states"], out["run_swingup_commands"] = tr.states, tr.commands
    # rig.closed_loop.run_in_process: both firmwares, latency, faults
    for firmware, latency in (("letters", 0.02), ("millis", 0.0)):
        c = PulseSwingUp(rig, Actuation(firmware, latency=latency))
        r = run_in_process(c, RigModel(rig, firmware=firmware, glitch_rate=0.01, noise_rate=0.01, seed=3),
                           rig, 3.0, latency=latency)
        out[f"in_process_{firmware}_t"], out[f"in_process_{firmware}_states"] = r.t, r.states
        out[f"in_process_{firmware}_pulses"] = np.array(r.stats.pulses, dtype=float).reshape(-1, 2)
        out[f"in_process_{firmware}_estimate"] = np.array([r.stats.x, r.stats.theta])
    # control.autopilot.Autopilot on the real-time twin, advanced in uneven frames
    twin = LiveTwin(rig, dt=1e-3)
    pilot = Autopilot(twin, PulseSwingUp(rig, Actuation("letters")))
    states = [np.concatenate([b.states[1:] for b in pilot.advance(n)]) for n in [17, 16, 17] * 40]
    out["autopilot_states"] = np.concatenate(states)
    out["autopilot_pulses"] = np.array(pilot.pulses, dtype=float).reshape(-1, 2)
    return out


if __name__ == "__main__":
    np.savez_compressed(HERE / "loops.npz", **loop_runs())
