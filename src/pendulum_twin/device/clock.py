"""The board's clock: the sample period, ``micros()`` and its wrap, power-on and reboot.

Both course firmwares sample every 25 ms (``letters`` paced on ``micros()``, ``millis``
one loop of ``delay(25)``); every part of the twin that samples as the rig does (the
firmware model, the virtual rig, synthetic recordings, the Gymnasium environments, the
controllers' loop, the recording reader) takes the period from here.
"""

from __future__ import annotations

#: The firmwares' sample period [ms] (an integer: the board's loops count whole ms).
SAMPLE_PERIOD_MS = 25
#: The firmwares' sample period [s].
SAMPLE_PERIOD = SAMPLE_PERIOD_MS * 1e-3
#: ``micros()`` is an unsigned 32-bit counter: it wraps after 2**32 us (71.6 min).
MICROS_WRAP = 1 << 32
#: ``micros()`` at the first sample after power-on: the recordings in shared/data/rig all
#: start near 346570 us (boot, then the firmware's setup with its delay(300)).
BOOT_MICROS = 346_570
#: How long a reboot keeps the board silent [ms] (ROM boot + setup), as BOOT_MICROS.
BOOT_MS = 347


def time_step(prev_micros: int, micros: int, wrap_window: int = 10_000_000) -> tuple[int, bool]:
    """Time from one sample to the next [us], and whether the board was reset between.

    ``micros()`` wraps at 2**32: a step that goes back from within ``wrap_window`` us
    of the top to within ``wrap_window`` of zero is a wrap (the step is returned mod
    2**32); any other step back is a reset (the returned step is then meaningless).
    """
    d = micros - prev_micros
    if d >= 0:
        return d, False
    if prev_micros > MICROS_WRAP - wrap_window and micros < wrap_window:
        return d % MICROS_WRAP, False
    return d, True
