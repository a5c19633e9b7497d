"""Progress bars (pendulum_twin.progress): on the long runs, with their true total, on
stderr only when it is a terminal, off with -q / --no-progress, and no error without tqdm."""

from __future__ import annotations

import io
import re
import sys

import pytest

from pendulum_twin import progress
from pendulum_twin.cli import main

pytest.importorskip("tqdm")


class Terminal(io.StringIO):
    """A stderr that says it is a terminal (tqdm draws only on one)."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def terminal(monkeypatch):
    """``terminal()``: stderr a :class:`Terminal` from now on (called in the test's body:
    pytest's capture sets sys.stderr again between a fixture and the test)."""
    def patch(stream=None):
        stream = stream if stream is not None else Terminal()
        monkeypatch.setattr(sys, "stderr", stream)
        return stream
    return patch


def _final(text: str, name: str) -> tuple[int, int]:
    """(done, total) of the last drawing of bar ``name`` in the stderr text."""
    found = re.findall(re.escape(name) + r":\s+\d+%\|[^|]*\|\s*(\d+)/(\d+)", text)
    assert found, text[-2000:]
    return tuple(map(int, found[-1]))


SWINGUP = ["control", "swingup", "--preset", "lab1", "--evaluations", "300", "--pop-size", "50",
           "--test-sets", "3", "--horizon", "1.5", "--max-presses", "3"]


def test_swingup_search_and_its_checks_show_bars_with_the_true_total(terminal, tmp_path):
    tty = terminal()
    main(SWINGUP + ["--out", str(tmp_path / "s.json")])
    text = tty.getvalue()
    assert _final(text, "cem") == (300, 300)  # 6 generations of 50 rollouts
    assert _final(text, "robustness check") == (3, 3)


@pytest.mark.parametrize("flags", [["-q"], ["--no-progress"]])
def test_quiet_or_no_progress_leaves_the_bars_out(terminal, tmp_path, flags):
    where = 0 if flags == ["-q"] else len(SWINGUP)  # -q before the subcommand, --no-progress after it
    argv = SWINGUP[:where] + flags + SWINGUP[where:]
    tty = terminal()
    main(argv + ["--out", str(tmp_path / "s.json")])
    assert "cem:" not in tty.getvalue() and "it/s" not in tty.getvalue()


def test_the_global_no_progress_flag_works_before_the_subcommand(terminal, tmp_path):
    tty = terminal()
    main(["--no-progress"] + SWINGUP + ["--out", str(tmp_path / "s.json")])
    assert "cem:" not in tty.getvalue()


def test_no_bar_when_stderr_is_not_a_terminal(terminal, tmp_path):
    err = terminal(io.StringIO())  # a pipe or a log file: tqdm's disable=None draws nothing
    main(SWINGUP + ["--out", str(tmp_path / "s.json")])
    assert "cem:" not in err.getvalue() and "%|" not in err.getvalue()


def test_validate_checks_have_a_bar(terminal):
    from pendulum_twin import validation
    tty = terminal()
    validation.run_checks(quick=True, figures=False, progress=True)
    assert _final(tty.getvalue(), "validate") == (len(validation.CHECKS), len(validation.CHECKS))


def test_pulse_balance_robust_runs_have_a_bar(terminal):
    tty = terminal()
    main(["control", "pulse-balance", "--preset", "lab1", "--duration", "0.3", "--robust", "2"])
    assert _final(tty.getvalue(), "robustness") == (2, 2)


def test_without_tqdm_there_is_no_bar_and_no_error(monkeypatch, terminal):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    tty = terminal()
    bar = progress.progress_bar(10, "x")
    assert bar is progress.NO_BAR
    with bar:
        bar.update(3)
    assert tty.getvalue() == ""
    assert progress.progress_bar(10, "x", enabled=False) is progress.NO_BAR
