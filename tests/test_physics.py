"""The invariants of MODEL.md, tested against theory (not against earlier output)."""

import math

import numpy as np
import pytest
from scipy.special import ellipk

from pendulum_twin import preset, simulate, simulate_batch
from pendulum_twin.data.swing import swing_frequency
from pendulum_twin.integrate import batch, fixed_step
from pendulum_twin.physics import dynamics
from pendulum_twin.physics.dynamics import derivatives, linearize
from pendulum_twin.sim.schedule import parse_keys, parse_voltage

FRICTIONLESS = {"cart.viscous": 0.0, "cart.dry": 0.0, "pendulum.viscous": 0.0, "pendulum.dry": 0.0,
                "pendulum.drag": 0.0, "motor.viscous": 0.0, "track.half_length": 100.0}


@pytest.fixture(scope="module")
def base():
    return preset("lab1")


@pytest.fixture(scope="module")
def free(base):
    return base.replace(FRICTIONLESS)


def test_energy_and_momentum_conserved_rk4(free):
    tr = simulate(free, [0.0, 0.3, 2.5, 1.0, 0.0], None, duration=20.0, dt=1e-3, idle="coast")
    e = tr.energy
    drift = np.max(np.abs(e - e[0])) / abs(e[0])
    assert drift < 1e-8, drift
    p = tr.momentum
    assert np.max(np.abs(p - p[0])) < 1e-9 * max(1.0, abs(p[0]))
    assert np.ptp(tr.x_dot) > 0.05  # the cart really moves: the test is not trivial


def test_euler_energy_error_bounded_when_separable_first_order_when_coupled(free):
    """Semi-implicit Euler is symplectic for the separable pendulum (cart held): no drift,
    an O(dt) oscillation.  With the cart free the mass matrix depends on theta (not
    separable) and its energy error grows, but only at first order in dt."""
    held = free.replace({"cart.mass": 1e9})
    tr = simulate(held, [0, 0, 2.0, 0, 0], None, duration=20.0, dt=1e-3, method="euler", idle="coast")
    err = np.abs(tr.energy - tr.energy[0])
    half = len(err) // 2
    assert 1e-6 < err.max() < 2e-3
    assert err[half:].max() < 1.5 * err[:half].max()  # bounded, no secular growth
    drifts = []
    for dt in (2e-3, 1e-3):
        tr = simulate(free, [0, 0, 2.0, 0, 0], None, duration=10.0, dt=dt, method="euler", idle="coast")
        drifts.append(np.abs(tr.energy - tr.energy[0]).max())
    assert drifts[0] / drifts[1] == pytest.approx(2.0, rel=0.1)


def test_friction_and_braking_only_remove_energy(base):
    p = base.replace({"cart.dry": 0.05, "pendulum.dry": 0.002, "pendulum.drag": 1e-4})
    for idle in ("coast", "brake"):
        tr = simulate(p, [0, 0.4, 2.8, 0.5, 0], None, duration=10.0, dt=1e-3, idle=idle)
        de = np.diff(tr.energy)
        assert de.max() < 1e-9, (idle, de.max())
        assert tr.energy[-1] < tr.energy[0] - 0.05


def test_braking_dissipates_more_than_coasting(free):
    x0 = [0, 0.5, 0.3, 0, 0]
    coast = simulate(free, x0, None, duration=2.0, idle="coast")
    brake = simulate(free, x0, None, duration=2.0, idle="brake")
    assert abs(coast.energy[-1] - coast.energy[0]) < 1e-9
    assert brake.energy[-1] < brake.energy[0] - 1e-3


def test_mirror_symmetry(base):
    p = base.replace({"cart.dry": 0.05, "pendulum.dry": 0.001})
    a = simulate(p, [0.01, 0.1, 0.4, -0.2, 0], parse_keys("0.2:a,0.9:k,1.5:s"), duration=3.0)
    b = simulate(p, [-0.01, -0.1, -0.4, 0.2, 0], parse_keys("0.2:;,0.9:d,1.5:l"), duration=3.0)
    np.testing.assert_allclose(b.states, -a.states, rtol=0, atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, math.pi])
def test_equilibria(base, theta):
    d = derivatives([0.0, 0.0, theta, 0.0, 0.0], 0.0, base)
    assert np.max(np.abs(d)) < 1e-12
    tr = simulate(base, [0, 0, theta, 0, 0], None, duration=1.0)
    assert np.max(np.abs(tr.states[:, :4] - [0, 0, theta, 0])) < 1e-12


def test_upright_is_unstable_and_hanging_stable(base):
    for theta, unstable in ((math.pi, True), (0.0, False)):
        A, _ = linearize(base, theta)
        assert (np.max(np.linalg.eigvals(A).real) > 1e-3) == unstable


def test_small_swing_period_cart_held(free):
    held = free.replace({"cart.mass": 1e9})
    tr = simulate(held, [0, 0, 0.01, 0, 0], None, duration=10.0, idle="coast")
    period = 1.0 / swing_frequency(tr.t, tr.theta, "crossings")
    assert period == pytest.approx(held.small_swing_period, rel=1e-4)


def test_small_swing_period_cart_free(free):
    """Cart free and coasting: effective inertia J_p - (m l)^2 / M_eq."""
    m, l = free.pendulum.mass, free.pendulum.length
    j_eff = free.J_p - (m * l) ** 2 / free.M_eq
    expected = 2 * math.pi * math.sqrt(j_eff / (m * free.world.g * l))
    tr = simulate(free, [0, 0, 0.01, 0, 0], None, duration=10.0, idle="coast")
    period = 1.0 / swing_frequency(tr.t, tr.theta, "crossings")
    assert period == pytest.approx(expected, rel=1e-4)
    assert abs(period - free.small_swing_period) > 1e-3 * period  # really different from held


@pytest.mark.parametrize("amplitude", [1.0, 2.0, 2.8])
def test_large_swing_period_elliptic(free, amplitude):
    held = free.replace({"cart.mass": 1e9})
    tr = simulate(held, [0, 0, amplitude, 0, 0], None, duration=12.0, idle="coast")
    period = 1.0 / swing_frequency(tr.t, tr.theta_dot, "crossings")  # the rate crosses 0 at the turning points
    k = math.sin(amplitude / 2)
    m, l, g = held.pendulum.mass, held.pendulum.length, held.world.g
    expected = 4 * math.sqrt(held.J_p / (m * g * l)) * ellipk(k * k)
    assert period == pytest.approx(expected, rel=1e-5)


def test_cart_first_order_speed_response(base):
    p = base.replace({"pendulum.mass": 0.0, "pendulum.inertia": 1e-4, "cart.dry": 0.0,
                      "cart.viscous": 0.2, "motor.viscous": 1e-6, "track.half_length": 1e3,
                      "drive.pulley_radius": 0.01})
    v = 6.0
    k, R, B, r, cx = p.motor.k, p.motor.resistance, p.motor.viscous, p.drive.pulley_radius, p.cart.viscous
    denom = k * k + B * R + cx * R * r * r
    v_ss = k * v * r / denom
    tau = p.M_eq * R * r * r / denom
    tr = simulate(p, None, parse_voltage("0:6"), duration=5 * tau, dt=tau / 2000)
    expected = v_ss * (1 - np.exp(-tr.t / tau))
    assert np.max(np.abs(tr.x_dot - expected)) < 1e-8 * v_ss
    # and the current is (v - k omega) / R
    np.testing.assert_allclose(tr.current, (v - k * tr.x_dot / r) / R, rtol=1e-12)


def _final_error(p, x0, inputs_text, method, dt, ref):
    tr = simulate(p, x0, parse_voltage(inputs_text), duration=1.0, dt=dt, method=method)
    return np.max(np.abs(tr.states[-1, :4] - ref[:4]))


@pytest.mark.parametrize("method,order", [("rk4", 4.0), ("euler", 1.0)])
def test_convergence_order(base, method, order):
    p = base.replace({"drive.pulley_radius": 0.01, "pendulum.drag": 0.0, "track.half_length": 10.0})
    x0 = [0, 0, 2.0, 0, 0]
    schedule = "0:8,0.5:-8"  # switches at 0.5 s, on every grid below
    ref = simulate(p, x0, parse_voltage(schedule), duration=1.0, dt=1e-3, method="reference").states[-1]
    dts = [0.02, 0.01, 0.005, 0.0025] if method == "rk4" else [0.004, 0.002, 0.001, 0.0005]
    errs = [_final_error(p, x0, schedule, method, dt, ref) for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope == pytest.approx(order, abs=0.3), (errs, slope)


def _rk4_order(p, x0, inputs, duration, dts, **kw):
    """(reference run at dt = 0.1 ms, errors of the end state per dt, fitted order)."""
    ref = simulate(p, x0, inputs, duration=duration, dt=1e-4, **kw)
    errs = [np.max(np.abs(simulate(p, x0, inputs, duration=duration, dt=dt, **kw).states[-1, :4]
                          - ref.states[-1, :4])) for dt in dts]
    return ref, errs, np.polyfit(np.log(dts), np.log(errs), 1)[0]


def test_rk4_keeps_fourth_order_through_dry_friction_stops(base):
    """A sliding cart comes to rest under dry friction and stays stuck, while the rod,
    with dry friction at its pivot, reverses three times: each stop is located inside its
    step (linear guess + Newton), so the error at the end still falls as dt^4 (a
    linearly located stop alone gives an O(dt^2) error per event)."""
    p = base.replace({"drive.pulley_radius": 0.01, "cart.dry": 2.0, "pendulum.dry": 0.004,
                      "pendulum.drag": 0.0, "track.half_length": 10.0})
    ref, errs, slope = _rk4_order(p, [0, 0.6, 1.0, 0, 0], None, 1.5, [0.01, 0.005, 0.0025, 0.00125],
                                  idle="coast")
    assert np.sum(np.diff(np.sign(ref.theta_dot)) != 0) >= 3 and ref.x_dot[-1] == 0.0
    assert slope > 3.5, (errs, slope)


def test_rk4_keeps_fourth_order_from_rest_into_an_end_stop():
    """The rig at rest at 0.3 rad gets a 200 ms left pulse: both bodies break away from
    rest together (the rod the way the cart's acceleration swings it, not the way gravity
    alone would), the cart hits the stop 6 cm away (plastic), is held there by the pulse,
    and leaves it.  Every event is located inside its step, so RK4 stays 4th order
    (break-away directions chosen without the coupling, or an impact put at the step's
    end, each gave order 1)."""
    p = preset("rig").replace({"track.half_length": 0.06, "track.restitution": 0.0})
    ref, errs, slope = _rk4_order(p, [0, 0, 0.3, 0, 0], parse_keys("0:a"), 0.6, [0.004, 0.002, 0.001, 0.0005])
    assert ref.x.min() == -0.06 and ref.theta_dot[1] > 0
    assert slope > 3.5, (errs, slope)


def test_rk4_keeps_fourth_order_through_break_away(base):
    """A swinging rod pushes its cart, held by dry friction, loose four times in 1.5 s
    (the holding force crosses the limit smoothly, inside steps): each break-away is
    located inside its step, so RK4 stays 4th order (detected at step starts only, the
    measured order was 1.6 and the error 2000x larger)."""
    p = base.replace({"drive.pulley_radius": 0.01, "cart.dry": 0.6, "pendulum.dry": 0.0,
                      "pendulum.drag": 0.0, "track.half_length": 10.0})
    ref, errs, slope = _rk4_order(p, [0, 0, 1.5, 0, 0], None, 1.5, [0.01, 0.005, 0.0025, 0.00125],
                                  idle="coast")
    held = ref.x_dot == 0.0
    assert np.sum(held[:-1] & ~held[1:]) >= 3
    assert slope > 3.5, (errs, slope)


def test_break_away_modes_are_consistent():
    """From rest, the chosen dry-friction modes are a consistent pair: a body set sliding
    accelerates the way it slides, a held one stays held (a heavy rod on the rig's cart,
    random motor commands; choosing each body's mode from the other's acceleration in the
    current guess gave a sliding rod accelerating backwards, about 1 % of such states)."""
    p = preset("rig").replace({"pendulum.mass": 0.5, "cart.dry": 4.7344256346869615,
                               "pendulum.dry": 0.07298621695176308})
    pa = p.to_array()
    rng = np.random.default_rng(3)
    bad = 0
    for th, u in zip(rng.uniform(-math.pi, math.pi, 3000), rng.uniform(-12, 12, 3000)):
        i = dynamics.motor_current(0.0, 0.0, u, pa)
        sx, sth = dynamics.friction_modes(0.0, 0.0, th, 0.0, i, pa)
        xdd, thdd = dynamics.accelerations(0.0, th, 0.0, i, pa, sx, sth)
        bad += (sx != 0 and xdd * sx <= 0) or (sth != 0 and thdd * sth <= 0)
    assert bad == 0
    # the state the scan first found: the rod must stay held, the cart slide left
    th, u = -3.031741887347713, -8.563122633924534
    tr = simulate(p, [0, 0, th, 0, 0], np.full(3, u), duration=0.003, dt=1e-3)
    assert np.all(tr.theta == th) and np.all(tr.theta_dot == 0.0) and tr.x_dot[1] < 0


def test_a_cart_pushed_into_an_elastic_stop_comes_to_rest_on_it():
    """Restitution 0.5, no dry friction, the motor pushing into the stop: the bounces
    (a Zeno sequence) end in the step where the push would bring the rebound back, and
    the cart then rests on the stop (it used to keep a rebound speed at every step)."""
    p = preset("rig").replace({"cart.dry": 0.0, "track.restitution": 0.5, "track.half_length": 0.1})
    tr = simulate(p, [0, 0, 0, 0, 0], np.full(2000, 6.0), duration=2.0, dt=1e-3)
    on = np.abs(tr.x) >= 0.1
    assert on.sum() > 1000 and np.all(tr.x_dot[on] == 0.0)
    e = simulate(p.replace({"track.restitution": 1.0}), [0, 0.5, 0, 0, 0], None, duration=2.0, dt=1e-3,
                 idle="coast").energy
    assert np.max(np.diff(e)) < 1e-9  # an elastic stop and a rebound made plastic add no energy


def test_batched_equals_looped_bit_for_bit(base):
    rng = np.random.default_rng(0)
    n = 16
    sets = [base.replace({"pendulum.length": 0.3 + 0.1 * rng.random(), "cart.dry": 0.05 * rng.random(),
                          "pendulum.dry": 0.002 * rng.random(), "track.half_length": 0.2})
            for _ in range(n)]
    x0 = np.column_stack([np.zeros(n), np.zeros(n), rng.uniform(-1, 1, n), np.zeros(n), np.zeros(n)])
    u = np.where(rng.random((n, 400)) < 0.3, np.inf * np.sign(rng.random((n, 400)) - 0.5), 0.0)
    batched = simulate_batch(sets, x0, u, dt=1e-3, substeps=5)
    for j in range(n):
        one = np.empty((401, 5))
        batch.rollout_one(sets[j].to_array(), x0[j], u[j], 5, 1e-3, fixed_step.RK4, one)
        assert np.array_equal(batched[j], one)
    final = simulate_batch(sets, x0, u, dt=1e-3, substeps=5, record=False)
    assert np.array_equal(final, batched[:, -1])


def test_single_trajectory_equals_batch_row(base):
    sched = parse_keys("0.1:a,0.6:l")
    tr = simulate(base, [0, 0, 0.2, 0, 0], sched, duration=1.0)
    u = sched.commands(1000, 1e-3)
    batched = simulate_batch(base, [0, 0, 0.2, 0, 0], u[None, :], dt=1e-3)
    assert np.array_equal(batched[0], tr.states)


def _stiction_params(base):
    return base.replace({"pendulum.dry": 0.01, "pendulum.viscous": 1e-4, "cart.mass": 1e6})


def test_released_inside_stiction_band_stays_put(base):
    p = _stiction_params(base)
    band = math.asin(p.pendulum.dry / (p.pendulum.mass * p.world.g * p.pendulum.length))
    tr = simulate(p, [0, 0, 0.9 * band, 0, 0], None, duration=2.0)
    assert np.all(tr.theta == 0.9 * band) and np.all(tr.theta_dot == 0.0)


def test_released_outside_band_stops_inside_it(base):
    p = _stiction_params(base)
    band = math.asin(p.pendulum.dry / (p.pendulum.mass * p.world.g * p.pendulum.length))
    tr = simulate(p, [0, 0, 0.5, 0, 0], None, duration=30.0)
    last = tr.theta[-2000:]
    assert np.all(tr.theta_dot[-2000:] == 0.0)  # at rest (stuck), not creeping
    assert np.ptp(last) == 0.0
    assert 0.0 < abs(last[-1]) <= band * (1 + 1e-9)
    assert abs(last[-1]) > 1e-3 * band  # rests off zero: real stick-slip, not viscous decay


def test_cart_dry_friction_holds_short_pulse(base):
    """A weak pulse does not overcome the cart's dry friction: the cart does not move at all."""
    stall_force = base.motor.k * base.drive.supply_voltage / (base.motor.resistance * base.drive.pulley_radius)
    p = base.replace({"cart.dry": 1.1 * stall_force})
    tr = simulate(p, None, parse_keys("0.1:;"), duration=0.5)
    assert np.all(tr.x == 0.0)
    weaker = base.replace({"cart.dry": 0.5 * stall_force})
    assert simulate(weaker, None, parse_keys("0.1:;"), duration=0.5).x[-1] > 0


@pytest.mark.parametrize("restitution", [0.0, 0.5])
def test_cart_stops_at_end_stop(base, restitution):
    p = base.replace({"drive.pulley_radius": 0.01, "track.half_length": 0.1, "track.restitution": restitution})
    tr = simulate(p, [0, 0, 0.3, 0, 0], parse_voltage("0:12"), duration=2.0)
    assert tr.x.max() <= 0.1 and tr.x.min() >= -0.1
    assert tr.x[-1] == pytest.approx(0.1)
    assert np.sum(tr.x == 0.1) > 100  # pressed against the stop for a while


def _inductance_limit(p0):
    """The reduced model's run of two presses, and the largest x error [m] of the run with
    L = 1e-3 and 1e-4 H against it (L -> 0 must converge to it)."""
    sched = parse_keys("0.05:a,0.4:l")
    reduced = simulate(p0, [0, 0, 0.3, 0, 0], sched, duration=0.8, dt=1e-4)
    errs = []
    for ind in (1e-3, 1e-4):
        full = simulate(p0.replace({"motor.inductance": ind}), [0, 0, 0.3, 0, 0], sched, duration=0.8, dt=1e-5)
        errs.append(np.max(np.abs(full.x[::10] - reduced.x)))
    return reduced, errs


def test_inductance_converges_to_reduced_model(base):
    _, errs = _inductance_limit(base.replace({"drive.pulley_radius": 0.01}))
    assert errs[1] < 0.2 * errs[0]
    assert errs[1] < 1e-3


def test_pulse_drives_then_brakes(base):
    sched = parse_keys("0.1:j")  # right, 50 ms
    tr = simulate(base, None, sched, duration=0.3)
    v_full = base.drive.supply_voltage - base.drive.bridge_drop
    driving = tr.voltage == v_full
    assert driving.sum() == 50 and np.all(tr.voltage[~driving] == 0.0)
    assert tr.x_dot[150] > 0 and tr.x[-1] > 0  # right is +x


@pytest.mark.parametrize("r_d", [0.0, 3.0])
def test_bridge_resistance_drives_through_r_plus_r_d_and_brakes_through_r(base, r_d):
    """MODEL.md's cart alone (m = 0, L = 0, no dry friction) with the bridge's series
    resistance R_d while it drives: a first-order rise to k v r / (k^2 + (B + c_x r^2)(R + R_d))
    with the time constant M_eq (R + R_d) r^2 / (k^2 + ...), the current (v - k omega) / (R + R_d);
    then braked (terminals shorted through the low sides) a decay with R alone,
    M_eq R r^2 / (k^2 + (B + c_x r^2) R), whatever R_d; energy only falls while braked."""
    p = base.replace({"pendulum.mass": 0.0, "pendulum.inertia": 1e-4, "cart.dry": 0.0,
                      "cart.viscous": 0.2, "motor.viscous": 1e-6, "track.half_length": 1e3,
                      "drive.pulley_radius": 0.01, "drive.bridge_resistance": r_d})
    v = 6.0
    k, R, B, r, cx = p.motor.k, p.motor.resistance, p.motor.viscous, p.drive.pulley_radius, p.cart.viscous

    def law(res):
        denom = k * k + B * res + cx * res * r * r
        return k * v * r / denom, p.M_eq * res * r * r / denom

    v_ss, tau_d = law(R + r_d)
    _, tau_b = law(R)
    dt = tau_b / 2000
    t_off = round(3 * tau_d / dt) * dt  # on the grid: the brake starts exactly there
    tr = simulate(p, None, parse_voltage(f"0:6,{t_off}:0"), duration=t_off + 3 * tau_b, dt=dt)
    on = tr.t <= t_off
    np.testing.assert_allclose(tr.x_dot[on], v_ss * (1 - np.exp(-tr.t[on] / tau_d)), atol=1e-8 * v_ss)
    driving = (tr.t > 0.5 * dt) & (tr.t < t_off - 0.5 * dt)  # the rows a driven step led to
    np.testing.assert_allclose(tr.current[driving], (v - k * tr.x_dot[driving] / r) / (R + r_d), rtol=1e-9)
    braked = tr.t > t_off + 0.5 * dt
    np.testing.assert_allclose(tr.current[braked], -k * tr.x_dot[braked] / r / R, rtol=1e-9)
    v_off = v_ss * (1 - math.exp(-t_off / tau_d))
    off = tr.t >= t_off - 0.5 * dt
    np.testing.assert_allclose(tr.x_dot[off], v_off * np.exp(-(tr.t[off] - t_off) / tau_b), atol=1e-8 * v_ss)
    assert np.all(np.diff(tr.energy[off]) <= 1e-15)


def test_bridge_resistance_with_inductance_converges_to_the_reduced_model(base):
    """With L > 0 the current through L di/dt = v - (R + R_d) i - k omega while driving
    (R alone braking) approaches the reduced model's as L -> 0."""
    p0 = base.replace({"drive.pulley_radius": 0.01, "drive.bridge_resistance": 4.0})
    reduced, errs = _inductance_limit(p0)
    assert errs[1] < 0.2 * errs[0] and errs[1] < 1e-3
    plain = simulate(p0.replace({"drive.bridge_resistance": 0.0}), [0, 0, 0.3, 0, 0], parse_keys("0.05:a,0.4:l"),
                     duration=0.8, dt=1e-4)
    assert np.max(np.abs(plain.x - reduced.x)) > 10 * errs[1]  # and R_d matters at all
