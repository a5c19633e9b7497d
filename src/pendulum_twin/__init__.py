"""pendulum-twin: a digital twin of the Lab-1 cart-pendulum rig (see README.md)."""

from ._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()  # before any compiled module is imported

from .errors import ParameterError, RecordingError, ScheduleError, SimulationError
from .physics.dynamics import energy, linearize, momentum
from .physics.params import Params, load_params, preset
from .sim.rollout import simulate, simulate_batch
from .sim.schedule import Schedule, parse_actions, parse_keys, parse_voltage
from .sim.trajectory import Trajectory

__all__ = ["Params", "preset", "load_params", "simulate", "simulate_batch", "Trajectory",
           "Schedule", "parse_keys", "parse_actions", "parse_voltage", "energy", "momentum",
           "linearize", "ParameterError", "RecordingError", "ScheduleError", "SimulationError"]
__version__ = "0.1.0"
