"""A sweep's specification: one TOML file, read and checked once, then evaluated by chunks.

::

    preset = "rig"                  # or params = "my.toml" (relative to this file)
    set = ["cart.mass=0.6"]         # fixed overrides, as --set takes them (optional)
    duration = 6.0                  # [s]
    dt = 0.001                      # physics step [s] (default 0.001)
    init = "theta=0"                # as --init (default: at rest, hanging)
    keys = "0:s,0.31:;"             # or sequence = "seq.json", actions = "0,3,0,7",
                                    # voltage = "0:6,0.5:0", controller = "swingup-balance",
                                    # or recording = "rec.csv" (a replay: its pulses, no duration)
    samples = 100000                # random draws (per grid point); omit for a pure grid
    seed = 1
    metrics = ["success", "time_to_upright"]   # default: all of METRICS
    [vary]
    "pendulum.length" = { dist = "normal", rel = 0.03 }   # or std = ..., mean = ..., truncate = 3
    "motor.k" = { dist = "uniform", low = 0.22, high = 0.28 }
    "cart.dry" = { grid = [2.0, 2.5, 3.0, 3.5] }

The runs: the cartesian product of the ``grid`` entries (in file order, the last varying
fastest), each with ``samples`` random draws of the ``dist`` entries; run ``i`` is at grid
point ``i // samples`` and its draws depend only on ``seed``, ``i`` and the parameter's
name (:mod:`.draws`).  Every run starts from the same state with the same inputs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..errors import ParameterError, ScheduleError
from ..inputs import MAX_SMALL_BYTES, read_text
from ..physics.layout import PARAM_NAMES
from ..physics.param_checks import suggest
from ..physics.param_files import default_preset, parse_assignments, preset
from ..physics.params import SECTIONS, Params, field_of
from ..sim.param_file import load_params
from . import draws

#: Every metric a sweep of inputs can report.
METRICS: tuple[str, ...] = ("success", "time_to_upright", "max_abs_x", "hit_stop", "final_energy")
#: The metrics of a sweep against a recording (``recording = "FILE"``): the angle rms of
#: the replay [rad] (:func:`pendulum_twin.identify.replay.replay`), the predicted cart's
#: largest |x| [m] and whether it reached a stop.
RECORDING_METRICS: tuple[str, ...] = ("angle_rms", "max_abs_x", "hit_stop")
#: The unit of each metric column ("" for a yes/no or a count)
METRIC_UNITS: dict[str, str] = {"success": "", "time_to_upright": "s", "max_abs_x": "m", "hit_stop": "",
                                "final_energy": "J", "angle_rms": "rad"}
#: Top-level fields of a specification and what each expects.
FIELDS: dict[str, str] = {
    "preset": "a preset name", "params": "a parameter file (TOML)", "set": "a list of 'section.key=VALUE'",
    "duration": "seconds > 0", "dt": "the physics step [s] > 0", "method": "rk4 or euler",
    "init": "an initial state as --init, e.g. 'theta=0'", "keys": "key presses as --keys",
    "sequence": "a sequence file as --sequence", "actions": "Lab actions as --actions",
    "action_period": "seconds per action", "voltage": "volts as --voltage", "controller": "a controller name",
    "control_period": "the controller's sample period [s]", "idle": "brake or coast",
    "samples": "a number of random draws >= 1", "seed": "an integer", "metrics": "a list of metric names",
    "vary": "a table of parameter -> distribution", "recording": "a rig recording file",
}
#: Fields of each kind of [vary] entry: required, optional.
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "normal": ((), ("rel", "std", "mean", "truncate")),
    "uniform": (("low", "high"), ()),
    "grid": (("grid",), ()),
}
INPUTS = ("keys", "sequence", "actions", "voltage", "controller")


def _ranges() -> dict[str, tuple[float, float, bool, str]]:
    out = {}
    for s, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            md = f.metadata
            out[f"{s}.{f.name}"] = (md["lo"], md["hi"], md["lo_open"], md["unit"])
    return out


_RANGES = _ranges()


@dataclass(frozen=True)
class Vary:
    """One varied parameter: ``kind`` normal, uniform or grid, and its numbers.

    normal: ``mean`` (default the base value), ``std`` or ``rel`` (std = rel * |mean|),
    ``truncate`` (draws beyond this many standard deviations are clipped there; inf:
    none); uniform: ``low``, ``high``; grid: ``values``.  Units those of the parameter.
    """

    name: str
    kind: str
    mean: float = math.nan
    std: float = math.nan
    truncate: float = math.inf
    low: float = math.nan
    high: float = math.nan
    values: tuple[float, ...] = ()

    def sample(self, seed: int, index: np.ndarray) -> np.ndarray:
        """The draws of runs ``index`` (int array (n,)) -> values (n,)."""
        if self.kind == "normal":
            z = draws.normals(seed, self.name, index)
            if math.isfinite(self.truncate):
                z = np.clip(z, -self.truncate, self.truncate)
            return self.mean + self.std * z
        u = draws.uniforms(seed, self.name, index)
        return self.low + (self.high - self.low) * u

    def bounds(self) -> tuple[float, float]:
        if self.kind == "grid":
            return min(self.values), max(self.values)
        if self.kind == "uniform":
            return self.low, self.high
        return self.mean - self.truncate * self.std, self.mean + self.truncate * self.std


#: Most physics steps in one run (duration / dt): its command array is 8 bytes a step
#: (10 M: 80 MB, 10,000 s at the default 1 ms).
MAX_RUN_STEPS = 10_000_000
#: Most runs in one sweep by default (rows of the table: 10 M rows of ~8 columns is about
#: 0.7 GB in memory; ``sweep.run(max_runs=...)``, ``--max-runs`` to change it).
MAX_RUNS = 10_000_000
#: A batched RK4 rig-step's time on one core [s] (execute.TARGET_STEPS's measurement), for
#: the estimate a refused sweep states.
STEP_SECONDS = 0.15e-6


def _spec_file(folder: Path, value: Any, key: str, w: str) -> Path:
    """A file a specification names (``params``, ``recording``, ``sequence``): for a
    specification file (``w``, its name, given), a relative path inside its folder, as the
    docs say; an absolute path or one that climbs out with ``..`` is refused (a
    specification from elsewhere must not read the machine's other files).  A mapping
    built in code (no file) names its files as it likes."""
    import os
    import posixpath
    text = str(value)
    if not isinstance(value, (str, os.PathLike)) or not text.strip():
        raise ParameterError(f"{w}{key} = {value!r}: expected a file name relative to the specification")
    if not w:
        return folder / text
    pure = text.replace("\\", "/")
    if posixpath.isabs(pure) or os.path.isabs(text) or (len(pure) > 1 and pure[1] == ":"):
        raise ParameterError(f"{w}{key} = {value!r}: an absolute path; expected a file name relative to the "
                             "specification's folder (and inside it)")
    norm = posixpath.normpath(pure)
    if norm == ".." or norm.startswith("../"):
        raise ParameterError(f"{w}{key} = {value!r}: climbs out of the specification's folder; expected a "
                             "file name inside it")
    return folder / norm


def _where(path) -> str:
    return f"{path}: " if path else ""


def _number(where: str, name: str, value: Any, expected: str = "a finite number") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"{where}{name} = {value!r}: expected {expected}")
    return float(value)


def check_value(name: str, values: np.ndarray, where: str = "", index: np.ndarray | None = None) -> None:
    """ParameterError if a value of parameter ``name`` is outside its allowed range."""
    lo, hi, lo_open, unit = _RANGES[name]
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v) & ((v > lo) if lo_open else (v >= lo)) & (v <= hi)
    if not ok.all():
        j = int(np.flatnonzero(~ok)[0])
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{']' if math.isfinite(hi) else ')'}"
        run = f" (run {int(index[j])})" if index is not None else ""
        raise ParameterError(f"{where}vary.{name}: value {float(v[j])!r} [{unit}]{run} is outside the allowed range "
                             f"{rng}; narrow the distribution or give it a truncate")


def _parse_vary(name: str, entry: Any, base: Params, where: str) -> Vary:
    if name not in PARAM_NAMES:
        hint = suggest(name, PARAM_NAMES) or f"; the parameters are {', '.join(PARAM_NAMES)}"
        extra = " (sensor parameters cannot be swept)" if name in _RANGES else ""
        raise ParameterError(f"{where}vary: unknown parameter '{name}'{extra}{hint}")
    key = f"vary.{name}"
    if not isinstance(entry, Mapping):
        raise ParameterError(f"{where}{key} = {entry!r}: expected a table, e.g. "
                             "{ dist = \"normal\", rel = 0.03 } or { grid = [1.0, 2.0] }")
    kind = "grid" if "grid" in entry else entry.get("dist")
    if kind is None:
        raise ParameterError(f"{where}{key}: missing field 'dist' (one of normal, uniform) or 'grid'")
    if kind not in ("normal", "uniform"):
        if kind != "grid":
            raise ParameterError(f"{where}{key}.dist = {kind!r}: expected one of normal, uniform"
                                 f"{suggest(str(kind), ('normal', 'uniform'))}")
    required, optional = DISTRIBUTIONS[kind]
    allowed = set(required) | set(optional) | ({"dist"} if kind != "grid" else set())
    for k in entry:
        if k not in allowed:
            raise ParameterError(f"{where}{key}.{k}: unknown field of a {kind} entry; expected "
                                 f"{', '.join(sorted(allowed))}{suggest(k, allowed)}")
    for k in required:
        if k not in entry:
            raise ParameterError(f"{where}{key}: missing field '{k}' (a {kind} entry needs {', '.join(required)})")
    if kind == "grid":
        vals = entry["grid"]
        if not isinstance(vals, list) or not vals:
            raise ParameterError(f"{where}{key}.grid = {vals!r}: expected a non-empty list of numbers")
        v = Vary(name, "grid", values=tuple(_number(where, f"{key}.grid[{j}]", x) for j, x in enumerate(vals)))
    elif kind == "uniform":
        low, high = _number(where, f"{key}.low", entry["low"]), _number(where, f"{key}.high", entry["high"])
        if not low < high:
            raise ParameterError(f"{where}{key}: low = {low!r} must be below high = {high!r}")
        v = Vary(name, "uniform", low=low, high=high)
    else:
        if ("rel" in entry) == ("std" in entry):
            raise ParameterError(f"{where}{key}: a normal entry needs exactly one of the fields 'rel' "
                                 "(relative standard deviation) or 'std' (absolute)")
        mean = _number(where, f"{key}.mean", entry.get("mean", base.get(name)))
        if "rel" in entry:
            std = abs(mean) * _number(where, f"{key}.rel", entry["rel"], "a relative standard deviation >= 0")
        else:
            std = _number(where, f"{key}.std", entry["std"], "a standard deviation >= 0")
        if std < 0:
            raise ParameterError(f"{where}{key}: standard deviation {std!r} must be >= 0")
        trunc = _number(where, f"{key}.truncate", entry["truncate"], "a number of standard deviations > 0") \
            if "truncate" in entry else math.inf
        if not trunc > 0:
            raise ParameterError(f"{where}{key}.truncate = {trunc!r}: expected a number of standard deviations > 0")
        v = Vary(name, "normal", mean=mean, std=std, truncate=trunc)
    if v.kind != "normal" or math.isfinite(v.truncate):
        check_value(name, np.array(v.bounds()), where)
    return v


@dataclass(eq=False)
class Spec:
    """A checked sweep specification (see the module docstring); picklable, so that the
    same object is what a Dask worker evaluates.

    Attributes: base (Params, the set every run starts from), x0 (N_STATE,) initial
    state, u (n_steps,) command of each physics step [V] (open loop), duration and dt
    [s], method, controller (name or None) and control_period [s], idle, samples, seed,
    vary (tuple of :class:`Vary`), metrics (names), source (the file or "").
    """

    base: Params
    x0: np.ndarray
    duration: float
    dt: float = 1e-3
    method: str = "rk4"
    u: np.ndarray | None = None
    controller: str | None = None
    control_period: float = SAMPLE_PERIOD
    idle: str = "brake"
    samples: int = 1
    seed: int = 0
    vary: tuple[Vary, ...] = ()
    metrics: tuple[str, ...] = METRICS
    source: str = ""
    inputs: dict = field(default_factory=dict)
    recording: Any = None
    recording_sha: str = ""
    #: the specification as given: the TOML file's text, or a mapping as JSON
    text: str = ""
    #: where the base set came from: ``preset 'rig'`` or ``params file my.toml``, and the ``set`` overrides
    base_from: str = ""
    files: tuple = ()

    # -- the runs --------------------------------------------------------------------
    @property
    def grid(self) -> tuple[Vary, ...]:
        return tuple(v for v in self.vary if v.kind == "grid")

    @property
    def random(self) -> tuple[Vary, ...]:
        return tuple(v for v in self.vary if v.kind != "grid")

    @property
    def n_runs(self) -> int:
        return math.prod(len(v.values) for v in self.grid) * self.samples  # Python ints: no overflow

    def estimate(self) -> str:
        """The sweep's size in words: runs, steps, the table's memory, the compute."""
        n, steps = self.n_runs, self.n_runs * self.cost_steps
        return (f"{n:,} runs of {self.n_steps:,} steps ({_grid_words(self)}), a table of about "
                f"{_bytes(8 * n * len(self.columns))} and about {_duration(steps * STEP_SECONDS)} of one core")

    def check_size(self, max_runs: int = MAX_RUNS, argument: str | None = None) -> None:
        """Refuse a sweep of more than ``max_runs`` runs before it starts, stating the
        estimate (:meth:`estimate`) and the limit."""
        if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1:
            raise ParameterError(f"max_runs = {max_runs!r}: expected a number of runs >= 1", argument="max_runs")
        if self.n_runs > max_runs:
            raise ParameterError(f"{_where(self.source)}the sweep is {self.estimate()}; at most {max_runs:,} "
                                 "runs are allowed (--max-runs, max_runs): expected fewer samples or grid "
                                 "points, or a larger limit", argument=argument)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def cost_steps(self) -> int:
        """One run's cost in compiled-batch rig-steps, for the chunk size: a controller (a
        Python call every sample, one rig at a time) or a replay of a recording (an
        initial-state fit per segment) costs ~100 times a batched step (measured: 0.25 s
        for 12 s of swing-up + LQR, 0.07 s for a 6 s pulse recording)."""
        return self.n_steps * (100 if self.recording is not None or self.controller else 1)

    @property
    def columns(self) -> tuple[str, ...]:
        """The result table's columns: ``run``, the varied names, the metrics."""
        return ("run",) + tuple(v.name for v in self.vary) + self.metrics

    def values(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """The varied values of runs ``start`` to ``stop - 1``: name -> (stop - start,)."""
        index = np.arange(start, stop, dtype=np.int64)
        out: dict[str, np.ndarray] = {}
        g = index // self.samples
        sizes = [len(v.values) for v in self.grid]
        for v, (j, size) in zip(self.grid, enumerate(sizes)):
            stride = int(np.prod(sizes[j + 1:], dtype=np.int64))
            out[v.name] = np.asarray(v.values)[(g // stride) % size]
        for v in self.random:
            out[v.name] = v.sample(self.seed, index)
            check_value(v.name, out[v.name], _where(self.source), index)
        return {v.name: out[v.name] for v in self.vary}

    def param_arrays(self, values: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        """(n, N_PARAMS): the base set with the varied values put in."""
        p = np.tile(self.base.to_array(), (n, 1))
        for name, v in values.items():
            p[:, PARAM_NAMES.index(name)] = v
        return p

    def units(self) -> dict[str, str]:
        """Column -> unit of the table (a varied parameter's from its field, "" for ``run``)."""
        out = {"run": ""}
        out.update({v.name: field_of(v.name).metadata["unit"] for v in self.vary})
        out.update({m: METRIC_UNITS[m] for m in self.metrics})
        return out

    def metadata(self) -> dict[str, Any]:
        """What a results table carries about itself (``df.attrs``; written into the
        Parquet's schema metadata by pandas, as ``#`` lines into a CSV): ``spec`` (the
        specification's text), ``spec_file``, ``package_version``, ``params_from`` (the
        base set's preset or file and overrides), ``params_source`` (its ``[meta]``
        source), ``params`` (every base value, ``section.key=value``), ``units`` (column
        -> unit), ``fingerprint``."""
        from .._version import __version__
        from ..sim.trajectory import params_line
        meta = self.base.meta
        return {
            "spec": self.text, "spec_file": self.source, "package_version": __version__,
            "params_from": self.base_from,
            "params_source": meta.source if meta is not None and meta.source else "parameters built in code (no [meta] table)",
            "params": params_line(self.base), "units": self.units(), "fingerprint": self.fingerprint(),
        }

    def fingerprint(self) -> str:
        """A hash of everything that decides the table (not of the chunking)."""
        doc = {
            "format": 1, "base": self.base.to_array().tolist(), "x0": np.asarray(self.x0).tolist(),
            "duration": self.duration, "dt": self.dt, "method": self.method,
            "u": hashlib.sha256(np.ascontiguousarray(self.u).tobytes()).hexdigest() if self.u is not None else None,
            "controller": self.controller, "control_period": self.control_period, "idle": self.idle,
            "samples": self.samples, "seed": self.seed, "metrics": list(self.metrics),
            "vary": [dataclasses.asdict(v) for v in self.vary], "recording": self.recording_sha,
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()


def load_spec(path: str | Path) -> Spec:
    """Read and check a specification file (TOML); errors name the file and the field."""
    path = Path(path)
    # a regular UTF-8 file of at most 1 MiB (not a folder, a device, a pipe, UTF-16 or binary)
    text = read_text(path, "a TOML sweep specification", max_bytes=MAX_SMALL_BYTES, error=ParameterError,
                     argument="spec")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}", argument="spec") from None
    spec = from_mapping(data, where=str(path), folder=path.parent)
    spec.text = text
    return spec


def from_mapping(data: Mapping[str, Any], where: str = "", folder: str | Path = ".") -> Spec:
    """A :class:`Spec` from the TOML's table (``folder``: where relative file names start;
    a file it names must be inside it)."""
    w = _where(where)
    folder = Path(folder)
    files = [Path(where)] if where else []
    for k in data:
        if k not in FIELDS:
            raise ParameterError(f"{w}unknown field '{k}'{suggest(k, FIELDS) or '; the fields are ' + ', '.join(FIELDS)}")
    if "preset" in data and "params" in data:
        raise ParameterError(f"{w}give one of 'preset' or 'params', not both")
    if "params" in data:
        files.append(_spec_file(folder, data["params"], "params", w))
    try:
        if "params" in data:
            base = load_params(files[-1])
        else:
            base = preset(str(data.get("preset", default_preset())))
        sets = data.get("set", [])
        if isinstance(sets, str):
            sets = [sets]
        if not isinstance(sets, list):
            raise ParameterError(f"set = {sets!r}: expected a list of 'section.key=VALUE'")
        if sets:
            base = base.replace(parse_assignments([str(s) for s in sets]))
        base_from = (f"params file {data['params']}" if "params" in data else
                     f"preset {str(data.get('preset', default_preset()))!r}")
        if sets:
            base_from += " with set " + ", ".join(str(s) for s in sets)
    except ParameterError as exc:
        raise ParameterError(f"{w}{exc}") from None
    given = [k for k in INPUTS if k in data]
    if len(given) > 1:
        raise ParameterError(f"{w}give one input of {', '.join(INPUTS)}; this file has {', '.join(given)}")
    recording, recording_sha = None, ""
    if "recording" in data:
        if given:
            raise ParameterError(f"{w}recording = {data['recording']!r}: a replay takes its inputs from the "
                                 f"recording; give no {', '.join(given)}")
        from ..data.recording import load_recording
        from ..errors import RecordingError
        rec_path = _spec_file(folder, data["recording"], "recording", w)
        files.append(rec_path)
        try:
            recording = load_recording(rec_path)
            recording_sha = hashlib.sha256(rec_path.read_bytes()).hexdigest()
        except (RecordingError, OSError) as exc:
            raise ParameterError(f"{w}recording = {data['recording']!r}: {exc}") from None
        if "duration" not in data:  # the recording's length (the replay runs each segment to its end)
            data = {**data, "duration": max(float(recording.t[-1] - recording.t[0]), 1e-3)}
    if "duration" not in data:
        raise ParameterError(f"{w}missing field 'duration' (the length of every run [s])")
    duration = _number(w, "duration", data["duration"], "a positive number of seconds")
    dt = _number(w, "dt", data.get("dt", 1e-3), "a positive number of seconds")
    positive(f"{w}duration", duration, unit="s")
    positive(f"{w}dt", dt, unit="s")
    method = data.get("method", "rk4")
    if method not in ("rk4", "euler"):
        raise ParameterError(f"{w}method = {method!r}: expected rk4 or euler")
    idle = data.get("idle", "brake")
    if idle not in ("brake", "coast"):
        raise ParameterError(f"{w}idle = {idle!r}: expected brake or coast")
    from ..sim import schedule as sch
    from ..sim.rollout import as_state, parse_state
    init = data.get("init")
    try:
        x0 = parse_state(init) if init else None
        n_steps = duration / dt
        if not n_steps <= MAX_RUN_STEPS:  # before the command array (8 bytes a step) is made
            raise ParameterError(f"duration = {duration:g} s at dt = {dt:g} s is {n_steps:.3g} steps per run "
                                 f"(its commands alone {_bytes(8 * n_steps)}); at most {MAX_RUN_STEPS:,} "
                                 f"({MAX_RUN_STEPS * dt:g} s at this dt): expected a shorter duration or a "
                                 "larger dt")
        n_steps = int(round(n_steps))
        sched, controller, inputs = sch.Schedule(idle=idle), None, {}
        if given:
            kind, text = given[0], data[given[0]]
            inputs = {kind: text}
            if kind == "keys":
                sched = sch.parse_keys(str(text), idle)
            elif kind == "actions":
                period = _number(w, "action_period", data.get("action_period", 0.2), "seconds > 0")
                sched = sch.parse_actions(str(text), period, idle)
            elif kind == "voltage":
                sched = sch.parse_voltage(str(text), idle)
            elif kind == "sequence":
                files.append(_spec_file(folder, text, "sequence", w))
                sched, seq_x0 = sch.load_sequence(files[-1], idle, with_x0=True)
                if x0 is None:
                    x0 = seq_x0
            else:
                from ..control.catalog import CONTROLLERS
                if text not in CONTROLLERS:
                    raise ParameterError(f"controller = {text!r}: unknown{suggest(str(text), CONTROLLERS)}; "
                                         f"the controllers are {', '.join(CONTROLLERS)}")
                controller = str(text)
        x0 = as_state(x0)
    except (ScheduleError, ParameterError) as exc:
        raise type(exc)(f"{w}{exc}") from None
    control_period = _number(w, "control_period", data.get("control_period", SAMPLE_PERIOD), "seconds > 0")
    vary_table = data.get("vary", {})
    if not isinstance(vary_table, Mapping):
        raise ParameterError(f"{w}vary: expected a table of parameter = distribution")
    vary = tuple(_parse_vary(str(k), v, base, w) for k, v in vary_table.items())
    has_random = any(v.kind != "grid" for v in vary)
    if "samples" in data:
        samples = data["samples"]
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ParameterError(f"{w}samples = {samples!r}: expected a number of random draws >= 1")
    elif has_random:
        names = ", ".join(v.name for v in vary if v.kind != "grid")
        raise ParameterError(f"{w}missing field 'samples': the random entries ({names}) need a number of draws")
    else:
        samples = 1
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"{w}seed = {seed!r}: expected an integer >= 0")
    known = RECORDING_METRICS if recording is not None else METRICS
    metrics = data.get("metrics", list(known))
    if isinstance(metrics, str):
        metrics = [metrics]
    if not isinstance(metrics, list) or not metrics:
        raise ParameterError(f"{w}metrics = {metrics!r}: expected a non-empty list of {', '.join(known)}")
    for m in metrics:
        if m not in known:
            kind = "a sweep against a recording" if recording is not None else "a sweep of inputs"
            hint = suggest(str(m), known) or ""
            raise ParameterError(f"{w}metrics: unknown metric '{m}' for {kind}{hint}; its metrics are "
                                 f"{', '.join(known)}")
    u = None if controller or recording is not None else sched.commands(n_steps, dt)
    return Spec(base=base, x0=x0, duration=duration, dt=dt, method=method, u=u, controller=controller,
                control_period=control_period, idle=idle, samples=int(samples), seed=int(seed), vary=vary,
                metrics=tuple(dict.fromkeys(metrics)), source=where, inputs=inputs, recording=recording,
                recording_sha=recording_sha, text=json.dumps(dict(data), default=str, sort_keys=True),
                base_from=base_from, files=tuple(files))


def _bytes(n: float) -> str:
    for unit, k in (("TB", 12), ("GB", 9), ("MB", 6), ("kB", 3)):
        if n >= 10 ** k:
            return f"{n / 10 ** k:.3g} {unit}"
    return f"{n:.0f} bytes"


def _duration(seconds: float) -> str:
    for unit, k in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= k:
            return f"{seconds / k:.3g} {unit}"
    return f"{seconds:.3g} s"


def _grid_words(spec) -> str:
    grid = " x ".join(str(len(v.values)) for v in spec.grid)
    if grid and spec.samples > 1:
        return f"a {grid} grid, {spec.samples:,} samples each"
    if grid:
        return f"a {grid} grid"
    return f"{spec.samples:,} samples"


def as_spec(spec: "Spec | str | Path | Mapping[str, Any]") -> Spec:
    """A :class:`Spec` from a Spec, a file name or a mapping (the TOML's table)."""
    if isinstance(spec, Spec):
        return spec
    if isinstance(spec, (str, Path)):
        return load_spec(spec)
    if isinstance(spec, Mapping):
        return from_mapping(spec)
    raise ParameterError(f"spec: expected a Spec, a TOML file name or a mapping, not {type(spec).__name__}",
                         argument="spec")

