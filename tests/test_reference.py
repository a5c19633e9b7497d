"""The adaptive reference (``method="reference"``) on the engine's contact code.

The reference integrates the same compiled vector field as the engine with solve_ivp
(DOP853, rtol 1e-11) and applies the same contact decisions, located exactly.  So RK4 at
a small dt must agree with it through every kind of event, to RK4's own accuracy.

Tolerance, from the theory: between events RK4's global error is ~ C h^4, with C set by
the solution's fifth derivatives, i.e. its rates to the fifth power times the state's
scale (here <= 5 in m, m/s, rad, rad/s).  The fastest rates in these runs are <= 100 /s
(the rod's 6 rad/s, the drive's 0.1-2 s time constants, the static friction's break-away
crossed at ~10 m/s^2, i.e. in ~2 ms), so at h = 1e-4 s the error is <= (100 h)^4 ~ 1e-8
of the scale; the engine locates every event to the same order (two Newton iterations
on a linear guess square an O(h) error twice), and the reference's own error is ~ rtol
times the scale, ~1e-10.  Hence TOL = 1e-8 on the mechanical states.  An event put at a
step boundary instead of located is off by ~ h times an acceleration, ~1e-3, a different
contact rule (e.g. a plastic stop instead of e = 0.5) by far more: either fails.
"""

from __future__ import annotations

import collections
import signal
import time
import types

import numpy as np
import pytest

from pendulum_twin import SimulationError, parse_keys, preset, simulate
from pendulum_twin.integrate import reference

DT = 1e-4
#: max |rk4 - reference| over a run, on x [m], x_dot [m/s], theta [rad], theta_dot [rad/s]
TOL = 1e-8

HANG = preset("lab1").replace({"drive.pulley_radius": 0.01, "cart.dry": 0.6, "track.half_length": 10.0})


class _Events(collections.Counter):
    """The events the reference applied: counts by kind, and (kind, before, after) states."""
    log: list


@pytest.fixture
def events(monkeypatch):
    """A spy on ``reference.apply_event``."""
    seen = _Events()
    seen.log = []
    real = reference.apply_event

    def spy(kind, state, *args):
        after, modes = real(kind, state, *args)
        seen[kind] += 1
        seen.log.append((kind, state.copy(), after.copy()))
        return after, modes

    monkeypatch.setattr(reference, "apply_event", spy)
    return seen


class _Timeout(Exception):
    pass


def _run_bounded(seconds, fn, *args, **kw):
    """fn(*args, **kw) or _Timeout after ``seconds`` (a hang fails the test, it does not hang it)."""
    def expire(signum, frame):
        raise _Timeout(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return fn(*args, **kw)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _both(p, x0, inputs, duration, idle="brake", dt=DT):
    ref = _run_bounded(60, simulate, p, x0, inputs, duration=duration, dt=dt, method="reference", idle=idle)
    rk4 = simulate(p, x0, inputs, duration=duration, dt=dt, method="rk4", idle=idle)
    return ref, rk4, np.max(np.abs(ref.states[:, :4] - rk4.states[:, :4]), axis=0)


def test_the_former_hang_finishes_and_agrees_with_rk4(events):
    """The CLI case that looped for ever (zero-length solve_ivp calls at t = 0.1625 s,
    where the swinging rod first pushes its held cart loose): the cart now breaks away
    there, and over 1.5 s it is pushed loose and stops again several times.  The bound
    is on the integration itself (the compiled core is compiled first): ~0.1 s here."""
    for method in ("reference", "rk4"):  # numba compiles on first use (and after any edit)
        _run_bounded(120, simulate, HANG, None, None, duration=1e-3, dt=DT, method=method)
    t0 = time.perf_counter()
    ref = _run_bounded(60, simulate, HANG, [0, 0, 1.5, 0, 0], None, duration=1.5, dt=DT,
                       method="reference", idle="coast")
    elapsed = time.perf_counter() - t0
    assert elapsed < 10.0, elapsed
    rk4 = simulate(HANG, [0, 0, 1.5, 0, 0], None, duration=1.5, dt=DT, idle="coast")
    diff = np.max(np.abs(ref.states[:, :4] - rk4.states[:, :4]), axis=0)
    assert np.all(diff < TOL), diff
    held = ref.x_dot == 0.0
    first_loose = ref.t[np.argmax(~held)]
    assert 0.1625 <= first_loose <= 0.1627, first_loose
    assert events["cart_breaks"] >= 3 and events["cart_stops"] >= 3, events


def test_dry_friction_stops_of_rod_and_cart(events):
    """A free swing with dry friction on both bodies decays to rest: the cart stops twice,
    the rod reverses at dry-friction stops and is finally held off the vertical."""
    p = preset("lab1").replace({"drive.pulley_radius": 0.01, "track.half_length": 10.0,
                                "cart.dry": 0.3, "pendulum.dry": 0.05})
    ref, rk4, diff = _both(p, [0, 0.3, 1.0, 0, 0], None, 3.0, idle="coast")
    assert np.all(diff < TOL), diff
    assert events["cart_stops"] >= 2 and events["rod_stops"] >= 3, events
    assert ref.x_dot[-1] == 0.0 and ref.theta_dot[-1] == 0.0 and ref.theta[-1] != 0.0
    assert np.array_equal(ref.x_dot == 0.0, rk4.x_dot == 0.0)  # the same rows at rest


def test_break_away_from_rest_under_a_drive_pulse(events):
    """The rig at rest gets a 200 ms left pulse at 0.1 s: both bodies break away from
    rest (held by dry friction), the cart slides and stops again."""
    ref, rk4, diff = _both(preset("rig"), [0, 0, 0, 0, 0], parse_keys("0.1:a"), 1.0)
    assert np.all(diff < TOL), diff
    assert np.all(ref.x[ref.t <= 0.1] == 0.0) and ref.x.min() < -0.1
    assert events["cart_stops"] >= 1 and ref.x_dot[-1] == 0.0, events


def test_end_stop_impact_with_restitution(events):
    """The Lab-1 cart, driven left, hits the stop 5 cm away with restitution 0.5 and
    rebounds at half its speed (the rod's velocity jumps through the coupling)."""
    p = preset("lab1").replace({"track.half_length": 0.05, "track.restitution": 0.5})
    ref, rk4, diff = _both(p, [0, 0, 0, 0, 0], parse_keys("0.05:a"), 0.6)
    assert np.all(diff < TOL), diff
    assert events["hits_left"] == 1, events
    (_, before, after), = [e for e in events.log if e[0] == "hits_left"]
    assert after[0] == -0.05 and before[1] < -0.05 and after[1] == pytest.approx(-0.5 * before[1], rel=1e-12)
    assert after[3] != before[3]  # the impulse on the cart jolts the rod
    j = int(np.argmin(ref.x))
    assert ref.x[j] > -0.05 and ref.x_dot[j - 1] < 0.0 < ref.x_dot[j + 1] and ref.x[-1] > -0.04


def test_a_cart_held_on_a_stop_while_pushed_into_it(events):
    """The rig's cart, driven left into the stop 5 cm away (restitution 0.5): it bounces,
    the rebounds die out (dry friction, the engine's plastic-rebound rule) and it rests
    on the stop, held there while the pulse pushes it in; the rod swings on."""
    p = preset("rig").replace({"track.half_length": 0.05, "track.restitution": 0.5})
    ref, rk4, diff = _both(p, [0, 0, 0, 0, 0], parse_keys("0.05:a"), 0.6)
    assert np.all(diff < TOL), diff
    assert events["hits_left"] >= 3, events
    on = ref.x == -0.05
    pushed = on & (ref.commands < 0)
    assert pushed.sum() > 200 and np.all(ref.x_dot[on] == 0.0)
    assert np.any(ref.theta_dot[pushed] != 0.0)


def test_static_friction_agrees_with_rk4(events):
    """Static friction 1.5 x the kinetic level: the break-away under a pulse (against the
    static level) and the cart's stop agree with RK4 within the tolerance, at dt and 2 dt."""
    p = preset("rig").replace({"cart.static_ratio": 1.5})
    x0, keys = [0, 0, 0.5, 0, 0], parse_keys("0.1:a")
    ref, rk4, diff = _both(p, x0, keys, 1.0)
    assert np.all(diff < TOL), diff
    assert events["cart_stops"] >= 1 and ref.x_dot[-1] == 0.0, events
    _, _, coarse = _both(p, x0, keys, 1.0, dt=2 * DT)
    assert np.all(coarse < TOL), coarse


def test_no_progress_raises_naming_the_time_and_the_event(monkeypatch):
    """The old rule, a cart breaking away only if ``modes_c`` says so, leaves it held at
    the located instant (its margin is 0 to rounding) and the same event fires again at
    once: the guard must stop that with a SimulationError naming the time."""
    real = reference.apply_event

    def keep_held(kind, state, u, c, sx, sth, t_left):
        if kind.endswith("_breaks"):
            return state, reference._modes(state, u, c)
        return real(kind, state, u, c, sx, sth, t_left)

    monkeypatch.setattr(reference, "apply_event", keep_held)
    with pytest.raises(SimulationError, match=r"no progress at t = 0\.1625\d* s: the cart breaks away"):
        _run_bounded(60, simulate, HANG, [0, 0, 1.5, 0, 0], None, duration=0.2, dt=1e-3,
                     method="reference", idle="coast")


def test_the_guard_stops_after_a_bounded_number_of_events(monkeypatch):
    """A solver that, from the command change at 5 ms on, reports an event at the
    interval's start every time: the reference gives up after MAX_STALLED_EVENTS such
    events, naming the time, instead of looping."""
    real = reference.solve_ivp
    calls = []

    def stalled(fun, t_span, y0, events=None, **kw):
        if t_span[0] < 0.005 - 1e-12:
            return real(fun, t_span, y0, events=events, **kw)
        calls.append(t_span[0])
        assert len(calls) < 1000, "no guard: the reference loops"
        y = np.asarray(y0, dtype=float)
        return types.SimpleNamespace(
            status=1, message="event", t=np.array([t_span[0]]), y=y[:, None],
            t_events=[np.array([t_span[0]])] + [np.array([])] * (len(events) - 1),
            sol=lambda tt: np.repeat(y[:, None], np.size(tt), axis=1))

    monkeypatch.setattr(reference, "solve_ivp", stalled)
    u = np.r_[np.full(50, np.nan), np.full(50, 6.0)]
    with pytest.raises(SimulationError, match=r"no progress at t = 0\.005 s") as err:
        simulate(HANG, [0, 0, 1.5, 0, 0], u, duration=0.01, dt=1e-4, method="reference")
    assert len(calls) == reference.MAX_STALLED_EVENTS, calls
    assert np.allclose(calls, 0.005, rtol=0, atol=1e-15) and "use method rk4" in str(err.value)
