"""Property-based tests of one simulator step (evjax.step) over random states.

Hypothesis draws vehicle states (standstill, locked and reverse-spinning
wheels, lifted wheels through extreme lagged accelerations), inputs
(steering, torque, brakes, friction down to 0, slope, the closed-loop
driver on or off) and parameters (mass, inertias and tire stiffnesses over
[0.2, 5] x default, speed-dependent friction). One step must give a finite
state and trajectory sample, and finite gradients of a scalar of the new
state with respect to the state, every parameter (tire cx, cy among them)
and the inputs (mu among them).

Each static configuration (tire type, drive, integrator) is compiled once;
the draws are fed to it as arrays. The default run covers all pairs of the
three binary choices with four configurations (an L4 orthogonal array); the
other four are marked ``slow`` (they run by default and in CI;
``-m 'not slow'`` leaves them out).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evjax
from evjax.driver import DriverState
from evjax.simulator import Path, State, StepInput
from evjax.vehicle import VehicleState

DT = 1e-3
DTYPE = jnp.float32
MAX_EXAMPLES = 100

# (tire, drive, integrator).
FAST = [
    ("dugoff", "ideal", "rk4"), ("dugoff", "lag", "euler"),
    ("magic", "lag", "rk4"), ("magic", "ideal", "euler"),
]
SLOW = [
    ("dugoff", "ideal", "euler"), ("dugoff", "lag", "rk4"),
    ("magic", "ideal", "rk4"), ("magic", "lag", "euler"),
]
# Each configuration costs 4 to 20 s of compilation on 2 CPU cores: the
# other four are marked slow, so that a quick local run can leave them out.
_SLOW_MARKS = [pytest.mark.slow]
CONFIGS = [pytest.param(c, id="-".join(c)) for c in FAST] + [
    pytest.param(c, id="-".join(c), marks=_SLOW_MARKS) for c in SLOW
]


def _path():
    s = np.arange(0.0, 301.0)
    pts = np.stack([s - 50.0, 2.0 * np.sin(s / 40.0)], -1)
    ds = jnp.asarray(float(np.hypot(1.0, 0.05)), DTYPE)
    return Path(x=jnp.asarray(pts[:, 0], DTYPE), y=jnp.asarray(pts[:, 1], DTYPE), ds=ds)


def _loss_and_outputs(params, state, u, *, config, path):
    new, out = evjax.step(params, config, DT, path, state, u)
    loss = sum(jnp.sum(jnp.square(leaf)) for leaf in jax.tree_util.tree_leaves(new.vehicle))
    return loss, (new, out)


@functools.cache
def compiled(tire, drive, integrator):
    """jit(value_and_grad) of one step for a static configuration."""
    config = evjax.SimConfig(integrator=integrator, drive=drive)
    f = functools.partial(_loss_and_outputs, config=config, path=_path())
    return jax.jit(jax.value_and_grad(f, argnums=(0, 1, 2), has_aux=True))


# --- strategies -------------------------------------------------------------------

finite = functools.partial(st.floats, allow_nan=False, allow_infinity=False)


def maybe_zero(lo, hi):
    return st.one_of(st.just(0.0), finite(lo, hi))


@st.composite
def wheel_speed(draw, vx, radius):
    mode = draw(st.sampled_from(["locked", "rolling", "slipping", "reverse", "any"]))
    if mode == "locked":
        return 0.0
    if mode == "rolling":
        return vx / radius
    if mode == "slipping":
        return vx / radius * (1.0 + draw(finite(-0.3, 0.3)))
    if mode == "reverse":
        return -abs(vx) / radius - draw(finite(0.0, 50.0))
    return draw(finite(-300.0, 300.0))


@st.composite
def cases(draw):
    """One (state, input, parameter-scale) draw as a dict of floats / lists."""
    radius = 0.294
    standstill = draw(st.booleans())
    vx = 0.0 if standstill else draw(maybe_zero(-15.0, 60.0))
    vy = 0.0 if standstill else draw(maybe_zero(-5.0, 5.0))
    r = 0.0 if standstill else draw(maybe_zero(-2.0, 2.0))
    omega = [draw(wheel_speed(vx, radius)) for _ in range(4)]
    case = dict(
        x=draw(finite(-50.0, 250.0)), y=draw(finite(-20.0, 20.0)), psi=draw(finite(-3.2, 3.2)),
        vx=vx, vy=vy, yaw_rate=r, omega=omega,
        torque_state=[draw(finite(-1200.0, 1200.0)) for _ in range(4)],
        ax_lt=draw(maybe_zero(-30.0, 30.0)), ay_lt=draw(maybe_zero(-30.0, 30.0)),
        speed_int=draw(finite(-20.0, 20.0)), path_s=draw(finite(-10.0, 300.0)),
        steer=draw(maybe_zero(-0.6, 0.6)),
        torque=[draw(maybe_zero(-2000.0, 2000.0)) for _ in range(4)],
        brake=[draw(maybe_zero(0.0, 3000.0)) for _ in range(4)],
        mu=[draw(st.sampled_from([0.0, 1.2]) | finite(0.0, 1.2)) for _ in range(4)],
        slope=draw(maybe_zero(-0.3, 0.3)), v_ref=draw(finite(0.0, 40.0)),
        speed_control=draw(st.sampled_from([0.0, 1.0]) | finite(0.0, 1.0)),
        path_follow=draw(st.sampled_from([0.0, 1.0]) | finite(0.0, 1.0)),
        m=draw(finite(0.2, 5.0)), jz=draw(finite(0.2, 5.0)), jw=draw(finite(0.2, 5.0)),
        cx=[draw(finite(0.2, 5.0)) for _ in range(2)], cy=[draw(finite(0.2, 5.0)) for _ in range(2)],
        eps_r=draw(st.sampled_from([0.0, 0.015]) | finite(0.0, 0.05)),
    )
    return case


def build(tire, case):
    """(params, state, input) pytrees of float32 arrays from one draw."""
    a = lambda v: jnp.asarray(np.asarray(v, np.float64), DTYPE)  # noqa: E731
    p = evjax.default_params(tire, dtype=DTYPE)
    pv = p.vehicle
    v = pv._replace(m=pv.m * a(case["m"]), jz=pv.jz * a(case["jz"]), jw=pv.jw * a(case["jw"]))
    t = p.tire._replace(cx=p.tire.cx * a(case["cx"]), cy=p.tire.cy * a(case["cy"]), eps_r=a(case["eps_r"]))
    params = p._replace(vehicle=v, tire=t)
    vehicle = VehicleState(
        x=a(case["x"]), y=a(case["y"]), psi=a(case["psi"]), vx=a(case["vx"]), vy=a(case["vy"]),
        yaw_rate=a(case["yaw_rate"]), omega=a(case["omega"]), torque=a(case["torque_state"]),
        ax_lt=a(case["ax_lt"]), ay_lt=a(case["ay_lt"]),
    )
    driver = DriverState(speed_int=a(case["speed_int"]), path_s=a(case["path_s"]))
    state = State(vehicle=vehicle, driver=driver)
    u = StepInput(
        time=a(0.0), steer=a(case["steer"]), torque=a(case["torque"]), brake=a(case["brake"]),
        mu=a(case["mu"]), slope=a(case["slope"]), v_ref=a(case["v_ref"]),
        speed_control=a(case["speed_control"]), path_follow=a(case["path_follow"]),
    )
    return params, state, u


def _nonfinite(tree):
    """Key paths of the leaves of ``tree`` that hold inf or NaN."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(k) for k, x in leaves if not np.all(np.isfinite(np.asarray(x)))]


def check_case(tire, drive, integrator, case):
    params, state, u = build(tire, case)
    evjax.validate_params(params)
    (loss, (new, out)), grads = compiled(tire, drive, integrator)(params, state, u)
    assert not _nonfinite(new), ("state", _nonfinite(new), case)
    assert not _nonfinite(out), ("trajectory", _nonfinite(out), case)
    assert np.isfinite(float(loss))
    g_params, g_state, g_u = grads
    assert not _nonfinite(g_state), ("d/d state", _nonfinite(g_state), case)
    assert not _nonfinite(g_params), ("d/d params", _nonfinite(g_params), case)
    assert not _nonfinite(g_u), ("d/d input", _nonfinite(g_u), case)
    # The named gradients exist (are not pruned to None) and have the right shape.
    assert g_params.tire.cx.shape == (2,) and g_params.tire.cy.shape == (2,) and g_u.mu.shape == (4,)

    # The sample is the state at the start of the step.
    xs = state.vehicle
    same = [("X", "x"), ("Y", "y"), ("vx", "vx"), ("yaw_rate", "yaw_rate"), ("wheel_speed", "omega")]
    for name, field in same:
        np.testing.assert_array_equal(np.asarray(getattr(out, name)), np.asarray(getattr(xs, field)))
    # Loads sum to the weight (MODEL.md 4); forces obey the friction ellipse (5).
    m, g = float(params.vehicle.m), float(params.vehicle.g)
    fz = np.asarray(out.Fz, np.float64)
    assert np.all(fz >= 0) and abs(fz.sum() - m * g) <= 1e-5 * m * g
    force = np.hypot(np.asarray(out.Fx, np.float64), np.asarray(out.Fy, np.float64))
    assert np.all(force <= np.asarray(u.mu, np.float64) * fz * (1 + 1e-5) + 1e-3), (force, fz, case)
    # The CG moved along its earth-frame velocity (MODEL.md 3): to first
    # order in dt; accelerations stay below ~200 m/s^2 here, so the
    # second-order term is below dt^2 / 2 * 200 = 1e-4 m.
    vx, vy, psi = (float(getattr(xs, k)) for k in ("vx", "vy", "psi"))
    dx = vx * np.cos(psi) - vy * np.sin(psi)
    dy = vx * np.sin(psi) + vy * np.cos(psi)
    tol = 2e-4 + 1e-6 * (abs(float(xs.x)) + abs(float(xs.y)))
    assert abs(float(new.vehicle.x) - float(xs.x) - DT * dx) < tol
    assert abs(float(new.vehicle.y) - float(xs.y) - DT * dy) < tol


@pytest.mark.parametrize("config", CONFIGS)
def test_step_finite_values_and_gradients(config):
    tire, drive, integrator = config
    compiled(*config)  # build the jitted function before hypothesis times anything

    @settings(
        max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(case=cases())
    def run(case):
        check_case(tire, drive, integrator, case)

    run()


@pytest.mark.parametrize("config", [pytest.param(c, id="-".join(c)) for c in FAST])
def test_step_corner_cases(config):
    """Hand-picked corners that random draws may miss, for every fast config."""
    base = dict(
        x=0.0, y=0.0, psi=0.0, vx=0.0, vy=0.0, yaw_rate=0.0, omega=[0.0] * 4, torque_state=[0.0] * 4,
        ax_lt=0.0, ay_lt=0.0, speed_int=0.0, path_s=0.0, steer=0.0, torque=[0.0] * 4, brake=[0.0] * 4,
        mu=[0.9] * 4, slope=0.0, v_ref=0.0, speed_control=0.0, path_follow=0.0, m=1.0, jz=1.0, jw=1.0,
        cx=[1.0, 1.0], cy=[1.0, 1.0], eps_r=0.0,
    )
    corners = [
        {},  # standstill, everything zero
        dict(mu=[0.0] * 4),  # no friction at standstill
        dict(brake=[3000.0] * 4, torque=[2000.0] * 4),  # brake against drive at standstill
        dict(vx=30.0, omega=[0.0] * 4, brake=[3000.0] * 4),  # locked wheels
        dict(vx=30.0, omega=[-50.0] * 4),  # wheels spinning backwards
        dict(vx=-5.0, omega=[-5.0 / 0.294] * 4, steer=0.6),  # reversing, full lock
        dict(vx=20.0, omega=[20 / 0.294] * 4, ay_lt=30.0, ax_lt=-30.0),  # three wheels lifted
        dict(vx=20.0, vy=5.0, yaw_rate=2.0, omega=[20 / 0.294] * 4, mu=[0.0, 1.2, 0.0, 1.2]),
        dict(vx=1e-3, omega=[1e-3 / 0.294] * 4, speed_control=1.0, v_ref=30.0, path_follow=1.0),
        dict(vx=60.0, omega=[60 / 0.294] * 4, torque=[2000.0] * 4, eps_r=0.05, m=0.2, jz=0.2, jw=0.2),
        dict(vx=10.0, omega=[10 / 0.294] * 4, cx=[5.0, 0.2], cy=[0.2, 5.0], m=5.0, jz=5.0, jw=5.0),
    ]
    for corner in corners:
        check_case(*config, {**base, **corner})
