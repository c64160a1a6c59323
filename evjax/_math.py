"""Gradient-safe elementwise math for the singular points of the model.

Every function here is safe by construction with the double-``where``
pattern: the argument of the dangerous operation is replaced by a harmless
value *before* the operation wherever the result is going to be discarded,
so that neither the value nor the gradient of the discarded branch can be
inf or NaN (a NaN in a discarded branch still poisons reverse-mode
gradients, because ``0 * nan = nan``).

All functions are dtype-polymorphic and elementwise (scalars or arrays).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

# Below this magnitude a quantity counts as zero for the safe functions.
# 1e-12 is far below any physical value of the model (slips ~1e-4, speeds
# ~1e-3 m/s) and far above float32's smallest normal number (1.2e-38), so
# squares of it do not underflow to zero in either precision.
_TINY = 1e-12


def lag_weight(tau, dt):
    """Weight of a new sample in a first-order lag of time constant ``tau``
    sampled every ``dt`` (the same units): 1 - exp(-dt / tau)."""
    return -jnp.expm1(-dt / tau)


def safe_div(num, den, *, fallback=0.0):
    """``num / den`` where ``den != 0``, else ``fallback``; finite gradients.

    Args:
      num: numerator.
      den: denominator.
      fallback: value returned where ``den == 0`` (default 0).
    """
    ok = den != 0
    den_safe = jnp.where(ok, den, 1.0)
    return jnp.where(ok, num / den_safe, fallback)


@jax.custom_jvp
def maximum(a, b):
    """``jnp.maximum(a, b)``, with the derivative of ``a`` where ``a == b``.

    ``jnp.maximum`` splits a tie's derivative 0.5/0.5, and computes that
    under differentiation with two compares, two selects and a division per
    operand, which XLA then recomputes in every loop of the gradient that
    reads it; here the derivative is one compare and one select. The value
    is ``jnp.maximum``'s. Where a tie matters (a slip ratio's denominator at
    free rolling, R omega = u; a clamp at its limit), either one-sided
    derivative is the model's derivative on one side of the tie.
    """
    return jnp.maximum(a, b)


@maximum.defjvp
def _maximum_jvp(primals, tangents):
    (a, b), (ta, tb) = primals, tangents
    return jnp.maximum(a, b), jnp.where(a < b, tb, ta)


@jax.custom_jvp
def minimum(a, b):
    """``jnp.minimum(a, b)``, with the derivative of ``a`` where ``a == b`` (as :func:`maximum`)."""
    return jnp.minimum(a, b)


@minimum.defjvp
def _minimum_jvp(primals, tangents):
    (a, b), (ta, tb) = primals, tangents
    return jnp.minimum(a, b), jnp.where(a > b, tb, ta)


@jax.custom_jvp
def clip(x, lo, hi):
    """``jnp.clip(x, lo, hi)`` (``lo <= hi``), with the derivative of ``x`` where
    it equals a bound (as :func:`maximum`)."""
    return jnp.clip(x, lo, hi)


@clip.defjvp
def _clip_jvp(primals, tangents):
    (x, lo, hi), (tx, tlo, thi) = primals, tangents
    return jnp.clip(x, lo, hi), jnp.where(x > hi, thi, jnp.where(x < lo, tlo, tx))


def safe_norm(x, y):
    """``sqrt(x^2 + y^2)`` with a zero (not NaN) gradient at the origin."""
    sq = x * x + y * y
    ok = sq > _TINY * _TINY
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def smooth_norm(x, y):
    """``sqrt(x^2 + y^2 + 1e-24)``: a norm that is never 0, cheap and smooth.

    Within 1e-12 of the true norm, with the gradient (x, y) / norm, which is
    0 at the origin. Used where a quantity is divided by the norm (the
    Dugoff model's D), so that no ``where`` is needed to keep the quotient
    finite; the floor is far below any physical slip force (N).
    """
    return jnp.sqrt(x * x + y * y + _TINY * _TINY)


def safe_atan2(y, x):
    """``atan2(y, x)``, 0 with a zero gradient at ``(0, 0)``."""
    ok = (x * x + y * y) > _TINY * _TINY
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def phi1(x):
    """``(1 - exp(-x)) / x``, equal to 1 at ``x = 0``; for ``x >= 0``.

    The first exponential-integrator function (Hochbruck & Ostermann,
    "Exponential integrators", Acta Numerica 19, 2010), written for a decay
    rate ``x = k h >= 0``; see :func:`phi1_terms`.
    """
    return phi1_terms(x)[1]


# phi1's Taylor series below PHI1_SWITCH: its number of terms by dtype.
PHI1_SWITCH = 0.5
_PHI1_TERMS = {"float32": 9, "float64": 15}


def phi1_terms(x):
    """``(expm1(-x), phi1(x))`` for ``x >= 0``, from one ``exp`` and no ``expm1``.

    Below x = 0.5, where the quotient (and even more its derivative) would
    cancel, phi1 is its Taylor series sum_{n<N} (-x)^n / (n+1)!, N = 9 in
    float32 and 15 in float64 (truncation below x^N / (N+1)!: 5.4e-10 and
    1.5e-18 relative at 0.5, that of the derivative below N x^(N-1) /
    (N+1)!), and expm1(-x) = -x phi1(x). From 0.5 on, expm1(-x) is
    exp(-x) - 1, whose rounding error is at most 1.6 times the ulp of its
    result (|expm1(-x)| >= 0.39 there), and phi1 = -expm1(-x) / x.

    Why not ``jnp.expm1``: XLA's CPU backend computes it as an ``exp`` and
    a ``tanh`` both (70 vector instructions on AVX2, against 33 for
    ``exp``), four times in every stiff RK4 step.
    """
    x = jnp.asarray(x)
    small = x < PHI1_SWITCH
    xs = jnp.where(small, 1.0, x)
    xt = jnp.where(small, x, 0.0)  # the series never sees a large x (x^N overflows)
    n_terms = _PHI1_TERMS["float64" if x.dtype == jnp.float64 else "float32"]
    series = 1.0 / math.factorial(n_terms)
    for n in range(n_terms - 2, -1, -1):  # Horner: 1/(n+1)! - x (...)
        series = 1.0 / math.factorial(n + 1) - xt * series
    em = jnp.where(small, -xt * series, jnp.exp(-jnp.where(small, 0.0, x)) - 1.0)
    return em, jnp.where(small, series, -jnp.where(small, 0.0, em) / xs)


# pi/2 split for Cody-Waite reduction: the first parts have few significant
# bits, so k * part is exact for |k| < 2^16 (float32) or 2^20 (float64).
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.549789954891882e-8)  # Cephes sinf DP1..3, times 2
_PIO2_F64 = (1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)  # fdlibm


def sincos(x):
    """(sin x, cos x), elementwise, in vectorisable arithmetic.

    XLA's CPU backend evaluates ``jnp.sin`` and ``jnp.cos`` by calling the C
    library once per element. With this function instead, the 'dtc' drive's
    motor model (a cosine and sine of the rotor angle every sample) ran 6.9
    times faster (benchmarks/bench_dtc.py, 1000 vehicles); the 'lag'
    rollout, where XLA duplicates the polynomial into several loops, ran as
    fast as before in float32 and 5 to 8 % faster in float64. This is the
    textbook method: k =
    round(2 x / pi), r = x - k pi/2 by Cody-Waite reduction with a
    three-part pi/2 (|r| <= pi/4), Taylor polynomials for sin r and cos r
    (to r^11 and r^12 in float32, r^19 and r^18 in float64: truncation
    below 1e-11 and 1e-19 at pi/4) and the quadrant k mod 4.

    Accuracy (tested against numpy): about 1 ulp of 1 for |x| up to 1e4 in
    float32 and 1e6 in float64; beyond |x| = 2^16 pi/2 (float32) the
    reduction loses digits, as any reduction without extra precision does.
    Derivatives are those of the polynomials (d sin = cos to the same
    order); round() and the quadrant choice have zero derivative.
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    f64 = x.dtype == jnp.float64
    p1, p2, p3 = _PIO2_F64 if f64 else _PIO2_F32
    k = jnp.round(x * (2.0 / math.pi))
    r = ((x - k * p1) - k * p2) - k * p3
    r2 = r * r
    n_sin, n_cos = (9, 9) if f64 else (5, 6)
    # Horner: sin r = r (1 - r^2/(2 3) (1 - r^2/(4 5) (...))), cos r likewise.
    ps = 1.0
    for n in range(n_sin, 0, -1):
        ps = 1.0 - ps * r2 / ((2 * n) * (2 * n + 1))
    pc = 1.0
    for n in range(n_cos, 0, -1):
        pc = 1.0 - pc * r2 / ((2 * n - 1) * (2 * n))
    sin_r, cos_r = r * ps, pc
    q = k - 4.0 * jnp.floor(k / 4.0)  # k mod 4, in {0, 1, 2, 3}
    odd = (q == 1.0) | (q == 3.0)
    s = jnp.where(odd, cos_r, sin_r)
    c = jnp.where(odd, sin_r, cos_r)
    s = jnp.where(q >= 2.0, -s, s)
    c = jnp.where((q == 1.0) | (q == 2.0), -c, c)
    return s, c


# Cephes' arctangent (Moshier, "Methods and programs for mathematical
# functions", 1989): atanf's polynomial in float32, atan's rational function
# with the pi/2 tail MOREBITS in float64.
_ATAN_F32 = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)
_ATAN_P64 = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
             -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q64 = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
             4.853903996359136964868e2, 1.945506571482613964425e2)
_ATAN_MOREBITS = 6.123233995736765886130e-17
_TAN_3PI_8 = 2.414213562373095048802


def arctan(x):
    """atan x, elementwise, in vectorisable arithmetic (Cephes ``atanf`` / ``atan``).

    With t = |x|: t > tan(3 pi/8) uses pi/2 + atan(-1/t), t > tan(pi/8)
    (float32) or 0.66 (float64) uses pi/4 + atan((t - 1)/(t + 1)), and the
    reduced argument's arctangent is a degree-9 odd polynomial (float32) or
    Cephes' rational function (float64); the sign is restored last. Within
    3 ulp of numpy's in float32 and 1 ulp in float64 (tested). The derivative is the
    polynomial's, 1 / (1 + x^2) to the same accuracy, and finite everywhere
    (the quotient -1/t is taken only where t > 2.4).

    Why not ``jnp.arctan``: XLA's CPU backend miscompiles it with 512-bit
    vectors (:data:`evjax._jit.COMPILER_OPTIONS`) on AVX-512 machines, for
    arrays of 64 elements or more: whole vector lanes came back 0 or
    shifted by 16 elements, and what it read past the array made repeated
    calls differ (jaxlib 0.10.2; ``tests/test_math.py`` holds the check).
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    f64 = x.dtype == jnp.float64
    sign = jnp.where(x < 0, -1.0, 1.0).astype(x.dtype)
    t = sign * x  # |x| with the derivative sign * sign = 1 at 0 too
    big = t > _TAN_3PI_8
    mid = (t > (0.66 if f64 else 0.4142135623730950)) & ~big
    r = jnp.where(big, -1.0 / jnp.where(big, t, 1.0), jnp.where(mid, (t - 1.0) / (t + 1.0), t))
    z = r * r
    if f64:
        p = _ATAN_P64[0]
        for c in _ATAN_P64[1:]:
            p = p * z + c
        q = z + _ATAN_Q64[0]
        for c in _ATAN_Q64[1:]:
            q = q * z + c
        poly = r * (z * p / q) + r
        base = jnp.where(big, math.pi / 2 + _ATAN_MOREBITS,
                         jnp.where(mid, math.pi / 4 + 0.5 * _ATAN_MOREBITS, 0.0))
        return sign * (base + poly)
    p = _ATAN_F32[0]
    for c in _ATAN_F32[1:]:
        p = p * z + c
    poly = p * z * r + r
    base = jnp.where(big, math.pi / 2, jnp.where(mid, math.pi / 4, 0.0))
    return sign * (base + poly)


def wheelwise(a, like):
    """Shape a per-wheel array to broadcast against ``(4,) + like.shape``.

    Model functions treat per-wheel quantities as arrays with the wheel axis
    *first*, followed by any batch axes of the scalar quantities (``like``).
    For one vehicle that is just (4,); for the batched rollout it is (4, B),
    which keeps the batch as the fast (minor) axis: XLA's CPU code then
    vectorises over the batch rather than over four wheels, about twice as
    fast as the (B, 4) layout that ``vmap`` would give.

    Args:
      a: array whose leading axis is the wheel axis (4,), optionally
        followed by the batch axes already.
      like: a per-vehicle (scalar-per-instance) array.
    """
    a = jnp.asarray(a)
    missing = 1 + jnp.ndim(like) - a.ndim
    if missing <= 0:
        return a
    return a.reshape(a.shape + (1,) * missing)


def opaque(tree):
    """The pytree ``tree`` unchanged, but opaque to XLA's constant folding.

    Parameters that a caller closes over in a jitted function (``jax.jit(
    lambda m: simulate(params, m))``, or a loss that closes over the fixed
    parameters) reach XLA as constants. XLA then folds them: a division by
    a parameter becomes a multiplication by its reciprocal. With JAX 0.10.2
    that costs no speed (``benchmarks/bench_compare.py --closed-params``
    runs as fast without the barrier), but it changes the rounding: with
    the barrier a closed-over rollout equals the one with the parameters as
    arguments bit for bit, without it ay differs by up to 6.5e-4 m/s^2
    (200 manoeuvres of 4 s). So results do not depend on how the
    parameters are passed
    (``tests/test_simulator.py::test_closed_over_parameters_compile_as_arguments_do``).
    Values and derivatives are the identity.

    The barrier is JAX's ``optimization_barrier`` in a primitive of its own
    (``evjax_opaque``) whose derivatives keep symbolic zeros: a leaf that is
    not differentiated has no tangent and no cotangent, where JAX's own
    barrier gives every leaf a tangent (``instantiate_zeros``). Through
    JAX's barrier a gradient with respect to a few tire parameters would
    carry a tangent of zeros for every other parameter, and a forward-mode
    derivative would propagate them through every step. XLA drops such
    cotangents as dead code where everything is inlined, but not out of a
    call it keeps (:func:`evjax._jit.one_kernel`): with the backward call
    one kernel, its loop would carry 209 values where 102 are needed, and
    compile for 100 s.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    if not leaves:
        return tree
    if _OPAQUE is None:  # pragma: no cover - a JAX without jax.extend.core
        return jax.lax.optimization_barrier(tree)
    return jax.tree_util.tree_unflatten(treedef, _OPAQUE.bind(*leaves))


def _make_opaque():
    """The primitive behind :func:`opaque`: ``optimization_barrier`` of its
    operands, linear, with symbolic zero (co)tangents passed through as
    zeros; None where this JAX lacks the extension APIs it needs."""
    try:
        from jax.extend.core import Primitive
        from jax.interpreters import ad, batching, mlir
    except ImportError:  # pragma: no cover - an older JAX: JAX's own barrier
        return None

    barrier = Primitive("evjax_opaque")
    barrier.multiple_results = True

    def apply(*xs):
        return list(jax.lax.optimization_barrier(list(xs)))

    barrier.def_impl(apply)
    barrier.def_abstract_eval(lambda *avals: list(avals))
    mlir.register_lowering(barrier, mlir.lower_fun(apply, multiple_results=True))

    def through(values):
        """The barrier applied to the values that are not symbolic zeros."""
        dense = [v for v in values if type(v) is not ad.Zero]
        moved = iter(barrier.bind(*dense) if dense else ())
        return [v if type(v) is ad.Zero else next(moved) for v in values]

    def transpose(cts, *args):
        def zero(a):  # a cotangent's aval, as JAX's own linear rules make it
            return ad.Zero(a.aval.to_ct_aval() if hasattr(a.aval, "to_ct_aval") else a.aval)

        return through([zero(a) if type(c) is ad.Zero else c for c, a in zip(cts, args, strict=True)])

    ad.primitive_jvps[barrier] = lambda primals, tangents: (barrier.bind(*primals), through(tangents))
    ad.primitive_transposes[barrier] = transpose
    batching.primitive_batchers[barrier] = lambda args, dims: (barrier.bind(*args), dims)
    return barrier


_OPAQUE = _make_opaque()


def materialize(tree):
    """The pytree ``tree`` unchanged, computed once and stored.

    A fusion boundary for XLA's CPU compiler. XLA fuses elementwise work
    into loops, and a cheap intermediate (adds, multiplies, selects) with
    several consumers is *recomputed* inside every consumer's loop rather
    than stored. In the VJP of an RK4 step, with every stage feeding every
    later one, that duplication compounds: without stores the compiled VJP
    of one step runs 86597 flops per vehicle where its jaxpr has about 7700
    element operations (``compiled.cost_analysis()``, B = 100).

    ``tree`` passes through a conditional whose branches both return it:
    XLA cannot fuse across a conditional, so its operands are computed once
    and stored, and a conditional costs no arithmetic. JAX differentiates
    through it, so the tangents and, in reverse mode, the cotangents are
    stored the same way. The branches differ (one negates every leaf twice,
    exact for every value, NaN and -0.0 included), since JAX drops a
    conditional with identical branches. The predicate is a constant behind
    ``optimization_barrier``, so XLA cannot fold the conditional away, and
    it is never batched, so under ``vmap`` the conditional stays one (a
    batched predicate turns it into a select of both branches, which stores
    nothing). ``optimization_barrier`` alone does not hold: XLA's CPU
    pipeline removes it.

    Against storing them behind a division (which XLA never duplicates
    either), the gradient of a trajectory loss and a JVP run 1.4 and 1.6
    times as fast on the 2-core CPU, the loss's forward pass 1.06
    (``python -m benchmarks.bench_compare OLD NEW --grad --jvp``;
    docs/benchmarks.md, "The forward step").
    A gradient a JAX transformation could not batch (a ``cond``
    inside a ``custom_jvp`` rule, under ``vmap``) is why there is no custom
    JVP here.
    """
    if not jax.tree_util.tree_leaves(tree):
        return tree
    pred = jax.lax.optimization_barrier(jnp.ones((), jnp.float32)) > 0
    negate_twice = lambda t: jax.tree_util.tree_map(lambda a: jnp.negative(jnp.negative(a)), t)  # noqa: E731
    return jax.lax.cond(pred, lambda t: t, negate_twice, tree)
