"""The recording formats the twin reads: one registry, every format named once.

A :class:`Format` says how a file's columns map onto the canonical fields of a
:class:`~pendulum_twin.data.recording.Recording` and what the file's clock and sensors
are; :func:`pendulum_twin.data.recording.load_recording` reads any registered format into
the same canonical arrays, so nothing downstream branches on a format's name: code asks
the recording what it has (``rec.has_z``, ``rec.clock``).

Canonical fields: ``time`` (converted to microseconds with ``time_scale``), ``ax``,
``ay``, ``az`` (accelerometer counts), ``encoder`` (counts growing towards -x, after
``encoder_sign``), ``pc_time`` [ms], ``sent`` (the command the recorder sent just
before the sample, signed ms; the recorder's own log has it) and ``action`` (a Lab action
index 0-8 logged with the sample, as Lab 2 asks the course software to; read as ``sent``).

Adding a format is one :func:`register` call here (see docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from ..device.wire import LOG_COLUMNS, RECORDING_HEADER

#: Every canonical field a format can fill, in this order.
FIELDS = ("time", "ax", "ay", "az", "encoder", "pc_time", "sent", "action")


@dataclass(frozen=True)
class Format:
    """How to read one recording format.

    name : what the reader reports (``rec.format``).
    columns : file column name (lower case) -> canonical field.
    required : canonical fields a file must have (a missing one is named in the error).
    clock : ``"board"``: the ESP32's micros(), a sample every 25 ms, none while a pulse
        drives (the gaps are the pulses), 32-bit wrap-around; ``"pc"``: the PC's receive
        time, with the link's jitter (no pulse can be read from it).
    time_scale : microseconds per unit of the ``time`` column (1 for micros(), 1000 for ms).
    has_z : whether the accelerometer's axis along the rod is in the file (the angle
        then comes from both axes; without it from the tangential axis alone, valid for
        |theta| < 90 degrees).
    encoder_sign : canonical encoder count = sign * the file's column.
    headerless : the column order of lines without a header (empty: a header is needed).
    sniff : given the set of header names, whether the file is in this format.
    description : one line for error messages and docs.
    """

    name: str
    columns: dict[str, str]
    required: tuple[str, ...]
    clock: str
    time_scale: float
    has_z: bool
    encoder_sign: float
    sniff: Callable[[set[str]], bool]
    description: str
    headerless: tuple[str, ...] = field(default=())


FORMATS: list[Format] = []


def register(fmt: Format, first: bool = False) -> Format:
    """Add a format (tried in order; ``first`` puts it before the others)."""
    if fmt.clock not in ("board", "pc"):
        raise ValueError(f"format {fmt.name}: clock {fmt.clock!r} is not 'board' or 'pc'")
    unknown = set(fmt.columns.values()) - set(FIELDS)
    if unknown:
        raise ValueError(f"format {fmt.name}: unknown canonical field(s) {sorted(unknown)}; expected {FIELDS}")
    FORMATS.insert(0, fmt) if first else FORMATS.append(fmt)
    return fmt


def expected() -> str:
    """The registered formats, for an error message."""
    return "; ".join(f.description for f in FORMATS)


ESP32 = register(Format(
    name="esp32",
    columns={name.lower(): field for name, field in LOG_COLUMNS},  # the device's log table
    required=("ax", "az", "encoder", "time"),
    clock="board", time_scale=1.0, has_z=True, encoder_sign=1.0,
    sniff=lambda h: {"xaccl", "zaccl", "time"} <= h or "newposition" in h,
    description="the ESP32 stream xAccl,yAccl,zAccl,newPosition,time[,pcTime][,sent] (time in micros)",
    headerless=tuple(name.lower() for name in RECORDING_HEADER[:6]),
))

COURSE = register(Format(
    name="course",
    columns={"time": "time", "theta": "ax", "x_pivot": "encoder", "action": "action"},
    required=("time", "ax"),
    clock="pc", time_scale=1000.0, has_z=False, encoder_sign=-1.0,
    sniff=lambda h: {"time", "theta"} <= h,
    description="the course software's log time,theta,x_pivot[,action] (PC time in ms, raw xAccl counts, "
                "the negated encoder count, the Lab action index sent)",
))
