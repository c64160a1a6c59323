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
anything else; ``jax.devices()`` then lists every host's devices and
:func:`shard_batch` spreads the batch over all of them.
"""

from __future__ import annotations

import os
import re

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_FLAG = "--xla_force_host_platform_device_count"


def use_all_cores(count: int | None = None) -> int:
    """Ask XLA for one CPU host device per core (an application-level switch).

    Does nothing if the flag is already in ``XLA_FLAGS`` (the user's choice
    wins) or the platform is not the CPU. Must run before JAX's first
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
    """
    devices = jax.devices()
    leaves = jax.tree_util.tree_leaves(tree)
    if len(devices) == 1 or not leaves:
        return tree
    b = np.shape(leaves[0])[0] if np.ndim(leaves[0]) else None
    if b is None or b % len(devices) or any(np.shape(x)[:1] != (b,) for x in leaves):
        return tree
    return jax.device_put(tree, batch_sharding())
