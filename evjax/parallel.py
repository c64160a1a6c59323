"""Using every core and every device: host devices and batch sharding.

evjax scales on JAX's own machinery. A batch of manoeuvres is split over
the visible devices along its leading axis with a ``NamedSharding`` on a
one-axis ``Mesh``; :func:`evjax.simulate_batch` then runs each device's
share in place (XLA partitions the jitted rollout, nothing else changes).

On a CPU, XLA runs a rollout's scan body on about one core, so a machine
with several cores is best used as several *host devices*, one per core
(``--xla_force_host_platform_device_count``). That flag must be set before
JAX creates its CPU backend; the library never sets it on its own, but
applications (the ``evjax`` command line, the benchmarks) call
:func:`use_all_cores` first thing.

Across hosts, call ``jax.distributed.initialize()`` on every host before
anything else (CPU hosts need ``jax_cpu_collectives_implementation`` set
to ``"gloo"`` first); ``jax.devices()`` then lists every host's devices and
:func:`shard_batch` spreads the batch over all of them. Results stay
spread over the processes (tests/test_multihost.py runs two processes).

A second application-level switch, :func:`one_kernel_loops`, has XLA's CPU
backend compile each rollout loop as one kernel instead of dispatching its
body operation by operation: long runs and their gradients get faster,
compilation slower (its docstring has the measurements).
"""

from __future__ import annotations

import os
import re
import warnings

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_FLAG = "--xla_force_host_platform_device_count"


def use_all_cores(count: int | None = None) -> int:
    """Ask XLA for one CPU host device per core (an application-level switch).

    Does nothing if the flag is already in ``XLA_FLAGS`` (the user's choice
    wins). The flag concerns XLA's CPU (host) platform only. Must run before JAX's first
    computation to take effect.

    Args:
      count: number of host devices; default ``os.cpu_count()``.

    Returns:
      The device count requested (or found in ``XLA_FLAGS``).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    found = re.search(_FLAG + r"=(\d+)", flags)
    if found:
        return int(found.group(1))
    n = int(count or os.cpu_count() or 1)
    os.environ["XLA_FLAGS"] = (flags + f" {_FLAG}={n}").strip()
    return n


#: XLA's CPU option that sets which while loops (scans) become one kernel.
LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"

#: Bytes a loop's body may access for :func:`one_kernel_loops` to compile it
#: as one kernel: above any rollout's (the option's default is 1024).
ONE_KERNEL_BYTES = 10**9


def one_kernel_flag(threshold: int = ONE_KERNEL_BYTES) -> str:
    """The ``XLA_FLAGS`` entry :func:`one_kernel_loops` adds (for child processes' environments)."""
    return f"--xla_backend_extra_options={LOOP_OPTION}={threshold}"


def one_kernel_active() -> bool:
    """Whether ``XLA_FLAGS`` raises :data:`LOOP_OPTION` above XLA's default
    (1024 bytes), so that rollout loops compile as one kernel (as
    :func:`one_kernel_loops` sets it, or the user did)."""
    found = re.search(LOOP_OPTION + r"=(\d+)", os.environ.get("XLA_FLAGS", ""))
    return found is not None and int(found.group(1)) > 1024


def _backend_started() -> bool:
    try:  # no public equivalent
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # pragma: no cover - a JAX without it: assume not yet
        return False
    return backends_are_initialized()


def one_kernel_loops(threshold: int = ONE_KERNEL_BYTES) -> bool:
    """Ask XLA's CPU backend to compile each rollout loop as one kernel (an application-level switch).

    XLA's CPU runtime executes a while loop's body (a rollout's scan step)
    as a sequence of separately dispatched kernels, one per fused loop:
    about 90 in a forward step's body, several hundred in a gradient's.
    Only loops whose body accesses fewer than
    ``xla_cpu_small_while_loop_byte_threshold`` bytes (default 1024) are
    compiled into one kernel instead. This raises the threshold through
    ``XLA_FLAGS`` (``--xla_backend_extra_options``), so that every rollout
    loop, forward and backward, runs as one kernel. Loops holding an
    operation that kernel cannot hold (a scatter, a custom call) stay as
    they are; evjax keeps scatters out of the rollout's gradient for that
    reason (:func:`evjax.tire.per_wheel`).

    Measured on the 2-core benchmark machine (AMD EPYC, AVX2), float32,
    ``python -m benchmarks.bench_loops`` (the same programs with and
    without the switch, in alternating processes): see the README's
    table. In short, small batches and gradients gain most (per-operation
    dispatch is a fixed cost per step), large sharded batches less, and
    compilation takes longer, so short, compile-bound jobs (a 60-step fit
    of a short log, the demo) got slower. Forward values came out
    bit-identical and gradients agreed to rounding (tested within float32
    tolerances).

    Must run before JAX's first computation (when XLA reads its flags).
    Does nothing if ``XLA_FLAGS`` already holds ``--xla_backend_extra_options``
    (the user's choice wins). Other platforms should ignore the option
    (XLA passes no ``xla_``-prefixed extra option on to LLVM; read in
    XLA's source, not tried on a GPU).

    Args:
      threshold: the byte threshold to set (default :data:`ONE_KERNEL_BYTES`).

    Returns:
      Whether the switch is in effect: True if set here or already in
      ``XLA_FLAGS`` (above 1024 bytes, as :func:`one_kernel_active` reads
      it); False if ``XLA_FLAGS`` sets other backend options, or
      (with a warning) if JAX's backend has already started.
    """
    if not (isinstance(threshold, int) and threshold >= 0):
        raise ValueError(f"threshold: must be an int >= 0 (bytes), got {threshold!r}")
    flags = os.environ.get("XLA_FLAGS", "")
    if "--xla_backend_extra_options" in flags:
        return one_kernel_active()
    if _backend_started():
        warnings.warn(
            "evjax.parallel.one_kernel_loops: JAX's backend has already started, so XLA_FLAGS "
            "is read already; call it before the first computation",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + one_kernel_flag(threshold)).strip()
    return True


def batch_multiple() -> int:
    """The number of devices a batch is split over (a batch size should be a multiple)."""
    return len(jax.devices())


def batch_sharding() -> NamedSharding | None:
    """The sharding :func:`shard_batch` uses: leading axis split over a one-axis
    mesh of every device; None with one device."""
    devices = jax.devices()
    if len(devices) == 1:
        return None
    return NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))


def shard_batch(tree):
    """Place a batched pytree (leading axis B on every leaf) across all devices.

    Leaves are split along axis 0 over a one-axis mesh of ``jax.devices()``.
    If B is not a multiple of the device count, or there is one device, the
    tree is returned unchanged (it then runs on one device).

    Across processes (after ``jax.distributed.initialize()``) every process
    passes the whole batch and each places the members that its own devices
    hold (``jax.make_array_from_callback``): unlike ``jax.device_put``, it
    does not first compare the values across processes, a comparison that
    fails on a batch holding a NaN (NaN != NaN) with an AssertionError
    before :func:`evjax.validate_maneuver` could name the field. Host
    arrays that differ between processes are therefore not detected here.
    """
    devices = jax.devices()
    leaves = jax.tree_util.tree_leaves(tree)
    if len(devices) == 1 or not leaves:
        return tree
    b = np.shape(leaves[0])[0] if np.ndim(leaves[0]) else None
    if b is None or b % len(devices) or any(np.shape(x)[:1] != (b,) for x in leaves):
        return tree
    return _place(tree, batch_sharding())


def _place(tree, sharding):
    """``tree``'s leaves placed with ``sharding``; across processes each
    process builds its own part from its host copy (:func:`shard_batch`)."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def place(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return jax.device_put(x, sharding)  # already global: resharded by JAX
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree_util.tree_map(place, tree)


def replicate(tree):
    """Place a pytree whole on every device of :func:`batch_sharding`'s mesh.

    For the arguments that a sharded computation shares between its
    devices (parameters, an optimiser's state). A jitted function compiled
    for arguments on one device compiles again when it is given its own
    outputs, which come back replicated over the mesh; placing the first
    arguments so keeps one compiled program for every call (an observer
    tuning step whose state starts on one device compiles twice, 3.9 and
    3.6 s). With one device the tree is returned unchanged. Across
    processes each process places its own copy, as :func:`shard_batch` does.
    """
    sharding = batch_sharding()
    if sharding is None or not jax.tree_util.tree_leaves(tree):
        return tree
    return _place(tree, NamedSharding(sharding.mesh, PartitionSpec()))
