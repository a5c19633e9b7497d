"""The play window's input: the keys a :class:`~.viewer.Viewer` reacts to, and scripted presses.

:class:`KeysMixin` handles one pygame event (the rig's keys, the digits 0-8, r restart,
p pause, c/F5 record, g autopilot, Esc); :func:`key_event` makes the KEYDOWN event that
:func:`~.play_loop.run_play` posts for a scripted press, the same path as a keyboard's.
"""

from __future__ import annotations

import numpy as np

from ..device.commands import ACTION_PULSES, KEY_PULSES
from ..errors import require


class KeysMixin:
    """Key handling of :class:`~.viewer.Viewer` (its ``pg``, ``twin``, ``strip``, the
    recording methods of :class:`~.play_recording.RecordingMixin`)."""

    # -- events --------------------------------------------------------------------------
    def key_name(self, event) -> str:
        """The character of a KEYDOWN event ('a', ';', '5', 'escape', 'f5' ...)."""
        pg = self.pg
        uni = getattr(event, "unicode", "") or ""
        if uni and uni.isprintable() and uni != " ":
            return uni.lower()
        name = pg.key.name(event.key)
        if name.startswith("[") and name.endswith("]"):  # keypad digits: "[5]"
            name = name[1:-1]
        return name.lower()

    def handle(self, event) -> None:
        """React to one pygame event (quit, keys)."""
        pg = self.pg
        if event.type == pg.QUIT:
            self.quit = True
            return
        if event.type != pg.KEYDOWN:
            return
        if event.key == pg.K_ESCAPE:
            self.quit = True
            return
        if event.key == pg.K_F5:
            self.toggle_recording()
            return
        name = self.key_name(event)
        t = getattr(event, "sim_time", None)  # scripted presses carry their exact time
        if name in KEY_PULSES:
            self.twin.press_key(name, t)
        elif len(name) == 1 and name.isdigit() and int(name) < len(ACTION_PULSES):
            self.twin.press_action(int(name), t)
        elif name == "r":
            self.restart()
        elif name == "p":
            self.paused = not self.paused
        elif name == "c":
            self.toggle_recording()
        elif name == "g":
            self.toggle_autopilot()

    def toggle_autopilot(self) -> None:
        """Hand the rig to the pulse controller (swing-up and balance with the rig's own
        keys, :class:`~pendulum_twin.control.pulse_mpc.PulseSwingUp`), or take it back."""
        if self.autopilot is not None:
            self.autopilot = None
            return
        from ..control.autopilot import Autopilot
        from ..control.base import Actuation
        from ..control.pulse_mpc import PulseSwingUp
        self.autopilot = Autopilot(self.twin, PulseSwingUp(self.twin.params, Actuation("letters")))

    def restart(self) -> None:
        """Back to the initial state at t = 0; a running recording continues in a new file."""
        recording = self.recorder is not None
        self.stop_recording()
        self.twin.reset()
        if self.autopilot is not None:
            self.autopilot.reset()
        self.strip.clear()
        self._push_strip(np.array([self.twin.t]), self.twin.state.reshape(1, -1))
        self.restarts += 1
        if recording:
            self.start_recording()


def _key_event(pg, key: str, t_press: float | None = None):
    """A KEYDOWN event for one of the rig's keys, a digit, or r/p/c (as a keyboard sends it)."""
    codes = {";": pg.K_SEMICOLON}
    code = codes.get(key, pg.key.key_code(key) if len(key) == 1 else pg.key.key_code(key))
    attrs = dict(key=code, unicode=key if len(key) == 1 else "", mod=0, scancode=0)
    if t_press is not None:
        attrs["sim_time"] = float(t_press)
    return pg.event.Event(pg.KEYDOWN, attrs)


def key_event(key: str, t_press: float | None = None):
    """Public form of the KEYDOWN event :func:`run_play` posts for a scripted press."""
    return _key_event(require("pygame", "viewer"), key, t_press)
