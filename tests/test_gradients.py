"""Gradients through the rollout (float64): finite differences and singular points.

The loss is a trajectory loss of the kind identification fits use:

    L = mean(r^2) + mean(vy^2) + mean((vx - v0)^2) + mean(lambda^2)

differentiated with respect to the tire's ``cx``, ``cy`` (per axle) and the
friction value ``mu`` that fills the manoeuvre's mu signal, and (for the
finiteness checks) every parameter leaf.

Compilation dominates: a reverse-mode RK4 rollout takes 13 s (Dugoff) to
27 s (Magic Formula) to compile on a CPU core, 70 s batched. So each tire
gets one compiled gradient, reused across manoeuvres by passing the signals
as arguments: Dugoff through :func:`evjax.simulate` with the default RK4,
the Magic Formula through :func:`evjax.simulate_batch` (all manoeuvres in
one batch, one parameter set each) with the Euler integrator (7 s). That
is also the check that ``jax.grad`` goes through the batched rollout;
Euler keeps the exponential wheel update, so the tire's second derivatives
(the JVP that gives the wheel rate) are still differentiated.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax import SimConfig, default_params, gradients, make_maneuver, maneuvers, simulate, simulate_batch

T, DT = 1500, 1e-3  # 1.5 s
CASES = ("saturating", "standstill", "free_rolling", "wheel_lock", "zero_friction")
FD_STEP = 1e-5  # relative; measured FD-AD agreement 2e-8 at worst (4e-7 with 1e-6: round-off)


def _case(name):
    """(signals, mu) of a named manoeuvre; call with float64 enabled."""
    t = np.arange(T) * DT
    steer, torque, brake, v0, mu = 0.0, 0.0, 0.0, 20.0, 0.9
    if name == "saturating":
        # Steer 0.12 rad at 20 m/s (about 1 g demanded: the front tires slide)
        # and 700 N m brakes from 0.8 s (the rear wheels lock).
        steer, brake = 0.12, np.where(t >= 0.8, 700.0, 0.0)[:, None] * np.ones(4)
    elif name == "standstill":
        v0 = 0.0
    elif name == "free_rolling":
        # 64 R (18.8 m/s): the rolling wheel's omega = v0 / R = 64 is exact,
        # so R omega - u is exactly 0 whatever the compiler's rounding (a
        # fused multiply-add of R omega - u would keep the rounding error
        # of R (v0 / R) at other speeds, about 1e-16, not an exact zero).
        v0 = 64 * 0.294
    elif name == "wheel_lock":
        brake = 3000.0
    elif name == "zero_friction":
        steer, torque, mu = 0.05, 100.0, 0.0
    signals = dict(
        steer=jnp.broadcast_to(jnp.asarray(steer, float), (T,)),
        torque=jnp.broadcast_to(jnp.asarray(torque, float), (T, 4)),
        brake=jnp.broadcast_to(jnp.asarray(brake, float), (T, 4)),
        v0=jnp.asarray(v0, float),
    )
    return signals, jnp.asarray(mu, float)


def _maneuver(mu, sig):
    return make_maneuver(
        T, DT, steer=sig["steer"], torque=sig["torque"], brake=sig["brake"], mu=mu, v0=sig["v0"]
    )


def _loss_of(tr, v0):
    """Per-manoeuvre loss; ``tr`` fields (..., T[, 4]), ``v0`` (...)."""
    mean_t = lambda a: jnp.mean(a, axis=-1)  # noqa: E731
    return (mean_t(tr.yaw_rate**2) + mean_t(tr.vy**2) + mean_t((tr.vx - v0[..., None]) ** 2)
            + jnp.mean(tr.slip_ratio**2, axis=(-2, -1)))


RK4_CONFIG = SimConfig()
BATCH_CONFIG = SimConfig(integrator="euler")


def _loss(params, mu, sig, config=RK4_CONFIG):
    tr = simulate(params, _maneuver(mu, sig), config)
    return _loss_of(tr, sig["v0"]), tr


_loss_jit = jax.jit(
    lambda params, mu, sig, config: _loss(params, mu, sig, config)[0], static_argnames="config"
)
_grad_jit = jax.jit(jax.value_and_grad(_loss, argnums=(0, 1), has_aux=True))


def _batch_loss(params_b, mu_b, sig_b):
    tr = simulate_batch(params_b, jax.vmap(_maneuver)(mu_b, sig_b), BATCH_CONFIG, batched_params=True)
    per_case = _loss_of(tr, sig_b["v0"])
    return jnp.sum(per_case), (per_case, tr)


_batch_grad_jit = jax.jit(jax.value_and_grad(_batch_loss, argnums=(0, 1), has_aux=True))


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def dugoff():
    """Dugoff: (params, {case: (loss, grad_params, grad_mu, trajectory)}) via simulate."""
    with jax.enable_x64(True):
        params = default_params("dugoff")
        out = {}
        for name in CASES:
            sig, mu = _case(name)
            (loss, tr), (g_params, g_mu) = _grad_jit(params, mu, sig)
            out[name] = jax.tree_util.tree_map(np.asarray, (loss, g_params, g_mu, tr))
        return params, out


@pytest.fixture(scope="module")
def magic_batch():
    """Magic Formula: the same, all cases in one simulate_batch gradient."""
    with jax.enable_x64(True):
        params = default_params("magic")
        sigs, mus = zip(*(_case(name) for name in CASES), strict=True)
        params_b = _stack([params] * len(CASES))
        (_, (per_case, tr)), (g_params, g_mu) = _batch_grad_jit(params_b, jnp.stack(mus), _stack(sigs))
        take = lambda tree, i: jax.tree_util.tree_map(lambda a: np.asarray(a[i]), tree)  # noqa: E731
        out = {name: (float(per_case[i]), take(g_params, i), float(g_mu[i]), take(tr, i))
               for i, name in enumerate(CASES)}
        return params, out


def _fd_check(params, g_params, g_mu, config, rtol=1e-5):
    """Central differences of the 'saturating' loss in cx, cy (each axle) and mu."""
    sig, mu = _case("saturating")
    loss = lambda p, m: float(_loss_jit(p, m, sig, config))  # noqa: E731
    errors = {}
    for field in ("cx", "cy"):
        value = np.asarray(getattr(params.tire, field))
        for axle in range(2):
            h = FD_STEP * value[axle]
            step = jnp.asarray(np.eye(2)[axle] * h)
            plus = params._replace(tire=params.tire._replace(**{field: value + step}))
            minus = params._replace(tire=params.tire._replace(**{field: value - step}))
            fd = (loss(plus, mu) - loss(minus, mu)) / (2 * h)
            ad = float(getattr(g_params.tire, field)[axle])
            errors[f"{field}[{axle}]"] = abs(fd - ad) / abs(ad)
    h = FD_STEP * float(mu)
    fd = (loss(params, mu + h) - loss(params, mu - h)) / (2 * h)
    errors["mu"] = abs(fd - g_mu) / abs(g_mu)
    assert max(errors.values()) < rtol, errors


def _assert_saturating(params, tr):
    """The manoeuvre reaches the friction limit: Dugoff's sliding regime."""
    cx = np.asarray(params.tire.cx)[[0, 0, 1, 1]]
    cy = np.asarray(params.tire.cy)[[0, 0, 1, 1]]
    lam, tan_alpha = tr.slip_ratio, np.tan(tr.slip_angle)
    d = np.hypot(cx * lam, cy * tan_alpha)
    sigma = tr.mu * tr.Fz * (1 + lam) / (2 * np.maximum(d, 1e-300))
    sliding = np.mean(sigma < 1.0, axis=0)
    # Measured: front wheels slide throughout, rear ones 80-90 % of the time.
    assert np.all(sliding > 0.5), sliding
    # At the friction ellipse (measured 0.958 to 0.99999 of mu Fz).
    assert np.all(np.max(np.hypot(tr.Fx, tr.Fy) / (tr.mu * tr.Fz), axis=0) > 0.95)
    assert tr.slip_ratio.min() < -0.99  # a locked wheel under the brakes


def test_dugoff_gradient_matches_finite_differences(x64, dugoff):
    params, out = dugoff
    _, g_params, g_mu, tr = out["saturating"]
    _assert_saturating(params, tr)
    _fd_check(params, g_params, g_mu, RK4_CONFIG)


def test_magic_formula_batch_gradient_matches_finite_differences(x64, magic_batch):
    params, out = magic_batch
    loss, g_params, g_mu, tr = out["saturating"]
    _assert_saturating(params, tr)
    # The batched loss of this case equals the single rollout's.
    sig, mu = _case("saturating")
    np.testing.assert_allclose(loss, float(_loss_jit(params, mu, sig, BATCH_CONFIG)), rtol=1e-10)
    _fd_check(params, g_params, g_mu, BATCH_CONFIG)


def _nonfinite(tree):
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    return [jax.tree_util.keystr(path) for path, leaf in leaves if not np.all(np.isfinite(leaf))]


@pytest.mark.parametrize("case", CASES[1:])
@pytest.mark.parametrize("tire", ["dugoff", "magic_batch"])
def test_gradients_finite_at_singular_points(x64, request, tire, case):
    """Finite gradients (every parameter and mu) where the model is singular.

    standstill: v0 = 0, no torque (zero speed, zero slip: D = 0, u below
    eps_v). free_rolling: straight at 20 m/s, no torque (slip exactly 0 at
    the start). wheel_lock: 3000 N m brakes at 20 m/s (1 + lambda -> 0).
    zero_friction: mu = 0 while steering and driving (no force at all).
    """
    params, out = request.getfixturevalue(tire)
    loss, g_params, g_mu, tr = out[case]
    assert np.isfinite(loss)
    assert not _nonfinite(g_params), _nonfinite(g_params)
    assert np.isfinite(g_mu)
    # Each case really is at its singular point.
    if case == "standstill":
        assert np.all(tr.vx == 0.0) and np.all(tr.slip_ratio == 0.0)
    elif case == "free_rolling":
        assert np.all(tr.slip_ratio[0] == 0.0) and np.max(np.abs(tr.slip_ratio)) < 1e-3
    elif case == "wheel_lock":
        assert tr.slip_ratio.min() < -0.99
    elif case == "zero_friction":
        assert np.all(tr.Fx == 0.0) and np.all(tr.Fy == 0.0)
        assert g_mu != 0.0  # friction would change the outcome: the gradient sees it


def test_checkpointed_rollout_gives_the_same_values_and_gradients(x64):
    """SimConfig(checkpoint=K) only changes what the backward pass stores:
    values and gradients equal the plain rollout's (float64, to round-off),
    per step (K = 1) and in segments (K = 10). Euler: what is checkpointed
    is the step, whatever the integrator, and Euler's compiles are shorter."""
    p = default_params()
    man = make_maneuver(40, 1e-3, steer=0.05, torque=300.0, v0=15.0)
    euler = dict(integrator="euler")

    def loss(cy, config):
        tr = simulate(p._replace(tire=p.tire._replace(cy=cy)), man, config)
        return jnp.mean(tr.yaw_rate**2) + jnp.mean(tr.ay**2)

    v0, g0 = jax.value_and_grad(loss)(p.tire.cy, SimConfig(checkpoint=0, **euler))
    assert np.all(np.abs(np.asarray(g0)) > 0)
    # The default is one output sample's steps per segment.
    assert SimConfig().checkpoint == 1 and SimConfig(output_stride=10).checkpoint == 10
    for config in (SimConfig(**euler), SimConfig(checkpoint=10, **euler)):
        v, g = jax.value_and_grad(loss)(p.tire.cy, config)
        np.testing.assert_allclose(float(v), float(v0), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g0), rtol=1e-10)
    with pytest.raises(ValueError, match="config.checkpoint"):
        simulate(p, man, SimConfig(checkpoint=7))
    with pytest.raises(ValueError, match="config.checkpoint"):
        SimConfig(checkpoint=10, output_stride=4)
    with pytest.raises(ValueError, match="config.checkpoint"):
        SimConfig(checkpoint=-1)


def test_chunked_batch_gradient_equals_single_rollouts(x64, monkeypatch):
    """A batch whose signals are laid out in chunks of steps (CHUNK_BYTES = 0,
    chunks of 10 steps) has the gradient of the single rollouts, with
    respect to a parameter and to a signal (the friction scale): float64,
    checkpoint segments of 10 steps nested in the chunks. Euler keeps the
    compiles short; the chunk's cotangent path (the transpose of its slice
    of the signals) does not depend on the checkpointing, which
    test_checkpointed_rollout_gives_the_same_values_and_gradients covers."""
    import evjax.simulator as sim

    p = default_params()
    t = np.arange(40) * 1e-3
    ramp = np.linspace(1.0, 0.7, 40)[:, None] * np.ones(4)  # signals vary by step
    mans = [make_maneuver(40, 1e-3, steer=0.05 * np.sin(2 * np.pi * t / 0.04), torque=300.0 * ramp,
                          mu=0.8 * ramp, v0=15.0),
            make_maneuver(40, 1e-3, steer=-0.02 * ramp[:, 0], brake=600.0 * ramp, mu=0.5 * ramp, v0=22.0)]
    batch = maneuvers.stack(mans)

    def loss(theta, traj):
        return jnp.mean(traj.yaw_rate**2) + jnp.mean(traj.ay**2) + jnp.mean(traj.slip_ratio**2)

    def single(theta, config):
        q = p._replace(tire=p.tire._replace(cy=theta[:2]))
        return sum(loss(theta, simulate(q, dataclasses.replace(m, mu=m.mu * theta[2]), config))
                   for m in mans) / len(mans)

    def batched(theta, config):
        q = p._replace(tire=p.tire._replace(cy=theta[:2]))
        return loss(theta, simulate_batch(q, dataclasses.replace(batch, mu=batch.mu * theta[2]), config))

    theta = jnp.concatenate([p.tire.cy, jnp.ones(1)])
    monkeypatch.setattr(sim, "CHUNK_BYTES", 0)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 10)
    sim._batch_jit.clear_cache()
    try:
        config = SimConfig(integrator="euler", checkpoint=10)
        assert sim._chunk_steps(40, 1, 10, 1) == 10
        v0, g0 = jax.value_and_grad(single)(theta, config)
        v, g = jax.value_and_grad(batched)(theta, config)
        assert np.all(np.abs(np.asarray(g0)) > 0)
        np.testing.assert_allclose(float(v), float(v0), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g0), rtol=1e-9)
    finally:
        sim._batch_jit.clear_cache()


# --------------------------------------------------------------------------
# evjax.gradients: forward or reverse mode by the number of parameters


def _two_param_loss(theta, man):
    """Loss of a steer-and-brake rollout in (front cx, mu scale), and the final vx as aux."""
    p = default_params()
    p = p._replace(tire=p.tire._replace(cx=p.tire.cx.at[0].set(theta["cx_front"])))
    tr = simulate(p, dataclasses.replace(man, mu=man.mu * theta["mu_scale"]))
    return jnp.mean(tr.yaw_rate**2) + jnp.mean(tr.ay**2) + jnp.mean(tr.slip_ratio**2), tr.vx[-1]


def test_forward_and_reverse_modes_match_finite_differences(x64):
    """value_and_grad in each mode equals central differences (float64) on a
    rollout that slides (1 g demanded, the brakes lock the rear), and both
    modes return the function's value and aux."""
    t = np.arange(600) * DT
    man = make_maneuver(600, DT, steer=0.12, brake=np.where(t >= 0.3, 700.0, 0.0)[:, None] * np.ones(4),
                        v0=20.0)
    theta = {"cx_front": jnp.asarray(37407.0), "mu_scale": jnp.asarray(0.9)}
    want_value, want_aux = _two_param_loss(theta, man)
    fd = {}
    for name, x in theta.items():
        h = 1e-5 * float(x)
        up = float(_two_param_loss({**theta, name: x + h}, man)[0])
        down = float(_two_param_loss({**theta, name: x - h}, man)[0])
        fd[name] = (up - down) / (2 * h)
    assert all(abs(v) > 0 for v in fd.values()), fd
    for mode in ("forward", "reverse", "auto"):
        vg = jax.jit(gradients.value_and_grad(_two_param_loss, has_aux=True, mode=mode))
        (value, aux), g = vg(theta, man)
        np.testing.assert_allclose(float(value), float(want_value), rtol=1e-12)
        np.testing.assert_allclose(float(aux), float(want_aux), rtol=1e-12)
        for name in theta:
            np.testing.assert_allclose(float(g[name]), fd[name], rtol=1e-6, err_msg=f"{mode} {name}")


def test_mode_is_chosen_by_parameter_count():
    """auto: forward for at most FORWARD_MAX scalars, reverse beyond; forced
    modes are kept; bad options are named."""
    assert gradients.FORWARD_MAX >= 1
    assert gradients.choose_mode(gradients.FORWARD_MAX) == "forward"
    assert gradients.choose_mode(gradients.FORWARD_MAX + 1) == "reverse"
    assert gradients.choose_mode(100, "forward") == "forward"
    assert gradients.choose_mode(1, "reverse") == "reverse"
    assert gradients.choose_mode(3, forward_max=3) == "forward"
    with pytest.raises(ValueError, match="mode"):
        gradients.value_and_grad(jnp.sum, mode="sideways")
    with pytest.raises(ValueError, match="forward_max"):
        gradients.choose_mode(1, forward_max=-1)
    with pytest.raises(TypeError, match="argnums"):
        gradients.value_and_grad(jnp.sum, argnums="x")


def test_forward_mode_gradient_of_several_arguments_and_jacobian():
    """Forward mode over a tuple of arguments, and jacobian_forward, against
    the analytic derivatives of f(a, b) = sum(a^2 sin(b)) (float32)."""
    a = jnp.asarray([0.5, -1.0, 2.0])
    b = jnp.asarray(0.3)
    f = lambda a, b: jnp.sum(a**2 * jnp.sin(b))  # noqa: E731
    value, (ga, gb) = gradients.value_and_grad(f, argnums=(0, 1), mode="forward")(a, b)
    np.testing.assert_allclose(float(value), float(jnp.sum(a**2) * np.sin(0.3)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ga), 2 * np.asarray(a) * np.sin(0.3), rtol=1e-6)
    np.testing.assert_allclose(float(gb), float(jnp.sum(a**2)) * np.cos(0.3), rtol=1e-6)
    assert ga.dtype == jnp.float32 and ga.shape == (3,)
    g = jax.jit(gradients.grad(f, mode="forward"))(a, b)
    np.testing.assert_allclose(np.asarray(g), 2 * np.asarray(a) * np.sin(0.3), rtol=1e-6)

    x = jnp.asarray([0.7, -0.2])
    h = lambda x: jnp.stack([jnp.sin(x[0]) * x[1], x[0] ** 2, 3.0 * x[1]])  # noqa: E731
    value, jac = gradients.jacobian_forward(h)(x)
    want = np.array([[np.cos(0.7) * -0.2, np.sin(0.7)], [1.4, 0.0], [0.0, 3.0]])
    np.testing.assert_allclose(np.asarray(value), np.asarray(h(x)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(jac), want, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="x: expected a flat"):
        gradients.jacobian_forward(h)(jnp.ones((2, 2)))
