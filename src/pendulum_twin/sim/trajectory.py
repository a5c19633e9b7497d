"""Trajectory: the result of a run, with one CSV / npz schema for the whole project."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..physics import dynamics
from ..physics.layout import N_STATE, STATE_NAMES
from ..physics.params import Params

#: CSV columns, in order (SI units; voltage is empty (nan) while the driver coasts).
COLUMNS: tuple[str, ...] = ("t",) + STATE_NAMES + ("voltage", "energy", "x_ddot", "theta_ddot",
                                                  "momentum", "command")
UNITS = {"t": "s", "x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s", "current": "A",
         "voltage": "V", "energy": "J", "x_ddot": "m/s^2", "theta_ddot": "rad/s^2",
         "momentum": "kg m/s", "command": "V", "action": "index"}


@dataclass
class Trajectory:
    """States of one rig over time.

    Attributes
    ----------
    t : (n,) times [s]
    states : (n, N_STATE) ``x, x_dot, theta, theta_dot, current`` (SI)
    commands : (n,) the motor command applied from each row on [V] (inf: full pulse,
        0: brake, nan: coast); the last row repeats the last command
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
        """(n, 6): voltage, current, x_ddot, theta_ddot, energy, momentum (from the core)."""
        if self._derived is None:
            out = np.empty((len(self.t), 6))
            dynamics.outputs(np.ascontiguousarray(self.states), np.ascontiguousarray(self.commands, dtype=float),
                           self.params.to_array(), out)
            self._derived = out
        return self._derived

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
        raise AttributeError(f"Trajectory has no signal '{name}'; signals: {', '.join(COLUMNS)}")

    def column(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        if name == "command":
            return self.commands
        if name == "action":
            return self.action if self.action is not None else np.full(len(self.t), -1)
        return getattr(self, name)

    def table(self) -> tuple[tuple[str, ...], np.ndarray]:
        cols = COLUMNS + (("action",) if self.action is not None else ())
        return cols, np.column_stack([self.column(c) for c in cols])

    @property
    def dt(self) -> float:
        """The step between rows [s] (the median step; nan with fewer than two rows)."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else math.nan

    def metadata(self) -> dict[str, str]:
        """What the CSV's ``#`` lines say: package version, where the parameters came from,
        the step and the columns' units (each value one line of text)."""
        from ..physics.params import package_version
        cols = self.table()[0]
        meta = self.params.meta
        return {
            "package_version": package_version(),
            "params_source": _one_line(meta.source if meta is not None and meta.source else
                                       "parameters built in code (no [meta] table)"),
            "dt": f"{self.dt:.9g} s",
            "units": " ".join(f"{c}={UNITS[c]}" for c in cols),
        }

    def to_csv(self, path: str | Path, metadata: bool = False) -> None:
        """Write the CSV: a header row, then one row per sample (SI units).

        metadata : first write ``# key: value`` lines (:meth:`metadata`: package version,
            the parameters' source, dt, units), which :func:`read_csv`, :func:`read_metadata`
            and ``pandas.read_csv(path, comment="#")`` read past.
        """
        cols, data = self.table()
        fmt = ["%.9g"] * len(cols)
        if "action" in cols:
            fmt[-1] = "%d"
        head = "".join(f"{COMMENT} {k}: {v}\n" for k, v in self.metadata().items()) if metadata else ""
        np.savetxt(path, data, delimiter=",", header=head + ",".join(cols), comments="", fmt=fmt)

    def to_dataframe(self):
        """The table as a ``pandas.DataFrame`` (``pip install -e '.[pandas]'``): one float
        column per CSV column (:data:`COLUMNS`, plus ``action`` when recorded), one row per
        sample; ``df.attrs`` holds ``units`` (column -> unit) and :meth:`metadata`'s
        package version, parameters' source and dt."""
        from ..errors import require
        pd = require("pandas", "pandas")
        cols, data = self.table()
        df = pd.DataFrame(np.asarray(data, dtype=np.float64), columns=list(cols))
        meta = self.metadata()
        df.attrs.update(units={c: UNITS[c] for c in cols}, package_version=meta["package_version"],
                        params_source=meta["params_source"], dt=self.dt)
        return df

    def to_npz(self, path: str | Path) -> None:
        cols, data = self.table()
        np.savez_compressed(path, columns=np.array(cols), data=data)


#: the first character of a metadata line in the CSV
COMMENT = "#"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines(keepends=True)
    except FileNotFoundError:
        raise RecordingError(f"{path}: file not found") from None


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``# key: value`` lines at the top of a trajectory CSV (empty for a file without)."""
    out = {}
    for line in _read_lines(Path(path)):
        if not line.startswith(COMMENT):
            break
        key, sep, value = line[1:].strip().partition(":")
        if sep:
            out[key.strip()] = value.strip()
    return out


def read_csv(path: str | Path, params: Params | None = None) -> Trajectory:
    """Read a CSV written by :meth:`Trajectory.to_csv` (or ``play --record``); ``#`` lines
    (the metadata) are skipped."""
    path = Path(path)
    lines = [ln for ln in _read_lines(path) if not ln.startswith(COMMENT)]
    if lines and not lines[-1].endswith("\n"):
        # a recorder killed mid-write (play --record) leaves a partial last row whose
        # truncated last field would still parse (e.g. "in" of "inf" -> nan): drop it
        lines = lines[:-1]
    if not lines:
        raise RecordingError(f"{path}: empty file; expected a header row {','.join(COLUMNS)}")
    header = lines[0].strip().split(",")
    data = np.genfromtxt(lines[1:], delimiter=",", invalid_raise=False, ndmin=2) if len(lines) > 1 \
        else np.empty((0, len(header)))
    if data.size == 0:
        data = np.empty((0, len(header)))
    missing = [c for c in ("t",) + STATE_NAMES if c not in header]
    if missing:
        raise RecordingError(f"{path}: not a twin trajectory: missing column(s) {', '.join(missing)}; "
                             f"expected the columns {','.join(COLUMNS)}")
    data = data[np.all(np.isfinite(data[:, [header.index(c) for c in ("t",) + STATE_NAMES]]), axis=1)]
    if len(data) == 0:
        raise RecordingError(f"{path}: no complete rows")
    col = {c: data[:, header.index(c)] for c in header}
    states = np.column_stack([col[c] for c in STATE_NAMES])
    commands = col.get("command", np.zeros(len(data)))
    action = col["action"].astype(int) if "action" in col else None
    return Trajectory(col["t"], np.ascontiguousarray(states), commands, params or Params(), action)


assert len(STATE_NAMES) == N_STATE
