"""The end-of-run report of a live session (``pendulum-twin live``), as text and as JSON.

:func:`print_report` says why the session ended, what the stream gave (rows, I2C
garbage, garbled lines and what they looked like, partial lines, reconnects, resets,
silences), the commands sent, the recording, the shadow twin's divergence from the rig
and, with ``--control``, the controller's run: upright at, held (the longest stretch,
and from when) on the board's clock (letters: its micros; millis: from the loop's first
sample), by the estimate; the pulses sent, refused and dropped late; the decision times
(p50, p99, largest), the deadline and the late decisions (docs/live.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

from .session import LiveSession, LiveStatus


def _upright(c: dict) -> str:
    """"upright at A s, held H s from B s", on the board's clock when the stream gives it
    (letters: micros / 1e6), else from the loop's first sample (millis)."""
    board = c["board_t0"] is not None
    up, start = (c["upright_at_board"], c["hold_from_board"]) if board else (c["time_to_upright"], c["hold_from"])
    text = f"upright {'never' if up is None else f'at {up:.2f} s'}, held {c['hold']:.1f} s"
    if start is not None:
        text += f" from {start:.2f} s"
    if board:
        return text + f" (the board's clock, micros / 1e6; the loop's first sample at {c['board_t0']:.2f} s)"
    return text + " (board time from the loop's first sample: the millis firmware sends no clock)"


def print_report(why: str, exit_code: int, session: LiveSession | None, link, twin, loop=None, *,
                 firmware: str, tracked: bool, control_mode: str | None = None, dry_run: bool = False,
                 path: str | Path | None = None, learner=None) -> None:
    """What happened in a session: why it ended, the stream's counters, the shadow twin's
    divergence, the controller's run (``loop``: a ClosedLoop or None), on stdout (the
    ending on stderr when ``exit_code`` is not 0); with ``path`` also as JSON.

    ``firmware``, ``tracked``, ``control_mode`` and ``dry_run`` are the run's own (``live``'s
    ``--firmware``, ``--track``, ``--control``, ``--dry-run``); ``learner`` the controller's
    :class:`~pendulum_twin.control.adapt.RigLearner` (what it learnt of the rig), or None."""
    status = session.status if session else LiveStatus()
    recorder = session.recorder if session else None
    out = sys.stdout
    print(f"live: {why}", file=sys.stderr if exit_code else out)
    n_bad = sum(status.garbled.values())
    print(f"received {status.samples} rows in {status.t:.1f} s ({link.bytes_in} bytes); "
          f"{status.glitches} rows with I2C garbage (kept, as the real recordings do); "
          f"{n_bad} garbled lines skipped; {link.partial_dropped} partial lines cut off; "
          f"{link.reconnects} reconnects; {status.resets} board resets", file=out)
    for kind, n in status.garbled.most_common():
        ex = status.examples[kind]
        print(f"  garbled x{n} ({kind}), e.g. {ex.raw!r}: {ex.reason}", file=out)
    if n_bad and status.other_firmware > 0.5 * n_bad:
        other = status.other_name
        print(f"  hint: {status.other_firmware} of the garbled lines have the shape of the {other} "
              f"firmware's lines: try --firmware {other}", file=out)
    if status.events:
        print(f"  the board ({status.firmware_version or 'no version line seen'}) printed "
              + ", ".join(f"{n} {kind}" for kind, n in sorted(status.events.items())) + " event lines", file=out)
    silences = [e for e in link.events if e.kind == "silence"]
    if silences:
        print(f"  silent {len(silences)} times (first at {silences[0].t:.1f} s)", file=out)
    print(f"commands sent {status.commands_sent}, failed {status.commands_failed}", file=out)
    if recorder:
        print(f"recorded {recorder.rows} rows to {', '.join(str(f) for f in recorder.files)}", file=out)
    s = twin.summary()
    if s:
        mode = "tracked (EKF; divergence of its forecast, before each update)" if tracked else "open loop"
        line = (f"shadow twin ({mode}): cart rig {s['x_final_rig_cm']:+.2f} cm, twin {s['x_final_twin_cm']:+.2f} cm;"
                f" |x rig - x twin| rms {s['dx_rms_cm']:.2f} cm, max {s['dx_max_cm']:.2f} cm; ")
        if "rest_angle_rms_deg" in s:
            line += (f"rest angle (atan2) - twin rms {s['rest_angle_rms_deg']:.2f} deg, "
                     f"max {s['rest_angle_max_deg']:.2f} deg over {s['rest_samples']} rest samples; ")
        line += (f"accelerometer counts - twin's prediction rms x {s['counts_residual_rms'][0]:.1f}, "
                 f"z {s['counts_residual_rms'][1]:.1f}; pulses placed {s['pulses_placed']}, "
                 f"unmatched {s['pulses_expired'] + s['pulses_pending']}")
        print(line, file=out)
    control = loop.stats.summary() if loop is not None else None
    if control:
        print(f"control ({control_mode}{', dry run' if dry_run else ''}): {_upright(control)}; "
              f"pulses sent {control['pulses_sent']}, refused by the end-stop guard {control['pulses_refused']}, "
              f"dropped late {control['pulses_dropped']}; "
              f"largest cart excursion {control['max_abs_x'] * 100:.1f} cm"
              + (f"; stopped: {control['stopped']}" if control["stopped"] else ""), file=out)
        d = control["decision"]
        if d:
            print(f"decisions ({d['priority']}): {d['samples']}, a sample's arrival to its pulse sent or not "
                  f"p50 {d['p50_ms']:.1f} ms, p99 {d['p99_ms']:.1f} ms, max {d['max_ms']:.1f} ms; "
                  f"late (after the {d['deadline_ms']:.1f} ms deadline) {d['late']}, "
                  f"their pulses dropped (not sent) {d['dropped']}", file=out)
        if learner is not None:
            print(f"  {learner.summary()}", file=out)
            control["learned"] = learner.report()
    out.flush()
    if path:
        import json
        data = {
            "ended": why, "exit_code": exit_code, "seconds": status.t, "rows": status.samples,
            "glitch_rows": status.glitches, "garbled": dict(status.garbled),
            "partial_lines_cut": link.partial_dropped, "reconnects": link.reconnects,
            "resets": status.resets, "silences": sum(e.kind == "silence" for e in link.events),
            "commands_sent": status.commands_sent, "commands_failed": status.commands_failed,
            "recorded_rows": recorder.rows if recorder else 0,
            "files": [str(f) for f in recorder.files] if recorder else [],
            "shadow": s, "tracked": bool(tracked), "control": control,
        }
        try:
            with open(path, "w") as fh:
                json.dump(data, fh, indent=1)
        except OSError as exc:
            print(f"live: cannot write the report {path}: {exc.strerror}", file=sys.stderr)
