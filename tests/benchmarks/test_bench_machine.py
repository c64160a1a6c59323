"""benchmarks/bench_machine.py counts a compiled step's element operations right."""


import jax
import jax.numpy as jnp

from benchmarks import bench_machine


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


def test_step_ops_skips_an_outer_loop_whose_body_calls_the_step_loop():
    """The tiled rollout's shape: an outer loop whose body holds the step
    loop inside a one-kernel call (evjax._jit.one_kernel), not as a
    while of its own; the outer body's own work (a sine over (16, B)) is
    not the step. The step as in the test above, without the conditional:
    per vehicle 2 on the (B,) array and 3 x 4 on the (4, B) one."""
    from evjax import _jit

    if _jit._MARKER is None:  # pragma: no cover - an older JAX
        return
    b = 1000

    def body(i, carry):
        y, w = carry
        return y * 1.5 + 0.5, jnp.tanh(w * 0.5) + y

    @_jit.one_kernel
    def inner(y, w):
        return jax.lax.fori_loop(0, 10, body, (y, w))

    def f(y, w):
        def outer(i, c):
            y, w = inner(*c)
            return y + jnp.sum(jnp.sin(jnp.outer(jnp.arange(16.0), y)), axis=0), w
        return jax.lax.fori_loop(0, 3, outer, (y, w))

    y, w = jnp.ones((b,)), jnp.ones((4, b))
    hlo = jax.jit(f).lower(y, w).compile().as_text()
    comps = bench_machine._computations(hlo)
    outer_bodies = [n for n in bench_machine.loop_ops(hlo, b) if bench_machine.holds_loop(comps, n)]
    assert outer_bodies and all(" while(" not in line for n in outer_bodies for line in comps[n])
    assert bench_machine.step_ops(hlo, b) == 14


def test_loop_ops_by_part_splits_by_the_innermost_named_scope():
    """The same kind of loop with its operations under named scopes: per
    vehicle a multiply, an add and a square root under "tire" (3), a tanh on
    (4, B) under "dynamics" nested in "tire" (4: the innermost scope counts),
    and a multiply outside any scope ("other", 1); the parts sum to
    loop_ops' total. (A part may not be called "body": JAX names a loop's
    body so.) Under
    reverse mode the transposed operations keep their scopes."""
    b = 1000

    def body(i, carry):
        y, w = carry
        with jax.named_scope("tire"):
            y = jnp.sqrt(y * y + 1.0)
            with jax.named_scope("dynamics"):
                w = jnp.tanh(w)
        return y * 0.999, w

    def f(y, w):
        return jax.lax.fori_loop(0, 10, body, (y, w))

    y, w = jnp.ones((b,)), jnp.ones((4, b))
    hlo = jax.jit(f).lower(y, w).compile().as_text()
    (counts,) = bench_machine.loop_ops_by_part(hlo, b, ("tire", "dynamics")).values()
    assert counts == {"tire": 3, "dynamics": 4, "other": 1}
    assert list(bench_machine.loop_ops(hlo, b).values()) == [8]

    def loss(x):
        def step(c, _):
            with jax.named_scope("tire"):
                return jnp.sin(c) * 1.5, None
        return jnp.sum(jax.lax.scan(step, x, None, length=5)[0])

    ghlo = jax.jit(jax.grad(loss)).lower(y).compile().as_text()
    parts = bench_machine.loop_ops_by_part(ghlo, b, ("tire",))
    assert parts and all(c.get("tire", 0) > 0 for c in parts.values())
