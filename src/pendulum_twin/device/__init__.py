"""The rig as a device: every fact about the ESP32 board and what it is told, in one place.

- :mod:`.clock`: the 25 ms sample period, ``micros()`` and its wrap, power-on, reboot;
- :mod:`.commands`: the rig's keys and the Lab's actions, typed motor commands
  (:class:`~.commands.Pulse`, :class:`~.commands.Voltage`, ``BRAKE``, ``COAST``) and the one
  conversion to the engine's command floats;
- :mod:`.wire`: the serial protocol (lines, commands, the log's columns, the I2C glitch,
  the boot banner) as pure functions on bytes;
- :mod:`.firmware`: the firmware loops (``letters``, ``millis``) as one event-driven model,
  and ``ours`` (the project's own firmware) polled tick by tick;
- :mod:`.ours`: the ``ours`` firmware's core modelled in Python, pass for pass its C++;
- :mod:`.sil`: that C++ core compiled for the PC and loaded (software in the loop);
- :mod:`.plant`: :class:`~.plant.Plant`, the engine behind one object (parameters packed
  once, state held, ``advance``/``read``, status codes raised as errors in one place).

It sits above the engine (physics/, integrate/) and below everything that drives or
reads a rig (sim/, data/, control/, envs/, rig/).
"""
