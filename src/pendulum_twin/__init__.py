"""pendulum-twin: a digital twin of the Lab-1 cart-pendulum rig (see README.md).

The public names are imported on first use (PEP 562), so ``pendulum-twin --help`` and
the command-line parser start without numba, scipy or matplotlib."""

from typing import TYPE_CHECKING

from ._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()  # before any compiled module is imported

from ._lazy import lazy_attributes
from .errors import ParameterError, RecordingError, ScheduleError, SimulationError

#: public name -> the module that defines it
_LAZY = {
    "energy": ".physics.dynamics", "linearize": ".physics.dynamics", "momentum": ".physics.dynamics",
    "Params": ".physics.params", "load_params": ".sim.param_file", "preset": ".physics.param_files",
    "simulate": ".sim.rollout", "simulate_batch": ".sim.rollout",
    "Schedule": ".sim.schedule", "parse_actions": ".sim.schedule", "parse_keys": ".sim.schedule",
    "parse_voltage": ".sim.schedule", "Trajectory": ".sim.trajectory",
}

__all__ = ["Params", "preset", "load_params", "simulate", "simulate_batch", "Trajectory",
           "Schedule", "parse_keys", "parse_actions", "parse_voltage", "energy", "momentum",
           "linearize", "ParameterError", "RecordingError", "ScheduleError", "SimulationError"]
from ._version import __version__  # noqa: F401 - written once, in _version.py (pyproject.toml reads it there)

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())

if TYPE_CHECKING:  # what type checkers see of the lazy names (tests/test_typing.py keeps _LAZY and this equal)
    from .physics.dynamics import energy, linearize, momentum
    from .physics.param_files import preset
    from .physics.params import Params
    from .sim.param_file import load_params
    from .sim.rollout import simulate, simulate_batch
    from .sim.schedule import Schedule, parse_actions, parse_keys, parse_voltage
    from .sim.trajectory import Trajectory


# --- the Gymnasium ids (issue 15) --------------------------------------------------------
# ``import pendulum_twin`` makes ``gymnasium.make("pendulum_twin/Voltage-v0")`` work, but
# importing gymnasium costs about 0.2 s (numpy with it), eight times this package's own
# import and what ``pendulum-twin --help`` should not pay.  Hence: gymnasium already
# imported -> register now; installed but not imported -> register right after its
# import; not installed -> nothing.  Registering imports no environment (string entry
# points and the specs of envs/specs.py, in envs/__init__.py).

class _RegisterAfterGymnasium:
    """A one-shot ``sys.meta_path`` finder: gymnasium's own spec, whose loader registers
    the ids once gymnasium's ``__init__`` has run."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util
        import sys

        sys.meta_path.remove(self)  # once; and the lookup below must not find this finder
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def exec_then_register(module):
                exec_module(module)
                try:
                    _register_gym_envs()
                except Exception as exc:  # noqa: BLE001 - never break the user's import of gymnasium
                    import warnings
                    warnings.warn(f"pendulum_twin: its Gymnasium environments are not registered ({exc!r}); "
                                  "import pendulum_twin.envs to see why", RuntimeWarning, stacklevel=2)

            spec.loader.exec_module = exec_then_register
        return spec


def _register_gym_envs() -> None:
    import importlib

    importlib.import_module(".envs", __name__)  # registers (envs/__init__.py)


def _register_when_gymnasium_loads() -> None:
    import sys

    if "gymnasium" in sys.modules:
        if sys.modules["gymnasium"] is not None:  # None: blocked on purpose
            _register_gym_envs()
        return
    import importlib.util

    if importlib.util.find_spec("gymnasium") is not None:
        sys.meta_path.insert(0, _RegisterAfterGymnasium())


_register_when_gymnasium_loads()
