"""Checks of parameter values: each field's type and allowed range, the magnitude a file may
give, the fields of a ``[meta]`` table; each failure a :class:`~pendulum_twin.errors.ParameterError`
naming the parameter (or ``meta.<field>``), its value and what was expected.

This module imports nothing of the model: the model (:mod:`.params`) hands it its frozen
section dataclasses, whose fields carry their unit and range as metadata (``unit``,
``lo``, ``hi``, ``lo_open``), so the model runs these checks on construction without an
import cycle.
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ParameterError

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
    "drive.bridge_resistance": 1e3,
    "track.half_length": 100.0, "world.g": 1e3,
    "sensors.accel_counts_per_g": 1e7, "sensors.accel_x_offset": 1e7, "sensors.accel_z_offset": 1e7,
    "sensors.accel_noise": 1e7, "sensors.encoder_metres_per_count": 1.0,
}


def suggest(name: str, valid) -> str:
    """"; did you mean a, b?" for the valid names closest to ``name`` ("" if none is close)."""
    close = difflib.get_close_matches(name, sorted(valid), n=3, cutoff=0.5)
    return f"; did you mean {', '.join(close)}?" if close else ""


def unknown_parameter(name: str, valid: Iterable[str], where: str = "") -> ParameterError:
    """The error for an unknown ``section.key`` ``name``: the closest of ``valid`` (every
    valid name, in file order), or all of them when none is close."""
    valid = list(valid)
    hint = suggest(name, valid) or f"; valid names: {', '.join(valid)}"
    return ParameterError(f"{where}unknown parameter '{name}'{hint}")


def check_section(obj: Any, section: str) -> None:
    """Check (and store as float) every field of the frozen section dataclass ``obj``
    (``section``: its name in ``section.key``): a real number, finite, inside the field's
    [lo, hi] and at most :data:`NUMERIC_MAX` in magnitude."""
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


def check_physical(name: str, value: float, unit: str, where: str = "") -> None:
    """Raise ParameterError if ``section.key`` = ``value`` is beyond :data:`PHYSICAL_MAX`
    (a value read from a parameter file; code may go further, e.g. a 1e12 kg cart holds it).
    ``unit``: the field's unit, for the message."""
    cap = PHYSICAL_MAX.get(name, DEFAULT_MAX)
    if abs(value) > cap:
        key = name.split(".")[-1]
        raise ParameterError(f"{where}parameter {name} = {value!r} [{unit}] is beyond the physical range of a "
                             f"lab rig; expected |{key}| <= {cap:g} {unit}")


def check_consistent(params: Any) -> None:
    """The checks across fields of a whole set (a :class:`~.params.Params`): the bridge
    drop below the supply voltage, a pendulum with inertia about its pivot."""
    if params.drive.bridge_drop >= params.drive.supply_voltage:
        raise ParameterError(
            f"parameter drive.bridge_drop = {params.drive.bridge_drop!r} V must be below "
            f"drive.supply_voltage = {params.drive.supply_voltage!r} V")
    if params.J_p <= 0.0:
        raise ParameterError("pendulum.mass and pendulum.inertia are both 0: the pendulum has no inertia "
                             "(J_p = I + m l^2 must be > 0)")


def check_swing(params: Any, purpose: str, argument: str | None = None) -> None:
    """Refuse a parameter set whose rod has no small swing (``m g l`` = 0: ``world.g`` = 0,
    a level table, or ``pendulum.mass`` = 0, a massless rod) for a ``purpose`` whose
    formulas need one: a swing's period (a recording's segments, the validation's
    theory), a balance about upright (LQR, whose linearisation has no gravity term).
    Both zeros are inside their fields' allowed ranges ([0, inf)) and the plain
    simulation runs with them (the period is then inf); this names what cannot."""
    m, g, length = params.pendulum.mass, params.world.g, params.pendulum.length
    if m * g * length > 0.0:
        return
    zero = ", ".join(f"{n} = {v:g} {u}" for n, v, u in (("world.g", g, "m/s^2"), ("pendulum.mass", m, "kg"))
                     if v == 0.0)
    raise ParameterError(f"parameter {zero}: allowed for a simulation (the range is [0, inf)), but {purpose} "
                         "needs a rod that swings: m g l > 0 (a restoring torque); expected a positive value",
                         argument=argument)


# -- the fields of a [meta] table (Provenance) ------------------------------------------

def meta_error(where: str, name: str, value: Any, expected: str) -> ParameterError:
    return ParameterError(f"{where}meta.{name} = {value!r} ({type(value).__name__}): expected {expected}")


def as_date(value: Any, where: str) -> str:
    if isinstance(value, (datetime.date, datetime.time)):  # TOML dates (datetime is a date)
        return value.isoformat()
    if not isinstance(value, str):
        raise meta_error(where, "date", value, "an ISO 8601 date string such as \"2026-12-15\"")
    if value:
        try:
            datetime.datetime.fromisoformat(value)
        except ValueError:
            raise meta_error(where, "date", value, "an ISO 8601 date such as \"2026-12-15\" "
                                                    "or 2026-12-15T02:41:10+00:00") from None
    return value


def as_names(value: Any, field_name: str, where: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)) or \
            not all(isinstance(v, str) for v in value):
        raise meta_error(where, field_name, value, "an array of strings")
    return tuple(value)


def as_sigma(sigma: Any, fitted: tuple[str, ...], where: str = "") -> tuple[tuple[str, float], ...]:
    """``meta.sigma`` (pairs or a mapping) -> ``((name, 1-sigma), ...)``: each name one of
    ``fitted``, each value a number >= 0 or nan (not determined)."""
    if isinstance(sigma, Mapping):
        sigma = tuple(sigma.items())
    elif not isinstance(sigma, (list, tuple)) or not all(
            isinstance(kv, (list, tuple)) and len(kv) == 2 and isinstance(kv[0], str) for kv in sigma):
        raise meta_error(where, "sigma", sigma, 'a table of name = number ("cart.mass" = 0.057)')
    out = []
    for name, value in sigma:
        if name not in fitted:
            raise ParameterError(f"{where}meta.sigma: '{name}' is not listed in meta.fitted "
                                 f"({', '.join(fitted) or 'empty'})")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                or not (value >= 0 or math.isnan(value)):
            raise ParameterError(f"{where}meta.sigma.{name} = {value!r} ({type(value).__name__}): "
                                 "expected a number >= 0 (its 1-sigma uncertainty; nan: not determined)")
        out.append((name, float(value)))
    return tuple(out)
