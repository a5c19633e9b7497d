"""The fit's free parameters: their names (one virtual name among them), scales and bounds.

``pendulum.equivalent_length`` (J_p / (m l)) is what a swing determines; setting it sets
``pendulum.length`` and ``pendulum.inertia`` (a uniform rod).  Every other name is a
``section.key`` of :mod:`pendulum_twin.physics.params`.
"""

from __future__ import annotations

import dataclasses

from ..errors import ParameterError
from ..physics.param_checks import suggest
from ..physics.params import SECTIONS, Params, all_names

#: the pendulum's equivalent length J_p / (m l): a virtual free name (sets length and inertia)
EQ_LENGTH = "pendulum.equivalent_length"

#: Free parameters of the default fit and their typical scale (for the optimizer).
#: The pivot's viscous term is left out by default (fixed at 0, free it with --free): over
#: these swings it trades off against dry friction and drag, and a fit on the 90-degree
#: swing with it extrapolates worse to the 180-degree one (angle rms 0.12 vs 0.07 rad);
#: the fit on both swings drives it to zero anyway.  Coulomb + quadratic drag is the
#: ball-bearing pivot in air.
PENDULUM_FREE = (EQ_LENGTH, "pendulum.dry", "pendulum.drag", "sensors.accel_radius")
#: With the reflected rotor inertia small beside the cart (J / r^2 << M, which the quick
#: stops demand: freeing r with the datasheet k, R, J gives a 2 kg M_eq and twice the
#: cost), the braked or driven cart obeys, per unit of its effective mass M_eq,
#: xdd = F_s / M_eq - (D / M_eq) xd - (F_c / M_eq) sign(xd) with stall force
#: F_s = (k / r) V_s / R and back-EMF damping D = (k / r)^2 / R: three ratios, three free
#: names.  r stays at the lab1 0.05 m and k carries k / r (a geared motor's torque
#: constant at the output shaft); cart.mass sets the time constant M_eq / D (the rig
#: stops within ~60 ms); cart.dry the stop.  The bridge drop is fixed at 0: freed, it
#: went to that bound (the pulses ask for more stall force per damping than V_s r / k
#: allows at the lab1 cart mass), and with cart.mass free it would only trade off
#: against k.  The pendulum's mass m stays fixed: it sets the scale (M_eq / m is what
#: the coupling could tell, and these recordings hardly do).
DRIVE_FREE = ("motor.k", "cart.mass", "cart.dry")
DEFAULT_FREE = PENDULUM_FREE + DRIVE_FREE
#: The drive with its braking apart (issue 24, item 3): DRIVE_FREE and the bridge's series
#: resistance while it drives (``drive.bridge_resistance``, MODEL.md: braked, the motor's
#: terminals are shorted through the bridge's low sides, R alone), a fourth ratio the
#: pulses fix, the braked cart's damping over the driven one's.  On the shared rig it
#: predicts a session's later presses from its first ones far better, while a file of
#: another session held out is predicted no better (docs/calibration.md,
#: benchmarks/pulse_response.py); it trades off with the cart's dry friction, and a fit
#: started at 0 stays near 0 (start it from a few ohm: ``--set
#: drive.bridge_resistance=9``).  Not in DEFAULT_FREE (that would change every fit with a
#: pulse and the shipped preset).  ``fit --free`` with these names, or
#: ``free=DRIVE_SPLIT_FREE``.
DRIVE_SPLIT_FREE = DRIVE_FREE + ("drive.bridge_resistance",)

def default_free(pulses: bool, base=None) -> tuple[str, ...]:
    """The free names of a fit not told which (``fit`` without ``--free``):
    :data:`DEFAULT_FREE` with a pulse recording, else :data:`PENDULUM_FREE`; and the
    pivot's viscous term too when ``base`` (the given parameters) has one.  The default
    model's pivot has none (Coulomb + air drag, above); a given non-zero value (the lab1
    preset's 1e-3 N m s, a document's guess) kept as it is would hold the fit to a decay
    the recording may not show (the rig's swing loses less than that term alone would
    take), so the recording's decay decides its share instead (tests/test_fit_start.py)."""
    free = DEFAULT_FREE if pulses else PENDULUM_FREE
    if base is not None and base.pendulum.viscous != 0.0:
        free = free + ("pendulum.viscous",)
    return free


def _typical(name: str) -> float:
    return {EQ_LENGTH: 0.3, "pendulum.viscous": 1e-4, "pendulum.dry": 1e-3, "pendulum.drag": 1e-4,
            "sensors.accel_radius": 0.3, "motor.k": 0.02, "drive.pulley_radius": 0.005, "cart.dry": 1.0,
            "drive.bridge_drop": 1.0, "cart.viscous": 1.0, "motor.inertia": 1e-6, "motor.resistance": 5.0,
            "motor.inductance": 1e-3, "cart.mass": 0.5, "drive.bridge_resistance": 5.0}.get(name, 1.0)


def _bounds(name: str, base: Params) -> tuple[float, float]:
    if name == EQ_LENGTH:
        return 0.02, 5.0
    if name == "drive.bridge_drop":
        return 0.0, 0.9 * base.drive.supply_voltage
    section, key = name.split(".")
    f = {f.name: f for f in dataclasses.fields(SECTIONS[section])}[key]
    lo, hi = f.metadata["lo"], f.metadata["hi"]
    if f.metadata["lo_open"]:
        lo = max(lo, 1e-9)
    return lo, hi


#: Sections (and sensor constants) whose values only a moving cart shows: without a
#: recording with a pulse the cart stays braked, and the data say nothing about them.
CART_SECTIONS = ("cart", "motor", "drive", "track")
CART_SENSORS = ("sensors.encoder_metres_per_count",)


def needs_pulses(name: str) -> bool:
    """Whether a free name is seen only when the drive moves the cart (a pulse recording)."""
    return name.split(".")[0] in CART_SECTIONS or name in CART_SENSORS


def check_free(free) -> tuple[str, ...]:
    """The free names, stripped and deduplicated; unknown names, an empty list, or the
    equivalent length together with what it sets, are a ParameterError."""
    given = list(free)
    names = tuple(dict.fromkeys(n.strip() for n in given if n.strip()))
    if not names:
        shown = ",".join(given)
        raise ParameterError(f"free: no parameter to fit (got '{shown}'); name at least one, e.g. "
                             f"{EQ_LENGTH} or motor.k", argument="free")
    valid = set(all_names()) | {EQ_LENGTH}
    for n in names:
        if n not in valid:
            raise ParameterError(f"free: unknown parameter '{n}'{suggest(n, valid)}", argument="free")
    if EQ_LENGTH in names and ("pendulum.length" in names or "pendulum.inertia" in names):
        raise ParameterError(f"free: {EQ_LENGTH} sets pendulum.length and pendulum.inertia; do not free them too",
                             argument="free")
    return names


def get_value(p: Params, name: str) -> float:
    return p.equivalent_length if name == EQ_LENGTH else p.get(name)


def field_values(names, values, pendulum_mass: float) -> dict:
    """The ``section.key`` fields that free values set: ``{field: value}``.

    Each name sets itself, except the equivalent length J_p / (m l) [m], which sets
    ``pendulum.length`` (3/4 of it) and ``pendulum.inertia`` (m l^2 / 3, ``pendulum_mass``
    m [kg]): a uniform rod.  ``values`` are floats (one set) or arrays (many sets at once,
    one array per name, e.g. the rows of a fit's batch), with the same arithmetic.
    """
    changes = {}
    for n, v in zip(names, values):
        if n == EQ_LENGTH:
            l = 0.75 * v
            changes["pendulum.length"] = l
            changes["pendulum.inertia"] = pendulum_mass * l * l / 3.0
        else:
            changes[n] = v
    return changes


def apply_values(base: Params, names, values) -> Params:
    """``base`` with the free parameters set (the equivalent length sets l and I)."""
    return base.replace(field_values(names, [float(v) for v in values], base.pendulum.mass))
