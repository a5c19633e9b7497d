"""The plant: one rig's physics behind one object, between the compiled engine and its users.

Every part of the twin that advances a single rig step by step (the virtual rig, the
shadow twin beside a live rig, the real-time twin of ``play``, the controllers' loop, the
Lab-1 class) holds a :class:`Plant` instead of calling the compiled rollouts itself:

- the parameters are packed once (``Params.to_array``, the sensor constants
  ``sensors.sensor_array``) when the plant is made or its parameters change;
- the state is held (``plant.state``, shape ``(N_STATE,)``: x [m], x_dot [m/s],
  theta [rad], theta_dot [rad/s], current [A]);
- :meth:`Plant.advance` runs commands (one engine float a step: MODEL.md's ``+/-inf``
  full pulse, ``0`` brake, ``nan`` coast, else volts; typed commands become them in
  :func:`pendulum_twin.device.commands.kernel_value`) in one compiled call, and is the one
  place a status code of the engine becomes an exception
  (:class:`~pendulum_twin.errors.SimulationError`, naming the time and the last finite
  state);
- :meth:`Plant.read` is what the rig's sensors read in a state: the accelerometer's counts
  through the core's accelerations (contact modes included) and the measurement model,
  and the encoder's count;
- :meth:`Plant.warm_up` loads (or compiles) the machine code before real time starts.

The batch form of the same engine (many rigs, one call) stays
:func:`pendulum_twin.sim.rollout.simulate_batch` and :mod:`pendulum_twin.integrate.batch`.
"""

from __future__ import annotations


import numpy as np

from ..checks import positive
from ..errors import ParameterError, SimulationError
from ..integrate import batch
from ..integrate.fixed_step import METHODS
from ..physics import dynamics, sensors
from ..physics.layout import N_STATE, S_I, S_TH, S_THD, S_X, S_XD, STATE_NAMES
from ..physics.params import Params


class Plant:
    """One rig advanced by the compiled engine on a fixed step.

    Parameters
    ----------
    params : Params
        The rig's parameters (dynamics and sensors).
    state : array (N_STATE,) or None
        Initial state; default hanging at rest.
    dt : float
        Physics step [s] (> 0).
    method : {"rk4", "euler"}
        The fixed-step integrator.
    name : str
        What the plant is, for error messages ("the virtual rig", "the live twin").

    Attributes
    ----------
    state : ndarray (N_STATE,)
        The state now (advanced in place).
    t : float
        Time now [s] since the plant was made (the sum of the steps taken).
    steps : int
        Physics steps taken.
    """

    def __init__(self, params: Params, state=None, dt: float = 1e-3, method: str = "rk4",
                 name: str = "the twin"):
        dt = positive("dt", dt, unit="s", argument="dt")
        if method not in METHODS:
            raise ParameterError(f"method '{method}' is not one of {', '.join(METHODS)}", argument="method")
        self.dt = float(dt)
        self.method = method
        self.code = METHODS[method]
        self.name = name
        self.set_params(params)
        self.state = np.zeros(N_STATE) if state is None else np.array(state, dtype=np.float64)
        if self.state.shape != (N_STATE,):
            raise ParameterError(f"state of shape {self.state.shape}: expected ({N_STATE},) "
                                 f"({', '.join(STATE_NAMES)})", argument="state")
        self.steps = 0
        self._t = 0.0
        self._u1 = np.empty(1)
        self._derived = np.empty((1, 6))

    def set_params(self, params: Params) -> None:
        """Take new parameters (packed once here); the state is kept."""
        self.params = params
        self.p = params.to_array()
        self.sa = sensors.sensor_array(params)

    @property
    def t(self) -> float:
        return self._t

    # -- time -------------------------------------------------------------------------
    def _run(self, u, out, substeps: int, dt: float | None):
        u = np.ascontiguousarray(u, dtype=np.float64)
        if out is None:
            out = np.empty((u.shape[0] + 1, N_STATE))
        step = self.dt if dt is None else float(dt)
        bad = batch.rollout_one(self.p, self.state, u, substeps, step, self.code, out)
        return u, out, bad, step

    def advance(self, u, out: np.ndarray | None = None, substeps: int = 1, dt: float | None = None) -> np.ndarray:
        """Run one command per period of ``substeps`` steps; returns the states.

        u : array (n,) of engine command floats;
        out : array (n + 1, N_STATE) to fill (row 0 the state now), or None for a new one;
        dt : this call's step [s] (default the plant's).
        The plant's state becomes the last row.  A run that turns non-finite raises
        SimulationError (the plant keeps its last finite state).
        """
        u, out, bad, step = self._run(u, out, substeps, dt)
        n = u.shape[0] if bad < 0 else bad
        self.state[:] = out[n]
        self.steps += n * substeps
        self._t += n * substeps * step
        if bad >= 0:
            last = ", ".join(f"{nm}={v:.6g}" for nm, v in zip(STATE_NAMES, out[bad]))
            raise SimulationError(f"{self.name} turned non-finite after t = {self._t:.6g} s "
                                  f"(last finite state: {last}); a smaller dt usually cures it")
        return out

    def predict(self, u, out: np.ndarray | None = None, substeps: int = 1, dt: float | None = None) -> np.ndarray:
        """The states :meth:`advance` would give, the plant left as it is (rows past a
        non-finite period are nan)."""
        return self._run(u, out, substeps, dt)[1]

    def warm_up(self) -> None:
        """Run the compiled functions once on scratch data (loads or compiles them), so the
        first real step does not stall; the plant's state is untouched."""
        scratch = np.empty((2, N_STATE))
        self._u1[0] = 0.0
        batch.rollout_one(self.p, self.state.copy(), self._u1, 1, self.dt, self.code, scratch)
        self.read(self.state, 0.0)

    # -- sensors ----------------------------------------------------------------------
    def accelerations(self, state: np.ndarray, u: float) -> tuple[float, float]:
        """(x_ddot [m/s^2], theta_ddot [rad/s^2]) of the core in ``state`` under command u."""
        return accelerations_of(state, u, self.p)

    def read(self, shown: np.ndarray, u_shown: float, noise_x: float = 0.0, noise_z: float = 0.0,
             quantize: bool = True, x: float | None = None) -> tuple[float, float, float]:
        """What the rig's sensors read: (accel x counts, accel z counts, encoder count).

        shown : the state the accelerometer shows (the caller passes the state
            ``sensors.accel_delay`` before the sample: :mod:`pendulum_twin.device.firmware`
            and the loops keep that history), u_shown the command in force then;
        noise_x, noise_z : standard-normal draws (scaled by ``accel_noise``);
        x : the cart position the encoder reads [m] (default the plant's now).
        """
        ax, az = accelerometer_counts_of(shown, u_shown, self.p, self.sa, noise_x, noise_z, quantize)
        enc = float(sensors.encoder_reading(self.state[S_X] if x is None else x, self.sa))
        return ax, az, enc


def accelerations_of(s: np.ndarray, u: float, p: np.ndarray) -> tuple[float, float]:
    """(x_ddot, theta_ddot) of the core for the state s (N_STATE,) under command u: the
    motor current, the contact modes and the equations of motion, as the engine takes them."""
    cur = dynamics.motor_current(s[S_XD], s[S_I], u, p)
    sx, sth = dynamics.friction_modes(s[S_X], s[S_XD], s[S_TH], s[S_THD], cur, p)
    return dynamics.accelerations(s[S_XD], s[S_TH], s[S_THD], cur, p, sx, sth)


def accelerometer_counts_of(s: np.ndarray, u: float, p: np.ndarray, sa: np.ndarray,
                            noise_x: float = 0.0, noise_z: float = 0.0,
                            quantize: bool = True) -> tuple[float, float]:
    """The accelerometer's counts (x, z) for the state s (N_STATE,) it shows under command u
    (:func:`pendulum_twin.physics.sensors.counts_of_state`; ``noise_*`` in standard
    deviations)."""
    return sensors.counts_of_state(s[S_X], s[S_XD], s[S_TH], s[S_THD], s[S_I], u, p, sa, noise_x, noise_z, quantize)


def rollouts(P: np.ndarray, S0: np.ndarray, U: np.ndarray, dt: float, substeps: int = 1,
             method: str = "rk4", out: np.ndarray | None = None,
             num_threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The batch form of :meth:`Plant.predict`: N rigs side by side in one compiled call.

    P (N, N_PARAMS) packed parameters, S0 (N, N_STATE), U (N, n) engine command floats
    per period of ``substeps`` steps of ``dt`` [s]; out (N, n + 1, N_STATE) or None.
    Returns (out, status): status[i] the first period of rig i that turned non-finite
    (its rows on nan) or -1.  A fit or a planner judges a rig that blew up as one more
    candidate, so the batch form reports rather than raises.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    S0 = np.ascontiguousarray(S0, dtype=np.float64)
    U = np.ascontiguousarray(U, dtype=np.float64)
    if out is None:
        out = np.empty((U.shape[0], U.shape[1] + 1, N_STATE))
    status = np.empty(U.shape[0], dtype=np.int64)
    batch.rollout_batch(P, S0, U, int(substeps), float(dt), METHODS[method], out, status, num_threads=num_threads)
    return out, status
