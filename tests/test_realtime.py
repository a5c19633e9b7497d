"""``live --control`` in real time: each decision on the reading thread with a deadline, late
pulses dropped and counted (rig/realtime.py, rig/closed_loop.py), and the report's times on
the board's clock, checked against a virtual rig's true state.  Real parts: a virtual rig
over a pty, pyserial, busy processes burning CPU beside the loop.  No assertion on how
fast the machine is: counts, ordering and loose bounds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import pytest

from pendulum_twin.cli import main
from pendulum_twin.control.base import Actuation
from pendulum_twin.device.clock import SAMPLE_PERIOD
from pendulum_twin.device.commands import Pulse
from pendulum_twin.device.firmware import Firmware
from pendulum_twin.device.rig import RigModel
from pendulum_twin.device.wire import format_pulse, parse_line
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import READY_SAMPLES, ClosedLoop
from pendulum_twin.rig.realtime import DEADLINE_MARGIN, deadline
from pendulum_twin.sim.metrics import UPRIGHT_BAND, upright_stats

serial = pytest.importorskip("serial")
from pendulum_twin.rig.virtual import HAS_PTY, VirtualRig, read_truth, start_in_thread  # noqa: E402

pytestmark = pytest.mark.skipif(not HAS_PTY, reason="needs pseudo-terminals")

RIG = preset("rig")
QUIET = RIG.replace({"sensors.accel_noise": 0.0})
BUDGET_MS = (SAMPLE_PERIOD - DEADLINE_MARGIN) * 1e3


class Sleepy:
    """Asks for a +-50 ms pulse at every ``every``-th sample, after ``sleep`` s of thought
    (none at the others); keeps what it was told was sent (``last_command``)."""

    name = "sleepy"
    actuation = Actuation("letters")

    def __init__(self, sleep: float, every: int = 4):
        self.sleep, self.every = sleep, every
        self.asked, self.heard, self._n = 0, [], 0

    def reset(self):
        self._n = 0

    def __call__(self, obs):
        self.heard.append(obs.last_command)
        self._n += 1
        if self._n % self.every:
            return None
        time.sleep(self.sleep)
        self.asked += 1
        return Pulse(50 if self.asked % 2 else -50)


@contextmanager
def serving(rig):
    thread = start_in_thread(rig)
    try:
        yield rig
    finally:
        rig.close()
        thread.join(timeout=5)


@contextmanager
def busy_processes(n):
    """``n`` processes burning CPU (``while True: pass``); yields a list that holds, after
    the block, the CPU seconds each used."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    used = []
    try:
        yield used
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            _, _, ru = os.wait4(p.pid, 0)
            p.returncode = -9
            used.append(ru.ru_utime + ru.ru_stime)


def _live(capsys, *argv):
    code = main(["live", "--headless", "--status-every", "0", *map(str, argv)])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


# --- in process: the deadline drops a late pulse ---------------------------------------------

def _decide(controller, n=80):
    """``controller`` on ``n`` samples of an in-process board, each with its deadline from
    when it was handed over; the loop and the pulses it sent."""
    sent = []
    fw = Firmware(RigModel(QUIET, firmware="letters"))

    def send(ms):
        sent.append(ms)
        fw.receive(format_pulse(ms, "letters"), fw.model.tick)
        return True

    loop = ClosedLoop(controller, QUIET, Actuation("letters"), send)
    for _ in range(n):
        _, line, _ = fw.emit()
        rx = time.monotonic()
        loop.on_sample(parse_line(line, "letters"), rx, deadline(rx))
    return loop, sent


def test_a_pulse_decided_after_its_deadline_is_not_sent_and_is_counted():
    slow = Sleepy(sleep=BUDGET_MS * 1e-3 + 0.01)
    loop, sent = _decide(slow)
    s = loop.stats.summary()
    assert slow.asked == 20 and sent == [] and s["pulses_sent"] == 0
    assert s["pulses_dropped"] == slow.asked == len(loop.stats.dropped)  # every one, none refused
    assert all(c is None for c in slow.heard)  # the controller is told none went out
    d = s["decision"]
    assert d["samples"] == 80 and d["dropped"] == slow.asked and d["late"] >= slow.asked
    assert d["deadline_ms"] == pytest.approx(BUDGET_MS)
    assert d["max_ms"] > d["deadline_ms"]  # the sleeps themselves
    assert d["p50_ms"] <= d["p99_ms"] <= d["max_ms"]
    # the same controller thinking at once: its pulses go out (the test can fail)
    quick = Sleepy(sleep=0.0)
    loop, sent = _decide(quick)
    assert sent and len(sent) == loop.stats.summary()["pulses_sent"]
    assert any(c is not None for c in quick.heard)


def test_without_a_deadline_nothing_is_timed():
    loop = ClosedLoop(Sleepy(0.0), QUIET, Actuation("letters"), lambda ms: True)
    fw = Firmware(RigModel(QUIET, firmware="letters"))
    for _ in range(10):
        tick, line, _ = fw.emit()
        loop.on_sample(parse_line(line, "letters"), tick / 1000)
    s = loop.stats.summary()
    assert s["decision"] is None and s["pulses_sent"] >= 1


# --- over a pty: the reading thread -------------------------------------------------------------

def test_a_sleeping_controller_on_the_reading_thread_sends_nothing(capsys):
    """A session read on its own thread (what ``live`` does): the controller sleeps past
    each deadline before it asks a pulse; the board drives none, each is counted dropped."""
    from pendulum_twin.rig.link import SerialLink
    from pendulum_twin.rig.live_report import print_report
    from pendulum_twin.rig.session import LiveSession, attach_loop
    from pendulum_twin.rig.shadow import ShadowTwin

    slow = Sleepy(sleep=BUDGET_MS * 1e-3 + 0.01)
    twin = ShadowTwin(QUIET)
    twin.warm_up()
    with serving(VirtualRig(RigModel(QUIET, seed=1))) as rig:
        link = SerialLink(rig.port).open()
        session = LiveSession(link, "letters", twin, on_message=lambda m: None)
        loop = attach_loop(session, slow, QUIET)
        reader = session.start()
        try:
            while link.now() < 2.5:
                session.poll()
            assert reader.is_alive() and reader.error is None
        finally:
            loop.stop("done")
            session.close()
        assert not reader.is_alive()
    assert slow.asked >= 5
    assert rig.model.pulses == [] and session.status.commands_sent == 0
    s = loop.stats.summary()
    assert s["pulses_sent"] == 0 and s["pulses_dropped"] == slow.asked
    assert all(c is None for c in slow.heard)
    d = s["decision"]
    assert d["priority"] == reader.priority and d["late"] >= slow.asked
    # decided on every sample from the READY_SAMPLES-th on (the rest came after the stop)
    assert READY_SAMPLES - 1 + d["samples"] <= session.status.samples
    print_report("done", 0, session, link, twin, loop, firmware="letters", tracked=False,
                 control_mode="sleepy")
    out = capsys.readouterr().out
    assert f"dropped late {slow.asked};" in out and f"their pulses dropped (not sent) {slow.asked}" in out


@pytest.mark.slow
def test_live_meets_its_deadlines_beside_two_busy_processes(tmp_path, capsys):
    """``live --control`` over a pty with two processes burning CPU on the machine: the
    decisions keep their deadlines (a loose bound: at most 5 % late), and the report's
    text and JSON say the same."""
    rep = tmp_path / "run.json"
    with serving(VirtualRig(RigModel(RIG, seed=3))) as rig, busy_processes(2) as cpu:
        code, out, err = _live(capsys, "--port", rig.port, "--control", "swingup-balance", "--duration", "6",
                               "--report", rep)
    assert code == 0, err
    assert len(cpu) == 2 and min(cpu) > 1.0  # they did burn CPU during the run
    c = json.loads(rep.read_text())["control"]
    d = c["decision"]
    assert d["samples"] > 50 and d["samples"] <= c["samples"]  # fewer the more it pulses
    assert d["late"] <= 0.05 * d["samples"], d
    assert d["dropped"] == c["pulses_dropped"] <= d["late"]
    assert d["deadline_ms"] == pytest.approx(BUDGET_MS)
    assert 0 < d["p50_ms"] <= d["p99_ms"] <= d["max_ms"]
    assert c["pulses_sent"] > 5 and c["pulses_sent"] - 1 <= len(rig.model.pulses) <= c["pulses_sent"]
    assert (f"decisions ({d['priority']}): {d['samples']}, a sample's arrival to its pulse sent or not "
            f"p50 {d['p50_ms']:.1f} ms, p99 {d['p99_ms']:.1f} ms, max {d['max_ms']:.1f} ms; "
            f"late (after the {d['deadline_ms']:.1f} ms deadline) {d['late']}") in out
    assert f"dropped late {c['pulses_dropped']};" in out


# --- the report's times on the board's clock ----------------------------------------------------

@pytest.mark.slow
def test_upright_at_and_held_are_on_the_boards_clock(tmp_path, capsys):
    """The report's "upright at" and "held ... from" (by the estimate) against the rig's true
    state stamped with the board's clock (micros / 1e6).  The rod is thrown over the top,
    lingers there 0.7 s and falls; the controller sends nothing (--dry-run), so the run is
    the same however loaded the machine.  (On the loop's own clock, from its first
    sample, the times would be 0.7-1 s off; on the PC's, not a sample's stamp at all.)"""
    from pendulum_twin.control.pulse_mpc import PulseSwingUp
    from pendulum_twin.rig.shadow import ShadowTwin
    # what live compiles before it opens the port, compiled before the rig's clock starts
    # (a cold cache would take long enough for the throw to be over)
    PulseSwingUp(QUIET, Actuation("letters"), mode="balance").warm_up()
    ShadowTwin(QUIET).warm_up()
    rep = tmp_path / "run.json"
    thrown = np.array([0.0, 0.0, 0.0, 14.0, 0.0])  # hanging, 14 rad/s: over the top once
    with serving(VirtualRig(RigModel(QUIET, seed=2, state=thrown), truth=tmp_path / "truth.csv")) as rig:
        code, out, err = _live(capsys, "--port", rig.port, "--control", "balance", "--dry-run",
                               "--duration", "4", "--report", rep)
    assert code == 0, err
    c = json.loads(rep.read_text())["control"]
    truth = read_truth(tmp_path / "truth.csv")
    t, th = truth["t"], truth["theta"]
    assert np.min(np.abs(t - c["board_t0"])) < 1e-9  # the loop's first sample, as the rig stamped it
    seen = t >= c["board_t0"] - 1e-9  # the truth from there on
    truth = upright_stats(t[seen], th[seen], UPRIGHT_BAND)
    assert truth["hold"] > 0.5, c  # the scenario: the rod lingers at the top after the loop's start
    up, start = c["upright_at_board"], c["hold_from_board"]
    assert up == pytest.approx(c["board_t0"] + c["time_to_upright"])
    assert abs(up - truth["time_to_upright"]) <= SAMPLE_PERIOD + 1e-9
    assert abs(start - truth["hold_from"]) <= SAMPLE_PERIOD + 1e-9
    assert abs(c["hold"] - truth["hold"]) <= 2 * SAMPLE_PERIOD + 1e-9
    assert f"upright at {up:.2f} s, held {c['hold']:.1f} s from {start:.2f} s (the board's clock" in out
