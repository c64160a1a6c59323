"""Standard errors and identifiability of fitted parameters (Gauss-Newton).

At the optimum of a least-squares fit the covariance of the parameters is
approximately (Gauss-Newton, e.g. Seber & Wild, "Nonlinear Regression",
1989, sec. 2.1)

    Cov(theta) = (J^T W J)^-1,   J = d r / d theta,

with r the normalised residuals of :mod:`identification.fit` (the
problem's ``residual_function``: this module does not import the fit) and
W the inverse residual variances. The residual variance of each signal s is
estimated at the optimum, sigma_s^2 = sum_{i in s} r_i^2 / (n_s (1 - p / N))
(n_s residuals of signal s, N in all, p parameters), so a signal that the
model fits worse than its noise weighs less. With a robust loss the rows
also carry the IRLS weights psi(r) / r. J comes from forward-mode
differentiation (``jax.jacfwd``: one pass per parameter) with respect to
the physical free values and the per-segment unknown velocities; the
standard errors of the free parameters are the marginal ones, with the
unknowns accounted for.

These errors hold for white residuals. Model error makes residuals
correlated in time (a 10 ms sample does not bring an independent
error), so on real logs they are lower bounds; the warnings are the more
robust output: a parameter is reported as not identifiable when its
relative standard error exceeds 50 % or when J^T W J is near-singular
along it (an eigenvalue below 1e-10 of the largest, in relative units),
and pairs with |correlation| > 0.95 are named. For mu the warning adds
how close the logs came to the friction limit.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax import jit
from identification.robust import robust_weight

#: Relative standard error above which a parameter counts as not identifiable.
REL_SE_LIMIT = 0.5
#: Smallest eigenvalue of the scaled J^T W J, relative to the largest, that
#: counts as non-singular (float64 resolves about 1e-16 of the largest).
EIG_RTOL = 1e-10
#: |correlation| above which a pair is reported.
CORR_LIMIT = 0.95
#: Segments per free parameter below which the robust standard errors are
#: said to be uncertain themselves (the meat sum_i g_i g_i^T has G terms).
FEW_CLUSTERS = 3


class Uncertainty(NamedTuple):
    """Uncertainty of the free parameters: cluster-robust and Gauss-Newton.

    Attributes:
      names: the free parameters.
      values: their values.
      se: standard errors (physical units): the cluster-robust (sandwich)
        ones, segments as clusters (module docstring).
      rel_se: se / |value|.
      corr: (p, p) correlation matrix of the robust covariance.
      condition: condition number of the scaled J^T W J (parameters
        relative to their values).
      residual_std: per signal, the RMS normalised residual at the optimum
        (1 when the model fits to the noise level the scales assume).
      identifiable: per parameter, False if flagged.
      warnings: plain-language warnings.
      se_gauss_newton: the Gauss-Newton standard errors (J^T W J)^-1, for
        white residuals (physical units).
      clusters: the number of segments G (the clusters of ``se``).
      t_quantile: the 97.5 % quantile of Student's t with G - 1 degrees of
        freedom: value +- t_quantile se is the 95 % interval.
    """

    names: tuple
    values: np.ndarray
    se: np.ndarray
    rel_se: np.ndarray
    corr: np.ndarray
    condition: float
    residual_std: dict
    identifiable: np.ndarray
    warnings: tuple
    se_gauss_newton: np.ndarray
    clusters: int
    t_quantile: float

    def interval(self) -> tuple[np.ndarray, np.ndarray]:
        """The 95 % intervals (value - t se, value + t se), physical units."""
        half = self.t_quantile * self.se
        return self.values - half, self.values + half


def t_quantile(prob: float, dof: float) -> float:
    """The ``prob`` quantile of Student's t with ``dof`` degrees of freedom (prob > 1/2).

    Bisection on the CDF, F(t) = 1 - I_x(dof / 2, 1/2) / 2 with
    x = dof / (dof + t^2) (I the regularised incomplete beta function),
    to 1e-10 in t; the library does not depend on scipy.
    """
    from jax.scipy.special import betainc

    def cdf(t):
        x = dof / (dof + t * t)
        return 1.0 - 0.5 * float(betainc(dof / 2.0, 0.5, x))

    lo, hi = 0.0, 1.0
    while cdf(hi) < prob:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < prob else (lo, mid)
    return 0.5 * (lo + hi)


def _row_segments(problem, n_seg: int) -> np.ndarray:
    """The segment of each row of the flat residual vector (signal-major, (N, n_s) per signal)."""
    parts = []
    for _, a, b in problem.signal_slices():
        parts.append(np.repeat(np.arange(n_seg), (b - a) // n_seg))
    return np.concatenate(parts)


def _cluster_covariance(jac, r, weights, row_seg, p: int, n_seg: int) -> np.ndarray:
    """The cluster-robust (sandwich) covariance of the first p unknowns, in x's scaled coordinates.

    Bread H = J^T diag(w) J over all unknowns (w the IRLS weights), score
    of cluster (segment) i g_i = J_i^T psi(r_i) = J_i^T (w_i r_i) over its
    rows, and Cov = G / (G - 1) H^-1 (sum_i g_i g_i^T) H^-1 (module
    docstring). H^-1 by the pseudo-inverse, eigenvalues below EIG_RTOL of
    the largest dropped (a flat direction has no finite variance; the
    warnings name it).
    """
    h = jac.T @ (weights[:, None] * jac)
    eig, vec = np.linalg.eigh(h)
    keep = eig > EIG_RTOL * max(float(eig[-1]), 1e-300)
    hinv = (vec[:, keep] / eig[keep]) @ vec[:, keep].T
    scores = np.zeros((n_seg, jac.shape[1]))
    np.add.at(scores, row_seg, jac * (weights * r)[:, None])
    infl = scores @ hinv[:, :p]  # (G, p): each cluster's influence on the parameters
    g = max(n_seg, 2)
    return g / (g - 1) * infl.T @ infl


def _friction_use(problem, mu: float) -> float:
    """Peak sqrt(ax^2 + ay^2) / (mu g) over the logs' present samples."""
    g = float(problem.base.vehicle.g)
    peak = 0.0
    for log in problem.logs:
        ok = log.valid_mask("ax") & log.valid_mask("ay")
        a = np.hypot(log.ax, log.ay)[ok]
        if a.size:
            # The 99th percentile, so a few noisy samples do not count as the limit.
            peak = max(peak, float(np.percentile(a, 99)))
    return peak / (mu * g) if mu > 0 else float("inf")


@functools.partial(jit, static_argnames=("residuals", "static", "q_shape"))
def _residuals_and_jacobian(residuals, static, base, data, x, scale, q_flat, active, q_shape):
    """Residuals at x and their Jacobian (forward mode), x = (p / scale, active unknowns).

    ``residuals(static, base, data, values, q)`` is the problem's residual
    function (static: one compiled program per function and structure).
    """
    p = scale.shape[0]

    def at(x):
        q = q_flat.at[active].set(x[p:]).reshape(q_shape)
        return residuals(static, base, data, x[:p] * scale, q)

    return at(x), jax.jacfwd(at)(x)


def gauss_newton(problem, values, q=None, jacobian=None) -> Uncertainty:
    """Standard errors, correlations and identifiability warnings at ``values``.

    Args:
      problem: the :class:`~identification.fit.Problem` of the fit (its
        ``residual_function``, ``static``, ``data``, ``base``, ``units``,
        ``logs``, ``q0`` and ``signal_slices()`` are used).
      values: (p,) free values at the optimum (physical units).
      q: the per-segment unknown velocities at the optimum; default the
        problem's starting values.
      jacobian: ``(r, J)`` at (values, q) where the caller has them (the
        Levenberg-Marquardt fit ends with them): r (M,) the flat residuals
        and J (M, p + n_active) their Jacobian with respect to x = (values
        / scale, the active unknowns), scale = max(|values|, 1e-6);
        default: computed here by forward mode.

    Returns:
      :class:`Uncertainty`.
    """
    st, data = problem.static, problem.data
    q = problem.q0 if q is None else np.asarray(q)
    dtype = data.mu0.dtype
    values = np.asarray(values, np.float64)
    p = values.size
    # Only the unknowns that act (velocities the log lacks).
    logged = np.asarray(data.logged) > 0
    active = np.flatnonzero(~logged.reshape(-1))
    q_flat = np.asarray(q, np.float64).reshape(-1)
    scale = np.concatenate([np.maximum(np.abs(values), 1e-6), np.ones(active.size)])

    if jacobian is None:
        x0 = jnp.asarray(np.concatenate([values / scale[:p], q_flat[active]]), dtype)
        jacobian = _residuals_and_jacobian(problem.residual_function, st, problem.base, data, x0,
                                           jnp.asarray(scale[:p], dtype), jnp.asarray(q_flat, dtype),
                                           jnp.asarray(active), q.shape)
    r, jac = jacobian
    r = np.asarray(r, np.float64)
    jac = np.asarray(jac, np.float64)
    weights = np.asarray(robust_weight(st.loss, st.robust_scale, jnp.asarray(r)), np.float64)
    row_w = np.zeros_like(r)
    n_total = 0
    residual_std = {}
    sig = {}
    for s, a, b in problem.signal_slices():
        used = np.asarray(data.weight[st.signals.index(s)]).reshape(-1) != 0
        n = int(used.sum())
        n_total += n
        sig[s] = (a, b, used, n)
    dof = max(1.0 - (p + active.size) / max(n_total, 1), 1e-3)
    for s, (a, b, used, n) in sig.items():
        if n == 0:
            continue
        rs = r[a:b][used]
        ws = weights[a:b][used]
        var = float(np.sum(ws * rs * rs) / (n * dof))
        residual_std[s] = float(np.sqrt(np.mean(rs * rs)))
        row_w[a:b] = np.where(used, weights[a:b] / max(var, 1e-300), 0.0)
    h = jac.T @ (row_w[:, None] * jac)
    eig, vec = np.linalg.eigh(h)
    top = max(float(eig[-1]), 1e-300)
    floor = EIG_RTOL * top
    inv_eig = np.where(eig > floor, 1.0 / np.maximum(eig, floor), 1.0 / floor)
    cov_scaled = (vec * inv_eig) @ vec.T
    se_gn = np.sqrt(np.maximum(np.diag(cov_scaled[:p, :p]), 0.0)) * scale[:p]
    n_seg = int(logged.shape[0])
    cov = _cluster_covariance(jac, r, weights, _row_segments(problem, n_seg), p, n_seg)
    cov = cov * np.outer(scale[:p], scale[:p])
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    rel = se / np.maximum(np.abs(values), 1e-300)
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    condition = float(top / max(float(eig[0]), 1e-300))

    names = st.names
    ok = np.ones(p, bool)
    warnings = []
    weak = eig <= floor
    for i, n in enumerate(names):
        unit = problem.units[i]
        flat = bool(weak.any() and np.max(np.abs(vec[i, weak])) > 0.3)
        if flat or rel[i] > REL_SE_LIMIT:
            ok[i] = False
            why = ("J^T J is near-singular along it" if flat
                   else f"relative standard error {100 * rel[i]:.0f} % (> {100 * REL_SE_LIMIT:.0f} %)")
            msg = (f"{n}: not identifiable from these logs ({why}; value {values[i]:.4g} {unit} is not "
                   "determined)")
            if n == "mu":
                use = _friction_use(problem, float(values[i]))
                msg += (f"; the logs reach {100 * use:.0f} % of the friction limit in acceleration: "
                        "mu shows only in logs that near it (large slip or |a| close to mu g)")
            warnings.append(msg)
        lo, hi = st.lower[i], st.upper[i]
        if min(values[i] - lo, hi - values[i]) <= 1e-3 * (hi - lo):
            ok[i] = False
            warnings.append(f"{n}: at its bound [{lo:g}, {hi:g}]; the fit is limited by the bound and the "
                            "standard error does not describe it")
    for i in range(p):
        for j in range(i + 1, p):
            if abs(corr[i, j]) > CORR_LIMIT:
                warnings.append(f"{names[i]} and {names[j]}: correlation {corr[i, j]:+.3f}; the logs "
                                "determine a combination of the two better than each")
    if n_seg < FEW_CLUSTERS * p:
        warnings.append(f"the standard errors rest on {n_seg} segments for {p} parameters (fewer than "
                        f"{FEW_CLUSTERS} per parameter): they are themselves uncertain; longer or more logs "
                        "make them firmer")
    return Uncertainty(names=names, values=values, se=se, rel_se=rel, corr=corr, condition=condition,
                       residual_std=residual_std, identifiable=ok, warnings=tuple(warnings),
                       se_gauss_newton=se_gn, clusters=n_seg, t_quantile=t_quantile(0.975, max(n_seg - 1, 1)))
