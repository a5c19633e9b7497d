"""A rig advanced frame by frame (the interactive twin) and a crash-safe CSV recorder.

:class:`LiveTwin` is the stateful shell the viewer drives: key presses arrive one at a
time, each frame advances the rig through a block of physics steps with ONE call of the
compiled core (:func:`pendulum_twin.integrate.batch.rollout_one`), never a Python loop
over steps.  The motor commands of a block come from the same :class:`Schedule` (and so
the same midpoint sampling and the same queueing of presses) that
:func:`pendulum_twin.sim.rollout.simulate` uses, so the same presses at the same times
give the same trajectory to the last bit, however the run is cut into frames.

:class:`CsvRecorder` writes those blocks in the schema of ``simulate --out``
(:data:`pendulum_twin.sim.trajectory.CSV_COLUMNS`) plus an ``action`` column, flushing each
block of rows as soon as it exists (line-buffered file, ``os.fsync`` about once a
second), so a killed process leaves a file that lacks at most its last, partial row.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checks import positive
from ..device.commands import ACTION_PULSES, KEY_PULSES, idle_command
from ..device.plant import Plant
from ..errors import RecordingError, ScheduleError
from ..outputs import metadata_text
from ..physics import dynamics
from ..physics.layout import N_STATE, STATE_NAMES
from ..physics.params import Params
from .rollout import _method_code, as_state
from .schedule import Schedule, from_pulses
from .trajectory import CSV_COLUMNS, UNITS, Trajectory, run_metadata

#: Columns of a recording: the ``simulate --out`` schema plus the Lab action index.
RECORD_COLUMNS: tuple[str, ...] = CSV_COLUMNS + ("action",)
#: Lab action index of each signed pulse length [ms].
ACTION_OF_PULSE: dict[int, int] = {ms: a for a, ms in enumerate(ACTION_PULSES)}


def action_of_key(key: str) -> int:
    """The Lab action index (1-8) that sends the same pulse as one of the rig's keys."""
    try:
        return ACTION_OF_PULSE[KEY_PULSES[key]]
    except KeyError:
        raise ScheduleError(f"'{key}' is not one of the rig's keys {' '.join(KEY_PULSES)}") from None


@dataclass
class Block:
    """The result of one :meth:`LiveTwin.advance`.

    Attributes
    ----------
    t : (n + 1,) times [s] of the step boundaries, ``t[0]`` the time before the block
    states : (n + 1, N_STATE) states at those times (``states[0]`` as before the block)
    commands : (n,) the command [V] of each step (inf: full pulse, 0: brake, nan: coast)
    actions : (n,) Lab action index started at each step (-1: none)
    """

    t: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    actions: np.ndarray

    def __len__(self) -> int:
        return len(self.commands)


@dataclass
class Press:
    """One press: when it arrived [s], its signed pulse [ms], its Lab action index, and
    when its pulse starts [s] (later than ``time`` if it waited for a running pulse)."""

    time: float
    ms: int
    action: int
    start: float


class LiveTwin:
    """One rig in (real or virtual) time: presses queue like the firmware, blocks of steps
    run in the compiled core.

    Parameters
    ----------
    params : the parameter set.
    x0 : initial state (N_STATE,) or (4,); restart goes back to it.
    dt : physics step [s].
    method : ``"rk4"`` or ``"euler"``.
    idle : driver state between pulses, ``"brake"`` (the firmware) or ``"coast"``.
    """

    def __init__(self, params: Params, x0=None, dt: float = 1e-3, method: str = "rk4",
                 idle: str = "brake") -> None:
        positive("dt", dt, unit="s", argument="dt")  # the physics step
        if method == "reference":
            raise ScheduleError("method 'reference' (scipy's adaptive solver) is for validation; "
                                "the live twin runs 'rk4' or 'euler'")
        _method_code(method)  # validates, naming the methods
        self.params = params
        self.x0 = as_state(x0)
        self.dt = float(dt)
        self.method = method
        idle_command(idle)  # validates
        self.idle = idle
        self.reset()

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state at t = 0; forget all presses."""
        self.step_index = 0
        self.plant = Plant(self.params, self.x0, self.dt, self.method, name="the live twin")
        self.p = self.plant.p
        self.presses: list[Press] = []
        self.schedule = Schedule(idle=self.idle)

    @property
    def state(self) -> np.ndarray:
        """The state now (N_STATE,), held by the plant."""
        return self.plant.state

    @property
    def t(self) -> float:
        """Simulated time [s] (an exact multiple of dt: no drift from summing steps)."""
        return self.step_index * self.dt

    @property
    def last_press(self) -> Press | None:
        return self.presses[-1] if self.presses else None

    def command_now(self) -> float:
        """The motor command [V] in effect at the current time."""
        return float(self.schedule.commands(1, self.dt, t0=self.t)[0])

    def pulse_state(self) -> tuple[Press | None, float, int]:
        """(the press whose pulse is driving now or None, its remaining time [s], pulses queued)."""
        t = self.t
        active, remaining, queued = None, 0.0, 0
        # pulse starts never decrease (presses queue), so scan back from the newest only
        # as far as the pulse driving now: a long session does not slow the frames down
        for pr in reversed(self.presses):
            if pr.ms == 0:
                continue
            end = pr.start + abs(pr.ms) / 1000.0
            if pr.start > t:
                queued += 1
            else:
                if t < end:
                    active, remaining = pr, end - t
                break
        return active, remaining, queued

    def signals(self) -> dict[str, float]:
        """Display values now: the state plus voltage [V] (nan: coasting) and current [A]."""
        out = np.empty((1, 6))
        u = np.array([self.command_now()])
        dynamics.outputs(self.state.reshape(1, N_STATE), u, self.p, out)
        sig = dict(zip(STATE_NAMES, map(float, self.state)))
        sig.update(voltage=float(out[0, 0]), current=float(out[0, 1]), command=float(u[0]),
                   energy=float(out[0, 4]))
        return sig

    def warm_up(self) -> None:
        """Run the compiled functions once on scratch data (loads or compiles them), so the
        first real frame does not stall; the twin's state is untouched."""
        self.plant.warm_up()
        self.signals()

    # -- input ---------------------------------------------------------------------------
    def press(self, ms: int, t: float | None = None) -> Press:
        """A press of a signed pulse of ``ms`` [ms] (0: the Lab's "no action") at time ``t``
        [s] (default now; a time in the past counts as now).  A press that arrives while a
        pulse still drives waits for it to end, as the blocking firmware does."""
        ms = int(ms)
        if ms not in ACTION_OF_PULSE:
            raise ScheduleError(f"a pulse of {ms} ms is not one the rig sends; pulses are "
                                f"{sorted(ACTION_OF_PULSE)} ms")
        t = self.t if t is None else max(float(t), self.t)
        busy_until = max((pr.start + abs(pr.ms) / 1000.0 for pr in self.presses if pr.ms), default=-math.inf)
        start = t if ms == 0 else max(t, busy_until)
        press = Press(t, ms, ACTION_OF_PULSE[ms], start)
        self.presses.append(press)
        # the one place that turns presses into commands, shared with simulate()
        self.schedule = from_pulses([(pr.time, pr.ms) for pr in self.presses], self.idle)
        return press

    def press_key(self, key: str, t: float | None = None) -> Press:
        """A press of one of the rig's keys (a s d f ; l k j)."""
        if key not in KEY_PULSES:
            raise ScheduleError(f"'{key}' is not one of the rig's keys {' '.join(KEY_PULSES)}")
        return self.press(KEY_PULSES[key], t)

    def press_action(self, action: int, t: float | None = None) -> Press:
        """A Lab action index 0-8 (0: no action, 1-4 left 50-200 ms, 5-8 right 50-200 ms)."""
        if not 0 <= int(action) < len(ACTION_PULSES):
            raise ScheduleError(f"action {action}: expected an index 0-8")
        return self.press(ACTION_PULSES[int(action)], t)

    # -- time ----------------------------------------------------------------------------
    def advance(self, n_steps: int) -> Block:
        """Advance ``n_steps`` physics steps in one compiled call; returns the block."""
        n = int(n_steps)
        if n < 0:
            raise ValueError(f"n_steps = {n_steps}: must be >= 0")
        k0 = self.step_index
        t0 = k0 * self.dt
        u = self.schedule.commands(n, self.dt, t0=t0)
        out = np.empty((n + 1, N_STATE))
        t = (k0 + np.arange(n + 1)) * self.dt
        self.plant.advance(u, out)  # raises SimulationError naming the time and the state
        actions = np.full(n, -1, dtype=np.int64)
        for pr in reversed(self.presses):  # the newest first; stop before this block
            # step j's command is sampled at its midpoint: the step a pulse starts in
            j = math.floor(pr.start / self.dt + 0.5) - k0
            if j < 0:
                if pr.ms == 0:  # a "no action" starts at once, maybe before a queued pulse
                    continue
                break
            if j < n:
                actions[j] = pr.action
        self.step_index = k0 + n
        return Block(t, out, u, actions)


def numbered_path(path: str | Path, n: int) -> Path:
    """``run.csv`` for n = 1, ``run-2.csv``, ``run-3.csv`` ... after it."""
    path = Path(path)
    return path if n <= 1 else path.with_name(f"{path.stem}-{n}{path.suffix or '.csv'}")


class CsvRecorder:
    """Writes a live run in the ``simulate --out`` schema plus ``action``, crash-safe.

    Every block of rows is written with one ``write`` on a line-buffered file (so it
    reaches the operating system at once: a killed process loses nothing written) and
    ``os.fsync`` runs at most every ``fsync_interval`` seconds of wall time (so a power
    cut loses at most that much).  A kill in the middle of a write leaves one partial
    last line, which :func:`pendulum_twin.sim.trajectory.read_csv` skips.

    Row k holds the state at ``t_k`` and the command applied from it (as ``simulate``);
    :meth:`close` writes the final state with the last command repeated.
    """

    def __init__(self, path: str | Path, params: Params, fsync_interval: float = 1.0) -> None:
        self.path = Path(path)
        self.params = params
        self.fsync_interval = fsync_interval
        try:
            self._fh = open(self.path, "w", buffering=1, newline="")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write the recording ({exc.strerror})") from None
        # the '#' metadata of every twin CSV (no dt: the recorder is not told the step)
        meta = run_metadata(params, {c: UNITS[c] for c in RECORD_COLUMNS},
                            inputs="play: the rig's keys as pressed (column action)")
        self._fh.write(metadata_text(meta) + ",".join(RECORD_COLUMNS) + "\n")
        self._sync()
        self.rows = 0
        self._last: tuple[float, np.ndarray, float] | None = None

    def _sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._synced = time.monotonic()

    def write_block(self, block: Block) -> None:
        """Rows 0 .. n-1 of a block (the last state waits for the next block's command)."""
        n = len(block)
        if n == 0:
            return
        tr = Trajectory(block.t[:n], block.states[:n], block.commands, self.params, block.actions)
        self._fh.write("".join(tr.csv_lines()))
        self.rows += n
        self._last = (float(block.t[n]), block.states[n].copy(), float(block.commands[-1]))
        if time.monotonic() - self._synced >= self.fsync_interval:
            self._sync()

    def close(self) -> None:
        """Write the final state row and close the file (idempotent)."""
        if self._fh.closed:
            return
        if self._last is not None:
            t, s, u = self._last
            tr = Trajectory(np.array([t]), s.reshape(1, N_STATE), np.array([u]), self.params,
                            np.array([-1]))
            self._fh.write("".join(tr.csv_lines()))
            self.rows += 1
        self._sync()
        self._fh.close()
