"""The Lab-1 ``DigitalTwin`` class, as a thin stateful shell over the compiled core.

Code written against the Lab-1 skeleton (``Digital_twin.py`` of the course) runs
unchanged: the same attribute and method names with the same meanings (docs/lab1.md maps
each one to the core).  The equations are not repeated here: every acceleration comes
from :mod:`pendulum_twin.physics.engine`.

Two modes:

``"physical"`` (the default)
    :meth:`DigitalTwin.step` advances the full coupled core (cart, pendulum, DC motor and
    H-bridge) by ``delta_t`` in compiled sub-steps of at most ``max_physics_dt``.  A key
    press drives the motor at the full supply for its duration and then brakes, as the
    rig's firmware does; a press that arrives while a pulse is running waits for it, as
    the blocking firmware does.  ``future_motor_*`` hold the core's prediction of the
    motor's acceleration, velocity and angle (phi = x / r) for the queued pulses, one
    entry per future step.  The Lab's profile functions compute and return the Lab's
    profiles for comparison but do not move anything.
``"lab1"``
    The Lab's kinematic model: a key press appends the Lab's motor profile
    (:meth:`update_motor_accelerations_real`, or :meth:`update_motor_accelerations` with
    ``profile="predefined"``) to the queue, the cart follows ``x = r phi`` exactly and the
    pendulum is driven by the cart's acceleration ``r alpha`` through the core's
    second equation of motion (no reaction of the pendulum on the cart).  The skeleton's
    bugs are not repeated (see docs/lab1.md).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import cumulative_trapezoid

from ..checks import positive
from ..device.commands import ACTION_MAP, KEY_LENGTHS, KEY_PULSES, idle_command
from ..device.plant import Plant
from ..errors import ParameterError, ScheduleError, SimulationError, require
from ..integrate import fixed_step
from ..physics import dynamics
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.param_files import default_preset, preset
from ..physics.params import Params
from ..sim.schedule import from_pulses
from ..viz.scene import Scene, Style

MODES = ("physical", "lab1")
PROFILES = ("real", "predefined")
INTEGRATORS = ("semi-implicit", "forward")

#: The look of :meth:`DigitalTwin.render` (painted by :mod:`pendulum_twin.viz.scene`).
RENDER_STYLE = Style(background=(255, 255, 255), rail=(0, 0, 0), rail_width=4, stop=(0, 0, 0), stop_shape="dot",
                     stop_size=8, cart=(40, 40, 160), cart_size=(50, 24), cart_outline=2, cart_radius=0,
                     rod=(0, 0, 0), rod_width=5, tip=(160, 40, 40), tip_radius=9)

#: Lab-1 attribute -> parameter (section.key) it stands for.  ``c_c`` is the pivot's dry
#: (Coulomb) torque: the skeleton multiplied it by theta_dot, which is viscous friction.
PARAM_ATTRIBUTES: dict[str, str] = {
    "mc": "cart.mass", "c_cart": "cart.viscous", "mp": "pendulum.mass", "l": "pendulum.length",
    "I": "pendulum.inertia", "c_air": "pendulum.viscous", "c_c": "pendulum.dry",
    "k": "motor.k", "B_v": "motor.viscous", "V_i": "drive.supply_voltage",
    "R_pulley": "drive.pulley_radius", "g": "world.g",
}


#: The longest press :meth:`DigitalTwin.perform_action` takes [ms] (10 s: the cart crosses
#: the track in well under one at full supply).
MAX_PULSE_MS = 10_000


@dataclass(frozen=True)
class MotorProfile:
    """A Lab-1 motor profile sampled at ``t = k delta_t``, k = 0 .. n.

    Attributes
    ----------
    t : (n + 1,) time since the press [s]
    alpha : (n + 1,) motor angular acceleration [rad/s^2]
    omega : (n + 1,) motor angular velocity [rad/s] (cumulative trapezoid, dx = delta_t)
    phi : (n + 1,) motor angle since the press [rad] (cumulative trapezoid of omega)
    """

    t: np.ndarray
    alpha: np.ndarray
    omega: np.ndarray
    phi: np.ndarray

    def to_csv(self, path: str | Path) -> None:
        """The Lab's ``motor_data.csv`` columns: time_s, alpha_m_rad_s2, omega_m_rad_s, theta_m_rad."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time_s", "alpha_m_rad_s2", "omega_m_rad_s", "theta_m_rad"])
            w.writerows(zip(self.t, self.alpha, self.omega, self.phi))


def _param_property(attr: str, name: str) -> property:
    def fget(self) -> float:
        return self._params.get(name)

    def fset(self, value: float) -> None:
        # a new validated Params: a non-physical value raises the core's ParameterError
        try:
            self.params = self._params.replace({name: value})
        except ParameterError as exc:
            raise ParameterError(f"DigitalTwin.{attr}: {exc}") from None

    return property(fget, fset, doc=f"``{name}`` of :attr:`DigitalTwin.params` (Lab-1 name ``{attr}``).")


def _state_property(index: int, doc: str) -> property:
    def fget(self) -> float:
        return float(self._state[index])

    def fset(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"DigitalTwin: state value {value!r} is not a finite number")
        self._state[index] = v
        self._state_changed()

    return property(fget, fset, doc=doc)


class DigitalTwin:
    """The Lab-1 digital twin (see the module docstring for the two modes).

    Parameters
    ----------
    params : the parameter set (default :func:`~pendulum_twin.physics.param_files.default_preset`: the
        calibrated ``rig`` preset when it ships, else ``lab1``; ``preset("lab1")`` for the Lab
        document's values, whose cart rolls on for tens of cm after a press).
    mode : ``"physical"`` (default) or ``"lab1"``.
    delta_t : time step of :meth:`step` [s] (the Lab's 0.005 s).
    profile : lab1 mode: the profile a key press queues, ``"real"`` (the Lab's
        ``update_motor_accelerations_real``, what its ``perform_action`` calls) or
        ``"predefined"`` (Eq. (6), the initial model).
    integrator : lab1 mode: ``"semi-implicit"`` Euler (velocity first; keeps the swing's
        energy bounded) or ``"forward"`` Euler (position first, as the skeleton's step:
        it pumps energy into the swing).
    method : physical mode: the core's integrator, ``"rk4"`` or ``"euler"``.
    max_physics_dt : physical mode: the longest compiled sub-step [s].
    idle : physical mode: driver state between pulses, ``"brake"`` (the firmware) or ``"coast"``.
    a_m : Eq. (6)'s peak motor acceleration [rad/s^2] of the predefined profile (the
        skeleton's 0.05).
    """

    def __init__(self, params: Params | None = None, mode: str = "physical", delta_t: float = 0.005, *,
                 profile: str = "real", integrator: str = "semi-implicit", method: str = "rk4",
                 max_physics_dt: float = 1e-3, idle: str = "brake", a_m: float = 0.05) -> None:
        for value, allowed, what in ((mode, MODES, "mode"), (profile, PROFILES, "profile"),
                                     (integrator, INTEGRATORS, "integrator")):
            if value not in allowed:
                raise ParameterError(f"DigitalTwin: {what} '{value}' is not one of {', '.join(allowed)}")
        if method not in fixed_step.METHODS:
            raise ParameterError(f"DigitalTwin: method '{method}' is not one of {', '.join(fixed_step.METHODS)}")
        self.mode = mode
        self.profile = profile
        self.integrator = integrator
        self.method = method
        self.idle = idle
        self._idle_u = idle_command(idle)
        self._max_physics_dt = positive("DigitalTwin: max_physics_dt", max_physics_dt, unit="s")
        self._delta_t = positive("DigitalTwin: delta_t", delta_t, unit="s")
        self.a_m = a_m
        from ..sim.rollout import params_from
        # a Params or a preset's name, as simulate takes them; anything else names the argument
        self._params = params_from(params) if params is not None else preset(default_preset())
        # the engine behind one object: parameters packed once, the state held (and shown
        # to the Lab's code as _state: the same array)
        self._plant = Plant(self._params, dt=self._delta_t, method=method, name="DigitalTwin: the state")
        self._p = self._plant.p
        self._state = self._plant.state

        # the Lab's bookkeeping
        self.steps = 0
        self.time = 0.0
        self.theta_double_dot = 0.0
        self.currentmotor_acceleration = 0.0
        self.currentmotor_velocity = 0.0
        self.currentmotor_position = 0.0
        self.future_motor_accelerations: list[float] = []
        self.future_motor_velocities: list[float] = []
        self.future_motor_positions: list[float] = []
        self.current_action = 0
        self.click_counter = 0
        self.last_action = "None"
        #: write the Lab's motor_data.csv on every profile computed (None: do not)
        self.motor_data_path: str | None = None

        # rig link of the skeleton (the real serial link is pendulum_twin.rig)
        self.ser = None
        self.device_connected = False

        # the Lab's key map: pygame key codes (= the characters' codes) -> (direction, ms)
        self.actions = {ord(key): ("left" if ms < 0 else "right", abs(ms)) for key, ms in KEY_PULSES.items()}
        self.action_map = list(ACTION_MAP)

        # firmware queue (physical mode): every press, as (press time [s], signed ms)
        self._presses: list[tuple[float, int]] = []
        self._schedule = from_pulses([], idle)
        self._busy_until = -math.inf

        self.screen = None  # the pygame window, opened by the first render()
        self._font = None

    # -- parameters ---------------------------------------------------------------
    @property
    def params(self) -> Params:
        """The parameter set (a frozen :class:`~pendulum_twin.physics.params.Params`)."""
        return self._params

    @params.setter
    def params(self, value: Params) -> None:
        if not isinstance(value, Params):
            raise ParameterError(f"DigitalTwin.params must be a Params, got {type(value).__name__}")
        self._params = value
        self._plant.set_params(value)
        self._p = self._plant.p
        self._state_changed()

    mc = _param_property("mc", "cart.mass")
    c_cart = _param_property("c_cart", "cart.viscous")
    mp = _param_property("mp", "pendulum.mass")
    l = _param_property("l", "pendulum.length")  # noqa: E741 - the Lab's name
    I = _param_property("I", "pendulum.inertia")  # noqa: E741 - the Lab's name
    c_air = _param_property("c_air", "pendulum.viscous")
    c_c = _param_property("c_c", "pendulum.dry")
    k = _param_property("k", "motor.k")
    B_v = _param_property("B_v", "motor.viscous")
    V_i = _param_property("V_i", "drive.supply_voltage")
    R_pulley = _param_property("R_pulley", "drive.pulley_radius")
    g = _param_property("g", "world.g")

    @property
    def delta_t(self) -> float:
        """Time step of :meth:`step` [s]."""
        return self._delta_t

    @delta_t.setter
    def delta_t(self, value: float) -> None:
        self._delta_t = positive("DigitalTwin: delta_t", value, unit="s")
        self._state_changed()

    # -- state ----------------------------------------------------------------------
    theta = _state_property(S_TH, "Pendulum angle [rad], 0 hanging, unwrapped.")
    theta_dot = _state_property(S_THD, "Pendulum angular velocity [rad/s].")
    x_pivot = _state_property(S_X, "Cart (pivot) position [m], 0 at the track centre.")
    x_dot = _state_property(S_XD, "Cart velocity [m/s].")

    @property
    def state(self) -> np.ndarray:
        """The core's state ``[x, x_dot, theta, theta_dot, current]`` (a copy)."""
        return self._state.copy()

    @property
    def cart_acceleration(self) -> float:
        """The cart's acceleration now [m/s^2]: the coupled core's in physical mode,
        ``R_pulley * currentmotor_acceleration`` (x = r phi) in lab1 mode."""
        if self.mode == "lab1":
            return self.R_pulley * self.currentmotor_acceleration
        return float(self._core_outputs(self._state[None, :], np.array([self._command_now()]))[0, 2])

    # -- the Lab's physics -------------------------------------------------------------
    def get_theta_double_dot(self, theta: float, theta_dot: float) -> float:
        """Pendulum angular acceleration [rad/s^2] at (theta, theta_dot), Eq. (2)-(5).

        Gravity, the pivot's viscous and dry friction and the cart term
        ``-(m l / J_p) x_ddot cos(theta)`` with the cart's present acceleration
        (:attr:`cart_acceleration`), from the core's second equation of motion
        (:func:`pendulum_twin.physics.dynamics.pendulum_acceleration`).  In physical mode
        at the present state it equals the coupled solution's theta_ddot.
        """
        return float(dynamics.pendulum_acceleration(self.cart_acceleration, float(theta), float(theta_dot), self._p))

    def update_motor_accelerations(self, direction: str, duration: float) -> MotorProfile:
        """The initial model's predefined profile, Eq. (6), for a press of ``duration`` [s].

        Three phases: ``alpha = -(4 a_m / t1^2) t (t - t1)`` for t < t1 = t_f / 4, 0 up to
        t2 = 3 t_f / 4, then the mirror ``(4 a_m / t1^2) (t - t2) (t - t_f)`` (the listing's
        form: Eq. (9) as printed, ``t (t - t2)``, is not zero at t_f).  Velocity and angle by
        cumulative trapezoid with dx = delta_t.  lab1 mode: queued for :meth:`step`;
        physical mode: only returned.
        """
        sign = _direction(direction)
        t = self._profile_times(duration)
        tf = t[-1] if len(t) > 1 else 0.0
        t1, t2 = tf / 4.0, tf - tf / 4.0
        alpha = np.zeros_like(t)
        if tf > 0.0:
            shape = np.where(t <= t1, -t * (t - t1), np.where(t >= t2, (t - t2) * (t - tf), 0.0))
            alpha = sign * 4.0 * self.a_m / (t1 * t1) * shape
        return self._finish_profile(t, alpha)

    def update_motor_accelerations_real(self, direction: str, duration: float) -> MotorProfile:
        """The Lab's "refined" profile (its section 6 listing) for a press of ``duration`` [s].

        At each sample the bare motor's acceleration of Eq. (15) with T_q = 0,
        ``k (V_i - k w) / (J R) - B_v w / J``, w the speed in the direction of travel,
        shaped by the same three phases; w itself stepped by Euler with delta_t; the lists
        by cumulative trapezoid with dx = delta_t.  (The listing uses the signed w, so a
        left press, w < 0, gets more back-EMF "help" than a right one; here left and right
        mirror each other.)  lab1 mode: queued; physical mode: only returned.
        """
        sign = _direction(direction)
        t = self._profile_times(duration)
        tf = t[-1] if len(t) > 1 else 0.0
        t1, t2 = tf / 4.0, tf - tf / 4.0
        k, R, J = self._params.motor.k, self._params.motor.resistance, self._params.motor.inertia
        B, V = self._params.motor.viscous, self._params.drive.supply_voltage
        if J <= 0.0:
            raise ParameterError("update_motor_accelerations_real needs motor.inertia > 0 (Eq. (15) divides by J)")
        alpha = np.zeros_like(t)
        speed = 0.0  # |omega| in the direction of travel
        # a handful of samples per press (duration / delta_t): the Lab's own recursion
        for n, tn in enumerate(t):
            bare = k * (V - k * speed) / (J * R) - B * speed / J
            if tf <= 0.0:
                a = 0.0
            elif tn < t1:
                a = -4.0 * bare / (t1 * t1) * tn * (tn - t1)
            elif tn < t2:
                a = 0.0
            else:
                a = 4.0 * bare / (t1 * t1) * (tn - t2) * (tn - tf)
            alpha[n] = sign * a
            speed += a * self._delta_t
        return self._finish_profile(t, alpha)

    def _profile_times(self, duration: float) -> np.ndarray:
        d = float(duration)
        if not (math.isfinite(d) and d >= 0.0):
            raise ScheduleError(f"duration = {duration!r} s: must be a finite number >= 0")
        n = int(round(d / self._delta_t))
        return np.arange(n + 1) * self._delta_t

    def _finish_profile(self, t: np.ndarray, alpha: np.ndarray) -> MotorProfile:
        omega = cumulative_trapezoid(alpha, dx=self._delta_t, initial=0.0)
        phi = cumulative_trapezoid(omega, dx=self._delta_t, initial=0.0)
        prof = MotorProfile(t, alpha, omega, phi)
        if self.motor_data_path:
            prof.to_csv(self.motor_data_path)
        if self.mode == "lab1":
            self._queue_profile(prof)
        return prof

    def _queue_profile(self, prof: MotorProfile) -> None:
        """Append a profile after what is queued (the firmware's queue), continuing the
        motor angle of the queue's end, so the three lists stay in step.

        Every profile starts from rest, as in the Lab: a profile's end is where the Lab's
        model stops the motor (the Eq. (15) listing ends near, not at, omega = 0).
        """
        phi0 = self.future_motor_positions[-1] if self.future_motor_positions else self.currentmotor_position
        # sample 0 (t = 0, all zero) is the press itself; step k of the queue ends at t = k delta_t
        self.future_motor_accelerations += list(prof.alpha[1:])
        self.future_motor_velocities += list(prof.omega[1:])
        self.future_motor_positions += list(phi0 + prof.phi[1:])

    def check_prediction_lists(self) -> None:
        """Keep the three future lists the same length (the motor at rest when they end)."""
        n = max(len(self.future_motor_accelerations), len(self.future_motor_velocities),
                len(self.future_motor_positions))
        for lst, fill in ((self.future_motor_accelerations, 0.0), (self.future_motor_velocities, 0.0),
                          (self.future_motor_positions, self.currentmotor_position)):
            lst += [fill] * (n - len(lst))

    # -- actions --------------------------------------------------------------------
    def perform_action(self, direction: str, duration: float) -> None:
        """A key press: a pulse towards ``direction`` ('left' = -x, 'right' = +x) of
        ``duration`` [ms] (0 does nothing).  Physical mode: queued on the driver as the
        firmware does; lab1 mode: the Lab's profile queued for :meth:`step`."""
        sign = _direction(direction)
        try:
            d = float(duration) if not isinstance(duration, bool) else math.nan
        except (TypeError, ValueError):
            d = math.nan
        if not (math.isfinite(d) and d >= 0.0):
            raise ScheduleError(f"perform_action: duration = {duration!r} ms must be a finite number >= 0",
                                argument="duration")
        if d > MAX_PULSE_MS:  # the prediction fills a list per step of the pulse: bounded here
            raise ScheduleError(f"perform_action: duration = {d:g} ms is longer than a press can be; expected "
                                f"at most {MAX_PULSE_MS} ms (the rig's keys are {min(KEY_LENGTHS)}-"
                                f"{max(KEY_LENGTHS)} ms; its own firmware drives at most 1000 ms)",
                                argument="duration")
        if self.device_connected and self.ser is not None:
            self.ser.write(str(int(round(sign * d))).encode())
        if d <= 0.0:
            return
        self.click_counter += 1
        self.last_action = f"{direction.capitalize()} ({duration:g} ms)"
        if self.mode == "lab1":
            if self.profile == "real":
                self.update_motor_accelerations_real(direction, d / 1000.0)
            else:
                self.update_motor_accelerations(direction, d / 1000.0)
            return
        self._presses.append((self.time, int(round(sign * d))))
        self._schedule = from_pulses(self._presses, self.idle)
        start, ms = self._schedule.pulses[-1]
        self._busy_until = start + abs(ms) / 1000.0
        self._predict()

    def perform_action_index(self, action: int) -> None:
        """The Lab's action index (0-8, :attr:`action_map`) as a press."""
        if not 0 <= int(action) < len(self.action_map):
            raise ScheduleError(f"action {action!r}: expected an index 0-{len(self.action_map) - 1}")
        self.current_action = int(action)
        self.perform_action(*self.action_map[int(action)])

    # -- time -----------------------------------------------------------------------
    def step(self):
        """Advance ``delta_t``; returns ``(theta, theta_dot, x_pivot, currentmotor_acceleration)``."""
        if self.mode == "lab1":
            self._step_lab1()
        else:
            self._step_physical()
        self.time += self._delta_t
        self.steps += 1
        return self.theta, self.theta_dot, self.x_pivot, self.currentmotor_acceleration

    def _substeps(self) -> tuple[int, float]:
        n = max(1, math.ceil(self._delta_t / self._max_physics_dt - 1e-9))
        return n, self._delta_t / n

    def _step_physical(self) -> None:
        n, dt = self._substeps()
        u = self._schedule.commands(n, dt, t0=self.time)
        try:
            self._plant.advance(u, dt=dt)
        except SimulationError:
            raise SimulationError(f"DigitalTwin: the state turned non-finite at t = {self.time:.6g} s; "
                                  f"a smaller max_physics_dt or physical parameters usually cure it") from None
        for lst in (self.future_motor_accelerations, self.future_motor_velocities, self.future_motor_positions):
            if lst:
                lst.pop(0)
        r = self.R_pulley
        d = self._core_outputs(self._state[None, :], np.array([self._schedule.value_at(self.time + self._delta_t)]))
        self.currentmotor_acceleration = float(d[0, 2]) / r
        self.currentmotor_velocity = self._state[S_XD] / r
        self.currentmotor_position = self._state[S_X] / r
        self.theta_double_dot = float(d[0, 3])

    def _step_lab1(self) -> None:
        self.check_prediction_lists()
        if self.future_motor_accelerations:
            alpha = self.future_motor_accelerations.pop(0)
            omega = self.future_motor_velocities.pop(0)
            phi = self.future_motor_positions.pop(0)
        else:  # nothing queued: the motor is at rest
            alpha, omega, phi = 0.0, 0.0, self.currentmotor_position
        r = self.R_pulley
        self.currentmotor_acceleration = alpha
        self.currentmotor_velocity = omega
        # the cart follows the motor angle (x = r phi): add the change, not the angle
        self._state[S_X] += r * (phi - self.currentmotor_position)
        self._state[S_XD] = r * omega
        self.currentmotor_position = phi
        th, thd = self._state[S_TH], self._state[S_THD]
        self.theta_double_dot = self.get_theta_double_dot(th, thd)
        dt = self._delta_t
        if self.integrator == "semi-implicit":
            thd = thd + dt * self.theta_double_dot
            th = th + dt * thd
        else:  # the skeleton's order: position with the old velocity
            th, thd = th + dt * thd, thd + dt * self.theta_double_dot
        self._state[S_TH], self._state[S_THD] = th, thd

    # -- physical-mode helpers --------------------------------------------------------
    def _command_now(self) -> float:
        return self._schedule.value_at(self.time) if self.mode == "physical" else self._idle_u

    def _core_outputs(self, states: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.empty((len(states), 6))
        dynamics.outputs(np.ascontiguousarray(states), np.ascontiguousarray(u, dtype=float), self._p, out)
        return out

    def _predict(self) -> None:
        """Fill future_motor_* with the core's prediction until the queue has run out."""
        for lst in (self.future_motor_accelerations, self.future_motor_velocities, self.future_motor_positions):
            lst.clear()
        if self.mode != "physical" or self._busy_until <= self.time:
            return
        n_steps = math.ceil((self._busy_until - self.time) / self._delta_t - 1e-9)
        n, dt = self._substeps()
        u = self._schedule.commands(n_steps * n, dt, t0=self.time)
        out = self._plant.predict(u, dt=dt)
        ends = out[n::n]
        u_next = np.array([self._schedule.value_at(self.time + (j + 1) * self._delta_t) for j in range(n_steps)])
        d = self._core_outputs(ends, u_next)
        r = self.R_pulley
        self.future_motor_accelerations += list(d[:, 2] / r)
        self.future_motor_velocities += list(ends[:, S_XD] / r)
        self.future_motor_positions += list(ends[:, S_X] / r)

    def _state_changed(self) -> None:
        # the prediction of the queued pulses starts from the present state and parameters
        if hasattr(self, "_schedule") and self.mode == "physical" and self._busy_until > self.time:
            self._predict()

    # -- the viewer -----------------------------------------------------------------
    def render(self, theta: float | None = None, x_pivot: float | None = None, last_action: str | None = None):
        """Draw the cart and pendulum in a pygame window (opened on the first call).

        pygame is imported here only; without it this raises MissingExtraError naming the
        ``viewer`` extra.  Returns the window surface.
        """
        pygame = require("pygame", "viewer")
        theta = self.theta if theta is None else float(theta)
        x_pivot = self.x_pivot if x_pivot is None else float(x_pivot)
        if self.screen is None:
            pygame.display.init()
            pygame.font.init()
            self.screen = pygame.display.set_mode((1000, 600))
            pygame.display.set_caption("pendulum-twin: Lab-1 DigitalTwin")
            self._font = pygame.font.Font(None, 24)
        scr = self.screen
        # 400 pixels per metre, the pivot's height 330 px down; the rod drawn 2 l long
        scene = Scene(self._params.track.half_length, self.l, (0, 0, 1000, 600), scale=400.0, origin=(500, 330))
        scene.draw(scr, x_pivot, theta, RENDER_STYLE)
        lines = [f"t = {self.time:.2f} s   mode = {self.mode}",
                 f"theta = {math.degrees(theta) % 360:.1f} deg   theta_dot = {self.theta_dot:.2f} rad/s",
                 f"x = {100 * x_pivot:.1f} cm   motor accel = {self.currentmotor_acceleration:.1f} rad/s^2",
                 f"last action: {last_action or self.last_action}   presses: {self.click_counter}"]
        for n, text in enumerate(lines):
            scr.blit(self._font.render(text, True, (0, 0, 0)), (20, 15 + 22 * n))
        pygame.display.flip()
        return scr

    def close(self) -> None:
        """Close the window if render() opened one."""
        if self.screen is not None:
            import pygame
            pygame.display.quit()
            self.screen = None


def _direction(direction: str) -> int:
    if direction == "left":
        return -1
    if direction == "right":
        return 1
    raise ScheduleError(f"direction {direction!r}: expected 'left' (towards -x) or 'right' (towards +x)")
