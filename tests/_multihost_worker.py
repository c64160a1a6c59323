"""One process of tests/test_multihost.py: ``python _multihost_worker.py PROCESS_ID PORT OUT``.

Two of these, each with two CPU host devices, form one JAX cluster through
``jax.distributed.initialize()`` (collectives over gloo), as two hosts
would. Each writes what it holds of the results to ``OUT/process_<id>.npz``.
"""

import os
import sys

import jax
import numpy as np

pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid)

import evjax  # noqa: E402
from evjax import maneuvers, parallel  # noqa: E402

assert jax.process_count() == 2 and jax.device_count() == 4 and jax.local_device_count() == 2

params = evjax.default_params()
# Euler: the integrator does not matter here, and it compiles in a third of the time.
config = evjax.SimConfig(output_stride=10, integrator="euler")
saved = {}


def keep(label, traj):
    """This process's rows of vx and wheel speeds, with their global batch indices."""
    for field in ("vx", "wheel_speed"):
        arr = getattr(traj, field)
        assert not arr.is_fully_addressable  # the result stays spread over both processes
        rows = [(s.index[0].start, np.asarray(s.data)) for s in arr.addressable_shards]
        saved[f"{label}_{field}_rows"] = np.concatenate([np.arange(r0, r0 + len(d)) for r0, d in rows])
        saved[f"{label}_{field}"] = np.concatenate([d for _, d in rows])


# 1. A batch drawn where it runs: on the mesh of all four devices.
drawn = maneuvers.random_batch(jax.random.PRNGKey(3), 8, duration=0.3, sharding=parallel.batch_sharding())
keep("drawn", evjax.simulate_batch(params, drawn, config))

# 1b. The same batch generated in the rollout, its random numbers drawn on the mesh.
source = maneuvers.random_source(jax.random.PRNGKey(3), 8, duration=0.3, sharding=parallel.batch_sharding())
keep("source", evjax.simulate_batch(params, source, config))

# 2. The same host batch on every process, placed by shard_batch.
local = maneuvers.random_batch(jax.random.PRNGKey(4), 8, duration=0.3)
host = local.__class__(**{
    f: (np.asarray(getattr(local, f)) if f != "dt" else local.dt) for f in local.__dataclass_fields__
})
keep("host", evjax.simulate_batch(params, parallel.shard_batch(host), config))

# 2b. The same, with the parameters replicated over both processes' devices
# (evjax.parallel.replicate, as the observer's tuning places its shared state).
shared = parallel.replicate(params)
for leaf in jax.tree_util.tree_leaves(shared):
    assert not leaf.is_fully_addressable and leaf.sharding.is_fully_replicated
    assert len(leaf.sharding.device_set) == 4
keep("replicated", evjax.simulate_batch(shared, parallel.shard_batch(host), config))

# 3. A NaN in manoeuvre 5 (on process 1's devices): both processes raise.
steer = host.steer.copy()
steer[5, 7] = np.nan
bad = parallel.shard_batch(host.__class__(**{**{f: getattr(host, f) for f in host.__dataclass_fields__},
                                             "steer": steer}))
try:
    evjax.simulate_batch(params, bad, config)
    saved["error"] = np.array("no error")
except ValueError as e:
    saved["error"] = np.array(str(e))

np.savez(os.path.join(out, f"process_{pid}.npz"), **saved)
jax.distributed.shutdown()
