"""Controllers by name, for the command line (``simulate --controller NAME``).

Each entry makes a :class:`~pendulum_twin.control.base.Controller` for a parameter set:

* ``energy-pump``: :class:`~.pump.EnergyPump`, pulses chosen from the readings alone;
* ``lqr``: :class:`~.lqr.LQRBalance` on the true state (a twin-only design study);
* ``swingup-balance``: :class:`~.lqr.SwingUpBalance` on the true state;
* ``pulse-swingup-balance``, ``pulse-swingup``, ``pulse-balance``:
  :class:`~.pulse_mpc.PulseSwingUp` from the readings alone, with the idealised firmware
  of :func:`~.base.run` (any length, no latency); ``live --control`` runs the same on the
  rig's firmware.
"""

from __future__ import annotations

from typing import Callable

from ..errors import ParameterError
from ..physics.param_checks import suggest
from ..physics.params import Params
from .base import Actuation, Controller, StateFeedback
from .lqr import LQRBalance, SwingUpBalance
from .pulse_mpc import PulseSwingUp
from .pump import EnergyPump

CONTROLLERS: dict[str, Callable[[Params], Controller]] = {
    "energy-pump": EnergyPump,
    "lqr": lambda p: StateFeedback(LQRBalance(p), "lqr"),
    "swingup-balance": lambda p: StateFeedback(SwingUpBalance(p), "swingup-balance"),
    "pulse-swingup-balance": lambda p: PulseSwingUp(p, Actuation("twin"), mode="swingup-balance"),
    "pulse-swingup": lambda p: PulseSwingUp(p, Actuation("twin"), mode="swingup"),
    "pulse-balance": lambda p: PulseSwingUp(p, Actuation("twin"), mode="balance"),
}


def make_controller(name: str, params: Params) -> Controller:
    """The controller called ``name`` for ``params``; a ParameterError names the choices."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ParameterError(f"controller {name!r}: unknown{suggest(name, CONTROLLERS) or ''}; "
                             f"the controllers are {', '.join(CONTROLLERS)}", argument="controller") from None
    return factory(params)
