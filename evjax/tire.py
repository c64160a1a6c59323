"""Tire models: Dugoff (MODEL.md section 5) and a combined-slip Magic Formula.

Frame and signs (MODEL.md sections 1 and 4), per wheel in the wheel's own
frame: ``slip`` is the slip ratio lambda = (R omega - u) / max(|R omega|,
|u|, eps_v) (> 0 driving, < 0 braking, -1 locked); ``tan_alpha`` is the
tangent of the slip angle alpha (> 0 when the contact patch slides to the
right, giving a leftward force Fy > 0). ``fx`` acts along the wheel
(forward positive), ``fy`` across it (leftward positive). Forces in N.

Both tires are kernels for one wheel (scalars in, scalars out); the caller
batches over wheels with ``jax.vmap``. The tire's *type* selects the model
(a static choice); its numbers are array leaves that can be fitted.

Parameters are per axle, ordered (front, rear); :func:`per_wheel` expands
them to the four wheels (FL, FR, RL, RR).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from evjax._math import maximum, safe_atan2, safe_norm, sincos, smooth_norm


class DugoffTire(NamedTuple):
    """Dugoff tire parameters (MODEL.md sections 2 and 5).

    Attributes:
      cx: longitudinal slip stiffness per tire, (front, rear) [N per unit
        slip] (paper Table 1: 37407 each). Shape (2,).
      cy: cornering stiffness per tire, (front, rear) [N/rad] (Table 1:
        51918 each). Shape (2,).
      eps_r: speed dependence of friction [s/m] (MODEL.md: 0 by default;
        about 0.015 is quoted). Scalar.
    """

    cx: jax.Array
    cy: jax.Array
    eps_r: jax.Array

    @staticmethod
    def rules():
        """Range rules used by :func:`evjax.params.validate_params`."""
        return dict(cx=(0.0, True), cy=(0.0, True), eps_r=(0.0, False))


class MagicFormulaTire(NamedTuple):
    """Combined-slip Magic Formula tire parameters.

    The stiffnesses and the friction are shared with Dugoff (same meaning
    and units), so the default gives the same linear behaviour; the shape
    factors set how the force saturates.

    Attributes:
      cx: longitudinal slip stiffness BCD_x per tire (front, rear) [N].
      cy: cornering stiffness BCD_y per tire (front, rear) [N/rad].
      eps_r: speed dependence of friction [s/m], as in Dugoff.
      c_x: longitudinal shape factor C_x [-], in (0, 2) (default 1.45: a
        locked-wheel force of sin(C_x pi / 2) = 0.76 of the peak, a typical
        sliding-to-peak ratio on dry asphalt).
      e_x: longitudinal curvature factor E_x [-], <= 1 (default -0.5).
      c_y: lateral shape factor C_y [-], in (0, 2) (default 1.3, a typical
        passenger-car value, Pacejka 2012 ch. 4).
      e_y: lateral curvature factor E_y [-], <= 1 (default -1.0).
    """

    cx: jax.Array
    cy: jax.Array
    eps_r: jax.Array
    c_x: jax.Array
    e_x: jax.Array
    c_y: jax.Array
    e_y: jax.Array

    @staticmethod
    def rules():
        """Range rules used by :func:`evjax.params.validate_params`."""
        return dict(
            cx=(0.0, True), cy=(0.0, True), eps_r=(0.0, False),
            c_x=(0.0, True), c_y=(0.0, True), e_x=None, e_y=None,
        )


#: The paper's tire stiffnesses (Table 1), per tire, front and rear alike:
#: longitudinal [N per unit slip] and cornering [N/rad].
DEFAULT_CX = 37407.0
DEFAULT_CY = 51918.0


def default_dugoff(*, dtype=None) -> DugoffTire:
    """The paper's Dugoff tire (Table 1), identical front and rear."""
    a = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return DugoffTire(cx=a([DEFAULT_CX, DEFAULT_CX]), cy=a([DEFAULT_CY, DEFAULT_CY]), eps_r=a(0.0))


def default_magic_formula(*, dtype=None) -> MagicFormulaTire:
    """A Magic Formula tire with the Dugoff default's stiffness and friction."""
    a = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return MagicFormulaTire(
        cx=a([DEFAULT_CX, DEFAULT_CX]), cy=a([DEFAULT_CY, DEFAULT_CY]), eps_r=a(0.0),
        c_x=a(1.45), e_x=a(-0.5), c_y=a(1.3), e_y=a(-1.0),
    )


_PER_AXLE = ("cx", "cy")


def per_wheel(tire):
    """Expand tire parameters to the four wheels (leading axis 4).

    The per-axle fields (``cx``, ``cy``: leading axis (front, rear)) are
    repeated per wheel (front, front, rear, rear); the other fields are
    broadcast. Any further axes (a trailing batch) are kept.

    A repeat rather than an index gather: the gradient of a gather is a
    scatter-add, and XLA's CPU backend cannot compile a loop holding a
    scatter as one kernel, which left the backward scan of every gradient
    on per-operation dispatch (:func:`evjax.parallel.one_kernel_loops`).
    """
    fields = {}
    for name, x in zip(tire._fields, tire, strict=True):
        x = jnp.asarray(x)
        fields[name] = jnp.repeat(x, 2, axis=0) if name in _PER_AXLE else jnp.broadcast_to(x, (4,) + x.shape)
    return type(tire)(**fields)


def _one_plus(slip):
    """max(1 + lambda, 0), with slope 1 at the locked wheel lambda = -1.

    (``jnp.maximum`` would split the slope at the tie, 0.5; a wheel locks
    from above, so the slope from above is the one that matters.)
    """
    return jnp.where(slip >= -1.0, 1.0 + slip, 0.0)


def _speed_friction(mu, eps_r, speed, slip, tan_alpha):
    reduction = eps_r * jnp.abs(speed) * smooth_norm(slip, tan_alpha)
    return mu * maximum(1.0 - reduction, 0.0)


@jax.custom_jvp
def effective_friction(mu, eps_r, speed, slip, tan_alpha):
    """Speed-dependent friction, MODEL.md section 5.

    mu_eff = mu (1 - eps_r |u| sqrt(lambda^2 + tan^2 alpha)), never below 0.
    With eps_r = 0 (the default) this is mu itself.

    When every eps_r is 0 the reduction is skipped at run time (a
    ``lax.cond``: it costs a quarter of a rollout's time otherwise). The
    derivatives always come from the full formula (a custom JVP), so the
    gradient with respect to eps_r is right at eps_r = 0 too, for fits that
    start there.
    """
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in (mu, eps_r, speed, slip, tan_alpha)))
    dtype = jnp.result_type(mu, eps_r, speed, slip, tan_alpha)

    def plain(_):
        return jnp.broadcast_to(mu, shape).astype(dtype)

    def full(_):
        return jnp.broadcast_to(_speed_friction(mu, eps_r, speed, slip, tan_alpha), shape).astype(dtype)

    return jax.lax.cond(jnp.all(eps_r == 0), plain, full, None)


def _effective_friction_jvp(primals, tangents):
    """The full formula's JVP; where eps_r is not differentiated (its tangent
    a symbolic zero) and every eps_r is 0, just mu and mu's tangent.

    That is the full formula's value and JVP there exactly (every other
    term is a product with eps_r = 0; mu max(1 - 0, 0) = mu), chosen at run
    time by one ``lax.cond`` for both, as the value alone is. With the full
    JVP, the Dugoff forces' value and gradient (with respect to cx, cy and
    the inputs) compiled to 162 element operations per wheel; with this, 97.
    """
    mu, eps_r = primals[0], primals[1]
    shape = jnp.broadcast_shapes(*(jnp.shape(p) for p in primals))
    dtype = jnp.result_type(*primals)
    fit = lambda x: jnp.broadcast_to(x, shape).astype(dtype)  # noqa: E731
    if all(isinstance(t, SymbolicZero) for t in tangents):
        return effective_friction(*primals), jnp.zeros(shape, dtype)
    dense = tuple(jnp.zeros_like(p) if isinstance(t, SymbolicZero) else t
                  for p, t in zip(primals, tangents, strict=True))

    def full(_):
        # The value as effective_friction's own branch computes it (the JVP's
        # primal may round differently).
        return fit(_speed_friction(*primals)), fit(jax.jvp(_speed_friction, primals, dense)[1])

    if not isinstance(tangents[1], SymbolicZero):
        return effective_friction(*primals), full(None)[1]
    return jax.lax.cond(jnp.all(eps_r == 0), lambda _: (fit(mu), fit(dense[0])), full, None)


effective_friction.defjvp(_effective_friction_jvp, symbolic_zeros=True)


def dugoff_forces(tire: DugoffTire, slip, tan_alpha, fz, mu, speed):
    """Dugoff tire forces for one wheel (paper eqs. 10-12, MODEL.md 5).

        Sx = Cx lambda,  Sy = Cy tan(alpha),  D = sqrt(Sx^2 + Sy^2)
        sigma = mu Fz (1 + lambda) / (2 D)
        f(sigma) = sigma (2 - sigma) if sigma < 1 else 1
        Fx = Sx f / (1 + lambda),  Fy = Sy f / (1 + lambda)

    Safe form: with q = mu Fz / (2 D), sigma = (1 + lambda) q, the sliding
    branch (sigma < 1) is evaluated as Fx = Sx q (2 - sigma), the finite
    limit at a locked wheel (1 + lambda = 0); the adhesion branch divides by
    1 + lambda only where it is selected (sigma >= 1 implies 1 + lambda > 0).
    D is floored at 1e-12 N (:func:`evjax._math.smooth_norm`), so zero slip
    takes the adhesion branch with zero force and slope Cx, Cy; the sliding
    branch's q is zeroed where it is discarded, so its huge value there
    cannot overflow a gradient. 1 + lambda is clamped at 0: lambda < -1 (the
    wheel turning against the direction of travel) is a full slide. Zero
    load or zero friction gives zero force, and zero slope, with finite
    gradients.

    Args:
      tire: a :class:`DugoffTire` for this wheel (scalar leaves).
      slip: slip ratio lambda [-].
      tan_alpha: tangent of the slip angle [-].
      fz: vertical load [N] (negative values count as 0).
      mu: road friction coefficient [-].
      speed: rolling speed u of the wheel centre [m/s] (for eps_r only).

    Returns:
      (fx, fy) [N].
    """
    # One implementation: the slope is dead code here and XLA drops it.
    fx, fy, _ = dugoff_forces_and_slope(tire, slip, tan_alpha, fz, mu, speed)
    return fx, fy


# Floor on C D relative to the slip stiffness: B = BCD / (C D) <= 1e6, so
# the curve reaches its peak no sooner than at a slip of about 1e-6. Without
# it, D -> 0 (mu or Fz -> 0) sends B to infinity and the second derivatives
# (the gradient of the wheel-spin slope) overflow float32 to inf * 0 = NaN.
_MF_B_MAX = 1e6


def _mf_cd(stiffness, shape_c, peak):
    """C D floored at stiffness / B_max [N] (see ``_MF_B_MAX``)."""
    return jnp.maximum(shape_c * peak, stiffness / _MF_B_MAX)


def _mf_pure(stiffness, shape_c, shape_e, s, opl, peak, cd):
    """Pure-slip Magic Formula D sin(C atan(x - E (x - atan x))) at x = B sigma.

    Written with sigma = s / (1 + lambda) and B = BCD / (C D) folded into
    two ``atan2`` calls, so that neither sigma -> inf (locked wheel) nor
    D -> 0 (no load, no friction) divides by zero; ``cd`` is C D from
    :func:`_mf_cd`, floored so that B stays finite.
    """
    a1 = safe_atan2(stiffness * s, cd * opl)  # atan(B sigma)
    a2 = safe_atan2((1.0 - shape_e) * stiffness * s + shape_e * a1 * cd * opl, cd * opl)
    return peak * sincos(shape_c * a2)[0]


def magic_formula_forces(tire: MagicFormulaTire, slip, tan_alpha, fz, mu, speed):
    """Combined-slip Magic Formula forces for one wheel.

    The combined-slip form based on the theoretical slip vector (Pacejka,
    "Tire and Vehicle Dynamics", 3rd ed., 2012, sec. 4.3.1; Bakker, Nyborg
    & Pacejka, SAE 870421, 1987):

        sigma_x = lambda / (1 + lambda),  sigma_y = tan(alpha) / (1 + lambda)
        sigma = sqrt(sigma_x^2 + sigma_y^2)
        F_x = (sigma_x / sigma) F_x0(sigma),  F_y = (sigma_y / sigma) F_y0(sigma)
        F_i0(sigma) = D sin(C_i atan(B_i sigma - E_i (B_i sigma - atan(B_i sigma))))

    with isotropic peak D = mu Fz and B_i = (BCD)_i / (C_i D), so that the
    slip stiffnesses equal the Dugoff ``cx``, ``cy``. For small slip both
    tires reduce to F = C lambda / (1 + lambda), C tan(alpha) / (1 + lambda).
    Since each F_i0 <= D, |F| <= mu Fz (the friction ellipse) holds exactly.
    B_i is capped at 1e6 (a peak at a slip of 1e-6 or more), which only
    acts when D < C_i / (1e6 C) (about 0.03 N with the default tire): it keeps
    the gradients finite as mu or Fz go to zero.

    Args and returns: as :func:`dugoff_forces`.
    """
    with jax.named_scope("tire_magic_formula"):
        mu_eff = effective_friction(mu, tire.eps_r, speed, slip, tan_alpha)
        peak = mu_eff * jnp.maximum(fz, 0.0)
        opl = _one_plus(slip)
        s = safe_norm(slip, tan_alpha)
        cdx = _mf_cd(tire.cx, tire.c_x, peak)
        cdy = _mf_cd(tire.cy, tire.c_y, peak)
        fx0 = _mf_pure(tire.cx, tire.c_x, tire.e_x, s, opl, peak, cdx)
        fy0 = _mf_pure(tire.cy, tire.c_y, tire.e_y, s, opl, peak, cdy)
        # F_i0 / s, with its limit at s = 0: stiffness / (1 + lambda), times
        # C D / cd (1 unless the B cap acts; 0 when D = 0).
        moving = s > 1e-12
        s_safe = jnp.where(moving, s, 1.0)
        opl_safe = jnp.where(opl > 0.0, opl, 1.0)
        rx = jnp.where(moving, fx0 / s_safe, tire.cx * (tire.c_x * peak / cdx) / opl_safe)
        ry = jnp.where(moving, fy0 / s_safe, tire.cy * (tire.c_y * peak / cdy) / opl_safe)
        return slip * rx, tan_alpha * ry


def tire_forces(tire, slip, tan_alpha, fz, mu, speed):
    """Forces of the tire model selected by the type of ``tire`` (one wheel).

    Args and returns: as :func:`dugoff_forces`.
    """
    if isinstance(tire, DugoffTire):
        return dugoff_forces(tire, slip, tan_alpha, fz, mu, speed)
    if isinstance(tire, MagicFormulaTire):
        return magic_formula_forces(tire, slip, tan_alpha, fz, mu, speed)
    raise TypeError(f"tire: expected DugoffTire or MagicFormulaTire, got {type(tire).__name__}")


def dugoff_forces_and_slope(tire: DugoffTire, slip, tan_alpha, fz, mu, speed):
    """Dugoff forces and the slope dFx/dlambda, in closed form.

    The slope feeds the wheel-spin decay rate of the stiff integrator
    (:func:`evjax.wheel.wheel_spin_rate`); written out it costs a few
    operations where a forward-mode JVP through the model costs about as
    much as the model itself. With q = mu Fz / (2 D), sigma = (1 + lambda) q:

        adhesion:  dFx/dlambda = Cx / (1 + lambda)^2
        sliding:   dFx/dlambda = Cx q (2 - sigma)
                                 + Sx [q' (2 - 2 sigma) - q^2 (1 + lambda)']
                   q' = -q Cx Sx / D^2

    The speed-dependent friction (eps_r) is held fixed in the slope: the
    rate only needs to be close, not exact (any rate keeps the integrator
    consistent; a close one keeps it accurate when stiff).

    The derivatives of all three outputs are written out too
    (:func:`_dugoff_jvp`), where JAX's own would differentiate every
    ``where`` branch and carry the selects into the gradient.

    Args and returns: as :func:`dugoff_forces`, plus the slope [N].
    """
    with jax.named_scope("tire_dugoff"):
        mu_eff = effective_friction(mu, tire.eps_r, speed, slip, tan_alpha)
        return _dugoff(tire.cx, tire.cy, slip, tan_alpha, mu_eff, maximum(fz, 0.0))


def _dugoff_parts(cx, cy, slip, tan_alpha, mu_eff, fzp):
    """The Dugoff model's intermediate values (see :func:`dugoff_forces_and_slope`)."""
    sx = cx * slip
    sy = cy * tan_alpha
    d = smooth_norm(sx, sy)
    opl = _one_plus(slip)
    q = mu_eff * fzp / (2.0 * d)
    adhesion = opl * q >= 1.0
    # Adhesion (sigma >= 1, f = 1): F = S / (1 + lambda).
    # Sliding (sigma < 1): F = S f / (1 + lambda) = S q (2 - sigma).
    # The gain ends in its division (by 1 in the sliding branch, the
    # same values as 1 / (1 + lambda) selected afterwards): XLA's CPU
    # compiler never duplicates a division, so the gain is computed once
    # rather than inside every loop that reads Fx or Fy.
    q_slide = jnp.where(adhesion, 0.0, q)
    sigma_slide = opl * q_slide
    gain = jnp.where(adhesion, 1.0, q_slide * (2.0 - sigma_slide)) / jnp.where(adhesion, opl, 1.0)
    # D >= 1e-3 N in the slope only: below that there is no force to
    # speak of (mu Fz ~ 0), and 1 / D^2 at D = 1e-12 would overflow the
    # gradient of a float32 slope.
    d_slope = maximum(d, 1e-3)
    dq = -q_slide * cx * sx / (d_slope * d_slope)
    # d(1 + lambda)/d lambda: 1 down to the locked wheel itself (the
    # one-sided slope from above, the side from which a wheel locks).
    dopl = jnp.where(1.0 + slip >= 0.0, 1.0, 0.0)
    return dict(sx=sx, sy=sy, d=d, opl=opl, q=q, adhesion=adhesion, q_slide=q_slide, sigma_slide=sigma_slide,
                gain=gain, d_slope=d_slope, dq=dq, dopl=dopl)


def _dugoff_outputs(cx, v):
    """(fx, fy, slope) from :func:`_dugoff_parts`' values ``v``."""
    sx, q_slide, sigma_slide, gain = v["sx"], v["q_slide"], v["sigma_slide"], v["gain"]
    slope_slide = cx * q_slide * (2.0 - sigma_slide) + sx * (
        v["dq"] * (2.0 - 2.0 * sigma_slide) - q_slide * q_slide * v["dopl"]
    )
    slope = jnp.where(v["adhesion"], cx * gain * gain, slope_slide)
    return sx * gain, v["sy"] * gain, slope


@jax.custom_jvp
def _dugoff(cx, cy, slip, tan_alpha, mu_eff, fzp):
    """(fx, fy, dFx/dlambda) of the Dugoff model, fzp = max(Fz, 0) [N, N, N]."""
    return _dugoff_outputs(cx, _dugoff_parts(cx, cy, slip, tan_alpha, mu_eff, fzp))


@_dugoff.defjvp
def _dugoff_jvp(primals, tangents):
    """The derivatives of :func:`_dugoff`, written out.

    With dots for tangents, S_x = Cx lambda, S_y = Cy tan(alpha), and g the
    gain (F = S g):

        D' = (S_x S_x' + S_y S_y') / D
        q' = (mu' Fz + mu Fz') / (2 D) - q D' / D
        g' = -g^2 (1 + lambda)'                          (adhesion, g = 1 / (1 + lambda))
        g' = (2 - 2 sigma) q' - q^2 (1 + lambda)'        (sliding, g = q (2 - sigma))
        F_x' = S_x' g + S_x g',  F_y' = S_y' g + S_y g'

    and the slope's (adhesion: Cx' g^2 + 2 Cx g g'; sliding: the product
    rule through q, sigma and q_D = -q Cx S_x / D_s^2, D_s = max(D, 1e-3)).
    Each branch's tangent is the derivative of the branch taken, as JAX's
    own derivative of the ``where``s gives (tested against it and against
    finite differences); the cost is the few products above instead of
    every branch's derivative selected afterwards.
    """
    cx, cy, slip, tan_alpha, mu_eff, fzp = primals
    dcx, dcy, dslip, dtan, dmu, dfzp = tangents
    v = _dugoff_parts(cx, cy, slip, tan_alpha, mu_eff, fzp)
    out = _dugoff_outputs(cx, v)
    sx, sy, d, opl, adhesion = v["sx"], v["sy"], v["d"], v["opl"], v["adhesion"]
    q_slide, sigma_slide, gain, d_slope, dq, dopl = (
        v["q_slide"], v["sigma_slide"], v["gain"], v["d_slope"], v["dq"], v["dopl"])
    sliding = jnp.logical_not(adhesion)
    dsx = dcx * slip + cx * dslip
    dsy = dcy * tan_alpha + cy * dtan
    dd = (sx * dsx + sy * dsy) / d
    d_opl = jnp.where(slip >= -1.0, dslip, 0.0)
    # q zeroed where discarded (q_slide), as in the values: at zero slip
    # D = 1e-12 makes q huge, and a huge discarded tangent would turn a
    # second derivative into inf * 0.
    dq_slide = jnp.where(sliding, (dmu * fzp + mu_eff * dfzp) / (2.0 * d), 0.0) - q_slide * dd / d
    sigma_term = 2.0 - 2.0 * sigma_slide
    dgain = jnp.where(adhesion, -gain * gain * d_opl, sigma_term * dq_slide - q_slide * q_slide * d_opl)
    dfx = dsx * gain + sx * dgain
    dfy = dsy * gain + sy * dgain
    # The slope. Sliding: cx G + sx H, G = q (2 - sigma) (the gain),
    # H = q_D (2 - 2 sigma) - q^2 [1 + lambda >= 0].
    dsigma = d_opl * q_slide + opl * dq_slide
    dd_slope = jnp.where(d < 1e-3, 0.0, dd)
    d2 = d_slope * d_slope
    ddq = -(dq_slide * cx * sx + q_slide * dcx * sx + q_slide * cx * dsx) / d2 - 2.0 * dq * dd_slope / d_slope
    h = dq * sigma_term - q_slide * q_slide * dopl
    dh = ddq * sigma_term - 2.0 * dq * dsigma - 2.0 * q_slide * dq_slide * dopl
    dslope = jnp.where(adhesion, dcx * gain * gain + 2.0 * cx * gain * dgain,
                       dcx * gain + cx * dgain + dsx * h + sx * dh)
    return out, (dfx, dfy, dslope)


def tire_forces_and_slope(tire, slip, tan_alpha, fz, mu, speed):
    """Forces and dFx/dlambda of the tire selected by the type of ``tire``.

    Closed form for Dugoff (:func:`dugoff_forces_and_slope`); a forward-mode
    JVP for the Magic Formula.

    Returns:
      (fx, fy, dfx_dslip) [N, N, N].
    """
    if isinstance(tire, DugoffTire):
        return dugoff_forces_and_slope(tire, slip, tan_alpha, fz, mu, speed)
    of_slip = lambda s: tire_forces(tire, s, tan_alpha, fz, mu, speed)  # noqa: E731
    (fx, fy), (slope, _) = jax.jvp(of_slip, (slip,), (jnp.ones_like(slip),))
    return fx, fy, slope
