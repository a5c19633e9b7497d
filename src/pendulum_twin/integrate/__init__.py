"""Integration methods behind one interface: ``simulate(..., method=NAME)``.

* ``euler``: semi-implicit Euler, the Lab-1 scheme, order 1 (compiled); symplectic only
  with the cart held (the coupled mass matrix depends on theta);
* ``rk4``: classic Runge-Kutta, order 4 between switching instants (compiled);
* ``reference``: scipy's adaptive DOP853 with event handling (:mod:`.reference`).

The fixed-step methods live in :mod:`pendulum_twin.physics.engine` because they must be
compiled together with the equations; see its docstring for how dry friction, the end
stops and the inductance are integrated.
"""

METHOD_NAMES = ("rk4", "euler", "reference")
