"""Public names imported on first use (PEP 562), for the packages whose import must stay
cheap: ``import pendulum_twin`` and ``pendulum_twin.envs`` load numba, scipy and
gymnasium only when a name that needs them is first touched."""

from __future__ import annotations

import importlib
from typing import Any, Callable


def lazy_attributes(package: str, table: dict[str, str],
                    namespace: dict[str, Any]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level ``__getattr__`` and ``__dir__`` of ``package``: a name of
    ``table`` (name -> relative module) is imported from its module on first use and kept
    in ``namespace`` (the package's ``globals()``); any other is an AttributeError."""

    def __getattr__(name: str) -> Any:
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(table))

    return __getattr__, __dir__
