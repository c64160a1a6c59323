"""Tests of the Levenberg-Marquardt solver (:mod:`identification.least_squares`).

Against closed forms (a linear least-squares problem of the fit's
block-arrowhead structure, numpy.linalg.lstsq; the Schur-complement step
against the dense solve of the same damped system), against
scipy.optimize.least_squares on a fit from the same start, all float64;
and bad fit options refused by name before anything compiles.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
import identification.fit as F
import identification.least_squares as L
from tests import _fit_cases


def _arrowhead(rng, n_seg=6, m=8, n_p=3, n_q=2):
    """A random block-arrowhead system: r_i = P_i p + Q_i q_i - b_i."""
    return rng.normal(size=(n_seg, m, n_p)), rng.normal(size=(n_seg, m, n_q)), rng.normal(size=(n_seg, m))


def _dense(jp, jq):
    """The (N m, n_p + N n_q) Jacobian of the whole problem."""
    n_seg, m, n_p = jp.shape
    n_q = jq.shape[2]
    j = np.zeros((n_seg * m, n_p + n_seg * n_q))
    for i in range(n_seg):
        j[i * m:(i + 1) * m, :n_p] = jp[i]
        j[i * m:(i + 1) * m, n_p + i * n_q:n_p + (i + 1) * n_q] = jq[i]
    return j


def test_schur_step_equals_the_dense_damped_solve(x64):
    rng = np.random.default_rng(0)
    jp, jq, r = _arrowhead(rng)
    lam, dp, dq = 0.37, rng.uniform(0.5, 2.0, 3), rng.uniform(0.5, 2.0, (6, 2))
    hp, hq = L.solve_damped(jnp.asarray(r), jnp.asarray(jp), jnp.asarray(jq), lam, jnp.asarray(dp),
                            jnp.asarray(dq))
    j = _dense(jp, jq)
    h = np.linalg.solve(j.T @ j + lam * np.diag(np.concatenate([dp, dq.reshape(-1)])), -j.T @ r.reshape(-1))
    np.testing.assert_allclose(np.concatenate([hp, np.asarray(hq).reshape(-1)]), h, rtol=1e-10, atol=1e-12)


def test_linear_arrowhead_problem_reaches_the_closed_form(x64):
    rng = np.random.default_rng(1)
    jp, jq, b = _arrowhead(rng)
    jp_, jq_, b_ = jnp.asarray(jp), jnp.asarray(jq), jnp.asarray(b)

    def fun(p, q):
        return jnp.einsum("nmp,p->nm", jp_, p) + jnp.einsum("nmq,nq->nm", jq_, q) - b_

    # Stopping on the gradient alone: a cost change resolves x to sqrt(eps) only.
    config = L.LMConfig(ftol=0.0, gtol=1e-12, xtol=0.0, chunk=50)
    state = L.lm_init(8, jnp.zeros(3), jnp.zeros((6, 2)), config)
    state = jax.jit(functools.partial(L.lm_chunk, fun, config=config))(state, 50)
    x = np.linalg.lstsq(_dense(jp, jq), b.reshape(-1), rcond=None)[0]
    got = np.concatenate([state.p, np.asarray(state.q).reshape(-1)])
    assert int(state.code) == 1 and int(state.it) < 30, (int(state.code), int(state.it))
    np.testing.assert_allclose(got, x, rtol=1e-10, atol=1e-12 * np.max(np.abs(x)))


def test_fit_matches_scipy_least_squares_from_the_same_start(x64):
    from scipy.optimize import least_squares

    log, _ = _fit_cases.dugoff_log()
    # The lateral-only fit (the cheaper model to compile) of three
    # parameters and every segment's starting vy, float64, l2, one RK4 step
    # per sample (half the program to compile).
    config = F.FitConfig(free=("cy_front", "cy_rear", "mu"), segment=1.0, lateral_only=True, substeps=1,
                         steps=100, ftol=1e-14, gtol=1e-12, xtol=1e-14)
    base = evjax.default_params("dugoff")
    ours = F.fit(log, base, mu=0.9, config=config, uncertainty=False)
    assert ours.converged, ours.reason
    problem = ours.problem
    p, q_shape = len(problem.names), problem.q0.shape

    def residuals(x):
        return np.asarray(problem.residuals(x[:p], x[p:].reshape(q_shape)), np.float64)

    st = problem.static
    x0 = np.concatenate([ours.start, problem.q0.reshape(-1)])
    bounds = (np.concatenate([st.lower, np.full(x0.size - p, -np.inf)]),
              np.concatenate([st.upper, np.full(x0.size - p, np.inf)]))
    sp = least_squares(residuals, x0, bounds=bounds, method="trf", x_scale=np.maximum(np.abs(x0), 1.0),
                       xtol=1e-14, ftol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(ours.values, sp.x[:p], rtol=1e-5)
    scipy_loss = 0.5 * np.sum(sp.fun**2) / float(problem.data.count)
    np.testing.assert_allclose(ours.loss_final, scipy_loss, rtol=1e-8)


@pytest.mark.parametrize("bad, match", [
    (dict(free="cx,cz"), "unknown parameter 'cz'"),
    (dict(bounds=(("mu", 1.5, 0.2),)), "config.bounds"),
    (dict(segment=10.0), "fewer than one segment of 10 s"),
    (dict(optimizer="newton"), "config.optimizer"),
])
def test_bad_fit_options_are_named_before_anything_compiles(bad, match, monkeypatch):
    log, _ = _fit_cases.dugoff_log()
    base = evjax.default_params("dugoff")

    def compiled(*args, **kwargs):
        raise AssertionError("reached a compiled model program before the error")

    # Every program of the model that fit() runs: the optimiser loops, the
    # loss and predictions, the uncertainty's Jacobian.
    for name in ("_run_lm_chunk", "_run_chunk", "_predict_jit", "gauss_newton"):
        monkeypatch.setattr(F, name, compiled)
    with pytest.raises(ValueError, match=match):
        F.fit(log, base, config=dataclasses.replace(F.FitConfig(), **bad))
