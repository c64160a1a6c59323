"""Fixed-step integrators with an exponential treatment of wheel spin.

The wheel-spin mode is stiff at low speed: the linearised rate of one wheel
is k = R^2 dFx/dslip / (Jw max(|R omega|, |u|, eps_v)), about
2500 / max(...) 1/s for the default tire, 5000 1/s below 0.5 m/s, and a
friction brake adds Tb / (0.1 Jw) (MODEL.md section 4). Explicit RK4 is
stable only for k h < 2.79, i.e. above about 1 m/s at h = 1 ms. The
brake's part is not left to the scheme: its tanh saturates within
0.3 rad/s, so it is found implicitly once a step and held (``hold``,
:func:`evjax.wheel.held_brake_torque`), and k is then the tire's alone.

Rather than sub-stepping (four times the cost everywhere, for a problem met
only at low speed) or a fully implicit solve, the wheel speeds are
integrated with an *exponential* (integrating-factor) method about the
local equilibrium, while every other state uses the classical scheme:

* k_i = max(-d(domega_i/dt)/d omega_i, 0) is computed once per step with
  RK4's first stage (:func:`evjax.wheel.wheel_spin_rate`: the tire's slope
  from a forward-mode JVP of the tire alone, the rest analytic). Only the
  diagonal is needed: a wheel's spin acceleration depends on its own omega
  only.
* With c = k omega_n + f(omega_n), the wheel ODE is rewritten exactly as
  d/dt (omega - c/k) = -k (omega - c/k) + N(omega), N = f + k omega - c,
  and RK4 is applied to e^{k t} (omega - c/k) (Lawson's integrating-factor
  RK4, shifted to the Newton estimate c/k of the equilibrium so that the
  equilibrium of a linear wheel is kept exactly; the unshifted Lawson
  method misplaces it by 12 % at k h = 5). The formulas below use
  phi1(x) = (1 - e^{-x}) / x, so k = 0 is exactly classical RK4.

For any frozen k the transformation is exact, so the scheme has classical
order 4 on smooth non-stiff motion (tested), and it is unconditionally
stable on the linearised wheel mode. Euler gets the same treatment
(exponential Euler: omega + h phi1(k h) f).

A state that relaxes linearly to a target held over the step,
dz/dt = (z_ref - z) / tau (the 'lag' drive's torque), is integrated
exactly instead (``relax``): z(t) = z_ref + (z_n - z_ref) e^{-t / tau} at
every stage's time. Classical RK4 would multiply the gap by RK4's
polynomial R(-h/tau) per step, 4e-4 off e^{-h/tau} at h/tau = 0.5 (the
default tau_m = 2 ms at h = 1 ms) and unstable above h/tau = 2.79 (the
'lag' drive diverged at dt = 10 ms); the exact update is stable at any
step, and cheaper (5 operations per element against 14 for RK4's stage
combinations and 8 for the stages' derivatives).
"""

from __future__ import annotations

import jax

from evjax._math import materialize, phi1, phi1_terms

INTEGRATORS = ("rk4", "euler")


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def _rk4_sum(a, b, c, d):
    """a + 2 (b + c) + d: six times RK4's weighted mean of the stage
    derivatives (the step then adds h/6 times it: 6 operations per state
    element, where the mean's own 2 b + 2 c and / 6 made it 8)."""
    return a + 2 * (b + c) + d


def _decay_factors(x):
    """(e^{-x}, phi1(x), phi1(2 x)) from one ``exp``, for x = k h / 2 >= 0.

    phi1(2 x) = phi1(x) (1 + e^{-x}) / 2 (since 1 - e^{-2x} = (1 - e^{-x})
    (1 + e^{-x})), and expm1(-x) and phi1(x) come without cancellation from
    :func:`evjax._math.phi1_terms`.
    """
    # Stored (evjax._math.materialize): XLA's CPU compiler otherwise
    # recomputed phi1's series in each of the two loops that read g (108 of
    # the step's 2573 compiled element operations per vehicle-step).
    em, g = materialize(phi1_terms(x))
    return 1.0 + em, g, g * (2.0 + em) / 2.0


def _wheel_rate(f, y):
    """(f(y), aux, k): the derivative, its aux, and the wheel-spin decay rates."""
    dy, aux = f(y, spin_rate=True)
    return dy, aux, aux.spin_rate


def _relaxation(y, relax):
    """``set(state, halves)``: ``state`` with ``relax``'s field at its exact
    value ``halves`` half-steps (1 or 2) into the step from ``y``.

    ``relax = (name, target, e_half)``: field ``name`` relaxes to ``target``
    with decay e_half = e^{-h / (2 tau)} over half a step; None leaves
    states unchanged.
    """
    if relax is None:
        return lambda state, halves: state
    name, target, e_half = relax
    gap = getattr(y, name) - target
    value = {1: target + e_half * gap, 2: target + (e_half * e_half) * gap}
    return lambda state, halves: state._replace(**{name: value[halves]})


def euler_step(f, y, h, *, stiff_wheels: bool = True, conserve=None, relax=None, hold=None):
    """One explicit Euler step, exponential Euler for the wheel speeds.

    Args:
      f: ``f(y, spin_rate=False) -> (dy/dt, aux)``, with ``y`` a
        :class:`~evjax.vehicle.VehicleState` and ``aux`` a
        :class:`~evjax.vehicle.Forces` (``fx``, ``axle_torque`` used);
        with ``spin_rate=True``, ``aux.spin_rate`` holds the wheels' decay
        rates k (1/s).
      y: state at t_n.
      h: step [s].
      stiff_wheels: use the exponential wheel update (else plain Euler).
      conserve: ``conserve(y0, y1, mean_domega) -> y1``, which hands the
        body the tire impulse the wheel update implies, given the step-mean
        of the stage wheel accelerations that the classical scheme would
        have used (:func:`evjax.vehicle.conserve_wheel_momentum`); None
        skips it.
      relax: None, or ``(name, target, e_half)``: the state's field ``name``
        obeys d/dt = (target - value) / tau with ``target`` held over the
        step, and is set to its exact solution (``e_half`` =
        e^{-h / (2 tau)}; module docstring) instead of the scheme's.
      hold: None, or ``hold(y, f1, aux, k) -> (f, f1, aux)`` (stiff wheels
        only): given the first stage, the derivative to use for the step's
        other stages and the first stage's own, corrected (the friction
        brakes' torque found implicitly and held over the step,
        :func:`evjax.vehicle.hold_brakes`); ``k`` then leaves the brakes out.

    Returns:
      (y at t_n + h, aux evaluated at t_n).
    """
    if not stiff_wheels:
        dy, aux = f(y)
        return _relaxation(y, relax)(_axpy(h, dy, y), 2), aux
    dy, aux, k = _wheel_rate(f, y)
    if hold is not None:
        f, dy, aux = hold(y, dy, aux, k)
    y1 = _axpy(h, dy, y)
    y1 = y1._replace(omega=y.omega + h * phi1(k * h) * dy.omega)
    y1 = _relaxation(y, relax)(y1, 2)
    if conserve is not None:
        y1 = conserve(y, y1, dy.omega)
    return y1, aux


def rk4_step(f, y, h, *, stiff_wheels: bool = True, conserve=None, relax=None, hold=None):
    """One classical RK4 step; shifted-Lawson RK4 for the wheel speeds.

    With phi = e^{-k h}, phh = e^{-k h/2}, c = k omega_n + f_1 and
    N_j = f_j + k omega_j - c (so N_1 = 0):

        omega_2 = phh omega_n + c (h/2) phi1(k h/2)
        omega_3 = omega_2 + (h/2) N_2
        omega_4 = phi omega_n + c h phi1(k h) + h phh N_3
        omega_{n+1} = phi omega_n + c h phi1(k h) + (h/6)(2 phh N_2 + 2 phh N_3 + N_4)

    ``conserve`` then gets RK4's weighted mean of the stage wheel
    accelerations. With ``stiff_wheels`` False and no ``relax``, ``y`` may
    be any pytree: the plain classical RK4 step, which the lateral fit
    (:mod:`identification.fit`) takes for its states.

    Args and returns: as :func:`euler_step`.
    """
    stage = _relaxation(y, relax)
    if not stiff_wheels:
        f1, aux = f(y)
        f2 = f(stage(_axpy(h / 2, f1, y), 1))[0]
        f3 = f(stage(_axpy(h / 2, f2, y), 1))[0]
        f4, _ = f(stage(_axpy(h, f3, y), 2))
        incr = jax.tree_util.tree_map(_rk4_sum, f1, f2, f3, f4)
        return stage(_axpy(h / 6, incr, y), 2), aux
    f1, aux, k = _wheel_rate(f, y)
    if hold is not None:
        f, f1, aux = hold(y, f1, aux, k)
    w0 = y.omega
    phi_hh, g_half, g_full = _decay_factors(k * (h / 2))
    phi_h = phi_hh * phi_hh
    c = k * w0 + f1.omega
    free_h = c * h * g_full  # c (1 - phi) / k
    y2 = stage(_axpy(h / 2, f1, y)._replace(omega=phi_hh * w0 + c * (h / 2) * g_half), 1)
    f2, _ = f(y2)
    n2 = f2.omega + k * y2.omega - c
    y3 = stage(_axpy(h / 2, f2, y)._replace(omega=y2.omega + (h / 2) * n2), 1)
    f3, _ = f(y3)
    n3 = f3.omega + k * y3.omega - c
    y4 = stage(_axpy(h, f3, y)._replace(omega=phi_h * w0 + free_h + h * phi_hh * n3), 2)
    f4, _ = f(y4)
    n4 = f4.omega + k * y4.omega - c
    incr = jax.tree_util.tree_map(_rk4_sum, f1, f2, f3, f4)
    y_next = _axpy(h / 6, incr, y)
    omega_next = phi_h * w0 + free_h + (h / 6) * (2 * phi_hh * (n2 + n3) + n4)
    y_next = stage(y_next._replace(omega=omega_next), 2)
    if conserve is not None:
        y_next = conserve(y, y_next, incr.omega / 6)
    return y_next, aux


def integrator_step(name: str):
    """The step function of integrator ``name`` (``"rk4"`` or ``"euler"``)."""
    if name == "rk4":
        return rk4_step
    if name == "euler":
        return euler_step
    raise ValueError(f"integrator: unknown integrator {name!r}; expected one of {INTEGRATORS}")
