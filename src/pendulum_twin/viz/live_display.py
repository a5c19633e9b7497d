"""What ``pendulum-twin live`` shows: the display protocol and the headless status lines.

A display is anything with ``update(status) -> keys``, ``close()`` and ``closed``
(:class:`ShadowDisplay`): the window (:class:`~.shadow_window.ShadowWindow`, pygame) or,
with ``--headless``, :class:`HeadlessDisplay`, which prints the session's status line
every ``every`` seconds.  ``status`` is a :class:`~pendulum_twin.rig.session.LiveStatus`
(read by duck typing: nothing here imports ``rig``).
"""

from __future__ import annotations

from typing import Protocol


class ShadowDisplay(Protocol):
    """What ``live`` needs of a display (``closed`` True ends the session)."""

    closed: bool

    def update(self, status) -> list[str]:
        """Show the latest state (a :class:`~pendulum_twin.rig.session.LiveStatus`, whose
        ``last`` is the latest rig/twin comparison); return the keys pressed since."""

    def close(self) -> None: ...


class HeadlessDisplay:
    """Status lines on stdout every ``every`` seconds."""

    def __init__(self, every: float):
        self.every = every
        self._next = every
        self.closed = False

    def update(self, status) -> list[str]:
        if self.every > 0 and status.t >= self._next:
            self._next += self.every
            print(status.line(), flush=True)
        return []

    def close(self) -> None:
        pass
