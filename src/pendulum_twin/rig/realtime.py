"""The link read on a thread of its own: each line stamped on arrival and decided on at once.

``live`` reads the rig's port on a :class:`LinkReader` thread, not on the thread that
draws the window, prints the status and writes the recording: the thread waits in the
port's read, stamps each line with the monotonic clock as it comes in
(:meth:`~pendulum_twin.rig.link.SerialLink.read_lines`), and hands it, on this thread, to
``on_line`` (the session's: parse, and with ``--control`` the tracker, the controller and
the pulse), which queues what the main thread is to do with it.  So a decision waits for
nothing the display, the shadow twin or the recorder do.

Each sample's decision has a deadline (:func:`deadline`): the next sample's expected
arrival, one sample period after this one's, less :data:`DEADLINE_MARGIN`.  A pulse
decided after it is not sent (the closed loop drops it and counts it late:
:class:`~pendulum_twin.rig.closed_loop.RigDevice`).

:func:`raise_priority` asks the operating system to run the calling thread before
ordinary ones (Linux: ``SCHED_FIFO`` at :data:`FIFO_PRIORITY`, else nice
:data:`NICE_BOOST`); without the right to (an ordinary user: no ``CAP_SYS_NICE``, and
``RLIMIT_RTPRIO`` / ``RLIMIT_NICE`` 0 by default) it leaves the thread as it is and says
so.  Both are per thread on Linux: the window and the recorder keep their priority.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable

from ..device.clock import SAMPLE_PERIOD

#: A sample's decision must be out this long before the next sample is expected [s of the
#: board's time]: the command still has to cross the USB-serial adapter (its latency
#: timer: 1-16 ms on the common FTDI / CP210x / CH340 bridges, 1 ms set by most
#: drivers for a port opened at 115200) and be read by the board before its next loop;
#: and a decision still running then would take the next sample's turn.
DEADLINE_MARGIN = 0.005
#: The real-time priority asked for the decision thread (SCHED_FIFO, 1-99): low, below
#: the kernel's own threaded interrupts (50), above every ordinary process.
FIFO_PRIORITY = 10
#: Failing SCHED_FIFO, the nice value taken off the decision thread's.
NICE_BOOST = 10


def deadline(arrival: float, time_scale: float = 1.0) -> float:
    """When the decision on a sample that arrived at ``arrival`` [s, any monotonic clock]
    must be out [s, the same clock]: one sample period later, less the margin, both in
    the board's time (``time_scale``: board seconds per PC second, a virtual rig's speed)."""
    return arrival + (SAMPLE_PERIOD - DEADLINE_MARGIN) / time_scale


def raise_priority() -> str:
    """Run the calling thread before ordinary threads, if the system lets it; what it got:
    ``"SCHED_FIFO 10"``, ``"nice -10"`` or ``"normal (...)"`` with the reason."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))  # this thread (Linux)
        return f"SCHED_FIFO {FIFO_PRIORITY}"
    except (AttributeError, OSError) as exc:  # AttributeError: not Linux; OSError: no right
        fifo = exc
    try:
        now = os.getpriority(os.PRIO_PROCESS, 0)  # 0: this thread on Linux (the process elsewhere)
        os.setpriority(os.PRIO_PROCESS, 0, now - NICE_BOOST)
        return f"nice {now - NICE_BOOST:+d}"
    except (AttributeError, OSError) as exc:
        why = exc if isinstance(exc, AttributeError) else fifo
    reason = ("no priority call on this system" if isinstance(why, AttributeError)
              else f"{why.strerror or why}: no right to raise it")
    return f"normal ({reason})"


class LinkReader(threading.Thread):
    """Read ``link`` on this thread until :meth:`stop`: each whole line goes to
    ``on_line(line, pc_t, sent_t)`` here, ``pc_t`` [s on the link's clock] when the read
    that brought it returned, ``sent_t`` its arrival spread back by a sample period for
    each line that came after it in the same read (they left the board one loop apart).

    An exception from the link or from ``on_line`` ends the thread; it is kept in
    :attr:`error` and handed to ``on_error`` (the session re-raises it on the main thread).

    Parameters
    ----------
    link : an open :class:`~pendulum_twin.rig.link.SerialLink` (this thread its only reader).
    on_line, on_error : callables, called on this thread.
    time_scale : board seconds per PC second (a virtual rig's speed).
    priority : ask for a higher priority (:func:`raise_priority`) when the thread starts;
        :attr:`priority` says what it got.
    """

    def __init__(self, link, on_line: Callable[[bytes, float, float], None],
                 on_error: Callable[[BaseException], None], time_scale: float = 1.0, priority: bool = True):
        super().__init__(name="live-decisions", daemon=True)
        self.link, self.on_line, self.on_error = link, on_line, on_error
        self.period = SAMPLE_PERIOD / time_scale
        self.want_priority = priority
        self.priority = "normal (not asked)"
        self.error: BaseException | None = None
        self._stop_event = threading.Event()
        self._ready = threading.Event()

    def start(self) -> "LinkReader":
        super().start()
        self._ready.wait(1.0)  # the priority is set before the first line is read
        return self

    def run(self) -> None:
        if self.want_priority:
            self.priority = raise_priority()
        self._ready.set()
        link = self.link
        try:
            while not self._stop_event.is_set():
                t0 = time.monotonic()
                batch = link.read_lines()
                n = len(batch)
                for j, (pc_t, line) in enumerate(batch):
                    self.on_line(line, pc_t, pc_t - (n - 1 - j) * self.period)
                if not n:
                    # a read that returned at once with nothing (a closed socket, a port
                    # without a timeout) must not spin, least of all at a raised priority
                    rest = link.poll - (time.monotonic() - t0)
                    if rest > 0.0 and self._stop_event.wait(rest):
                        break
        except BaseException as exc:  # noqa: BLE001 - the main thread raises it
            if not self._stop_event.is_set():
                self.error = exc
                self.on_error(exc)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop reading (a reconnect in progress is cancelled) and wait for the thread."""
        self._stop_event.set()
        self.link.cancel()
        if self.is_alive() and self is not threading.current_thread():
            self.join(timeout)
