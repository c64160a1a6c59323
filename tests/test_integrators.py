"""Tests of :mod:`evjax.integrators`: convergence order, low-speed stiffness.

References are independent of the integrators under test: scipy's DOP853
at rtol 1e-13 on the same vehicle ODE (``evjax.vehicle.vehicle_derivative``
with inputs held constant, so that the zero-order hold of the manoeuvre
signals does not limit the order), and analytic quasi-steady wheel slips.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import evjax
from evjax import SimConfig, default_params, make_maneuver, rollout, simulate
from evjax.driver import DriverState
from evjax.integrators import integrator_step
from evjax.tire import per_wheel
from evjax.vehicle import WheelInputs, from_step_frame, step_frame, vehicle_derivative

# --------------------------------------------------------------------------
# Convergence order on a smooth, non-stiff manoeuvre

# 20 m/s, constant steer and drive torque from t = 0, over 1 s: a yaw and
# speed transient, every tire in its linear range, slip > 0 throughout (so
# the max() in the slip denominator never switches branch), 'lag' drive
# started at its request (no 2 ms transient).
SPEED, STEER, TORQUE, DURATION = 20.0, 0.02, 150.0, 1.0


def _problem(params, steer, torque, v0, torque0):
    """(f(y) -> (dy/dt, forces), y0) for constant inputs, 'lag' drive."""
    dtype = params.vehicle.m.dtype
    c, s = np.cos(steer), np.sin(steer)
    u = WheelInputs(
        cos_steer=jnp.asarray(c, dtype), sin_steer=jnp.asarray(s, dtype),
        torque_request=jnp.full((4,), torque, dtype), brake=jnp.zeros((4,), dtype),
        mu=jnp.full((4,), 0.9, dtype), sin_slope=jnp.zeros((), dtype),
    )
    tire = per_wheel(params.tire)
    f = functools.partial(vehicle_derivative, params, tire, "lag", u=u)
    y0 = evjax.initial_state(params, make_maneuver(1, 1e-3, v0=v0, dtype=dtype)).vehicle
    return f, y0._replace(torque=jnp.full((4,), torque0, dtype))


def _reference(f, y0, duration):
    """Final state of a DOP853 solve at rtol 1e-13 (flat float64 vector)."""
    flat0, unravel = ravel_pytree(y0)
    rhs = jax.jit(lambda y: ravel_pytree(f(unravel(y))[0])[0])
    sol = solve_ivp(lambda t, y: np.asarray(rhs(jnp.asarray(y))), (0.0, duration), np.asarray(flat0),
                    method="DOP853", rtol=1e-13, atol=1e-12)
    assert sol.success, sol.message
    return sol.y[:, -1]


@pytest.fixture(scope="module")
def smooth_reference():
    with jax.enable_x64(True):
        f, y0 = _problem(default_params(), STEER, TORQUE, SPEED, TORQUE)
        return _reference(f, y0, DURATION)


@functools.partial(jax.jit, static_argnames=("name", "stiff", "heading"))
def _integrate(params, h, n, *, name, stiff, heading=False):
    """n steps of size h (both traced: one compilation serves every h).

    ``heading``: each step integrates in the step frame (the pose relative
    to the step start's) and turns the displacement into the earth frame
    once, as the simulator's step does."""
    f, y0 = _problem(params, STEER, TORQUE, SPEED, TORQUE)
    advance = integrator_step(name)

    def body(i, y):
        if not heading:
            return advance(f, y, h, stiff_wheels=stiff)[0]
        frame = (jnp.cos(y.psi), jnp.sin(y.psi))
        g = functools.partial(f.func, *f.args, u=f.keywords["u"]._replace(heading=frame))
        return from_step_frame(y, advance(g, step_frame(y), h, stiff_wheels=stiff)[0], frame)

    return ravel_pytree(jax.lax.fori_loop(0, n, body, y0))[0]


@pytest.mark.parametrize(
    "name, stiff, steps, order, heading",
    [
        ("rk4", True, (200, 400, 800), 4.0, False),
        ("rk4", False, (200, 400, 800), 4.0, True),
        ("rk4", False, (200, 400, 800), 4.0, False),
        ("euler", True, (1000, 2000, 4000), 1.0, False),
        ("euler", False, (1000, 2000, 4000), 1.0, False),
    ],
)
def test_convergence_order(x64, smooth_reference, name, stiff, steps, order, heading):
    """Halving dt divides the final-state error by 2^order.

    Error: max over the state of |y - y_ref| / max(|y_ref|, 1). Measured
    orders (dt = 1/200 -> 1/400 -> 1/800 s): RK4 with the exponential wheel
    update 4.12, 4.06; plain RK4 4.24, 4.12. Euler (dt = 1/1000 -> 1/4000 s):
    1.012, 1.006 exponential, 1.000, 1.000 plain. The exponential wheel
    update keeps order 4 but with a larger error constant (1.1e-5 vs 3.6e-9
    at dt = 1/200 s).
    """
    params = default_params()
    scale = np.maximum(np.abs(smooth_reference), 1.0)
    errors = []
    for n in steps:
        y = np.asarray(_integrate(params, DURATION / n, n, name=name, stiff=stiff, heading=heading))
        errors.append(np.max(np.abs(y - smooth_reference) / scale))
    errors = np.array(errors)
    observed = np.log2(errors[:-1] / errors[1:])
    assert np.all(np.abs(observed - order) < (0.5 if order == 4.0 else 0.1)), (errors, observed)


def test_rollout_matches_reference(x64, smooth_reference):
    """The full rollout (driver sampling, step wiring) integrates the same ODE.

    Default config (RK4, exponential wheels) at dt = 1 ms; the inputs come
    through a manoeuvre with the speed controller and path follower off.
    Measured error 1.5e-8 (the RK4 truncation error at this dt).
    """
    params = default_params()
    n = 1000
    man = make_maneuver(n, DURATION / n, steer=STEER, torque=TORQUE, v0=SPEED)
    _, y0 = _problem(params, STEER, TORQUE, SPEED, TORQUE)
    z = jnp.zeros(())
    final, _ = rollout(params, man, state0=evjax.State(vehicle=y0, driver=DriverState(speed_int=z, path_s=z)))
    y = np.asarray(ravel_pytree(final.vehicle)[0])
    err = np.max(np.abs(y - smooth_reference) / np.maximum(np.abs(smooth_reference), 1.0))
    assert err < 1e-6, err
    # The reference did move: 20 m/s plus acceleration, and a turn.
    ref = ravel_pytree(y0)[1](jnp.asarray(smooth_reference))
    assert float(ref.vx) > 20.5 and float(ref.yaw_rate) > 0.1


# --------------------------------------------------------------------------
# Low speed: the stiff wheel mode at dt = 1 ms

LOW_T, LOW_DT = 3000, 1e-3  # 3 s
FULL_TORQUE = 3.0 * 385.0  # G Tm_max [N m at the wheel]
LAUNCH_TORQUE = 100.0  # well inside the tire's adhesion: the stiffest case


def _launch_slip(params, torque):
    """Quasi-steady slip of every wheel of a car launched by ``torque`` per wheel.

    Momentum: m_eff a = 4 T / R - Crr m g (tanh ~ 1 once rolling), wheel:
    R Fx = T - Jw a / R, Dugoff in adhesion: Fx = Cx lambda / (1 + lambda).
    """
    v = params.vehicle
    m, jw, radius = float(v.m), float(v.jw), float(v.radius)
    accel = (4.0 * torque / radius - float(v.crr) * m * float(v.g)) / (m + 4.0 * jw / radius**2)
    fx = (torque - jw * accel / radius) / radius
    cx = float(params.tire.cx[0])
    return fx / (cx - fx)


@pytest.fixture(scope="module")
def low_speed():
    """Trajectories of three low-speed cases (float32), with and without stiff wheels."""
    params = default_params()
    cases = {
        "brake": make_maneuver(LOW_T, LOW_DT, brake=700.0, v0=5.0),
        "full": make_maneuver(LOW_T, LOW_DT, torque=FULL_TORQUE, v0=0.0),
        "launch": make_maneuver(LOW_T, LOW_DT, torque=LAUNCH_TORQUE, v0=0.0),
    }
    out = {}
    for stiff in (True, False):
        for name, man in cases.items():
            tr = simulate(params, man, SimConfig(stiff_wheels=stiff))
            out[name, stiff] = jax.tree_util.tree_map(np.asarray, tr)
    return params, out


def _sign_flips(a):
    s = np.sign(a)
    return int(np.sum(s[1:] != s[:-1]))


@pytest.mark.parametrize("case", ["brake", "full", "launch"])
def test_low_speed_finite(low_speed, case):
    _, out = low_speed
    traj = out[case, True]
    for name in evjax.TRAJECTORY_FIELDS:
        assert np.all(np.isfinite(getattr(traj, name))), name


def test_brake_to_standstill_stays_at_rest(low_speed):
    """700 N m on each wheel from 5 m/s: the car stops and stays parked.

    With the brake's tanh(omega / 0.1) the wheel mode has a rate of
    Tb / (0.1 Jw) = 5450 1/s (k dt = 5.5 at 1 ms, beyond RK4's 2.79).
    """
    _, out = low_speed
    tr = out["brake", True]
    t = tr.time
    assert tr.vx[t < 0.5].min() > 1.0 and tr.vx[t >= 1.0].max() < 1e-3  # stops near 0.9 s
    rest = t >= 1.5
    assert np.max(np.abs(tr.vx[rest])) < 1e-4 and np.std(tr.vx[rest]) < 1e-5
    assert np.max(np.abs(tr.wheel_speed[rest])) < 1e-3 and np.max(np.std(tr.wheel_speed[rest], axis=0)) < 1e-5
    # Parked on flat ground: the tires carry no longitudinal force.
    assert np.max(np.abs(tr.Fx[rest])) < 1.0


@pytest.mark.parametrize("case", ["full", "launch"])
def test_start_from_rest_does_not_chatter(low_speed, case):
    """From rest, full torque (wheels spin up) or 100 N m (adhesion, k dt = 5).

    After the first 0.2 s the slip ratio keeps its sign and the wheel
    speed's increments do not alternate step to step (measured: no slip
    flip; at most 4 sign changes of d omega in 2800 steps, where the front
    wheels reach their power limit).
    """
    params, out = low_speed
    tr = out[case, True]
    later = tr.time >= 0.2
    for w in range(4):
        assert _sign_flips(tr.slip_ratio[later, w]) == 0, w
        assert _sign_flips(np.diff(tr.wheel_speed[later, w])) <= 10, w
    assert tr.vx[-1] > 2.0  # it did get going
    if case == "launch":
        # Quasi-steady slip (measured at 0.5 s: 0.00932 vs 0.00888, +5 %;
        # see test_low_speed_launch_accuracy for the tighter check).
        expected = _launch_slip(params, LAUNCH_TORQUE)
        got = tr.slip_ratio[np.searchsorted(tr.time, 0.5)]
        np.testing.assert_allclose(got, expected, rtol=0.1)


def test_plain_rk4_fails_at_low_speed(low_speed):
    """Why the exponential wheel update exists: the same cases with plain RK4.

    Plain RK4 does not blow up here (the tire and brake saturate), but it
    settles on spurious states: parked with the brakes on, the front wheels
    keep turning at 0.32 rad/s, the rear ones at -0.21 rad/s, the tires
    fight with +-3 kN and the car creeps backwards (-0.014 m/s after 3 s);
    the 100 N m launch runs at a slip of 0.128 instead of 0.0089 (14 times).
    """
    params, out = low_speed
    brake = out["brake", False]
    rest = brake.time >= 1.5
    assert np.max(np.abs(brake.wheel_speed[rest])) > 0.1
    assert np.max(np.abs(brake.Fx[rest])) > 1000.0
    assert abs(brake.vx[-1]) > 1e-3
    launch = out["launch", False]
    expected = _launch_slip(params, LAUNCH_TORQUE)
    assert np.min(launch.slip_ratio[np.searchsorted(launch.time, 0.5)]) > 5.0 * expected


def test_low_speed_launch_accuracy(x64):
    """Launch from rest at 100 N m, default config at dt = 1 ms, vs DOP853.

    A stiff treatment should be accurate as well as stable: demand vx(1 s)
    within 0.5 % and the slip within 2 % of the tight reference (measured:
    6e-6 and 1.0 %; before the momentum correction of
    :func:`evjax.vehicle.conserve_wheel_momentum`, 2.4 % and 5 %).
    """
    params = default_params()
    n = 1000
    f, y0 = _problem(params, 0.0, LAUNCH_TORQUE, 0.0, 0.0)
    ref = ravel_pytree(y0)[1](jnp.asarray(_reference(f, y0, DURATION)))
    final, _ = rollout(params, make_maneuver(n, DURATION / n, torque=LAUNCH_TORQUE, v0=0.0))
    assert float(ref.vx) > 0.5  # it moved
    rel_vx = abs(float(final.vehicle.vx) / float(ref.vx) - 1.0)
    _, forces_ref = f(ref)
    _, forces = f(final.vehicle)
    rel_slip = np.max(np.abs(np.asarray(forces.slip) / np.asarray(forces_ref.slip) - 1.0))
    assert rel_vx < 5e-3, f"vx(1 s) off by {100 * rel_vx:.2f} %"
    assert rel_slip < 2e-2, f"slip off by {100 * rel_slip:.2f} %"
    # The momentum the tires pass between wheels and body is conserved:
    # m vx + sum(Jw omega) / R agrees with the reference's.
    v = params.vehicle
    momentum = lambda y: float(v.m * y.vx + v.jw / v.radius * jnp.sum(y.omega))  # noqa: E731
    assert momentum(final.vehicle) == pytest.approx(momentum(ref), rel=1e-4)


def test_braking_to_rest_accuracy(x64):
    """700 N m on each wheel from 5 m/s to rest, default config at dt = 1 ms
    (the brake torque found implicitly each step, evjax.wheel.held_brake_torque),
    vs DOP853 at rtol 1e-10 of the same equations with the brake's
    tanh(omega / 0.1) at every instant: the speed within 1 mm/s over the
    stop (it ends near 0.9 s) and parked at rest after it (measured:
    1.5e-5 m/s at most before the stop, 6e-5 m/s around it)."""
    params = default_params()
    dtype = params.vehicle.m.dtype
    u = WheelInputs(
        cos_steer=jnp.asarray(1.0, dtype), sin_steer=jnp.asarray(0.0, dtype),
        torque_request=jnp.zeros((4,), dtype), brake=jnp.full((4,), 700.0, dtype),
        mu=jnp.full((4,), 0.9, dtype), sin_slope=jnp.zeros((), dtype),
    )
    f = functools.partial(vehicle_derivative, params, per_wheel(params.tire), "lag", u=u)
    y0 = evjax.initial_state(params, make_maneuver(1, 1e-3, v0=5.0, dtype=dtype)).vehicle
    flat0, unravel = ravel_pytree(y0)
    rhs = jax.jit(lambda y: ravel_pytree(f(unravel(y))[0])[0])
    times = np.arange(0, 1500) * 1e-3
    sol = solve_ivp(lambda t, y: np.asarray(rhs(jnp.asarray(y))), (0.0, times[-1]), np.asarray(flat0),
                    method="DOP853", rtol=1e-10, atol=1e-10, t_eval=times)
    assert sol.success, sol.message
    marker = jax.tree_util.tree_map(jnp.zeros_like, y0)._replace(vx=jnp.ones_like(y0.vx))
    ref_vx = sol.y[int(np.flatnonzero(np.asarray(ravel_pytree(marker)[0]))[0])]
    tr = simulate(params, make_maneuver(1500, 1e-3, brake=700.0, v0=5.0))
    err = np.abs(np.asarray(tr.vx) - ref_vx)
    assert ref_vx[times < 0.5].min() > 1.0 and ref_vx[-1] < 1e-4  # the reference stops
    assert np.max(err) < 1e-3, np.max(err)
    assert np.max(np.abs(np.asarray(tr.vx)[times >= 1.2])) < 1e-4
