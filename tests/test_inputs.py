"""Input files (inputs.py): every reader of a user's file refuses what is not a regular text
file by name, reads nothing without bound, and never echoes binary content.

The readers: a recording (``load_recording``), a parameter file (``load_params``),
a key-sequence file (``load_sequence``), a sweep specification (``load_spec``), and the
two behind ``play --replay`` (``load_replay``, a twin CSV's ``read_csv``).  A reader
that reads ``/dev/zero`` or blocks on a FIFO is stopped by a time and memory bound
(:func:`bounded`) and the test fails instead of hanging the run."""

from __future__ import annotations

import contextlib
import gzip
import os
import resource
import signal
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.cli import main
from pendulum_twin.data.recording import load_recording
from pendulum_twin.data.tracks import load_replay
from pendulum_twin.errors import ParameterError, PendulumTwinError, RecordingError, ScheduleError
from pendulum_twin.inputs import MAX_SMALL_BYTES, check_input, open_text, quote, read_text
from pendulum_twin.sim.param_file import load_params
from pendulum_twin.sim.schedule import load_sequence
from pendulum_twin.sim.trajectory import read_csv
from pendulum_twin.sweep.spec import load_spec

FIXTURES = Path(__file__).parent / "fixtures" / "rig"
PULSE = FIXTURES / "pulse_L50_2.3cm.csv"

#: reader, the error class it raises, a valid small content of its kind
READERS = {
    "recording": (load_recording, RecordingError, None),
    "params": (load_params, ParameterError, "[pendulum]\nlength = 0.3\n"),
    "sequence": (load_sequence, ScheduleError, '{"keys": [[0.5, "a"]]}'),
    "spec": (load_spec, ParameterError, 'preset = "rig"\nduration = 1.0\n'),
    "replay": (load_replay, RecordingError, None),  # play --replay: a rig recording or a twin CSV
    "trajectory": (read_csv, RecordingError, None),  # a twin CSV (play --record, simulate --out)
}


class Unbounded(Exception):
    pass


@contextlib.contextmanager
def bounded(seconds: int = 10, extra_bytes: int = 1 << 30):
    """Fail (not hang, not eat the machine's memory) if the body reads without bound: an
    alarm after ``seconds`` and an address-space limit ``extra_bytes`` above the current
    size (the soft limit, restored on exit)."""
    def alarm(*_):
        raise Unbounded(f"still reading after {seconds} s")
    with open("/proc/self/status") as fh:
        vm = next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("VmSize:"))
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = vm + extra_bytes if hard == resource.RLIM_INFINITY else min(vm + extra_bytes, hard)
    old = signal.signal(signal.SIGALRM, alarm)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    signal.alarm(seconds)
    try:
        yield
    except MemoryError:
        raise Unbounded("read past the memory bound") from None
    finally:
        signal.alarm(0)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        signal.signal(signal.SIGALRM, old)


def refused(reader: str, path, *needles) -> str:
    """The reader's message on ``path`` (its own error class), checked for ``needles``, the
    file's name, and printable ASCII only."""
    load, error, _ = READERS[reader]
    with bounded(), pytest.raises(error) as info:
        load(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for n in needles:
        assert n in msg, (n, msg)
    assert msg.isprintable() and msg.isascii(), repr(msg)
    return msg


@pytest.fixture
def fifo(tmp_path):
    p = tmp_path / "pipe"
    os.mkfifo(p)
    return p


# -- not a regular file ---------------------------------------------------------------

@pytest.mark.parametrize("reader", list(READERS))
def test_dev_zero_is_refused_by_name(reader):
    refused(reader, Path("/dev/zero"), "character device", "not a regular file", "expected")


@pytest.mark.parametrize("reader", list(READERS))
def test_a_folder_is_refused_by_name(reader, tmp_path):
    refused(reader, tmp_path, "is a folder", "expected")


@pytest.mark.parametrize("reader", list(READERS))
def test_a_fifo_is_refused_by_name_without_blocking(reader, fifo):
    refused(reader, fifo, "named pipe (FIFO)", "not a regular file")


@pytest.mark.parametrize("reader", list(READERS))
def test_a_missing_file_is_named(reader, tmp_path):
    refused(reader, tmp_path / "nope.txt", "not found")


def test_the_command_line_names_dev_zero_in_one_line(tmp_path, capsys):
    with bounded():
        rc = main(["simulate", "--params", "/dev/zero", "--out", str(tmp_path / "a.csv"), "--plot", "none"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "/dev/zero" in err and "character device" in err, err


# -- size -------------------------------------------------------------------------------

def test_an_oversized_recording_is_refused_with_its_size(tmp_path):
    f = tmp_path / "big.csv"
    f.write_bytes(PULSE.read_bytes())
    size = f.stat().st_size
    with pytest.raises(RecordingError) as info:
        load_recording(f, max_bytes=size - 1)
    msg = str(info.value)
    assert f"is {size} bytes" in msg and f"{size - 1} bytes" in msg and "allowed" in msg, msg
    assert len(load_recording(f, max_bytes=size)) > 0  # at the limit: read


@pytest.mark.parametrize("reader", ["params", "sequence", "spec"])
def test_an_oversized_small_file_is_refused_with_its_size(reader, tmp_path):
    """A valid file padded past 1 MiB with comments or spaces (each kind parses it otherwise)."""
    _, _, content = READERS[reader]
    pad = ("#" if reader != "sequence" else " ") * MAX_SMALL_BYTES
    f = tmp_path / "big.txt"
    f.write_text(content + ("\n" + pad + "\n" if reader != "sequence" else pad))
    size = f.stat().st_size
    refused(reader, f, f"is {size} bytes", f"{MAX_SMALL_BYTES} bytes (1.0 MiB)")


# -- encodings --------------------------------------------------------------------------

def _same_recording(a, b):
    for name in ("t", "time_us", "ax", "ay", "az", "encoder", "line_numbers"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.format == b.format and a.n_lines == b.n_lines
    assert [str(n) for n in a.report] == [str(n) for n in b.report]
    assert [(p.start, p.ms) for p in a.pulses] == [(p.start, p.ms) for p in b.pulses]


def test_a_utf8_bom_and_crlf_recording_reads_as_the_plain_file(tmp_path):
    text = PULSE.read_bytes().replace(b"\r\n", b"\n")
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    plain.write_bytes(text)
    bom.write_bytes(b"\xef\xbb\xbf" + text.replace(b"\n", b"\r\n"))
    a, b = load_recording(plain), load_recording(bom)
    assert len(a) > 100 and a.pulses
    _same_recording(a, b)


@pytest.mark.parametrize("ends", ["\r\n", "\r"], ids=["crlf", "cr"])
def test_a_course_log_with_a_utf8_bom_reads_as_the_plain_file(tmp_path, ends):
    """The course software's log as a spreadsheet saves it (a byte-order mark, CRLF or CR
    line ends): the same samples, notes and pulses (here found from the encoder: the log
    has no action column) as the plain file."""
    from pendulum_twin import preset
    from pendulum_twin.data.synthetic import course_recording

    text, _ = course_recording(preset("rig"), 6.0, rng=np.random.default_rng(4), pulses=[(1.0, -150), (3.5, 100)],
                               action=False)
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    plain.write_text(text)
    bom.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", ends).encode())
    a, b = load_recording(plain), load_recording(bom)
    assert a.format == "course" and len(a) > 100 and len(a.pulses) == 2
    _same_recording(a, b)


@pytest.mark.parametrize("reader", ["params", "sequence", "spec"])
def test_a_utf8_bom_and_crlf_small_file_reads_as_the_plain_file(reader, tmp_path):
    load, _, content = READERS[reader]
    plain, bom = tmp_path / "plain.txt", tmp_path / "bom.txt"
    plain.write_text(content)
    bom.write_bytes(b"\xef\xbb\xbf" + content.replace("\n", "\r\n").encode())
    a, b = load(plain), load(bom)
    assert repr(a) == repr(b) if reader != "spec" else a.fingerprint() == b.fingerprint()


def _utf16(text: str, mark: bool) -> bytes:
    return text.encode("utf-16") if mark else text.encode("utf-16-le")


@pytest.mark.parametrize("mark", [True, False], ids=["bom", "no-bom"])
@pytest.mark.parametrize("reader", list(READERS))
def test_a_utf16_copy_is_named(reader, mark, tmp_path):
    content = READERS[reader][2] or PULSE.read_text()
    f = tmp_path / "u16.txt"
    f.write_bytes(_utf16(content, mark))
    refused(reader, f, "looks like a UTF-16 text file", "save it as UTF-8")


BINARIES = {
    "gzip": lambda: gzip.compress(PULSE.read_bytes()),
    "nul": lambda: b"\x00\xff\xfe\x01junk\x80" * 50,
    "high-bytes": lambda: bytes(range(128, 256)) * 40,  # no NUL at all: not UTF-8
    "controls": lambda: bytes(range(1, 32)) * 100,
}


@pytest.mark.parametrize("kind", list(BINARIES))
@pytest.mark.parametrize("reader", list(READERS))
def test_a_binary_file_is_named_and_not_echoed(reader, kind, tmp_path):
    f = tmp_path / "blob.bin"
    f.write_bytes(BINARIES[kind]())
    refused(reader, f, "is a binary file, not a text file")


def test_a_stray_non_utf8_byte_names_its_offset_in_a_small_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_bytes(b"\xef\xbb\xbf[pendulum]\n# caf\xe9\nlength = 0.3\n")
    msg = refused("params", f, "not a UTF-8 text file", "byte 19 is 0xe9")
    assert "caf" not in msg


def test_a_recording_header_is_quoted_short_and_escaped(tmp_path):
    f = tmp_path / "weird.csv"
    f.write_text("caf\u00e9\x1b[31m," + "x" * 5000 + "\n" + "1,2\n" * 20)
    with pytest.raises(RecordingError, match="unknown format") as info:
        load_recording(f)
    msg = str(info.value)
    assert msg.isprintable() and msg.isascii() and "x" * 50 not in msg and len(msg) < 700, msg


# -- the API itself ---------------------------------------------------------------------

def test_quote_is_short_ascii_and_printable():
    q = quote("\x00\x1b[2Jcaf\u00e9 " + "y" * 100)
    assert q.isascii() and q.isprintable() and q.endswith("...") and len(q) < 80
    assert quote("abc") == "'abc'"


def test_open_text_streams_and_read_text_reads_with_the_callers_error(tmp_path):
    f = tmp_path / "a.txt"
    f.write_bytes(b"\xef\xbb\xbfone\r\ntwo\rthree\n")
    with open_text(f, "a list") as fh:
        assert fh.readline() == "one\n" and fh.read() == "two\nthree\n"
    assert read_text(f, "a list") == "one\ntwo\nthree\n"
    assert check_input(f) == f
    with pytest.raises(ScheduleError) as info:
        read_text(tmp_path, "a list", error=ScheduleError, argument="sequence")
    assert info.value.argument == "sequence" and isinstance(info.value, PendulumTwinError)
