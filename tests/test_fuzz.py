"""Fuzz tier (issue 17): the input parsers, the TOML loader and the recording reader on
generated and mutated inputs either succeed or raise the project's own error, in bounded
time.

Hypothesis runs derandomized (the same inputs on every run, so CI is repeatable) with a
small fixed budget: :data:`EXAMPLES` inputs per test and a deadline per input.  Raise the
budget locally with ``FUZZ_EXAMPLES=2000``.
"""

from __future__ import annotations

import math
import os
import string
import tempfile
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pendulum_twin.cli import flag_message  # noqa: E402
from pendulum_twin.data.recording import load_recording  # noqa: E402
from pendulum_twin.device.commands import KEY_PULSES  # noqa: E402
from pendulum_twin.errors import PendulumTwinError  # noqa: E402
from pendulum_twin.physics.layout import STATE_NAMES  # noqa: E402
from pendulum_twin.physics.param_files import parse_assignments, preset, to_toml  # noqa: E402
from pendulum_twin.physics.params import SECTIONS, Params, all_names  # noqa: E402
from pendulum_twin.sim.param_file import load_params  # noqa: E402
from pendulum_twin.sim.rollout import parse_state  # noqa: E402
from pendulum_twin.sim.schedule import load_sequence, parse_actions, parse_keys, parse_voltage  # noqa: E402

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "150"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=timedelta(seconds=2), database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
FIXTURES = sorted((Path(__file__).parent / "fixtures").rglob("*.csv"))
RECORDINGS = [f for f in FIXTURES if f.name != "manifest.csv"]

# -- text in the parsers' own alphabet (mostly near-valid), and any text ----------------------
_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.integers(-10**20, 10**20).map(str),
                 st.sampled_from(["", "-", "1e", "1e999", "-0", "0x10", "1_0", " 1 ", "nan", "inf", "-inf",
                                  "\u0661", "1,5", "٣"]))
_KEY = st.sampled_from(list(KEY_PULSES) + ["", "q", "A", "aa", "brake", "coast", "\x00", ";;", ":"])
_VOLTS = st.one_of(_NUM, st.sampled_from(["brake", "coast", "Brake", "off"]))


def _joined(token):
    return st.lists(token, max_size=8).map(",".join)


KEYS_TEXT = st.one_of(_joined(st.tuples(_NUM, _KEY).map(":".join)), st.text(max_size=60))
ACTIONS_TEXT = st.one_of(_joined(st.one_of(st.integers(-3, 12).map(str), _NUM)), st.text(max_size=60))
VOLTAGE_TEXT = st.one_of(_joined(st.tuples(_NUM, _VOLTS).map(":".join)), st.text(max_size=60))
STATE_TEXT = st.one_of(_joined(st.tuples(st.sampled_from(list(STATE_NAMES) + ["", "omega", " x"]),
                                         _NUM).map("=".join)), st.text(max_size=60))
ASSIGN_TEXT = st.one_of(st.tuples(st.sampled_from(all_names() + ["", "cart", "cart.", "x.y", "pendulum.lenght"]),
                                  _NUM).map("=".join), st.text(max_size=60))


def _must_be_ours(fn, *args):
    """Call ``fn``: return its result, or None if it raised one of the project's errors
    (anything else fails the test)."""
    try:
        return fn(*args)
    except PendulumTwinError as exc:
        line = flag_message(exc)  # what the command line prints
        assert line and line.isprintable(), repr(line)
        return None


@FUZZ
@given(text=KEYS_TEXT)
def test_fuzz_parse_keys(text):
    s = _must_be_ours(parse_keys, text)
    if s is not None:
        u = s.commands(50, 1e-2)
        assert u.shape == (50,) and not np.isnan(u).any()


@FUZZ
@given(text=ACTIONS_TEXT, period=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                            st.sampled_from([0.2, 0.05])))
def test_fuzz_parse_actions(text, period):
    s = _must_be_ours(parse_actions, text, period)
    if s is not None:
        assert s.commands(20, 1e-2).shape == (20,)


@FUZZ
@given(text=VOLTAGE_TEXT)
def test_fuzz_parse_voltage(text):
    s = _must_be_ours(parse_voltage, text)
    if s is not None:
        u = s.commands(50, 1e-2)
        assert u.shape == (50,) and np.all(np.isnan(u) | (np.abs(u) <= 1e308) | np.isinf(u))


@FUZZ
@given(text=STATE_TEXT)
def test_fuzz_parse_state(text):
    x = _must_be_ours(parse_state, text, preset("lab1"))
    if x is not None:
        assert x.shape == (len(STATE_NAMES),) and np.all(np.isfinite(x)) and abs(x[0]) <= 0.5


@FUZZ
@given(text=ASSIGN_TEXT)
def test_fuzz_parse_assignments(text):
    out = _must_be_ours(parse_assignments, [text])
    if out:
        _must_be_ours(Params().replace, out)  # a parsed value is either accepted or refused by name


# -- the TOML loader: generated tables and mutated bytes of a real file ----------------------
_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30), st.booleans(),
                   st.text(max_size=8), st.lists(st.floats(), max_size=2), st.dates(),
                   st.dictionaries(st.sampled_from(["a", "b"]), st.integers(), max_size=2))
_KEYS = st.sampled_from([n.split(".")[1] for n in all_names()] + ["x", "mass ", "schema"])
_SECTION_NAMES = st.sampled_from(list(SECTIONS) + ["meta", "nope", "cart.sub"])


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return v.isoformat()  # a date


TOML_TEXT = st.dictionaries(_SECTION_NAMES, st.dictionaries(_KEYS, _VALUE, max_size=4), max_size=4).map(
    lambda d: "\n".join(f"[{s}]\n" + "".join(f'"{k}" = {_toml_value(v)}\n' for k, v in t.items())
                        for s, t in d.items()))

_GOOD = to_toml(preset("rig")).encode()


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, pos, payload in ops:
        if not b:
            b += payload
            continue
        i = pos % len(b)
        if kind == 0:
            b[i:i + len(payload)] = payload  # overwrite
        elif kind == 1:
            b[i:i] = payload  # insert
        elif kind == 2:
            del b[i:i + 1 + len(payload) * 7]  # delete a stretch
        else:
            del b[i:]  # truncate (a killed writer)
    return bytes(b)


MUTATIONS = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**9),
                               st.one_of(st.binary(min_size=1, max_size=6),
                                         st.sampled_from([b"1e300", b"true", b"nan", b"-", b"\n[", b"=", b'"',
                                                          b"99999999999999999999", b"\xff", b"\n", b","]))),
                     min_size=1, max_size=4)


@pytest.fixture(scope="module")
def scratch():
    with tempfile.TemporaryDirectory() as d:
        yield Path(d)


@FUZZ
@given(text=TOML_TEXT)
def test_fuzz_toml_loader_generated(text, scratch):
    f = scratch / "gen.toml"
    f.write_text(text)
    p = _must_be_ours(load_params, f)
    if p is not None:
        assert np.all(np.isfinite(p.to_array()))


@FUZZ
@given(ops=MUTATIONS)
def test_fuzz_toml_loader_mutated(ops, scratch):
    f = scratch / "mut.toml"
    f.write_bytes(_mutate(_GOOD, ops))
    p = _must_be_ours(load_params, f)
    if p is not None:
        assert np.all(np.isfinite(p.to_array()))


# -- the recording reader: a mutated copy of each fixture recording --------------------------
_FIELD = st.one_of(st.integers(-10**13, 10**13).map(str), st.floats().map(repr),
                   st.sampled_from(["", "nan", "inf", "-", "67110626", "1e12", "4294967295", "x", " ", "\x00"]))
LINE_OPS = st.lists(st.tuples(st.sampled_from(["field", "delete", "duplicate", "insert", "truncate", "jump",
                                               "swap", "bytes"]),
                              st.integers(0, 10**9), st.integers(0, 10), _FIELD),
                    min_size=1, max_size=5)


def _mutate_recording(text: str, ops) -> bytes:
    lines = text.splitlines()
    for kind, pos, col, value in ops:
        if not lines:
            lines = [value]
            continue
        i = pos % len(lines)
        if kind == "field":
            fields = lines[i].split(",")
            fields[col % len(fields)] = value
            lines[i] = ",".join(fields)
        elif kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "insert":
            lines.insert(i, value)
        elif kind == "truncate":
            lines = lines[:i] + [lines[i][:col]]
        elif kind == "jump":  # a time stamp jump of up to 10^12 us from line i on
            fields = [ln.split(",") for ln in lines]
            head = [f.strip().lower() for f in fields[0]]
            tcol = next((j for j, h in enumerate(head) if h in ("time", "pctime", "t", "time_us", "micros")),
                        4 if len(head) > 4 else len(head) - 1)
            jump = 10 ** (6 + col % 7)
            for f in fields[max(i, 1):]:
                if tcol < len(f):
                    try:
                        f[tcol] = str(int(float(f[tcol])) + jump)
                    except (ValueError, OverflowError):  # not a number, or inf
                        pass
            lines = [",".join(f) for f in fields]
        elif kind == "swap" and len(lines) > 1:
            j = (i + 1 + col) % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
    data = ("\n".join(lines) + "\n").encode("utf-8", "replace")
    for kind, pos, col, value in ops:
        if kind == "bytes" and data:
            i = pos % len(data)
            data = data[:i] + bytes([col * 23 % 256]) + data[i + 1:]
    return data


@pytest.mark.parametrize("fixture", RECORDINGS, ids=[f"{f.parent.name}/{f.name}" for f in RECORDINGS])
def test_fuzz_recording_reader_mutated(fixture, scratch):
    text = fixture.read_text()

    @settings(FUZZ, max_examples=max(EXAMPLES // 5, 5))
    @given(ops=LINE_OPS)
    def check(ops):
        f = scratch / fixture.name
        f.write_bytes(_mutate_recording(text, ops))
        rec = _must_be_ours(load_recording, f)
        if rec is not None:
            assert len(rec.t) >= 10 and np.all(np.diff(rec.t) > 0) and np.all(np.isfinite(rec.t))

    check()


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(alphabet=string.printable, max_size=300)))
def test_fuzz_recording_reader_garbage(data, scratch):
    f = scratch / "garbage.csv"
    f.write_bytes(data if isinstance(data, bytes) else data.encode())
    _must_be_ours(load_recording, f)


# -- the key-sequence file (simulate/play --sequence) -------------------------------------------
_JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10**400, 10**400), st.floats(),
                               st.text(max_size=6)),
                     lambda inner: st.one_of(st.lists(inner, max_size=4),
                                             st.dictionaries(st.sampled_from(["keys", "x0", "x", "theta", "q"]),
                                                             inner, max_size=3)),
                     max_leaves=12)
SEQUENCES = st.one_of(
    st.fixed_dictionaries({"keys": st.lists(st.tuples(_JSON, _JSON).map(list), max_size=4)},
                          optional={"x0": _JSON}),
    _JSON)


@FUZZ
@given(data=SEQUENCES)
def test_fuzz_sequence_loader(data, scratch):
    import json
    f = scratch / "seq.json"
    f.write_text(json.dumps(data))
    out = _must_be_ours(lambda p: load_sequence(p, with_x0=True), f)
    if out is not None:
        sched, x0 = out
        assert sched.commands(10, 1e-2).shape == (10,)
        assert x0 is None or np.all(np.isfinite(x0))


# -- issue 27: the classes of round two on generated inputs -----------------------------------

@FUZZ
@given(text=VOLTAGE_TEXT)
def test_fuzz_voltages_are_refused_or_within_the_supply(text):
    """A voltage schedule the rig cannot give is refused, never clipped silently."""
    from pendulum_twin.sim.schedule import check_against
    s = _must_be_ours(parse_voltage, text)
    if s is None:
        return
    supply = preset("lab1").drive.supply_voltage
    if _must_be_ours(check_against, s, supply, 1.0, "voltage") is not None:
        assert all(not math.isfinite(v) or abs(v) <= supply for v in s.values)


@settings(FUZZ, max_examples=max(EXAMPLES // 3, 10))
@given(grid=st.lists(st.integers(1, 3000), max_size=3), samples=st.one_of(st.integers(1, 10 ** 12), st.just(1)),
       duration=st.floats(1e-3, 1e12), dt=st.sampled_from([1e-4, 1e-3, 0.02]))
def test_fuzz_sweep_sizes_are_estimated_before_anything_is_made(grid, samples, duration, dt):
    """Any size of sweep: refused with its estimate and the limit, or within the limits;
    never an allocation first (each input within the deadline)."""
    from pendulum_twin.sweep import from_mapping
    from pendulum_twin.sweep.spec import MAX_RUN_STEPS, MAX_RUNS
    names = ["cart.dry", "motor.k", "pendulum.viscous"]
    base = preset("rig")
    vary = {n: {"grid": [base.get(n) * (1 + 1e-6 * i) for i in range(k)]} for n, k in zip(names, grid)}
    if samples > 1:
        vary["pendulum.length"] = {"dist": "normal", "rel": 0.01}
    spec = _must_be_ours(from_mapping, {"preset": "rig", "duration": duration, "dt": dt, "samples": samples,
                                        "vary": vary})
    if spec is None:
        assert duration / dt > MAX_RUN_STEPS
        return
    assert spec.n_steps <= MAX_RUN_STEPS
    try:
        spec.check_size()
        assert spec.n_runs <= MAX_RUNS
    except PendulumTwinError as exc:
        assert spec.n_runs > MAX_RUNS and f"{spec.n_runs:,} runs" in str(exc) and "at most" in str(exc)


_SPELLINGS = st.lists(st.sampled_from(["./", "sub/../", ".//", "sub/./../"]), max_size=4).map("".join)


@FUZZ
@given(prefix=_SPELLINGS, via=st.sampled_from(["name", "symlink", "hardlink"]))
def test_fuzz_an_input_under_any_name_is_never_an_output(prefix, via, scratch):
    from pendulum_twin.errors import OutputError
    from pendulum_twin.outputs import check_distinct
    (scratch / "sub").mkdir(exist_ok=True)
    src = scratch / "in.csv"
    src.write_text("x\n")
    alias = scratch / f"alias-{via}.csv"
    if via == "symlink" and not alias.exists():
        alias.symlink_to(src)
    elif via == "hardlink" and not alias.exists():
        os.link(src, alias)
    out = Path(str(scratch) + "/" + prefix + (alias.name if via != "name" else "in.csv"))
    with pytest.raises(OutputError, match="an input of this run"):
        check_distinct([("out", out)], [("the recording", src)])


@settings(FUZZ, deadline=None)  # the first call compiles the batch kernel
@given(n_params=st.integers(0, 4), x0_rows=st.sampled_from([None, 1, 2, 3]),
       cmd_shape=st.sampled_from([(0,), (5,), (1, 5), (2, 5), (3, 5), (2, 0), (2, 2, 2)]))
def test_fuzz_simulate_batch_shapes(n_params, x0_rows, cmd_shape):
    from pendulum_twin.sim.rollout import simulate_batch
    params = [preset("lab1")] * n_params if n_params != 1 else preset("lab1")
    x0 = None if x0_rows is None else np.zeros((x0_rows, 5))
    out = _must_be_ours(simulate_batch, params, x0, np.zeros(cmd_shape), 1e-3)
    if out is not None:
        sizes = [n_params, x0_rows or 1, cmd_shape[0] if len(cmd_shape) == 2 else 1]
        assert out.shape == (max(sizes), cmd_shape[-1] + 1, 5)
