"""experiments/bench_machine.py counts a compiled step's element operations right."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp

_PATH = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "bench_machine.py"
_spec = importlib.util.spec_from_file_location("bench_machine", _PATH)
bench_machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_machine)


def test_step_ops_counts_the_loop_body_per_vehicle():
    """A loop body of known size: per vehicle one multiply and one add on a
    (B,) array, a multiply, a tanh and an add on a (4, B) array (4 wheels),
    and a multiply and an add in the branch a conditional takes (not the
    other branch's negation): 2 + 12 + 2 = 16."""
    b = 1000

    def body(i, carry):
        y, w = carry
        pred = jax.lax.optimization_barrier(jnp.ones(())) > 0
        z = jax.lax.cond(pred, lambda t: t * 1.25 + 1.0, lambda t: -t, y * 1.5 + 0.5)
        return z, jnp.tanh(w * 0.5) + y

    def f(y, w):
        # An outer loop around it, on (16, B) arrays, is not the step.
        def outer(i, c):
            y, w = jax.lax.fori_loop(0, 10, body, c)
            return y + jnp.sum(jnp.sin(jnp.outer(jnp.arange(16.0), y)), axis=0), w
        return jax.lax.fori_loop(0, 3, outer, (y, w))

    y, w = jnp.ones((b,)), jnp.ones((4, b))
    hlo = jax.jit(f).lower(y, w).compile().as_text()
    assert bench_machine.step_ops(hlo, b) == 16
