"""Several hosts: two processes joined by ``jax.distributed.initialize()``.

The README says the same code runs across hosts once every host has called
``jax.distributed.initialize()``. Here two local processes, each with two
CPU host devices, form one four-device cluster (collectives over gloo) and
run tests/_multihost_worker.py: a batch drawn on the global mesh, the
same batch generated in the rollout (``maneuvers.random_source``, its
random numbers drawn on the mesh), a host
batch placed with ``evjax.parallel.shard_batch`` (also with the parameters
placed on every device by ``evjax.parallel.replicate``), and a batch with a NaN
that only one process holds. Their results must equal this process's
single-device rollouts of the same manoeuvres, and both processes must
reject the bad batch, the one that holds the NaN naming its index.
"""

import os
import pathlib
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

import evjax
from evjax import maneuvers

_WORKER = pathlib.Path(__file__).with_name("_multihost_worker.py")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    out = tmp_path_factory.mktemp("multihost")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    env.pop("EVJAX_TEST_XLA_CACHE", None)
    port = str(_free_port())
    procs = [
        subprocess.Popen([sys.executable, str(_WORKER), str(i), port, str(out)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for i in range(2)
    ]
    logs = []
    for p in procs:
        try:
            logs.append(p.communicate(timeout=300)[0])
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, log[-3000:]
    return [dict(np.load(out / f"process_{i}.npz")) for i in range(2)]


def _reference(seed):
    params = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(seed), 8, duration=0.3)
    config = evjax.SimConfig(output_stride=10, integrator="euler")  # as the worker
    return evjax.simulate_batch(params, ms, config)


@pytest.mark.parametrize("label, seed", [("drawn", 3), ("source", 3), ("host", 4), ("replicated", 4)])
def test_two_processes_equal_one_device(cluster, label, seed):
    ref = _reference(seed)
    for field in ("vx", "wheel_speed"):
        rows = np.concatenate([c[f"{label}_{field}_rows"] for c in cluster])
        assert sorted(rows.tolist()) == list(range(8))  # each manoeuvre on exactly one process
        got = np.concatenate([c[f"{label}_{field}"] for c in cluster])
        want = np.asarray(getattr(ref, field))[rows]
        # Blocks of 2 against one block of 8: rounding only (tests/test_parallel.py).
        scale = np.max(np.abs(want))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * scale)
        assert np.all(np.abs(got) > 0)


def test_nan_on_another_process_is_reported_by_both(cluster):
    errors = [str(c["error"]) for c in cluster]
    # Manoeuvres 4..7 lie on process 1's devices.
    assert errors[1] == "maneuver.steer: NaN or inf at index (5, 7)"
    assert errors[0] == "maneuver.steer: NaN or inf in a part of the batch held by another process"
