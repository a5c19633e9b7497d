"""The package's version, written once (layer 0: imports nothing).

``pyproject.toml`` reads it (``[tool.setuptools.dynamic] version = {attr = ...}``), the
package root re-exports it as ``pendulum_twin.__version__``, and a parameter file's
``[meta] package_version`` and a CSV's ``# package_version:`` line take it from here, so
``physics`` and ``outputs`` need not import the package root (which is above them).
"""

__version__ = "0.1.0"
