"""Levenberg-Marquardt for block-arrowhead least squares (multiple shooting).

The problem: minimise F(p, q) = 1/2 sum_i |r_i(p, q_i)|^2 over shared
unknowns p (n_p) and per-segment unknowns q_i (n_q each, i = 1..N), where
segment i's residuals r_i (m each) depend on p and its own q_i only (the
structure of :mod:`identification.fit`: the free parameters and each
multiple-shooting segment's starting velocities).

Jacobian. J_i = [dr_i/dp, dr_i/dq_i] = [P_i, Q_i] is exact, from forward
mode: n_p + n_q Jacobian-vector products of the whole vmapped residual
function, one per column of P and one per column j of Q (the tangent e_j
in every segment's q at once: segment i's residuals see only q_i's, so
the product is Q_i e_j for all i together). N segments cost n_p + n_q
products, not n_p + N n_q.

Step. The damped Gauss-Newton (Levenberg-Marquardt) step h = (h_p, h_q)
solves

    (J^T J + lambda D) h = -J^T r,   D = diag(d),

with Marquardt's scaling d = diag(J^T J), kept as its running maximum over
the iterations (More, "The Levenberg-Marquardt algorithm: implementation
and theory", 1978) so that a column that fades does not lose its damping.
The matrix is block-arrowhead,

    [ A    C_1 ... C_N ] [h_p ]     [g_p ]    A   = sum_i P_i^T P_i + lambda D_p
    [ C_1^T B_1        ] [h_q1] = - [g_q1]    C_i = P_i^T Q_i
    [  ...     ...     ] [ .. ]     [ .. ]    B_i = Q_i^T Q_i + lambda D_qi
    [ C_N^T        B_N ] [h_qN]     [g_qN]    g_p = sum_i P_i^T r_i, g_qi = Q_i^T r_i,

so the q_i are eliminated block by block (the Schur complement on the
segment unknowns):

    S = A - sum_i C_i B_i^-1 C_i^T,   S h_p = -g_p + sum_i C_i B_i^-1 g_qi,
    h_qi = -B_i^-1 (g_qi + C_i^T h_p),

N small (n_q x n_q) solves and one n_p x n_p solve: O(N (m (n_p + n_q)^2
+ n_q^3) + n_p^3) where a dense solve over every unknown costs
O((n_p + N n_q)^3).

Acceptance and damping (Nielsen's rule; Madsen, Nielsen and Tingleff,
"Methods for non-linear least squares problems", 2004, sec. 3.2). The gain
ratio of a step is

    rho = (F(x) - F(x + h)) / (L(0) - L(h)),   L(0) - L(h) = 1/2 h^T (lambda D h - g),

the actual over the predicted reduction of the quadratic model L. A step
with rho > 0 is accepted and lambda <- lambda max(1/3, 1 - (2 rho - 1)^3),
nu <- 2; otherwise (also where F(x + h) is not finite) it is rejected and
lambda <- lambda nu, nu <- 2 nu.

Evaluation order. Each iteration evaluates r and J once, at the trial
point x + h, then accepts or rejects it: one residual-and-Jacobian
program per iteration, so the loop body compiles one copy of the model
(a rejected step's Jacobian is discarded; with Nielsen's rule steps are
rarely rejected).

Stopping (one code, as :mod:`identification.fit`'s loop): 1 when
|g|_2 <= gtol * scale (the gradient of F / scale), 2 when an accepted step
lowered F by no more than ftol F or the next step's predicted reduction
L(0) - L(h) is below ftol F (MINPACK's test: in float32 the actual
reduction of such a step is rounding noise, and the rejections that
follow would only grow lambda), 4 when the next step is below
xtol (|x| + xtol) or lambda exceeds 1e16 (no step can lower F), 3 when
F at the start is not finite.

Everything is traceable: :func:`lm_chunk` is one ``lax.while_loop`` to be
jitted by the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

#: lambda above which no step is tried any more (code 4).
LAMBDA_MAX = 1e16


class LMConfig(NamedTuple):
    """Tolerances (hashable, static): see the module docstring."""

    ftol: float = 1e-7
    gtol: float = 1e-7
    xtol: float = 1e-10
    lambda0: float = 1e-3
    chunk: int = 10


class LMState(NamedTuple):
    """The iteration's carry.

    Attributes:
      p, q: (n_p,) and (N, n_q): the current (accepted) point.
      r, jp, jq: residuals (N, m) and Jacobians (N, m, n_p), (N, m, n_q) there.
      cost: F at the current point.
      hp, hq: the step to be tried next.
      predicted: its predicted reduction L(0) - L(h).
      lam, nu: damping and its growth factor.
      dp, dq: Marquardt's scaling (running maximum of diag(J^T J)).
      it: iterations run (residual-and-Jacobian evaluations).
      code: 0 running, else the stopping code (module docstring).
      history: (chunk,) F / scale at the start of each iteration of the chunk.
      gnorm: |g|_2 / scale at the current point.
      accepted: steps accepted.
    """

    p: jax.Array
    q: jax.Array
    r: jax.Array
    jp: jax.Array
    jq: jax.Array
    cost: jax.Array
    hp: jax.Array
    hq: jax.Array
    predicted: jax.Array
    lam: jax.Array
    nu: jax.Array
    dp: jax.Array
    dq: jax.Array
    it: jax.Array
    code: jax.Array
    history: jax.Array
    gnorm: jax.Array
    accepted: jax.Array


def arrowhead_jacobian(fun: Callable, p, q):
    """Residuals (N, m) and their exact Jacobians (N, m, n_p), (N, m, n_q) by forward mode.

    ``fun(p, q) -> (N, m)`` with row i depending on p and q[i] only (the
    module's structure; not checked). n_p + n_q Jacobian-vector products,
    batched with ``vmap``.
    """
    n_p, n_q = p.shape[0], q.shape[1]
    tp = jnp.concatenate([jnp.eye(n_p, dtype=p.dtype), jnp.zeros((n_q, n_p), p.dtype)])
    tq = jnp.concatenate([jnp.zeros((n_p,) + q.shape, q.dtype),
                          jnp.broadcast_to(jnp.eye(n_q, dtype=q.dtype)[:, None, :], (n_q,) + q.shape)])

    def jvp(t_p, t_q):
        return jax.jvp(fun, (p, q), (t_p, t_q))

    r, dr = jax.vmap(jvp, out_axes=(None, 0))(tp, tq)  # dr: (n_p + n_q, N, m)
    dr = jnp.moveaxis(dr, 0, -1)
    return r, dr[..., :n_p], dr[..., n_p:]


def gradient(r, jp, jq):
    """g = J^T r: (n_p,), (N, n_q)."""
    return jnp.einsum("nmp,nm->p", jp, r), jnp.einsum("nmq,nm->nq", jq, r)


def solve_damped(r, jp, jq, lam, dp, dq):
    """The step h of (J^T J + lambda D) h = -J^T r by the Schur complement on q.

    Args:
      r: (N, m) residuals; jp: (N, m, n_p), jq: (N, m, n_q) Jacobians.
      lam: damping lambda >= 0.
      dp: (n_p,), dq: (N, n_q) the diagonal of D.

    Returns:
      ``(hp, hq)``: (n_p,), (N, n_q) (module docstring for the equations).
    """
    gp, gq = gradient(r, jp, jq)
    a = jnp.einsum("nmp,nmk->pk", jp, jp) + jnp.diag(lam * dp)
    c = jnp.einsum("nmp,nmq->npq", jp, jq)  # (N, n_p, n_q)
    b = jnp.einsum("nmq,nmk->nqk", jq, jq) + jax.vmap(jnp.diag)(lam * dq)
    # B_i^-1 [C_i^T, g_qi] in one batched solve.
    rhs = jnp.concatenate([jnp.swapaxes(c, 1, 2), gq[..., None]], axis=-1)  # (N, n_q, n_p + 1)
    x = jnp.linalg.solve(b, rhs)
    binv_ct, binv_g = x[..., :-1], x[..., -1]
    s = a - jnp.einsum("npq,nqk->pk", c, binv_ct)
    hp = jnp.linalg.solve(s, -gp + jnp.einsum("npq,nq->p", c, binv_g))
    hq = -(binv_g + jnp.einsum("nqp,p->nq", binv_ct, hp))
    return hp, hq


def _scaling(dp, dq, jp, jq):
    """Running maximum of diag(J^T J), floored so D stays positive definite."""
    dp = jnp.maximum(dp, jnp.einsum("nmp,nmp->p", jp, jp))
    dq = jnp.maximum(dq, jnp.einsum("nmq,nmq->nq", jq, jq))
    tiny = jnp.finfo(dp.dtype).tiny
    return jnp.maximum(dp, tiny), jnp.maximum(dq, tiny)


def _next_step(fun_state: LMState, lam):
    """The trial step from the current point and its predicted reduction."""
    s = fun_state
    hp, hq = solve_damped(s.r, s.jp, s.jq, lam, s.dp, s.dq)
    gp, gq = gradient(s.r, s.jp, s.jq)
    predicted = 0.5 * (jnp.sum(hp * (lam * s.dp * hp - gp)) + jnp.sum(hq * (lam * s.dq * hq - gq)))
    return hp, hq, predicted


def lm_init(m: int, p, q, config: LMConfig) -> LMState:
    """The state before the first iteration: a "trial step" of 0 from (p, q).

    ``m``: residuals per segment. Traceable. The first iteration evaluates
    at (p, q) and accepts it.
    """
    m_shape = (q.shape[0], m)
    dtype = p.dtype
    z = jnp.zeros((), dtype)
    return LMState(
        p=p, q=q, r=jnp.zeros(m_shape, dtype), jp=jnp.zeros(m_shape + p.shape, dtype),
        jq=jnp.zeros(m_shape + q.shape[1:], dtype), cost=jnp.asarray(jnp.inf, dtype), hp=jnp.zeros_like(p),
        hq=jnp.zeros_like(q), predicted=z, lam=jnp.asarray(config.lambda0, dtype), nu=jnp.asarray(2.0, dtype),
        dp=jnp.zeros_like(p), dq=jnp.zeros_like(q), it=jnp.asarray(0, jnp.int32),
        code=jnp.asarray(0, jnp.int32), history=jnp.full((config.chunk,), jnp.nan, dtype),
        gnorm=jnp.asarray(jnp.inf, dtype), accepted=jnp.asarray(0, jnp.int32),
    )


def lm_chunk(fun: Callable, state: LMState, stop_at, config: LMConfig, scale=1.0) -> LMState:
    """Levenberg-Marquardt iterations until ``stop_at`` or a stopping code (traceable).

    Args:
      fun: ``fun(p, q) -> (N, m)`` residuals (module docstring).
      state: from :func:`lm_init` or a previous chunk.
      stop_at: iteration count to stop at (a traced int).
      config: :class:`LMConfig` (static).
      scale: F is reported (``history``) and ``gnorm`` tested divided by
        it (the fit's loss is F / its number of samples).

    Returns:
      The new :class:`LMState`; ``state.p, state.q`` is the best point.
    """

    def cond(s: LMState):
        return (s.it < stop_at) & (s.code == 0)

    def body(s: LMState):
        pt, qt = s.p + s.hp, s.q + s.hq
        r, jp, jq = arrowhead_jacobian(fun, pt, qt)
        cost = 0.5 * jnp.sum(r * r)
        first = s.it == 0
        finite = jnp.isfinite(cost) & jnp.all(jnp.isfinite(jp)) & jnp.all(jnp.isfinite(jq))
        rho = (s.cost - cost) / s.predicted
        accept = first | (finite & (s.predicted > 0) & (rho > 0))
        sel = lambda a, b: jnp.where(accept, a, b)  # noqa: E731
        new = s._replace(p=sel(pt, s.p), q=sel(qt, s.q), r=sel(r, s.r), jp=sel(jp, s.jp), jq=sel(jq, s.jq),
                         cost=sel(cost, s.cost))
        lam_acc = s.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        lam = jnp.where(first, s.lam, jnp.where(accept, lam_acc, s.lam * s.nu))
        nu = jnp.where(accept, 2.0, 2.0 * s.nu).astype(s.nu.dtype)
        dp, dq = _scaling(s.dp, s.dq, new.jp, new.jq)
        new = new._replace(dp=dp, dq=dq, lam=lam, nu=nu)
        gp, gq = gradient(new.r, new.jp, new.jq)
        gnorm = jnp.sqrt(jnp.sum(gp * gp) + jnp.sum(gq * gq)) / scale
        hp, hq, predicted = _next_step(new, lam)
        xnorm = jnp.sqrt(jnp.sum(new.p**2) + jnp.sum(new.q**2))
        hnorm = jnp.sqrt(jnp.sum(hp**2) + jnp.sum(hq**2))
        small_change = accept & ~first & (s.cost - cost <= config.ftol * cost)
        code = jnp.where(hnorm <= config.xtol * (xnorm + config.xtol), 4, 0)
        code = jnp.where((lam > LAMBDA_MAX) | ~jnp.isfinite(hnorm), 4, code)
        code = jnp.where(small_change | (accept & (predicted <= config.ftol * new.cost)), 2, code)
        code = jnp.where(gnorm <= config.gtol, 1, code)
        code = jnp.where(first & ~finite, 3, code).astype(jnp.int32)
        return new._replace(hp=hp, hq=hq, predicted=predicted, it=s.it + 1, code=code, gnorm=gnorm,
                            history=s.history.at[s.it % config.chunk].set(new.cost / scale),
                            accepted=s.accepted + accept.astype(jnp.int32))

    return jax.lax.while_loop(cond, body, state)
