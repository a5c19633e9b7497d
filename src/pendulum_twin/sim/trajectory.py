"""Trajectory: the result of a run, with one CSV / npz schema for the whole project.

The CSV (:meth:`Trajectory.to_csv`) is ``#`` metadata lines, a header row of
:data:`CSV_COLUMNS` (plus ``action`` when the run has Lab actions), then one row per
sample.  Every number is written as a float (``0.0``, never ``0``), so that
``pandas.read_csv(path, comment="#")`` gives float64 columns whatever the run; the
driver's state is the ``drive`` column, one of :data:`DRIVE_STATES`, and ``voltage``
is the voltage the bridge puts across the motor (finite: 0 while braking or coasting).

In memory the motor command keeps the engine's convention
(:mod:`pendulum_twin.physics.motor`: ``+/-inf`` a full pulse, ``0`` braking, ``nan``
coasting), which :func:`read_csv` rebuilds from ``drive`` and ``voltage``.  Files of
earlier versions, with a ``command`` column holding those sentinels instead of
``drive``, still read (:data:`LEGACY_COLUMNS`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..device.commands import pulse_value
from ..errors import ParameterError, RecordingError
from ..inputs import MAX_RECORDING_BYTES, read_text
from .._version import __version__
from ..outputs import COMMENT, float_text, metadata_text, one_line, parse_metadata
from ..physics import dynamics
from ..physics.layout import N_STATE, STATE_NAMES
from ..physics.param_files import from_mapping
from ..physics.params import Params

log = logging.getLogger(__name__)

#: The driver's states (MODEL.md "DC motor and driver"), the values of the ``drive`` column.
DRIVE_STATES: tuple[str, ...] = ("drive", "brake", "coast")
#: Columns of the CSV the twin writes, in order (SI units; ``drive`` is text).
CSV_COLUMNS: tuple[str, ...] = ("t",) + STATE_NAMES + ("voltage", "energy", "x_ddot", "theta_ddot",
                                                      "momentum", "drive")
#: Columns of the earlier, all-numeric schema: ``command`` [V] in place of ``drive``, with
#: the engine's sentinels (inf: full pulse, 0: brake, nan: coast); :func:`read_csv` still
#: reads it (files written before the ``drive`` column).
LEGACY_COLUMNS: tuple[str, ...] = CSV_COLUMNS[:-1] + ("command",)
UNITS = {"t": "s", "x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s", "current": "A",
         "voltage": "V", "energy": "J", "x_ddot": "m/s^2", "theta_ddot": "rad/s^2",
         "momentum": "kg m/s", "command": "V", "drive": "drive/brake/coast", "action": "index"}
#: Rows formatted per block by :meth:`Trajectory.csv_lines` (bounds the memory of a 2 M row run).
CSV_BLOCK_ROWS = 50_000
#: A driven row whose voltage is within this fraction of the bridge's full output reads
#: back as a full pulse (the written voltage has 9 significant digits).
FULL_PULSE_TOLERANCE = 1e-7


def drive_states(commands: np.ndarray) -> np.ndarray:
    """The driver's state of each engine command: (n,) ``str`` array of :data:`DRIVE_STATES`
    (``nan``: coast, ``0``: brake, anything else, ``+/-inf`` included: drive)."""
    u = np.asarray(commands, dtype=float)
    return np.where(np.isnan(u), "coast", np.where(u == 0.0, "brake", "drive"))


def commands_from_drive(drive, voltage: np.ndarray, params: Params) -> np.ndarray:
    """Engine commands [V] (n,) from the CSV's ``drive`` states and terminal ``voltage`` [V].

    The inverse of :func:`pendulum_twin.physics.motor.voltage_c` under ``params``: a driven
    row at the bridge's full output ``V_s - V_d`` (within :data:`FULL_PULSE_TOLERANCE`) is a
    full pulse ``+/-inf``, a lower one the PWM command ``V_s v / (V_s - V_d)``; ``brake``
    is 0 and ``coast`` nan.
    """
    drive = np.asarray(drive)
    v = np.asarray(voltage, dtype=float)
    full = params.drive.supply_voltage - params.drive.bridge_drop
    u = np.where(drive == "coast", np.nan, 0.0)
    on = drive == "drive"
    if full > 0.0:
        pwm = v * (params.drive.supply_voltage / full)
        u[on] = np.where(np.abs(v[on]) >= full * (1.0 - FULL_PULSE_TOLERANCE), pulse_value(v[on]), pwm[on])
    else:  # a bridge without output: the command cannot be told from the voltage
        u[on] = v[on]
    return u


@dataclass
class Trajectory:
    """States of one rig over time.

    Attributes
    ----------
    t : (n,) times [s]
    states : (n, N_STATE) ``x, x_dot, theta, theta_dot, current`` (SI)
    commands : (n,) the motor command applied from each row on [V], the engine's
        convention (inf: full pulse, 0: brake, nan: coast); the last row repeats the
        last command.  :attr:`drive` and :attr:`voltage` are what the CSV shows of it.
    params : the parameters it was run with
    action : (n,) optional Lab action index taken at each row (-1: none)
    """

    t: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    params: Params
    action: np.ndarray | None = None
    _derived: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def derived(self) -> np.ndarray:
        """(n, 6): voltage, current, x_ddot, theta_ddot, energy, momentum (from the core).

        The voltage [V] is the one across the motor terminals from the bridge, 0 while
        coasting (the core's nan: the bridge is open and applies none)."""
        if self._derived is None:
            out = np.empty((len(self.t), 6))
            dynamics.outputs(np.ascontiguousarray(self.states), np.ascontiguousarray(self.commands, dtype=float),
                             self.params.to_array(), out)
            out[np.isnan(out[:, 0]), 0] = 0.0
            self._derived = out
        return self._derived

    @property
    def drive(self) -> np.ndarray:
        """(n,) the driver's state of each row, one of :data:`DRIVE_STATES` (``str``)."""
        return drive_states(self.commands)

    def __getattr__(self, name: str) -> np.ndarray:
        # trajectory.x, trajectory.theta_dot, trajectory.energy ...
        if name.startswith("_"):
            raise AttributeError(name)
        # the current is taken from the core under each row's own command (for L = 0 it
        # is algebraic, and the state slot holds the value under the previous command)
        derived = ("voltage", "current", "x_ddot", "theta_ddot", "energy", "momentum")
        if name in derived:
            return self.derived[:, derived.index(name)]
        if name in STATE_NAMES:
            return self.states[:, STATE_NAMES.index(name)]
        raise AttributeError(f"Trajectory has no signal '{name}'; signals: {', '.join(CSV_COLUMNS)}")

    def column(self, name: str) -> np.ndarray:
        """One column of the CSV (or ``command``, ``action``) by name, (n,)."""
        if name == "t":
            return self.t
        if name == "command":
            return self.commands
        if name == "drive":
            return self.drive
        if name == "action":
            return self.action if self.action is not None else np.full(len(self.t), -1)
        return getattr(self, name)

    def columns(self) -> tuple[str, ...]:
        """The CSV's columns for this run: :data:`CSV_COLUMNS`, plus ``action`` when recorded."""
        return CSV_COLUMNS + (("action",) if self.action is not None else ())

    @property
    def dt(self) -> float:
        """The step between rows [s] (the median step; nan with fewer than two rows)."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else math.nan

    def metadata(self, inputs: str | None = None) -> dict[str, str]:
        """What the CSV's ``#`` lines say (:func:`pendulum_twin.sim.trajectory.run_metadata`):
        package version, where the parameters came from, every parameter (exact:
        :func:`read_csv` rebuilds the set from it), the inputs (``inputs``, when given:
        what drove the run), the step [s] and the columns' units."""
        return run_metadata(self.params, {c: UNITS[c] for c in self.columns()}, self.dt, inputs)

    def csv_lines(self, start: int = 0, stop: int | None = None) -> Iterator[str]:
        """The CSV rows ``start:stop`` as text, in blocks of at most :data:`CSV_BLOCK_ROWS`
        rows (each block ends with a newline; no header).

        Numbers have 9 significant digits and always read as floats (``0.0``, ``1e-05``,
        never ``0``); ``drive`` is a word of :data:`DRIVE_STATES`; ``action`` an integer.
        """
        stop = len(self.t) if stop is None else stop
        cols = self.columns()
        for a in range(start, stop, CSV_BLOCK_ROWS):
            b = min(a + CSV_BLOCK_ROWS, stop)
            fields = []
            for c in cols:
                values = self.column(c)[a:b]
                if c == "drive":
                    fields.append(values.tolist())
                elif c == "action":
                    fields.append([str(v) for v in np.asarray(values, dtype=np.int64).tolist()])
                else:
                    fields.append([float_text(v) for v in np.asarray(values, dtype=float).tolist()])
            yield "".join(",".join(row) + "\n" for row in zip(*fields))

    def to_csv(self, path: str | Path, metadata: bool = True, inputs: str | None = None) -> None:
        """Write the CSV: ``# key: value`` lines, a header row, then one row per sample.

        metadata : write the ``#`` lines first (:meth:`metadata`), which :func:`read_csv`,
            :func:`read_metadata` and ``pandas.read_csv(path, comment="#")`` read past;
            False: the header row is the first line.
        inputs : one line saying what drove the run (``--keys 0.5:a``, a controller ...),
            written as the ``inputs`` metadata line.
        """
        with open(path, "w", newline="") as fh:
            if metadata:
                fh.write(metadata_text(self.metadata(inputs)))
            fh.write(",".join(self.columns()) + "\n")
            fh.writelines(self.csv_lines())

    def to_dataframe(self):
        """The table as a ``pandas.DataFrame`` (``pip install -e '.[pandas]'``), the CSV's
        columns (:meth:`columns`), one row per sample: float64 numbers, ``drive`` a
        Categorical of :data:`DRIVE_STATES`, ``action`` int64.  ``df.attrs`` holds
        ``units`` (column -> unit) and :meth:`metadata`'s package version, parameters'
        source and dt [s]."""
        from ..errors import require
        pd = require("pandas", "pandas")
        data = {}
        for c in self.columns():
            if c == "drive":
                data[c] = pd.Categorical(self.drive, categories=DRIVE_STATES)
            elif c == "action":
                data[c] = np.asarray(self.column(c), dtype=np.int64)
            else:
                data[c] = np.asarray(self.column(c), dtype=np.float64)
        df = pd.DataFrame(data)
        meta = self.metadata()
        df.attrs.update(units={c: UNITS[c] for c in self.columns()}, package_version=meta["package_version"],
                        params_source=meta["params_source"], dt=self.dt)
        return df

    def to_npz(self, path: str | Path) -> None:
        """The CSV's table as arrays: ``columns`` (names) and ``data`` (n, columns) float64
        of every column but ``drive``, which is ``drive`` (n,) int8, an index into
        ``drive_states`` (:data:`DRIVE_STATES`)."""
        cols = tuple(c for c in self.columns() if c != "drive")
        data = np.column_stack([np.asarray(self.column(c), dtype=np.float64) for c in cols])
        code = {s: k for k, s in enumerate(DRIVE_STATES)}
        drive = np.array([code[s] for s in self.drive.tolist()], dtype=np.int8)
        np.savez_compressed(path, columns=np.array(cols), data=data, drive=drive,
                            drive_states=np.array(DRIVE_STATES))


def run_metadata(params, units: dict[str, str], dt: float | None = None, inputs: str | None = None) -> dict[str, str]:
    """The metadata of a CSV the twin writes, each value one line of text.

    params : the parameters of the run (:class:`~pendulum_twin.physics.params.Params`):
        their source and every value (``params``: ``section.key=value``, exact, which
        :func:`pendulum_twin.sim.trajectory.params_from_line` reads back).
    units : column -> unit, in the order of the columns.
    dt : the step between rows [s] (omitted when None).
    inputs : one line saying what drove the run (omitted when None or empty).
    """
    meta = params.meta
    out = {
        "package_version": __version__,
        "params_source": one_line(meta.source if meta is not None and meta.source else
                                  "parameters built in code (no [meta] table)"),
        "params": params_line(params),
    }
    if inputs:
        out["inputs"] = one_line(inputs)
    if dt is not None:
        out["dt"] = f"{dt:.9g} s"
    out["units"] = " ".join(f"{c}={u}" for c, u in units.items())
    return out


def params_line(params) -> str:
    """Every parameter as ``section.key=value`` on one line, the values exact (repr): the
    ``params`` metadata line (:func:`pendulum_twin.sim.trajectory.params_from_line` reads it)."""
    return " ".join(f"{sec}.{key}={float(v)!r}" for sec, table in params.to_dict().items()
                    for key, v in table.items())


def params_from_line(line: str, where: str = "") -> Params:
    """The Params of a :func:`params_line` (ParameterError for an unknown or bad value)."""
    table: dict[str, dict[str, float]] = {}
    for item in line.split():
        name, _, value = item.partition("=")
        sec, _, key = name.partition(".")
        try:
            table.setdefault(sec, {})[key] = float(value)
        except ValueError:
            raise ParameterError(f"{where}{name}: '{value}' is not a number") from None
    return from_mapping(table, where=where)


def _params_of_file(path: Path, line: str | None) -> Params:
    """The parameters a CSV's ``params`` line names; the defaults without one, or (with a
    warning) when it names a parameter this version does not know (a newer version's file):
    the file's data must still read."""
    if not line:
        return Params()
    try:
        return params_from_line(line, where=f"{path}: params line: ")
    except ParameterError as exc:
        log.warning("%s; the default parameters are used instead", exc)
        return Params()


def _read_lines(path: Path) -> list[str]:
    # a regular UTF-8 file of at most 512 MiB (not a folder, a device, a pipe, UTF-16 or binary)
    return read_text(path, "a twin trajectory CSV", max_bytes=MAX_RECORDING_BYTES,
                     error=RecordingError).splitlines(keepends=True)


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``# key: value`` lines at the top of a trajectory CSV (empty for a file without)."""
    return parse_metadata(_read_lines(Path(path)))


def read_csv(path: str | Path, params: Params | None = None) -> Trajectory:
    """Read a CSV written by :meth:`Trajectory.to_csv` (or ``play --record``).

    ``#`` lines are metadata; without ``params`` the run's parameters are its ``params``
    line (else the defaults).  Both schemas read: ``drive`` + ``voltage``
    (:data:`CSV_COLUMNS`) and the earlier ``command`` column (:data:`LEGACY_COLUMNS`);
    either way :attr:`Trajectory.commands` holds the engine's commands.  A partial last
    line (a recorder killed mid-write) and rows with a missing field or a non-finite
    time or state are skipped.
    """
    path = Path(path)
    all_lines = _read_lines(path)
    if params is None:
        params = _params_of_file(path, parse_metadata(all_lines).get("params"))
    lines = [ln for ln in all_lines if not ln.startswith(COMMENT)]
    if lines and not lines[-1].endswith("\n"):
        # a recorder killed mid-write (play --record) leaves a partial last row whose
        # truncated last field would still parse (e.g. "in" of "inf" -> nan): drop it
        lines = lines[:-1]
    if not lines:
        raise RecordingError(f"{path}: empty file; expected a header row {','.join(CSV_COLUMNS)}")
    header = [h.strip() for h in lines[0].strip().split(",")]
    missing = [c for c in ("t",) + STATE_NAMES if c not in header]
    if missing:
        raise RecordingError(f"{path}: not a twin trajectory: missing column(s) {', '.join(missing)}; "
                             f"expected the columns {','.join(CSV_COLUMNS)}")
    if "drive" in header and "voltage" not in header:
        raise RecordingError(f"{path}: a drive column without voltage; expected the columns {','.join(CSV_COLUMNS)}")
    body = [ln for ln in lines[1:] if ln.count(",") == len(header) - 1]  # a torn row has fewer fields
    numeric = [j for j, c in enumerate(header) if c != "drive"]
    try:
        data = np.loadtxt(body, delimiter=",", usecols=numeric, ndmin=2, dtype=float) if body \
            else np.empty((0, len(numeric)))
        drive = np.char.strip(np.loadtxt(body, delimiter=",", usecols=[header.index("drive")], dtype=str,
                                         ndmin=1)) if body and "drive" in header else None
    except ValueError as exc:
        raise RecordingError(f"{path}: a row that is not numbers ({str(exc).splitlines()[0]})") from None
    col = {c: data[:, k] for k, c in enumerate(header[j] for j in numeric)}
    ok = np.all(np.isfinite(np.column_stack([col[c] for c in ("t",) + STATE_NAMES])), axis=1) if len(data) \
        else np.zeros(0, dtype=bool)
    if drive is not None:
        bad = sorted(set(drive[ok].tolist()) - set(DRIVE_STATES))
        if bad:
            raise RecordingError(f"{path}: drive '{bad[0]}' is not one of {', '.join(DRIVE_STATES)}")
    if not ok.any():
        raise RecordingError(f"{path}: no complete rows")
    col = {c: v[ok] for c, v in col.items()}
    states = np.column_stack([col[c] for c in STATE_NAMES])
    if drive is not None:
        commands = commands_from_drive(drive[ok], col["voltage"], params)
    else:
        commands = col.get("command", np.zeros(int(ok.sum())))
    action = col["action"].astype(int) if "action" in col else None
    return Trajectory(col["t"], np.ascontiguousarray(states), commands, params, action)


__all__ = ["COMMENT", "CSV_COLUMNS", "DRIVE_STATES", "LEGACY_COLUMNS", "Trajectory", "commands_from_drive",
           "drive_states", "params_from_line", "params_line", "read_csv", "read_metadata"]

assert len(STATE_NAMES) == N_STATE
