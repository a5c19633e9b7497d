"""Checks of the twin against theory: what ``pendulum-twin validate`` runs.

Every check simulates one scenario with the compiled core and compares one number with a
value derived by hand from the equations of MODEL.md (never with a number the code
printed before).  The derivations are in docs/validation.md; each check's docstring
names its formula.

- :mod:`.theory`: the closed-form results, from the parameters alone;
- :mod:`.checks`: the checks, the :class:`Check` row (name, theory, simulated, error,
  tolerance, pass), :data:`CHECKS` and :func:`run_checks`;
- :mod:`.report`: report.md, report.html and the figures (matplotlib is imported only
  there, and only when a report is written).

Test hook: ``run_checks(sim_params=f)`` runs every simulation with ``f(params)`` while the
theory keeps the true parameters, so a test can show that a check fails when the physics
the simulator sees is wrong.
"""

from __future__ import annotations

from . import theory
from .checks import (
                     CHECKS,
                     Check,
                     Context,
                     ParamsHook,
                     Plot,
                     frictionless,
                     run_checks,
)
from .report import check_table, prepare_out_dir, write_report
from .theory import (
                     cart_response,
                     dry_loss_per_period,
                     log_decrement,
                     period_free,
                     period_free_small,
                     period_held,
                     stiction_edge,
)

__all__ = [
    "CHECKS", "Check", "Context", "ParamsHook", "Plot", "cart_response", "check_table", "dry_loss_per_period",
    "frictionless", "log_decrement", "period_free", "period_free_small", "period_held",
    "prepare_out_dir", "run_checks", "stiction_edge", "theory", "write_report",
]
