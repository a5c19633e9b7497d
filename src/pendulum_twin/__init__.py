"""pendulum-twin: a digital twin of the Lab-1 cart-pendulum rig (see README.md).

The public names are imported on first use (PEP 562), so ``pendulum-twin --help`` and
the command-line parser start without numba, scipy or matplotlib."""

from ._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()  # before any compiled module is imported

from .errors import ParameterError, RecordingError, ScheduleError, SimulationError

#: public name -> the module that defines it
_LAZY = {
    "energy": ".physics.dynamics", "linearize": ".physics.dynamics", "momentum": ".physics.dynamics",
    "Params": ".physics.params", "load_params": ".physics.params", "preset": ".physics.params",
    "simulate": ".sim.rollout", "simulate_batch": ".sim.rollout",
    "Schedule": ".sim.schedule", "parse_actions": ".sim.schedule", "parse_keys": ".sim.schedule",
    "parse_voltage": ".sim.schedule", "Trajectory": ".sim.trajectory",
}

__all__ = ["Params", "preset", "load_params", "simulate", "simulate_batch", "Trajectory",
           "Schedule", "parse_keys", "parse_actions", "parse_voltage", "energy", "momentum",
           "linearize", "ParameterError", "RecordingError", "ScheduleError", "SimulationError"]
#: the one place the version is written (pyproject.toml reads it: [tool.setuptools.dynamic])
__version__ = "0.1.0"


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'pendulum_twin' has no attribute {name!r}")
    import importlib
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
