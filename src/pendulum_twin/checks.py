"""Checks of plain values shared by every layer (layer 0: imports only :mod:`.errors`).

One positive-number check for the package, so that a step, a duration or a period given
to the twin, the environments, the Lab class, a controller or a command is refused the
same way: the error names the argument (or flag), the value and what was expected.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import ParameterError, PendulumTwinError


def positive(name: str, value: Any, *, unit: str = "", allow_zero: bool = False,
             error: type[PendulumTwinError] = ParameterError, argument: str | None = None) -> float:
    """``value`` as a float if it is a finite number > 0 (>= 0 with ``allow_zero``).

    name : what the caller calls it: an argument (``"dt"``, message ``dt = 0.0 s: ...``)
        or a command-line flag (``"--duration"``, message ``--duration 0.0 s: ...``).
    unit : the value's unit for the message (``"s"``); "" for none.
    error : the exception class to raise (the caller's kind of error: a
        :class:`~.errors.ParameterError`, a :class:`~.errors.ScheduleError` for a run's
        timing, a :class:`~.errors.LinkError` for the rig's).
    argument : passed on as the error's ``argument`` (the CLI then names the flag).
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not (math.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)):
        shown = f"{name} {value!r}" if name.startswith("--") else f"{name} = {value!r}"
        raise error(f"{shown}{' ' + unit if unit else ''}: expected a {'non-negative' if allow_zero else 'positive'} "
                    "number", argument=argument)
    return v


#: Seeds are unsigned 64-bit integers (the environments' keys are ``uint64``).
SEED_LIMIT = 2 ** 64


def seed(value: Any, argument: str = "seed", count: int = 1,
         error: type[PendulumTwinError] = ParameterError) -> int:
    """``value`` as an int if it is a seed: an integer (not a bool) with ``value + count - 1``
    in [0, 2**64) (``count`` consecutive seeds: a vector environment's s, s + 1, ...)."""
    import numbers
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= int(value) <= SEED_LIMIT - count:
        most = f"2**64 - {count}" if count > 1 else "2**64 - 1"
        raise error(f"{argument} = {value!r:.60}: expected an integer seed from 0 to {most}", argument=argument)
    return int(value)
