"""Physical parameters of the rig: frozen dataclasses in SI units, TOML in and out, presets.

The names are those of shared/design/MODEL.md: a parameter is addressed as
``section.key`` (``cart.mass``, ``motor.k`` ...) both in a TOML file and on the command
line (``--set pendulum.length=0.3``).  Every value is checked on construction: a
non-finite or non-physical value raises :class:`~pendulum_twin.errors.ParameterError`
naming the parameter, the value and the allowed range.

The compiled engine does not see these objects: :meth:`Params.to_array` packs the
physical parameters into a float64 vector whose layout is given by :data:`PARAM_NAMES`
(and the ``P_*`` index constants of :mod:`.layout`), so a batch of N parameter sets is an ``(N, N_PARAMS)``
array.

A parameter file may carry a ``[meta]`` table, its provenance (:class:`Provenance`,
:data:`META_SCHEMA`): which values were fitted and their 1-sigma, the recordings, the
date, the package version, a free-text source.  It travels with the set as
``Params.meta`` and is written back by :meth:`Params.to_toml`; it never enters
:meth:`Params.to_array` nor ``==``.
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ParameterError
from ..inputs import MAX_SMALL_BYTES, read_text
from .layout import N_PARAMS, PARAM_NAMES


def _p(default: float, unit: str, doc: str, lo: float = 0.0, hi: float = math.inf,
       lo_open: bool = False, guess: bool = False) -> Any:
    """A parameter field: default (the Lab-1 preset), unit, allowed range [lo, hi]."""
    return field(default=default, metadata=dict(unit=unit, doc=doc, lo=lo, hi=hi,
                                                lo_open=lo_open, guess=guess))


@dataclass(frozen=True)
class Cart:
    mass: float = _p(0.5, "kg", "cart mass plus everything that moves with it (M)", lo_open=True, guess=True)
    viscous: float = _p(0.1, "N s/m", "cart viscous friction: bearings, strap (c_x)", guess=True)
    dry: float = _p(0.0, "N", "cart dry (Coulomb) friction force while sliding (F_c)")
    static_ratio: float = _p(1.0, "1", "static over kinetic dry friction (F_s / F_c: the break-away force over the sliding one; 1: plain Coulomb)", lo=1.0, hi=10.0)


@dataclass(frozen=True)
class Pendulum:
    mass: float = _p(0.1, "kg", "pendulum mass (m)", guess=True)
    length: float = _p(0.35, "m", "pivot to pendulum centre of mass (l)", lo_open=True)
    inertia: float = _p(0.1 * 0.7**2 / 12, "kg m^2", "inertia about the centre of mass (I): a 0.7 m rod", guess=True)
    viscous: float = _p(1.0e-3, "N m s/rad", "pivot + air viscous friction (c_theta)", guess=True)
    dry: float = _p(0.0, "N m", "pivot dry (Coulomb) friction torque while sliding (tau_c)")
    static_ratio: float = _p(1.0, "1", "static over kinetic dry friction (tau_s / tau_c; 1: plain Coulomb)", lo=1.0, hi=10.0)
    drag: float = _p(0.0, "N m s^2/rad^2", "quadratic air drag on the rod (c_d)")


@dataclass(frozen=True)
class Motor:
    k: float = _p(0.0174, "N m/A", "motor constant: torque per amp = back-EMF per rad/s", lo_open=True)
    resistance: float = _p(8.18, "ohm", "armature resistance (R)", lo_open=True)
    inductance: float = _p(0.0, "H", "armature inductance (L); 0 is the reduced model")
    inertia: float = _p(8.5075e-6, "kg m^2", "rotor + pulleys reflected to the motor shaft (J)")
    viscous: float = _p(1.5e-8, "N m s/rad", "motor viscous friction (B)")


@dataclass(frozen=True)
class Drive:
    supply_voltage: float = _p(12.0, "V", "H-bridge supply (V_s)", lo_open=True)
    bridge_drop: float = _p(0.0, "V", "voltage lost in the bridge while driving (V_d)")
    pulley_radius: float = _p(0.05, "m", "motor pulley radius (r)", lo_open=True)


@dataclass(frozen=True)
class Track:
    half_length: float = _p(0.5, "m", "the end stops are at +/- half_length (x_max)", lo_open=True, guess=True)
    restitution: float = _p(0.0, "1", "coefficient of restitution at the end stops", hi=1.0)


@dataclass(frozen=True)
class World:
    g: float = _p(9.81, "m/s^2", "gravity")


@dataclass(frozen=True)
class Sensors:
    """Measurement-model parameters (not used by the dynamics)."""

    # d is a signed coordinate on the rod's axis u (pivot -> bob): MODEL.md's specific
    # force holds for any point on that line.  Negative is a sensor on the hub or a stub
    # above the pivot axis, as on the course rig: at the bottom of a fast swing its
    # reading's magnitude dips below 1 g (|f_u| = g + d thd^2 with d < 0), about -5 mm
    # from either swing recording, and the fit puts it at about -1.6 cm.
    accel_radius: float = _p(0.3, "m", "signed distance from the pivot to the accelerometer along the rod, towards the bob (d; negative: above the pivot axis)", lo=-0.1, hi=1.0, guess=True)
    accel_counts_per_g: float = _p(1024.0, "counts/g", "accelerometer gain (z axis, along the rod)", lo_open=True)
    accel_x_gain_ratio: float = _p(1.0, "1", "x-axis gain over z-axis gain (hand-rotation calibration)", lo=0.5, hi=2.0)
    accel_x_offset: float = _p(0.0, "counts", "accelerometer x (tangential) offset", lo=-math.inf)
    accel_z_offset: float = _p(0.0, "counts", "accelerometer z (along the rod) offset", lo=-math.inf)
    accel_x_sign: float = _p(1.0, "1", "+1 if x reads +f_w (tangential, increasing theta), -1 otherwise", lo=-1.0, hi=1.0)
    # the MMA8452Q's output data rate and the firmware's read order make a sample older
    # than its micros() stamp; the fit scans it (identify.fit.DELAY_SCAN)
    accel_delay: float = _p(0.0, "s", "age of the accelerometer's reading at its time stamp (sensor latency)", hi=0.05)
    accel_noise: float = _p(3.0, "counts", "accelerometer noise standard deviation", guess=True)
    encoder_metres_per_count: float = _p(0.01 / 7.9, "m/count", "cart travel per encoder count (counts grow towards -x)", lo_open=True)


SECTIONS: dict[str, type] = {
    "cart": Cart, "pendulum": Pendulum, "motor": Motor, "drive": Drive,
    "track": Track, "world": World, "sensors": Sensors,
}

#: Lab-1 attribute names of the parameters (docs/lab1.md maps them all).
LAB1_NAMES = {
    "cart.mass": "mc", "cart.viscous": "c_cart", "pendulum.mass": "mp", "pendulum.length": "l",
    "pendulum.inertia": "I", "pendulum.viscous": "c_air", "pendulum.dry": "c_c",
    "motor.viscous": "B_v", "drive.supply_voltage": "V_i", "drive.pulley_radius": "R_pulley",
    "world.g": "g",
}

def all_names() -> list[str]:
    """Every valid ``section.key`` name, in file order."""
    return [f"{s}.{f.name}" for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


def suggest(name: str, valid) -> str:
    """"; did you mean a, b?" for the valid names closest to ``name`` ("" if none is close)."""
    close = difflib.get_close_matches(name, sorted(valid), n=3, cutoff=0.5)
    return f"; did you mean {', '.join(close)}?" if close else ""


def _unknown(name: str, where: str) -> ParameterError:
    hint = suggest(name, all_names()) or f"; valid names: {', '.join(all_names())}"
    return ParameterError(f"{where}unknown parameter '{name}'{hint}")


def _check_section(obj: Any, section: str) -> None:
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{section}.{f.name}"
        if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
            value = value[()]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ParameterError(f"parameter {name} = {value!r} ({type(value).__name__}) is not a number; "
                                 f"expected a number in {f.metadata['unit']}")
        value = float(value)
        object.__setattr__(obj, f.name, value)
        md = f.metadata
        lo, hi, lo_open = md["lo"], md["hi"], md["lo_open"]
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{']' if math.isfinite(hi) else ')'}"
            raise ParameterError(f"parameter {name} = {value!r} [{md['unit']}] is outside the allowed range {rng}")
        if abs(value) > NUMERIC_MAX:
            raise ParameterError(f"parameter {name} = {value!r} [{md['unit']}] is too large; expected "
                                 f"|{f.name}| <= {NUMERIC_MAX:g} (the derived constants would overflow)")


def check_physical(name: str, value: float, where: str = "") -> None:
    """Raise ParameterError if ``section.key`` = ``value`` is beyond :data:`PHYSICAL_MAX`
    (a value read from a parameter file; code may go further, e.g. a 1e12 kg cart holds it)."""
    cap = PHYSICAL_MAX.get(name, DEFAULT_MAX)
    if abs(value) > cap:
        section, key = name.split(".")
        unit = next(f.metadata["unit"] for f in dataclasses.fields(SECTIONS[section]) if f.name == key)
        raise ParameterError(f"{where}parameter {name} = {value!r} [{unit}] is beyond the physical range of a "
                             f"lab rig; expected |{key}| <= {cap:g} {unit}")


#: No value may exceed this magnitude (any source): squares and products of the values
#: stay finite.  Theory checks hold the cart with a 1e12 kg mass.
NUMERIC_MAX = 1e15
#: The largest magnitude a value read from a parameter file may have (SI units): far
#: beyond any bench rig (a pendulum 1e300 m long is a typo).  Kept apart from the fields'
#: [lo, hi], which are also the fit's bounds.
DEFAULT_MAX = 1e6
PHYSICAL_MAX: dict[str, float] = {
    "cart.mass": 1e3, "cart.viscous": 1e4, "cart.dry": 1e4,
    "pendulum.mass": 1e3, "pendulum.length": 100.0, "pendulum.inertia": 1e4, "pendulum.viscous": 1e3,
    "pendulum.dry": 1e3, "pendulum.drag": 1e3,
    "motor.k": 100.0, "motor.resistance": 1e6, "motor.inductance": 100.0, "motor.inertia": 100.0,
    "motor.viscous": 100.0,
    "drive.supply_voltage": 1e3, "drive.bridge_drop": 1e3, "drive.pulley_radius": 10.0,
    "track.half_length": 100.0, "world.g": 1e3,
    "sensors.accel_counts_per_g": 1e7, "sensors.accel_x_offset": 1e7, "sensors.accel_z_offset": 1e7,
    "sensors.accel_noise": 1e7, "sensors.encoder_metres_per_count": 1.0,
}


#: The ``[meta]`` schema versions :func:`load_params` reads (the one written is the last).
SCHEMA_VERSIONS: tuple[int, ...] = (1,)

#: Names a fit may set that are not fields: a combination and the fields it sets.
#: ``pendulum.equivalent_length`` (J_p / (m l), :attr:`Params.equivalent_length`) sets
#: ``pendulum.length`` and ``pendulum.inertia`` (a uniform rod; ``identify.free.EQ_LENGTH``).
COMBINATIONS: dict[str, tuple[str, ...]] = {
    "pendulum.equivalent_length": ("pendulum.length", "pendulum.inertia"),
}

#: The ``[meta]`` table, schema 1: field -> (TOML type, meaning).  Only ``schema`` is
#: required; an unknown field is an error (a new field is a new schema version).
META_SCHEMA: dict[str, tuple[str, str]] = {
    "schema": ("integer", f"version of this table's layout (supported: {', '.join(map(str, SCHEMA_VERSIONS))})"),
    "source": ("string", "free text: what produced the set (e.g. the fit and how it ended)"),
    "date": ("string or TOML date/date-time", "when the set was produced, ISO 8601 (e.g. 2026-12-15)"),
    "package_version": ("string", "pendulum_twin.__version__ of the code that produced it"),
    "recordings": ("array of strings", "file names of the recordings the values were fitted to"),
    "fitted": ("array of strings", ("names determined from the data: section.key, or a combination of "
                                    "COMBINATIONS (pendulum.equivalent_length sets length and inertia)")),
    "sigma": ("table of name = number", ("1-sigma uncertainty of fitted names (keys quoted: \"cart.mass\" = 0.057; "
                                        "nan: not determined)")),
}


def package_version() -> str:
    """``pendulum_twin.__version__`` (imported on call: the package imports this module first)."""
    from .. import __version__
    return __version__


def _meta_error(where: str, name: str, value: Any, expected: str) -> ParameterError:
    return ParameterError(f"{where}meta.{name} = {value!r} ({type(value).__name__}): expected {expected}")


def _as_date(value: Any, where: str) -> str:
    if isinstance(value, (datetime.date, datetime.time)):  # TOML dates (datetime is a date)
        return value.isoformat()
    if not isinstance(value, str):
        raise _meta_error(where, "date", value, "an ISO 8601 date string such as \"2026-12-15\"")
    if value:
        try:
            datetime.datetime.fromisoformat(value)
        except ValueError:
            raise _meta_error(where, "date", value, "an ISO 8601 date such as \"2026-12-15\" "
                                                    "or 2026-12-15T02:41:10+00:00") from None
    return value


def _as_names(value: Any, field_name: str, where: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)) or \
            not all(isinstance(v, str) for v in value):
        raise _meta_error(where, field_name, value, "an array of strings")
    return tuple(value)


@dataclass(frozen=True, eq=False)
class Provenance:
    """Where a parameter set came from: a parameter file's ``[meta]`` table (schema 1).

    schema : the table's version (:data:`SCHEMA_VERSIONS`).
    source : free text, what produced the set.
    date : ISO 8601 date (or date-time) it was produced, "" if unknown.
    package_version : ``pendulum_twin.__version__`` of the code that produced it.
    recordings : file names of the recordings fitted.
    fitted : names determined from the data: ``section.key`` fields or a combination of
        :data:`COMBINATIONS` (``pendulum.equivalent_length``, which sets the pendulum's
        length and inertia); see :meth:`fitted_fields`.
    sigma : ``(name, 1-sigma)`` pairs for fitted names (a mapping is accepted); nan: not
        determined.  :meth:`sigma_of` looks one up.

    Validated on construction: a wrong type or value raises
    :class:`~pendulum_twin.errors.ParameterError` naming the field (``meta.<field>``).
    Equal when every field is (a nan sigma equals a nan sigma: a file read back equals
    the table written).
    """

    schema: int = SCHEMA_VERSIONS[-1]
    source: str = ""
    date: str = ""
    package_version: str = ""
    recordings: tuple[str, ...] = ()
    fitted: tuple[str, ...] = ()
    sigma: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        self._check("")

    def _key(self) -> tuple:
        sigma = tuple((n, None if math.isnan(v) else v) for n, v in self.sigma)
        return (self.schema, self.source, self.date, self.package_version, self.recordings, self.fitted, sigma)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Provenance):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def _check(self, where: str) -> None:
        """Validate and normalise every field; ``where`` prefixes the messages (a file)."""
        def set_(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)
        if isinstance(self.schema, bool) or not isinstance(self.schema, int):
            raise _meta_error(where, "schema", self.schema, "an integer schema version "
                              f"(supported: {', '.join(map(str, SCHEMA_VERSIONS))})")
        if self.schema not in SCHEMA_VERSIONS:
            raise ParameterError(f"{where}meta.schema = {self.schema}: unsupported parameter-file schema version; "
                                 f"supported: {', '.join(map(str, SCHEMA_VERSIONS))}")
        for name in ("source", "package_version"):
            if not isinstance(getattr(self, name), str):
                raise _meta_error(where, name, getattr(self, name), "a string")
        set_("date", _as_date(self.date, where))
        set_("recordings", _as_names(self.recordings, "recordings", where))
        fitted = _as_names(self.fitted, "fitted", where)
        valid = set(all_names()) | set(COMBINATIONS)
        for n in fitted:
            if n not in valid:
                raise ParameterError(f"{where}meta.fitted: unknown parameter '{n}'{suggest(n, valid)}")
        set_("fitted", tuple(dict.fromkeys(fitted)))
        sigma = self.sigma
        if isinstance(sigma, Mapping):
            sigma = tuple(sigma.items())
        elif not isinstance(sigma, (list, tuple)) or not all(
                isinstance(kv, (list, tuple)) and len(kv) == 2 and isinstance(kv[0], str) for kv in sigma):
            raise _meta_error(where, "sigma", sigma, 'a table of name = number ("cart.mass" = 0.057)')
        out = []
        for name, value in sigma:
            if name not in self.fitted:
                raise ParameterError(f"{where}meta.sigma: '{name}' is not listed in meta.fitted "
                                     f"({', '.join(self.fitted) or 'empty'})")
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not (value >= 0 or math.isnan(value)):
                raise ParameterError(f"{where}meta.sigma.{name} = {value!r} ({type(value).__name__}): "
                                     "expected a number >= 0 (its 1-sigma uncertainty; nan: not determined)")
            out.append((name, float(value)))
        set_("sigma", tuple(out))

    @classmethod
    def from_table(cls, table: Any, where: str = "") -> Provenance:
        """A ``[meta]`` table as parsed by tomllib -> Provenance; errors name ``where`` and the field."""
        if not isinstance(table, Mapping):
            raise ParameterError(f"{where}meta = {table!r}: expected a table ([meta])")
        unknown = [k for k in table if k not in META_SCHEMA]
        if unknown:
            raise ParameterError(f"{where}meta.{unknown[0]}: unknown field{suggest(unknown[0], META_SCHEMA)} "
                                 f"(schema {SCHEMA_VERSIONS[-1]} has {', '.join(META_SCHEMA)})")
        if "schema" not in table:
            raise ParameterError(f"{where}meta.schema: missing; the [meta] table must give its schema version "
                                 f"(supported: {', '.join(map(str, SCHEMA_VERSIONS))})")
        kwargs = dict(table)
        obj = object.__new__(cls)
        for f in dataclasses.fields(cls):
            object.__setattr__(obj, f.name, kwargs.get(f.name, f.default))
        obj._check(where)
        return obj

    # -- queries ---------------------------------------------------------------------
    def sigma_of(self, name: str) -> float | None:
        """The 1-sigma of a fitted name, or None if the table gives none."""
        return dict(self.sigma).get(name)

    def fitted_fields(self) -> tuple[str, ...]:
        """The ``section.key`` fields set from the data (combinations expanded)."""
        out: list[str] = []
        for n in self.fitted:
            out += COMBINATIONS.get(n, (n,))
        return tuple(dict.fromkeys(out))

    def fitted_through(self, name: str) -> str | None:
        """The fitted name that set field ``name``: itself, a combination, or None."""
        if name in self.fitted:
            return name
        return next((c for c in self.fitted if name in COMBINATIONS.get(c, ())), None)

    def without(self, names: Iterable[str]) -> Provenance:
        """A copy that no longer lists ``names`` (fields changed after the fit) as fitted;
        a combination goes with any field it sets."""
        gone = set(names)
        keep = tuple(n for n in self.fitted if n not in gone and not gone & set(COMBINATIONS.get(n, ())))
        if keep == self.fitted:
            return self
        return dataclasses.replace(self, fitted=keep, sigma=tuple(kv for kv in self.sigma if kv[0] in keep))

    # -- TOML ------------------------------------------------------------------------
    def to_toml(self) -> str:
        """The ``[meta]`` table (and ``[meta.sigma]``); :meth:`from_table` reads it back."""
        lines = ["[meta]", f"schema = {self.schema}", f"source = {_toml_str(self.source)}",
                 f"date = {_toml_str(self.date)}", f"package_version = {_toml_str(self.package_version)}",
                 "recordings = " + _toml_list(self.recordings), "fitted = " + _toml_list(self.fitted)]
        if self.sigma:
            lines += ["", "[meta.sigma]  # 1 sigma of the fitted names"]
            lines += [f"{_toml_str(n)} = {v!r}" for n, v in self.sigma]
        return "\n".join(lines) + "\n"


def _toml_str(text: str) -> str:
    """A TOML basic string."""
    esc = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
    return '"' + "".join(esc.get(c) or (f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
                         for c in text) + '"'


def _toml_list(items: Iterable[str]) -> str:
    items = list(items)
    if len(items) <= 2:
        return "[" + ", ".join(map(_toml_str, items)) + "]"
    return "[\n" + "".join(f"    {_toml_str(i)},\n" for i in items) + "]"


@dataclass(frozen=True)
class Params:
    """A complete parameter set of the rig (SI units), validated on construction.

    Build variants with :meth:`replace` (``p.replace({"pendulum.length": 0.3})``).
    Derived quantities (``J_p``, ``M_eq``, ...) are properties.

    ``meta``: where the set came from (a :class:`Provenance`, the file's ``[meta]``
    table), None for the built-in ``lab1`` set and for sets built in code.  It is
    excluded from ``==`` and ``hash``: two sets with the same physical values are equal
    whatever their provenance (the engine sees only :meth:`to_array`, and a set loaded
    from a file must equal the same values built in code); compare ``p.meta == q.meta``
    to compare provenance.  :meth:`replace` keeps it, minus the fitted names whose value
    it changes; :meth:`with_meta` sets it.
    """

    cart: Cart = field(default_factory=Cart)
    pendulum: Pendulum = field(default_factory=Pendulum)
    motor: Motor = field(default_factory=Motor)
    drive: Drive = field(default_factory=Drive)
    track: Track = field(default_factory=Track)
    world: World = field(default_factory=World)
    sensors: Sensors = field(default_factory=Sensors)
    meta: Provenance | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        for section in SECTIONS:
            _check_section(getattr(self, section), section)
        if self.meta is not None and not isinstance(self.meta, Provenance):
            raise ParameterError(f"Params.meta must be a Provenance or None, got {type(self.meta).__name__}")
        if self.drive.bridge_drop >= self.drive.supply_voltage:
            raise ParameterError(
                f"parameter drive.bridge_drop = {self.drive.bridge_drop!r} V must be below "
                f"drive.supply_voltage = {self.drive.supply_voltage!r} V")
        if self.J_p <= 0.0:
            raise ParameterError("pendulum.mass and pendulum.inertia are both 0: the pendulum has no inertia "
                                 "(J_p = I + m l^2 must be > 0)")

    # -- derived values ------------------------------------------------------------
    @property
    def J_p(self) -> float:
        """Pendulum inertia about the pivot, I + m l^2 [kg m^2]."""
        return self.pendulum.inertia + self.pendulum.mass * self.pendulum.length ** 2

    @property
    def M_eq(self) -> float:
        """Mass the cart equation sees, M + m + J / r^2 [kg]."""
        return self.cart.mass + self.pendulum.mass + self.motor.inertia / self.drive.pulley_radius ** 2

    @property
    def equivalent_length(self) -> float:
        """Length of the simple pendulum with the same small-swing period, J_p / (m l) [m]."""
        return self.J_p / (self.pendulum.mass * self.pendulum.length)

    @property
    def small_swing_period(self) -> float:
        """Small-swing period with the cart held, 2 pi sqrt(J_p / (m g l)) [s]."""
        return 2 * math.pi * math.sqrt(self.J_p / (self.pendulum.mass * self.world.g * self.pendulum.length))

    @property
    def back_emf_damping(self) -> float:
        """Viscous force coefficient of back-EMF with the terminals shorted, k^2 / (R r^2) [N s/m]."""
        return self.motor.k ** 2 / (self.motor.resistance * self.drive.pulley_radius ** 2)

    # -- access by name --------------------------------------------------------------
    def get(self, name: str) -> float:
        """The value of ``section.key``."""
        section, key = self._split(name)
        return getattr(getattr(self, section), key)

    def replace(self, values: Mapping[str, Any] | None = None, **sections: Any) -> "Params":
        """A copy with ``{"section.key": value}`` changed (validated again)."""
        changes: dict[str, dict[str, Any]] = {}
        for name, value in (values or {}).items():
            section, key = self._split(name)
            changes.setdefault(section, {})[key] = value
        new = {s: dataclasses.replace(getattr(self, s), **kv) for s, kv in changes.items()}
        new.update(sections)
        out = dataclasses.replace(self, **new)
        if self.meta is not None and "meta" not in sections:
            # a value changed after the fit is no longer the fitted one
            changed = [n for n in all_names() if out.get(n) != self.get(n)]
            object.__setattr__(out, "meta", self.meta.without(changed))
        return out

    def with_meta(self, meta: Provenance | None) -> Params:
        """The same values with provenance ``meta`` (None: none)."""
        return dataclasses.replace(self, meta=meta)

    def is_guess(self, name: str) -> bool:
        """True if ``section.key`` still holds the built-in default that is a documented
        guess (the lab1 preset's "(a guess)") and ``meta`` does not list it as fitted."""
        section, key = self._split(name)
        f = next(f for f in dataclasses.fields(SECTIONS[section]) if f.name == key)
        if not f.metadata["guess"] or self.get(name) != f.default:
            return False
        return self.meta is None or name not in self.meta.fitted_fields()

    @staticmethod
    def _split(name: str, where: str = "") -> tuple[str, str]:
        section, _, key = name.partition(".")
        cls = SECTIONS.get(section)
        if cls is None or key not in {f.name for f in dataclasses.fields(cls)}:
            raise _unknown(name, where)
        return section, key

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {s: dataclasses.asdict(getattr(self, s)) for s in SECTIONS}

    def to_array(self) -> np.ndarray:
        """The physical parameters packed for the compiled engine, shape (N_PARAMS,)."""
        return np.array([self.get(n) for n in PARAM_NAMES], dtype=np.float64)

    # -- TOML ----------------------------------------------------------------------
    def mark(self, name: str, fitted: Iterable[str] = ()) -> str:
        """What ``to_toml`` writes after a value's comment: "(fitted, +/- s)" for a value
        ``meta`` lists as fitted (with its 1-sigma, or that of the combination that set
        it), "(fitted)" for one in ``fitted`` alone, "(a guess)" for :meth:`is_guess`."""
        through = self.meta.fitted_through(name) if self.meta is not None else None
        if through is not None:
            sd = self.meta.sigma_of(through)
            pm = ("" if sd is None else ", sigma not determined" if math.isnan(sd) else f", +/- {sd:.2g}")
            if through == name:
                return f" (fitted{pm})"
            value = self.equivalent_length if through == "pendulum.equivalent_length" else math.nan
            return f" (fitted through {through} = {value:.6g}{pm})"
        if name in fitted:
            return " (fitted)"
        return " (a guess)" if self.is_guess(name) else ""

    def to_toml(self, header: str = "", fitted: tuple[str, ...] = ()) -> str:
        """The whole set as TOML with units as comments, and ``meta`` as a ``[meta]`` table
        (before the parameters) if set; round-trips through :func:`load_params`.

        fitted: ``section.key`` names determined from data (beside ``meta.fitted``),
        marked "(fitted)"; see :meth:`mark` for the marks.
        """
        fitted = tuple(fitted)
        lines = [f"# {h}" for h in header.splitlines()] if header else []
        if self.meta is not None:
            lines += ([""] if lines else []) + self.meta.to_toml().splitlines()
        for s, cls in SECTIONS.items():
            lines.append(f"\n[{s}]" if lines else f"[{s}]")
            for f in dataclasses.fields(cls):
                value = getattr(getattr(self, s), f.name)
                mark = self.mark(f"{s}.{f.name}", fitted)
                lines.append(f"{f.name} = {value!r}  # {f.metadata['unit']}: {f.metadata['doc']}{mark}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path, header: str = "", fitted: tuple[str, ...] = ()) -> None:
        """Write :meth:`to_toml` to ``path`` (the commands write through
        ``pendulum_twin.outputs.atomic_write``)."""
        Path(path).write_text(self.to_toml(header, fitted))


def from_mapping(data: Mapping[str, Any], base: Params | None = None, where: str = "") -> Params:
    """Params from nested ``{section: {key: value}}`` (e.g. parsed TOML) over ``base``.

    A ``meta`` table becomes the result's :class:`Provenance`; without one the result
    keeps ``base.meta`` (minus the fitted names the data change)."""
    flat: dict[str, Any] = {}
    meta = None
    for section, table in data.items():
        if section == "meta":
            meta = Provenance.from_table(table, where)
            continue
        if not isinstance(table, Mapping):
            raise _unknown(section, where)
        for key, value in table.items():
            Params._split(f"{section}.{key}", where)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                check_physical(f"{section}.{key}", value, where)
            flat[f"{section}.{key}"] = value
    base = base or Params()
    try:
        out = base.replace(flat)
    except ParameterError as exc:
        raise ParameterError(f"{where}{exc}") from None
    return out.with_meta(meta) if meta is not None else out


def _read_toml(path: Path) -> dict:
    # checked by inputs.read_text: a regular UTF-8 file of at most 1 MiB (not a folder, a
    # device, a pipe, UTF-16 or binary), a byte-order mark and CRLF tolerated
    text = read_text(path, "a TOML parameter file", max_bytes=MAX_SMALL_BYTES, error=ParameterError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ParameterError(f"{path}: not valid TOML: nested too deeply") from None


def load_params(path: str | Path, base: Params | None = None) -> Params:
    """Read a TOML parameter file; missing entries come from ``base`` (the lab1 preset).

    Its ``[meta]`` table (optional) becomes ``.meta`` (:class:`Provenance`); a bad field
    or an unknown schema version is a :class:`ParameterError` naming the file and the field.
    :func:`load_params_completed` also says which entries came from ``base``."""
    return load_params_completed(path, base)[0]


def load_params_completed(path: str | Path, base: Params | None = None) -> tuple[Params, list[str]]:
    """:func:`load_params`, and the ``section.key`` names the file did not give (taken from
    ``base``), in file order."""
    path = Path(path)
    data = _read_toml(path)
    given = {f"{s}.{k}" for s, t in data.items() if s != "meta" and isinstance(t, Mapping) for k in t}
    params = from_mapping(data, base, where=f"{path}: ")
    return params, [n for n in all_names() if n not in given]


def parse_assignments(items: Iterable[str]) -> dict[str, float]:
    """``["cart.mass=0.6", ...]`` (the ``--set`` option) -> ``{"cart.mass": 0.6}``."""
    out: dict[str, float] = {}
    for item in items:
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq:
            raise ParameterError(f"assignments: '{item}': expected section.key=VALUE", argument="assignments")
        try:
            Params._split(name, where=f"assignments: '{item}': ")
        except ParameterError as exc:
            raise ParameterError(str(exc), argument="assignments") from None
        try:
            out[name] = float(value)
            if not math.isfinite(out[name]):
                raise ValueError(value)
        except ValueError:
            raise ParameterError(f"assignments: '{item}': value '{value}' is not a finite number",
                                 argument="assignments") from None
    return out


_PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"


def default_preset() -> str:
    """The preset used wherever the user does not choose: ``"rig"`` (the calibrated twin of
    the real rig) if it ships, else ``"lab1"``."""
    return "rig" if "rig" in preset_names() else "lab1"


def preset_names() -> list[str]:
    return ["lab1"] + sorted(p.stem for p in _PRESET_DIR.glob("*.toml"))


def preset(name: str = "lab1") -> Params:
    """A named parameter set.

    ``lab1``: the Lab-1 document's values where it has them (pendulum length 0.35 m, pulley
    radius 0.05 m, the motor constants k = 0.0174 N m/A, R = 8.18 ohm, J = 8.5075e-6 kg m^2,
    B_v = 1.5e-8 N m s/rad, a 12 V supply); documented physical guesses elsewhere (the
    fields marked "a guess" in ``pendulum-twin params``); ``meta`` None. Other presets
    (``rig``, the calibration of the real rig) are TOML files shipped in
    ``pendulum_twin/presets``, with their provenance in ``[meta]``.
    """
    if name == "lab1":
        return Params()
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):
        raise ParameterError(f"preset: {name!r}: unknown preset; available: {', '.join(preset_names())}",
                             argument="preset")
    path = _PRESET_DIR / f"{name}.toml"
    if not path.exists():
        raise ParameterError(f"preset: unknown preset '{name}'; available: {', '.join(preset_names())}",
                             argument="preset")
    return load_params(path, Params())


def stack(params: "Params | Iterable[Params] | np.ndarray") -> np.ndarray:
    """Parameters as the engine's ``(N, N_PARAMS)`` float64 array (N = 1 for a single set)."""
    if isinstance(params, Params):
        return params.to_array()[None, :]
    if isinstance(params, np.ndarray):
        arr = np.ascontiguousarray(params, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != N_PARAMS:
            raise ParameterError(f"parameter array has shape {params.shape}; expected (N, {N_PARAMS})")
        return arr
    return np.stack([p.to_array() for p in params])
