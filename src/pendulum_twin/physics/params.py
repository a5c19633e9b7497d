"""Physical parameters of the rig, the model: frozen dataclasses in SI units, each field
with its unit, allowed range and whether its default is a guess; :class:`Params`, the
whole set, with ``replace`` and the derived values; the provenance it carries.

The names are those of shared/design/MODEL.md: a parameter is addressed as
``section.key`` (``cart.mass``, ``motor.k`` ...) both in a TOML file and on the command
line (``--set pendulum.length=0.3``).  Every value is checked on construction
(:mod:`.param_checks`): a non-finite or non-physical value raises
:class:`~pendulum_twin.errors.ParameterError` naming the parameter, the value and the
allowed range.  Files, presets and ``--set`` are :mod:`.param_files`.

The compiled engine does not see these objects: :meth:`Params.to_array` packs the
physical parameters into a float64 vector whose layout is given by :data:`PARAM_NAMES`
(and the ``P_*`` index constants of :mod:`.layout`), so a batch of N parameter sets is an ``(N, N_PARAMS)``
array.

A set may carry its provenance (:class:`Provenance`, a parameter file's ``[meta]``
table, :data:`~.param_files.META_SCHEMA`): which values were fitted and their 1-sigma,
the recordings, the date, the package version, a free-text source.  It travels with the
set as ``Params.meta`` and is written back by :func:`~.param_files.to_toml`; it never
enters :meth:`Params.to_array` nor ``==``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ParameterError
from .layout import N_PARAMS, PARAM_NAMES
from .param_checks import (
    as_date,
    as_names,
    as_sigma,
    check_consistent,
    check_section,
    meta_error,
    suggest,
    unknown_parameter,
)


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
    bridge_resistance: float = _p(0.0, "ohm", "series resistance of the bridge while driving (R_d: its high side; the brake's loop through the low sides has R alone)", hi=100.0)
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
    # than its micros() stamp; the fit scans it (identify.stages.DELAY_SCAN)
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


def field_of(name: str) -> dataclasses.Field:
    """The dataclass field of ``section.key`` (its metadata: unit, doc, lo, hi, lo_open, guess)."""
    section, key = Params._split(name)
    return next(f for f in dataclasses.fields(SECTIONS[section]) if f.name == key)


#: The ``[meta]`` schema versions :func:`pendulum_twin.sim.param_file.load_params` reads (the one written is the last).
SCHEMA_VERSIONS: tuple[int, ...] = (1,)

#: Names a fit may set that are not fields: a combination and the fields it sets.
#: ``pendulum.equivalent_length`` (J_p / (m l), :attr:`Params.equivalent_length`) sets
#: ``pendulum.length`` and ``pendulum.inertia`` (a uniform rod; ``identify.free.EQ_LENGTH``).
COMBINATIONS: dict[str, tuple[str, ...]] = {
    "pendulum.equivalent_length": ("pendulum.length", "pendulum.inertia"),
}


@dataclass(frozen=True, eq=False)
class Provenance:
    """Where a parameter set came from: a parameter file's ``[meta]`` table (schema 1;
    read and written by :func:`~.param_files.meta_from_table` and
    :func:`~.param_files.meta_to_toml`).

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

    Validated on construction (:mod:`.param_checks`): a wrong type or value raises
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
            raise meta_error(where, "schema", self.schema, "an integer schema version "
                             f"(supported: {', '.join(map(str, SCHEMA_VERSIONS))})")
        if self.schema not in SCHEMA_VERSIONS:
            raise ParameterError(f"{where}meta.schema = {self.schema}: unsupported parameter-file schema version; "
                                 f"supported: {', '.join(map(str, SCHEMA_VERSIONS))}")
        for name in ("source", "package_version"):
            if not isinstance(getattr(self, name), str):
                raise meta_error(where, name, getattr(self, name), "a string")
        set_("date", as_date(self.date, where))
        set_("recordings", as_names(self.recordings, "recordings", where))
        fitted = as_names(self.fitted, "fitted", where)
        valid = set(all_names()) | set(COMBINATIONS)
        for n in fitted:
            if n not in valid:
                raise ParameterError(f"{where}meta.fitted: unknown parameter '{n}'{suggest(n, valid)}")
        set_("fitted", tuple(dict.fromkeys(fitted)))
        set_("sigma", as_sigma(self.sigma, self.fitted, where))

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
            check_section(getattr(self, section), section)
        if self.meta is not None and not isinstance(self.meta, Provenance):
            raise ParameterError(f"Params.meta must be a Provenance or None, got {type(self.meta).__name__}")
        check_consistent(self)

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
        """Length of the simple pendulum with the same small-swing period, J_p / (m l) [m];
        inf for a massless rod (m = 0 with inertia I: gravity gives it no torque)."""
        ml = self.pendulum.mass * self.pendulum.length
        return self.J_p / ml if ml > 0 else math.inf

    @property
    def small_swing_period(self) -> float:
        """Small-swing period with the cart held, 2 pi sqrt(J_p / (m g l)) [s]; inf when
        nothing pulls the rod back (``world.g`` = 0 or ``pendulum.mass`` = 0: no swing)."""
        mgl = self.pendulum.mass * self.world.g * self.pendulum.length
        return 2 * math.pi * math.sqrt(self.J_p / mgl) if mgl > 0 else math.inf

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
        f = field_of(name)
        if not f.metadata["guess"] or self.get(name) != f.default:
            return False
        return self.meta is None or name not in self.meta.fitted_fields()

    @staticmethod
    def _split(name: str, where: str = "") -> tuple[str, str]:
        section, _, key = name.partition(".")
        cls = SECTIONS.get(section)
        if cls is None or key not in {f.name for f in dataclasses.fields(cls)}:
            raise unknown_parameter(name, all_names(), where)
        return section, key

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {s: dataclasses.asdict(getattr(self, s)) for s in SECTIONS}

    def to_array(self) -> np.ndarray:
        """The physical parameters packed for the compiled engine, shape (N_PARAMS,)."""
        return np.array([self.get(n) for n in PARAM_NAMES], dtype=np.float64)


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
