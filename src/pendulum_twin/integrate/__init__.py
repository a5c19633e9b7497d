"""Integration methods behind one interface: ``simulate(..., method=NAME)``.

* ``euler``: semi-implicit Euler, the Lab-1 scheme, order 1 (compiled, :mod:`.fixed_step`);
* ``rk4``: classic Runge-Kutta, order 4 between and through switching instants
  (compiled, :mod:`.fixed_step`; orders declared in ``fixed_step.ORDER``);
* ``reference``: scipy's adaptive DOP853 between exactly located events, on the same
  compiled contact code (:mod:`.reference`).

:mod:`.batch` runs the fixed-step methods over one rig or N rigs in parallel.
"""

METHOD_NAMES = ("rk4", "euler", "reference")
