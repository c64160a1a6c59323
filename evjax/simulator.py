"""Rollouts: one ``lax.scan`` over a vehicle ``step``.

A step samples the driver (PI speed control, pure pursuit) once, holds its
commands over the step, and advances the vehicle with the configured
integrator (:mod:`evjax.integrators`). The trajectory holds the state and
the forces at the *start* of each step, t_k = k dt for k = 0..T-1 (the
initial state is the first sample; the state after the last step is
returned apart by :func:`rollout`).

Frames and signs: MODEL.md section 1 (ISO 8855 body frame at the CG, earth
frame X, Y, psi; wheels FL, FR, RL, RR).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax._jit import jit, one_kernel
from evjax._math import arctan, materialize, opaque, sincos, wheelwise
from evjax.driver import DriverState, pure_pursuit, speed_control_torque
from evjax.integrators import INTEGRATORS, integrator_step
from evjax.maneuvers.random import RandomBatch
from evjax.maneuvers.signals import Maneuver, validate_maneuver
from evjax.parallel import one_kernel_active
from evjax.params import Params, validate_params
from evjax.powertrain.drives import DRIVE_NAMES, DRIVES
from evjax.powertrain.dtc import DEFAULT_TS, MotorState
from evjax.summary import fold_finish, fold_init, fold_step
from evjax.tire import per_wheel
from evjax.trajectory import Trajectory
from evjax.vehicle import (
    VehicleState,
    WheelInputs,
    conserve_wheel_momentum,
    from_step_frame,
    hold_brakes,
    step_frame,
    vehicle_derivative,
)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static discretisation and model choices (hashable; never traced).

    Attributes:
      integrator: ``"rk4"`` (default) or ``"euler"``.
      drive: ``"lag"`` (default), ``"ideal"`` or ``"dtc"`` (MODEL.md
        section 6; 'dtc' runs the PMSMs under Direct Torque Control at
        ``dtc_ts`` inside each step): a name in
        :data:`evjax.powertrain.drives.DRIVES`.
      stiff_wheels: integrate the wheel speeds with the exponential method
        of :mod:`evjax.integrators` (default). Without it the wheel mode is
        unstable below about 1 m/s at dt = 1 ms.
      output_stride: keep every n-th sample in the trajectory (the
        simulation still runs at dt); T must be a multiple of it.
      dtc_ts: DTC sampling period Ts of the 'dtc' drive [s] (default
        25e-6, MODEL.md's motor table); the vehicle step must be a whole
        multiple of it (dt / Ts motor samples per step, 40 at defaults).
        Static because it sets the length of the motor-rate scan.
      checkpoint: rematerialisation for reverse-mode gradients, in steps
        per checkpointed segment: a multiple of ``output_stride`` that
        divides the manoeuvre's steps, or 0 for none. The default (None)
        is ``output_stride``: each output sample's steps form one segment.
        The backward pass keeps one state per segment and recomputes each
        segment's steps as it differentiates them: memory of order
        (T / checkpoint + checkpoint) states instead of T steps'
        residuals. On CPU it is also the faster choice, because storing
        every step's residuals (several kB per vehicle-step) costs more
        than recomputing them (benchmarks/bench_gradients.py measures
        both). Values are unchanged; it only matters under ``jax.grad`` /
        ``jax.vjp``.
      one_kernel: on CPU, compile the rollout's loop as one XLA kernel
        (:func:`evjax._jit.one_kernel`), and under ``jax.grad`` its
        backward loop too. XLA otherwise dispatches each of
        a step's 130-odd fused loops separately, every step. Faster runs
        (the forward pass 1.3 to 1.8 times as fast in
        benchmarks/bench_compare.py, a gradient 1.5 to 1.8 times),
        slower compiles (about a third
        more); values are XLA's for the same operations (they may round
        differently). True or False forces it; the default (None) turns it
        on where a call's work pays for the compile: steps x (80 +
        members) >= :data:`KERNEL_AUTO_WORK` (members per device; see
        :func:`_kernel`). Ignored on other platforms. The process-wide
        switch :func:`evjax.parallel.one_kernel_loops` does the same for
        every loop.
    """

    integrator: str = "rk4"
    drive: str = "lag"
    stiff_wheels: bool = True
    output_stride: int = 1
    dtc_ts: float = DEFAULT_TS
    checkpoint: int | None = None
    one_kernel: bool | None = None

    def __post_init__(self):
        if self.checkpoint is None and isinstance(self.output_stride, int):
            object.__setattr__(self, "checkpoint", self.output_stride)
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"config.integrator: unknown {self.integrator!r}; expected one of {INTEGRATORS}")
        if self.drive not in DRIVES:
            raise ValueError(f"config.drive: unknown {self.drive!r}; expected one of {DRIVE_NAMES}")
        if not (isinstance(self.output_stride, int) and self.output_stride >= 1):
            raise ValueError(f"config.output_stride: must be an int >= 1, got {self.output_stride!r}")
        if not (isinstance(self.dtc_ts, float) and 0.0 < self.dtc_ts < float("inf")):
            raise ValueError(f"config.dtc_ts: must be a positive finite float, got {self.dtc_ts!r}")
        if not (isinstance(self.checkpoint, int) and self.checkpoint >= 0):
            raise ValueError(
                f"config.checkpoint: must be an int >= 0 (steps per segment), got {self.checkpoint!r}"
            )
        if self.one_kernel is not None and not isinstance(self.one_kernel, bool):
            raise ValueError(
                f"config.one_kernel: must be True, False or None (auto), got {self.one_kernel!r}"
            )
        if self.checkpoint and self.checkpoint % self.output_stride:
            raise ValueError(
                f"config.checkpoint: {self.checkpoint} steps must be a multiple of "
                f"config.output_stride {self.output_stride}"
            )


class State(NamedTuple):
    """Full simulator state: the vehicle, the driver's memory and the motors.

    ``motor`` is the drive's own state: the
    :class:`~evjax.powertrain.dtc.MotorState` of the four PMSMs ((4,)
    fields) for the 'dtc' drive, None (no leaves) for the others; a rollout
    fills a None with the drive's ``init``
    (:class:`~evjax.powertrain.drives.Drive`).
    """

    vehicle: VehicleState
    driver: DriverState
    motor: MotorState | None = None


class StepInput(NamedTuple):
    """One time sample of a manoeuvre's signals (see :class:`~evjax.maneuvers.signals.Maneuver`).

    The last three fields are functions of the others that the rollouts
    compute for the whole manoeuvre before the scan (:func:`_with_trig`);
    None (the default) makes :func:`step` compute them itself.

    Attributes:
      cos_steer, sin_steer: cos and sin of ``steer``. Used only where the
        step's path following is off before tracing (``path.active`` the
        Python bool False), since the pure-pursuit driver changes the steer.
      sin_slope: sin of ``slope``.

    Why: inside the scan body XLA fuses the cheap polynomial of
    :func:`evjax._math.sincos` into every loop that reads its result, and
    the steer angle's cosine and sine are read by every stage of the step.
    Evaluated once over the signals instead, random batches ran 1.26 to
    1.31 times as fast in float32 sharded over the 2 cores of the benchmark
    machine (N = 1000 x 10 s and 10000 x 4 s), 1.37 times on one device and
    1.20 times in float64, with the same results
    (benchmarks/bench_compare.py, the README has the table).
    """

    time: jax.Array
    steer: jax.Array
    torque: jax.Array
    brake: jax.Array | None
    mu: jax.Array
    slope: jax.Array
    v_ref: jax.Array
    speed_control: jax.Array
    path_follow: jax.Array
    cos_steer: jax.Array | None = None
    sin_steer: jax.Array | None = None
    sin_slope: jax.Array | None = None


def _with_trig(u: StepInput, follows_path: bool | None, brakes: bool = True) -> StepInput:
    """``u`` (any leading axes) with ``sin_slope`` filled, and ``cos_steer``
    and ``sin_steer`` where ``follows_path`` is False (the only case in
    which :func:`step` reads them); without ``brakes`` (:func:`_uses_brakes`),
    ``brake`` None."""
    u = u._replace(sin_slope=sincos(u.slope)[0])
    if not brakes:
        u = u._replace(brake=None)
    if follows_path is not False:
        return u
    sin_steer, cos_steer = sincos(u.steer)
    return u._replace(cos_steer=cos_steer, sin_steer=sin_steer)


class Path(NamedTuple):
    """The reference path of a manoeuvre: points spaced ``ds`` [m] apart.

    Attributes:
      x, y: (P,) earth-frame coordinates of the points [m] ((B, P) batched).
      ds: spacing [m] (scalar, or (B,)).
      active: whether any sample of the rollout (any manoeuvre of a batch)
        follows the path: a Python bool when the entry point could read the
        manoeuvre's ``path_follow`` before tracing (:func:`_follows_path`),
        else a traced () bool. When false the pure-pursuit driver is not
        evaluated at all, which changes nothing since its steering is
        weighted by ``path_follow = 0`` throughout. A Python bool selects
        the branch while tracing: a rollout without path following then
        compiles without the driver (its gathers cost a tenth of a step's
        time, and a ``lax.cond`` that skips them at run time still costs
        0.5 to 10 % of the throughput of random batches, sharded, N = 1000
        to 10000, float32, in back-to-back runs); a traced one selects it at
        run time (``lax.cond``).
    """

    x: jax.Array
    y: jax.Array
    ds: jax.Array
    active: jax.Array | bool = True

    @classmethod
    def of(cls, maneuver: Maneuver, dtype, active: bool | None = None) -> Path:
        """The path of a manoeuvre (points (..., P, 2)) as a :class:`Path`;
        ``active`` None computes it from ``maneuver.path_follow`` (traced)."""
        pts = jnp.asarray(maneuver.path, dtype)
        if active is None:
            active = jnp.any(jnp.asarray(maneuver.path_follow) > 0)
        return cls(x=pts[..., 0], y=pts[..., 1], ds=jnp.asarray(maneuver.path_ds, dtype), active=active)


def _follows_path(maneuver: Maneuver) -> bool | None:
    """Whether any sample of ``maneuver`` (any member of a batch) follows its
    path, read before tracing; None where ``path_follow`` is traced (the
    rollout then decides at run time). The static argument ``follows_path``
    of the jitted rollouts. A concrete manoeuvre closed over by the caller's
    ``jax.jit`` is read too (:func:`_read_any`)."""
    return _read_any(maneuver.path_follow, lambda a: a > 0)


def _read_any(signal, test) -> bool | None:
    """``any(test(signal))`` read before tracing, or None where ``signal``
    is traced. A concrete ``jax.Array`` closed over by the caller's
    ``jax.jit`` is read eagerly (``jax.ensure_compile_time_eval``), as a
    traced ``jnp.any`` could not be converted to a bool."""
    if isinstance(signal, jax.core.Tracer):
        return None
    if isinstance(signal, jax.Array):
        with jax.ensure_compile_time_eval():
            return bool(jnp.any(test(signal)))
    return bool(np.any(test(np.asarray(signal))))


def _uses_brakes(maneuver) -> bool:
    """Whether the friction brakes act anywhere in ``maneuver`` (any member
    of a batch), read before tracing: False only where the brake torques
    are concrete and all 0 (a :class:`~evjax.maneuvers.RandomBatch` has
    none), True where they are traced. The static argument ``brakes`` of
    the jitted rollouts: without brakes the rollout compiles without the
    brake model (:func:`evjax.wheel.axle_torque` with no brake torque),
    whose values it leaves unchanged, since a zero torque times
    tanh(omega / 0.1) is 0, and whose derivatives too, but for those with
    respect to the brake torques, which a traced brake signal keeps.
    Why: the brake model's tanh calls and its implicit brake torque
    (:func:`evjax.wheel.held_brake_torque`) would compute zeros every step
    of every random batch (``benchmarks.bench_machine --with-brakes`` times
    the rollout with them). A
    concrete manoeuvre closed over by the caller's ``jax.jit`` is read too
    (:func:`_read_any`)."""
    if isinstance(maneuver, RandomBatch):
        return False
    return _read_any(maneuver.brake, lambda a: a != 0) is not False


def initial_state(params: Params, maneuver: Maneuver) -> State:
    """The state a manoeuvre starts from.

    The car is at the origin heading along X at ``maneuver.v0``, wheels
    rolling freely (omega = v0 / R), no drive torque, static loads, driver
    memory empty. Dtype follows the parameters. A batched ``maneuver.v0``
    of shape (B,) gives per-vehicle fields (B,) and per-wheel fields (4, B).
    """
    dtype = jnp.result_type(params.vehicle.m)
    v0 = jnp.asarray(maneuver.v0, dtype)
    z = jnp.zeros(v0.shape, dtype)
    wheels = (4,) + v0.shape
    vehicle = VehicleState(
        x=z,
        y=z,
        psi=z,
        vx=v0,
        vy=z,
        yaw_rate=z,
        omega=jnp.broadcast_to(v0 / params.vehicle.radius, wheels),
        torque=jnp.zeros(wheels, dtype),
        ax_lt=z,
        ay_lt=z,
    )
    return State(vehicle=vehicle, driver=DriverState(speed_int=z, path_s=z))


def step(
    params: Params,
    config: SimConfig,
    dt: float,
    path: Path,
    state: State,
    u: StepInput,
    *,
    motor_samples: bool = False,
    slip_tangent: bool = False,
):
    """Advance the simulator by one step of ``dt`` seconds.

    The drive (:data:`evjax.powertrain.drives.DRIVES`) steps first, at the
    wheel speeds of t_k. With drive 'dtc' the four motors run
    ``dt / config.dtc_ts`` DTC samples, and the vehicle
    integrator then applies their step-mean torque, held over the step like
    a zero-order hold (its step-to-step variation carries the torque ripple
    into the wheel speeds). With drive 'lag' the request is clamped to the
    torque-speed envelope at the wheel speeds of t_k and held over the step,
    as the 'dtc' drive's reference is: the drive's controller samples the
    wheel speed once a vehicle step (docs/numerics.md, departures). The 'lag'
    torque then follows its exact first-order response to that held
    reference over the step (``relax`` of :mod:`evjax.integrators`; RK4 on
    the lag diverged above dt = 2.79 tau_m, 5.6 ms). The 'ideal'
    drive's torque is the request clamped at every stage's wheel speeds.

    The integrator runs in the step frame (:func:`evjax.vehicle.step_frame`)
    and the step's displacement is turned into the earth frame once.

    Args:
      params: model parameters.
      config: static configuration.
      dt: time step [s] (static).
      path: the manoeuvre's reference path.
      state: state at t_k.
      u: the manoeuvre's signals at t_k.
      motor_samples: drive 'dtc' only (static): also return every motor
        sample of the step (``motor_samples`` of the sample).
      slip_tangent: (static) put tan(alpha) in the sample's ``slip_angle``
        field instead of alpha, for the summary statistics, which take the
        arctangent of the peak only (it is monotonic), and of the kept
        samples only.

    Returns:
      (state at t_k + dt, trajectory sample at t_k as a :class:`Trajectory`
      of scalars and (4,) arrays). With drive 'dtc' its ``motor`` holds
      the step's :class:`~evjax.powertrain.dtc.MotorTrajectory` row, and
      with ``motor_samples`` its ``motor_samples`` the step's
      :class:`~evjax.powertrain.dtc.MotorSamples` (leading axis dt / Ts).
    """
    v, drv = params.vehicle, params.driver
    xs = state.vehicle
    # Driver, sampled once per step.
    total, speed_int = speed_control_torque(v, drv, state.driver.speed_int, u.v_ref, xs.vx, dt)
    speed_int = jnp.where(u.speed_control > 0, speed_int, state.driver.speed_int)

    def follow(_):
        return pure_pursuit(v, drv, state.driver.path_s, path.x, path.y, path.ds, xs.x, xs.y, xs.psi)

    def idle(_):
        return jnp.zeros_like(xs.x), state.driver.path_s

    if isinstance(path.active, bool):
        pp_steer, path_s = (follow if path.active else idle)(None)
    else:
        pp_steer, path_s = jax.lax.cond(path.active, follow, idle, None)
    steer = u.steer + u.path_follow * pp_steer
    torque_request = u.torque + u.speed_control * total / 4.0
    drive = DRIVES[config.drive]
    driven = drive.step(params, config, dt, state.motor, xs.omega, torque_request, u.time, motor_samples)
    if driven.torque is not None:  # held over the step
        xs = xs._replace(torque=driven.torque)
    if path.active is False and u.cos_steer is not None:
        cos_steer, sin_steer = u.cos_steer, u.sin_steer  # steer = u.steer
    else:
        sin_steer, cos_steer = sincos(steer)
    heading = materialize(sincos(xs.psi)[::-1])
    inputs = WheelInputs(
        cos_steer=cos_steer,
        sin_steer=sin_steer,
        torque_request=torque_request,
        brake=u.brake,
        mu=u.mu,
        sin_slope=sincos(u.slope)[0] if u.sin_slope is None else u.sin_slope,
        heading=heading,
        torque_ref=driven.torque_ref,
    )
    tire_wheels = jax.tree_util.tree_map(lambda a: wheelwise(a, xs.vx), per_wheel(params.tire))
    held = inputs.brake is not None and config.stiff_wheels  # the brake torque found implicitly
    derivative = functools.partial(vehicle_derivative, params, tire_wheels, drive)
    f = functools.partial(derivative, u=inputs)
    hold = hold_brakes(params, lambda w: functools.partial(derivative, u=w), inputs, dt) if held else None
    advance = integrator_step(config.integrator)
    conserve = functools.partial(conserve_wheel_momentum, params, inputs, h=dt)
    relax = drive.relax(params, dt, inputs.torque_ref)  # the 'lag' torque's exact response
    with jax.named_scope("integrator"):  # the stages' combination (the derivative has its own scopes)
        moved, forces = advance(
            f, step_frame(xs), dt, stiff_wheels=config.stiff_wheels, conserve=conserve, relax=relax, hold=hold
        )
        new_xs = from_step_frame(xs, moved, heading)
    out = Trajectory(
        time=u.time,
        X=xs.x,
        Y=xs.y,
        psi=xs.psi,
        vx=xs.vx,
        vy=xs.vy,
        yaw_rate=xs.yaw_rate,
        ax=forces.ax,
        ay=forces.ay,
        wheel_speed=xs.omega,
        slip_ratio=forces.slip,
        slip_angle=forces.tan_alpha if slip_tangent else arctan(forces.tan_alpha),
        Fx=forces.fx,
        Fy=forces.fy,
        Fz=forces.fz,
        torque=forces.torque,
        mu=u.mu,
        steer=steer,
        motor=driven.motor,
        motor_samples=driven.samples,
    )
    driver = DriverState(speed_int=speed_int, path_s=path_s)
    return State(vehicle=new_xs, driver=driver, motor=driven.state), out


def _inputs(maneuver: Maneuver, dtype) -> StepInput:
    t = jnp.arange(maneuver.num_steps, dtype=dtype) * jnp.asarray(maneuver.dt, dtype)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return StepInput(
        time=t,
        steer=cast(maneuver.steer),
        torque=cast(maneuver.torque),
        brake=cast(maneuver.brake),
        mu=cast(maneuver.mu),
        slope=cast(maneuver.slope),
        v_ref=cast(maneuver.v_ref),
        speed_control=cast(maneuver.speed_control),
        path_follow=cast(maneuver.path_follow),
    )


def _with_drive(params: Params, config: SimConfig, state0: State) -> State:
    """``state0`` with the drive's own state (its ``init``: the 'dtc' motors at
    rest electrically where ``state0`` has none)."""
    return state0._replace(motor=DRIVES[config.drive].init(params, state0.vehicle.omega, state0.motor))


def _outputs(final, traj: Trajectory, motor_outputs: bool):
    """(final, traj), the motor outputs kept only with ``motor_outputs``."""
    return final, (traj if motor_outputs else traj._replace(motor=None))


def _rollout(
    params: Params,
    maneuver: Maneuver,
    state0: State,
    config: SimConfig,
    motor_outputs: bool = False,
    follows_path: bool | None = None,
    brakes: bool = True,
):
    params = opaque(params)  # closed-over parameters must not become constants
    dtype = jnp.result_type(params.vehicle.m)
    body = functools.partial(step, params, config, maneuver.dt, Path.of(maneuver, dtype, follows_path))
    xs = _with_trig(_inputs(maneuver, dtype), follows_path, brakes)
    state0 = _with_drive(params, config, state0)
    kernel = _kernel(config, maneuver.num_steps)
    final, out = _scan(body, state0, xs, config.output_stride, config.checkpoint, kernel)
    return _outputs(final, out, motor_outputs)


def _scan(body, state0, xs, n, checkpoint=0, kernel=False):
    """``lax.scan`` of ``body`` over ``xs``, keeping every n-th output;
    with ``kernel``, compiled as one XLA:CPU kernel (:func:`evjax._jit.one_kernel`).

    The call holds the whole scan, not each step, so that the while loop's
    own per-iteration dispatch goes too; under ``jax.grad`` the backward
    (transposed) call is one kernel as well. Measured speed-ups and compile
    times: docs/benchmarks.md ("The rollout's loop as one kernel"; ``python
    -m benchmarks.bench_compare --grad --jvp``).
    """
    if kernel:
        return one_kernel(functools.partial(_scan_loop, body, n=n, checkpoint=checkpoint))(state0, xs)
    return _scan_loop(body, state0, xs, n, checkpoint)


def _scan_loop(body, state0, xs, n, checkpoint=0):
    """:func:`_scan` as a plain ``lax.scan``.

    ``checkpoint`` (steps, a multiple of ``n`` dividing the length; 0: off)
    rematerialises the rollout for reverse-mode gradients: the scan runs
    over segments of ``checkpoint`` steps, each under ``jax.checkpoint``, so
    the backward pass stores one state per segment and recomputes a
    segment's steps while it differentiates them; with ``checkpoint = 1``
    each step is checkpointed on its own. Values are unchanged.
    """
    if n == 1:
        one = body
    else:

        def one(state, u):
            first = jax.tree_util.tree_map(lambda a: a[0], u)
            rest = jax.tree_util.tree_map(lambda a: a[1:], u)
            state, out = body(state, first)
            state, _ = jax.lax.scan(lambda s, x: (body(s, x)[0], None), state, rest)
            return state, out

        xs = jax.tree_util.tree_map(lambda a: a.reshape((a.shape[0] // n, n) + a.shape[1:]), xs)
    if checkpoint == 0:
        return jax.lax.scan(one, state0, xs)
    per_segment = checkpoint // n  # outputs per segment
    if per_segment == 1:
        return jax.lax.scan(jax.checkpoint(one, prevent_cse=False), state0, xs)
    length = jax.tree_util.tree_leaves(xs)[0].shape[0]
    segments = jax.tree_util.tree_map(
        lambda a: a.reshape((length // per_segment, per_segment) + a.shape[1:]), xs
    )

    @functools.partial(jax.checkpoint, prevent_cse=False)
    def segment(state, u):
        return jax.lax.scan(one, state, u)

    final, out = jax.lax.scan(segment, state0, segments)
    return final, jax.tree_util.tree_map(lambda a: a.reshape((length,) + a.shape[2:]), out)


_rollout_jit = jit(_rollout, static_argnames=("config", "motor_outputs", "follows_path", "brakes"))


def _check(params, maneuver, config, batched):
    validate_params(params)
    if isinstance(maneuver, RandomBatch) and not batched:
        raise TypeError("maneuver: a RandomBatch is a batch: simulate it with simulate_batch, or simulate "
                        "one member of its materialize()")
    if not isinstance(maneuver, RandomBatch):  # a RandomBatch's signals are bounded by construction
        validate_maneuver(maneuver, batched=batched)
    if not isinstance(config, SimConfig):
        raise TypeError(f"config: expected evjax.SimConfig, got {type(config).__name__}")
    if maneuver.num_steps % config.output_stride:
        raise ValueError(
            f"config.output_stride: {config.output_stride} does not divide the "
            f"manoeuvre's {maneuver.num_steps} steps"
        )
    if config.checkpoint and maneuver.num_steps % config.checkpoint:
        raise ValueError(
            f"config.checkpoint: {config.checkpoint} steps do not divide the "
            f"manoeuvre's {maneuver.num_steps} steps"
        )
    DRIVES[config.drive].check(params, config, maneuver.dt)


def _check_motor_outputs(config, motor_outputs):
    if motor_outputs and not DRIVES[config.drive].motor_rate:
        raise ValueError(f"motor_outputs: needs config.drive 'dtc', got {config.drive!r}")


def rollout(
    params: Params,
    maneuver: Maneuver,
    config: SimConfig = SimConfig(),
    *,
    state0: State | None = None,
    motor_outputs: bool = False,
):
    """Simulate one manoeuvre; return the final state and the trajectory.

    Args:
      params: model parameters (:func:`evjax.default_params`).
      maneuver: the input signals (:mod:`evjax.maneuvers`), time step
        ``maneuver.dt``.
      config: static configuration.
      state0: initial state; default :func:`initial_state` (with drive
        'dtc', the motors at rest electrically).
      motor_outputs: drive 'dtc' only: also return the vehicle-rate motor
        outputs in the trajectory's ``motor``, a
        :class:`~evjax.powertrain.dtc.MotorTrajectory` of (T, 4) fields (one
        row per kept step; for the motor rate see :func:`motor_window`).

    Returns:
      (final :class:`State`, :class:`Trajectory`).

    Raises:
      ValueError, TypeError: malformed or unphysical input (checked before
        tracing when the values are concrete).
    """
    _check(params, maneuver, config, batched=False)
    _check_motor_outputs(config, motor_outputs)
    if state0 is None:
        state0 = initial_state(params, maneuver)
    return _rollout_jit(
        params, maneuver, state0, config, motor_outputs, _follows_path(maneuver), _uses_brakes(maneuver)
    )


def simulate(
    params: Params,
    maneuver: Maneuver,
    config: SimConfig = SimConfig(),
    *,
    state0: State | None = None,
    motor_outputs: bool = False,
) -> Trajectory:
    """Simulate one manoeuvre and return its :class:`Trajectory`.

    With drive 'dtc' and ``motor_outputs``, its ``motor`` holds the
    :class:`~evjax.powertrain.dtc.MotorTrajectory`.

    Jitted on the static ``config`` and the manoeuvre's shape and ``dt``:
    new parameter or signal *values* reuse the compiled rollout. It can be
    wrapped in ``jax.vmap`` (over manoeuvres or parameters), ``jax.grad`` and
    ``jax.jit`` by the caller.

    Args and raises: as :func:`rollout`.
    """
    return rollout(params, maneuver, config, state0=state0, motor_outputs=motor_outputs)[1]


def _batch_last(a):
    """Move a leading batch axis to the end: (B, ...) -> (..., B)."""
    return jnp.moveaxis(a, 0, -1)


#: Largest batch run as one block; bigger batches run as consecutive tiles
#: of about this size (``lax.map``). A block's working set (state and inputs
#: of every vehicle through a step's stages) then stays in the CPU's caches:
#: on the 2-core benchmark machine one block of 10000 ran at 3.7 M
#: vehicle-steps/s against 4.7 M at 1000 (benchmarks/bench_simulate.py).
BATCH_TILE = 1024

#: The tile size instead of BATCH_TILE where the rollout loops compile as
#: one kernel (:attr:`SimConfig.one_kernel` on CPU, the default, or
#: :func:`evjax.parallel.one_kernel_active`). A step's
#: intermediates are then not dispatched kernel by kernel, and a smaller
#: tile presumably keeps them in the core's L2 cache (an inference from the
#: timings, not a count of cache misses); with XLA's default loops the
#: per-kernel cost of each step makes small tiles slower. Measured with
#: ``benchmarks/bench_compare.py`` (tile 1024 against 256, one process,
#: one-kernel loops, 2 host devices, float32, medians of 3 to 5): stored
#: signals 2000 x 4 s 14.67 against 16.59 M vehicle-steps/s (1.13), 1000 x
#: 10 s 16.16 against 17.30 (1.07), generated 2560 x 10 s 17.30 against
#: 17.52 (1.01); with default loops, 2000 x 4 s 11.91 against 11.41 (0.96)
#: and tiles of 128 0.83.
ONE_KERNEL_TILE = 256


#: :attr:`SimConfig.one_kernel`'s automatic rule: one kernel where steps x
#: (KERNEL_DISPATCH_MEMBERS + members per device) reaches KERNEL_AUTO_WORK.
#: The one-kernel loop saves a fixed per-step dispatch (one vehicle's
#: 600 s log: 3.55 against 0.33 s forward, about 5 us a step) plus about
#: 0.06 us per member and step (2000 x 4 s on two devices: 9.2 against
#: 13 M vehicle-steps/s), so a member-step is worth 1/80 of a step's
#: dispatch; the compile costs 1 to 3 s more. From 1.5e6 (100 members of
#: 10 s, or one vehicle's 20 s log) a call saves 0.05 s or more, paid back
#: within tens of calls (a fit, a benchmark, the runner's chunks); the
#: tests' small rollouts stay below it and compile as before.
KERNEL_DISPATCH_MEMBERS = 80
KERNEL_AUTO_WORK = 1.5e6


def _kernel(config: SimConfig, steps: int, members: int = 1) -> bool:
    """Whether the rollout's loop is one kernel (:attr:`SimConfig.one_kernel`;
    it acts on CPU only: the marker's lowering is the CPU platform's)."""
    if config.one_kernel is not None:
        return config.one_kernel
    return steps * (KERNEL_DISPATCH_MEMBERS + members) >= KERNEL_AUTO_WORK


def _tile_limit(kernel: bool = False) -> int:
    """The largest tile: :data:`ONE_KERNEL_TILE` where the loops are one
    kernel (``kernel``, :func:`_kernel`'s decision, on a CPU default
    backend, or :func:`evjax.parallel.one_kernel_active`), else :data:`BATCH_TILE`."""
    marked = kernel and jax.default_backend() == "cpu"
    return ONE_KERNEL_TILE if marked or one_kernel_active() else BATCH_TILE


def _width(m: int) -> int:
    """The number of members a tile of about ``m`` runs (:func:`_tiling`).

    The batch is the minor axis of every array of the step, so its width
    sets their alignment. Measured per device on the 2-core AVX-512 machine
    (float32, sharded, 4 s manoeuvres): blocks of 960 to 1040 members that
    are multiples of 16 ran at 8.5 to 9.2 M vehicle-steps/s, but 999 (odd)
    at 6.0, 998 at 8.0 to 8.5, and 1024 at 7.7 (rows a power of two apart
    share cache sets). So from 64 members up the width is a multiple of 16,
    and not one of 512.
    """
    if m < 64:
        return m
    w = -(-m // 16) * 16
    return w + 16 if w % 512 == 0 else w


def _tiling(b: int, limit: int | None = None, kernel: bool = False) -> tuple[int, int]:
    """(number of tiles, tile size) for a batch of ``b``.

    One block of ``b`` up to ``limit`` members (default :func:`_tile_limit`:
    :data:`BATCH_TILE`, or :data:`ONE_KERNEL_TILE`), unless ``b`` is
    odd (from 64 up) or 1024; else the fewest tiles (at least
    two) of about ``limit``, each of the width :func:`_width` gives, n
    tiles x size >= b, the last tile overlapping its neighbour. Measured
    (float32, 4 s manoeuvres): 999 members per device ran at 6.0 M
    vehicle-steps/s as one block, 1962 sharded as tiles of 496 at 8.8 M;
    1024 per device 7.7 M as one block, as tiles of 528 8.6 to 8.7 M. On
    one device even sizes that are not multiples of 16 lose less than
    splitting costs: 1000 as one block 4.6 M, as two tiles of 528 4.0 M.
    """
    limit = _tile_limit(kernel) if limit is None else limit
    if b <= limit and (b < 64 or (b % 2 == 0 and b % 1024 != 0)):
        return 1, b
    n = max(2, -(-b // limit))
    return n, _width(-(-b // n))


#: A batched rollout's scan wants the signals time-major and batch-minor,
#: (T, ..., B), whereas a batch of manoeuvres comes batch-major, (B, T, ...).
#: Where that copy of the signals would exceed CHUNK_BYTES, it is made one
#: chunk of at least CHUNK_STEPS steps at a time inside the scan
#: (:func:`_chunk_steps`). Transposing the whole manoeuvre at once allocates
#: and page-faults a fresh 720 MB on every call at 1000 ten-second
#: manoeuvres; chunks of 100 to 1000 steps make that call 1.15 to 1.2 times
#: as fast, chunks of 20 are slower again (per-chunk overhead), and a
#: per-step gather from the batch-major signals is slower than the whole
#: transposition. Below the threshold the whole copy is cheap, and for one
#: long log chunks make the gradient slower (7.4 against 6.5 times the
#: forward pass at 60 s).
CHUNK_STEPS = 200
CHUNK_BYTES = 64 * 2**20


def _chunk_steps(steps: int, stride: int, checkpoint: int, step_bytes: int | None) -> int:
    """Chunk length for :func:`_batch_block`: ``steps`` (one chunk) if the
    signals of the whole rollout, ``step_bytes`` a step, fit in
    :data:`CHUNK_BYTES`; else (and always where ``step_bytes`` is None)
    the smallest multiple of the output stride and of the checkpoint
    segment that divides ``steps`` and is at least :data:`CHUNK_STEPS`, or
    ``steps`` if there is none."""
    if step_bytes is not None and steps * step_bytes <= CHUNK_BYTES:
        return steps
    unit = checkpoint or stride  # checkpoint is a multiple of the stride
    for m in range(1, steps // unit + 1):
        chunk = m * unit
        if chunk >= CHUNK_STEPS and steps % chunk == 0:
            return chunk
    return steps


def _batch(
    params, maneuvers, config, params_axis, motor_outputs=False, follows_path=None, summary="", brakes=True
):
    params = opaque(params)  # closed-over parameters must not become constants (evjax._math.opaque)
    b = maneuvers.v0.shape[0]
    kernel = _kernel(config, maneuvers.num_steps, b)  # one decision for the tiling and all tiles
    n_tiles, tile = _tiling(b, kernel=kernel)
    if n_tiles == 1:
        return _batch_block(
            params, maneuvers, config, params_axis, motor_outputs, follows_path, summary=summary,
            kernel=kernel, brakes=brakes,
        )
    # Tile k covers members k tile .. k tile + tile - 1; where the tiles do
    # not divide the batch, the last one starts earlier (at b - tile) and
    # overlaps its neighbour. Each tile reads its members in place: no
    # padded or re-folded copy of the batch's signals.
    overlap = n_tiles * tile - b

    def run_tile(k):
        rows = (jnp.minimum(k * tile, b - tile), tile)
        return _batch_block(
            params, maneuvers, config, params_axis, motor_outputs, follows_path, rows=rows, summary=summary,
            kernel=kernel, brakes=brakes,
        )

    out = jax.lax.map(run_tile, jnp.arange(n_tiles))
    if not overlap:
        return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)
    return jax.tree_util.tree_map(
        lambda a: jnp.concatenate([a[:-1].reshape((-1,) + a.shape[2:]), a[-1, overlap:]]), out
    )


def _with_random_constants(body, n: int, dtype):
    """``body`` given the signals a :class:`~evjax.maneuvers.RandomBatch`
    holds constant (no slope, no path following, the speed controller on)
    as constants rather than as scanned inputs; it has no brake at all
    (``brake`` stays None: the rollout leaves the brake model out)."""

    def with_constants(state, u):
        zero = jnp.zeros((n,), dtype)
        u = u._replace(slope=zero, sin_slope=zero,
                       speed_control=jnp.ones((n,), dtype), path_follow=zero)
        return body(state, u)

    return with_constants


def _folding(body, state0, keep: bool):
    """``body`` made to carry the running summary statistics
    (:func:`evjax.summary.fold_step`) of every step's sample, and its
    initial carry; the samples are returned too only with ``keep``."""

    def folded(carry, u):
        state, acc = carry
        state, out = body(state, u)
        return (state, fold_step(acc, out)), (out if keep else None)

    return folded, (state0, fold_init(state0.vehicle.vx))


def _batch_block(
    params, maneuvers, config, params_axis, motor_outputs=False, follows_path=None, rows=None, summary="",
    kernel=False, brakes=True,
):
    """The batched rollout of ``maneuvers`` (leading axis B), or with ``rows
    = (r0, n)`` of its members r0 .. r0 + n - 1 (r0 traced, n static);
    ``follows_path`` as :attr:`Path.active` (None: traced); ``summary``
    as :func:`_folding` ("": none; "also": the statistics in the
    trajectory's ``summary``; "only": the statistics alone); returns
    (final state, :class:`Trajectory`);
    ``kernel``: the scan as one kernel (:func:`_kernel`, decided by :func:`_batch`);
    ``brakes``: False leaves the brake model out (:func:`_uses_brakes`)."""
    # Not a vmap: the model functions broadcast over trailing batch axes, so
    # the batch is run with per-vehicle arrays (B,) and per-wheel arrays
    # (4, B). Keeping the batch as the minor axis lets XLA vectorise over it
    # (about twice the speed of vmap's (B, 4) layout on CPU).
    dtype = jnp.result_type(params.vehicle.m)
    r0, n = (0, maneuvers.v0.shape[0]) if rows is None else rows
    generated = isinstance(maneuvers, RandomBatch)
    take = functools.partial(jax.lax.dynamic_slice_in_dim, start_index=r0, slice_size=n, axis=0)
    if generated:
        numbers = maneuvers.numbers if rows is None else jax.tree_util.tree_map(take, maneuvers.numbers)
        numbers = jax.tree_util.tree_map(_batch_last, numbers)
        starts = dataclasses.replace(maneuvers, numbers=numbers)  # v0 (n,)
        flat = jnp.zeros((n, 2), dtype)  # no path is followed: never read
        path = Path(x=flat, y=flat, ds=jnp.ones((n,), dtype), active=False)
        # Always in chunks: the sine tables and signals are then a chunk
        # long. In one chunk of 10000 steps, computing the tables (a C
        # library call per element) made the rollout of 100 ten-second
        # manoeuvres 0.72 times as fast as the stored batch's (bench_simulate.py).
        step_bytes = None
    else:
        signals = _inputs(maneuvers, dtype)  # time (T,), the others (B, T, ...)
        if rows is not None:
            fields = {f: take(getattr(maneuvers, f)) for f in ("path", "path_ds", "v0")}
            maneuvers = dataclasses.replace(maneuvers, **fields)
        starts = maneuvers
        path = Path.of(maneuvers, dtype, follows_path)
        member_signals = jax.tree_util.tree_leaves(signals._replace(time=None))
        step_bytes = n * sum(a[0].size * a.dtype.itemsize for a in member_signals) // maneuvers.num_steps
    if rows is not None and params_axis is not None:
        params = jax.tree_util.tree_map(take, params)
    if params_axis is not None:
        params = jax.tree_util.tree_map(_batch_last, params)
    state0 = _with_drive(params, config, initial_state(params, starts))
    # With the statistics folded, the samples carry tan(alpha): the
    # statistics take the arctangent of its peak, and a kept trajectory of
    # its samples (four arctangents every step cost 10 % of it).
    body = functools.partial(step, params, config, maneuvers.dt, path, slip_tangent=bool(summary))
    if generated:
        body = _with_random_constants(body, n, dtype)
    stride = config.output_stride
    if summary:
        body, state0 = _folding(body, state0, keep=summary == "also")
        stride = stride if summary == "also" else 1
    steps = maneuvers.num_steps
    chunk = _chunk_steps(steps, config.output_stride, config.checkpoint, step_bytes)
    if generated:
        tables = maneuvers.sine_tables(numbers, chunk, dtype)  # the same for every chunk

    def run_chunk(state, k0):
        if generated:  # this chunk's signals, built from the members' random numbers
            sig = maneuvers.chunk_signals(numbers, k0, chunk, tables, dtype)
            sin_steer, cos_steer = sincos(sig["steer"])
            xs = StepInput(
                time=jnp.broadcast_to(sig["time"][:, None], (chunk, n)), steer=sig["steer"],
                torque=sig["torque"], brake=None, mu=sig["mu"], slope=None, v_ref=sig["v_ref"],
                speed_control=None, path_follow=None, cos_steer=cos_steer, sin_steer=sin_steer,
            )
            return _scan(body, state, xs, stride, config.checkpoint, kernel)

        # This chunk's signals of the block's members, (n, C, ...) ->
        # (C, ..., n): time leading for the scan, batch minor.
        def cut(a):
            start = (r0, k0) + (0,) * (a.ndim - 2)
            return _batch_last(jax.lax.dynamic_slice(a, start, (n, chunk) + a.shape[2:]))

        xs = jax.tree_util.tree_map(cut, signals._replace(time=None))
        time = jax.lax.dynamic_slice_in_dim(signals.time, k0, chunk)
        xs = _with_trig(xs._replace(time=jnp.broadcast_to(time[:, None], (chunk, n))), follows_path, brakes)
        return _scan(body, state, xs, stride, config.checkpoint, kernel)

    if chunk == steps:
        final, traj = run_chunk(state0, 0)
    else:
        final, traj = jax.lax.scan(run_chunk, state0, jnp.arange(0, steps, chunk))
        traj = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), traj)
    # Outputs (T, ..., B) -> (B, T, ...); final state (..., B) -> (B, ...).
    if summary:
        final, acc = final
        acc = acc._replace(slip_angle=arctan(acc.slip_angle))  # the peak of tan(alpha)
        stats = fold_finish(acc, final.vehicle.vx, final.vehicle.vy)
        if summary == "also":
            traj = traj._replace(slip_angle=arctan(traj.slip_angle), summary=stats)
        else:
            traj = Trajectory(summary=stats)
    result = _outputs(final, traj, motor_outputs)
    return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), result)


_batch_jit = jit(
    _batch, static_argnames=("config", "params_axis", "motor_outputs", "follows_path", "summary", "brakes")
)


def _batch_mesh(maneuvers):
    """``(mesh, axis)`` when the batch is split along its leading axis over
    several devices by a ``NamedSharding`` (:func:`evjax.parallel.shard_batch`),
    else None."""
    leaves = jax.tree_util.tree_leaves(maneuvers)
    sharding = getattr(leaves[0], "sharding", None) if leaves else None
    if not isinstance(sharding, jax.sharding.NamedSharding) or sharding.mesh.size == 1:
        return None
    spec = sharding.spec
    if not spec or spec[0] is None or not isinstance(spec[0], str):
        return None
    return sharding.mesh, spec[0]


@functools.lru_cache(maxsize=32)
def _batch_sharded_jit(
    mesh, axis, config, params_axis, motor_outputs, follows_path=None, summary="", brakes=True
):
    """The batched rollout run by each device on its own share (``shard_map``):
    every device tiles its share (:func:`_tile_limit`) and scans it with no
    communication; XLA's automatic partitioning of the tiled rollout would
    gather the batch instead (measured: out of memory at 10000 x 10 s)."""
    batch = jax.sharding.PartitionSpec(axis)
    in_specs = (jax.sharding.PartitionSpec() if params_axis is None else batch, batch)
    fn = jax.shard_map(
        functools.partial(
            _batch, config=config, params_axis=params_axis, motor_outputs=motor_outputs,
            follows_path=follows_path, summary=summary, brakes=brakes,
        ),
        mesh=mesh,
        in_specs=in_specs,
        out_specs=batch,
        check_vma=False,
    )
    return jit(fn)


def simulate_batch(
    params: Params,
    maneuvers: Maneuver,
    config: SimConfig = SimConfig(),
    *,
    batched_params: bool = False,
    motor_outputs: bool = False,
    summary: bool = False,
    trajectory: bool = True,
):
    """Simulate a batch of manoeuvres (leading axis B) in one vmapped rollout.

    Args:
      params: parameters, shared by the batch, or with a leading axis B on
        every leaf when ``batched_params`` is true (one parameter set per
        manoeuvre).
      maneuvers: a :class:`~evjax.maneuvers.signals.Maneuver` with a leading batch
        axis (e.g. from :func:`evjax.maneuvers.stack` or a vmapped
        :func:`evjax.maneuvers.random_maneuver`), or a
        :class:`~evjax.maneuvers.RandomBatch`
        (:func:`evjax.maneuvers.random_source`), whose signals the
        rollout builds chunk by chunk from the members' random numbers.
      config: static configuration.
      batched_params: see ``params``.
      motor_outputs: drive 'dtc' only: also return the
        :class:`~evjax.powertrain.dtc.MotorTrajectory` (leading axes (B, T))
        in the trajectory's ``motor``.
      summary: also return per-run summary statistics computed on the fly
        (:mod:`evjax.summary`: peaks over every step, whatever the output
        stride; final speed of the final state), as a dict of (B,) arrays.
      trajectory: with ``summary``, False returns the statistics alone: no
        trajectory is stored, so a batch needs memory for its inputs only.

    Returns:
      A :class:`Trajectory` with leading axes (B, T); with ``summary`` the
      statistics in its ``summary``, and with ``trajectory`` False its
      signals None.
    """
    if not trajectory and not summary:
        raise ValueError("trajectory: False needs summary=True (there would be nothing to return)")
    if motor_outputs and not trajectory:
        raise ValueError("motor_outputs: needs trajectory=True")
    if batched_params:
        first = jax.tree_util.tree_map(lambda a: a[0], params)
        validate_params(first)
        validate_params(jax.tree_util.tree_map(lambda a: a[-1], params))
        _check(first, maneuvers, config, batched=True)
    else:
        _check(params, maneuvers, config, batched=True)
    _check_motor_outputs(config, motor_outputs)
    params_axis = 0 if batched_params else None
    sharded = _batch_mesh(maneuvers)
    follows = False if isinstance(maneuvers, RandomBatch) else _follows_path(maneuvers)
    brakes = _uses_brakes(maneuvers)
    mode = "" if not summary else ("also" if trajectory else "only")
    if sharded is None:
        result = _batch_jit(params, maneuvers, config, params_axis, motor_outputs, follows, mode, brakes)
    else:
        run = _batch_sharded_jit(*sharded, config, params_axis, motor_outputs, follows, mode, brakes)
        result = run(params, maneuvers)
    return result[1]


def _window(params, maneuver, state0, config, k0, k1, follows_path=None, brakes=True):
    params = opaque(params)
    dtype = jnp.result_type(params.vehicle.m)
    path = Path.of(maneuver, dtype, follows_path)
    xs = _with_trig(_inputs(maneuver, dtype), follows_path, brakes)
    state = _with_drive(params, config, state0)
    if k0 > 0:
        body = functools.partial(step, params, config, maneuver.dt, path)
        head = jax.tree_util.tree_map(lambda a: a[:k0], xs)
        state = jax.lax.scan(lambda s, u: (body(s, u)[0], None), state, head)[0]
    fine = functools.partial(step, params, config, maneuver.dt, path, motor_samples=True)
    window = jax.tree_util.tree_map(lambda a: a[k0:k1], xs)
    final, traj = jax.lax.scan(fine, state, window)
    # (steps, samples per step, 4) -> (steps * samples, 4)
    rows = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), traj.motor_samples)
    return final, traj._replace(motor_samples=rows)


_window_jit = jit(_window, static_argnames=("config", "k0", "k1", "follows_path", "brakes"))


def motor_window(
    params: Params,
    maneuver: Maneuver,
    config: SimConfig = SimConfig(drive="dtc"),
    *,
    t0: float,
    t1: float,
    state0: State | None = None,
):
    """Simulate a manoeuvre with drive 'dtc' and return a window at the motor rate.

    The rollout runs from the start to ``t1`` as :func:`rollout` does; the
    steps k0 = round(t0 / dt) .. k1 - 1, k1 = round(t1 / dt), are returned
    with every motor sample (dt / Ts per step). ``config.output_stride`` is
    not applied to the window.

    Args:
      params: model parameters.
      maneuver: the input signals.
      config: static configuration; ``drive`` must be 'dtc'.
      t0, t1: start and end of the window [s], 0 <= t0 < t1 <= duration.
      state0: initial state; default :func:`initial_state`.

    Returns:
      The :class:`Trajectory` of the window's steps, with their
      :class:`~evjax.powertrain.dtc.MotorTrajectory` in ``motor`` and the
      :class:`~evjax.powertrain.dtc.MotorSamples` in ``motor_samples``
      (leading axis (k1 - k0) dt / Ts, per-wheel fields (N, 4)), all at
      time stamps t >= k0 dt.

    Raises:
      ValueError: drive not 'dtc', or a window outside the manoeuvre.
    """
    if not DRIVES[config.drive].motor_rate:
        raise ValueError(f"config.drive: motor_window needs drive 'dtc', got {config.drive!r}")
    _check(params, maneuver, config, batched=False)
    k0, k1 = int(round(t0 / maneuver.dt)), int(round(t1 / maneuver.dt))
    if not 0 <= k0 < k1 <= maneuver.num_steps:
        raise ValueError(
            f"t0, t1: the window [{t0!r}, {t1!r}) s must lie within the manoeuvre's "
            f"{maneuver.duration:g} s and hold at least one step of {maneuver.dt:g} s"
        )
    if state0 is None:
        state0 = initial_state(params, maneuver)
    config = dataclasses.replace(config, output_stride=1)
    return _window_jit(
        params, maneuver, state0, config, k0, k1, _follows_path(maneuver), _uses_brakes(maneuver)
    )[1]
