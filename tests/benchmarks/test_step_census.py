"""benchmarks/step_census.py reads compiled programs right."""


import jax
import jax.numpy as jnp

from benchmarks import step_census

# LLVM IR in the form XLA's CPU backend writes it (lines of a kernel).
_IR = """
  %a = load <8 x float>, ptr %p, align 32
  %1 = tail call <8 x float> @llvm.maximum.v8f32(<8 x float> %a, <8 x float> splat (float 0x3F50624DE0000000))
  %2 = fmul fast <8 x float> %1, %a
  %3 = fcmp olt <4 x float> %b, %c
  %4 = fadd float %x, 1.000000e+00
  %5 = tail call float @tanhf(float %4)
  call void @llvm.memcpy.p0.p0.i64(ptr %d, ptr %s, i64 64, i1 false)
  %6 = fsub nnan ninf <8 x float> %2, %1
"""


def test_ir_calls_counts_callees_and_flags_library_calls():
    assert step_census.ir_calls(_IR) == {
        "llvm.maximum.v8f32": 1, "tanhf": 1, "llvm.memcpy.p0.p0.i64": 1, "external": 1,
    }


def test_vector_ops_counts_float_instructions_by_lanes():
    # fmul and fsub on 8 lanes, fcmp on 4, fadd scalar; the load and the calls are not counted.
    assert step_census.vector_ops(_IR) == {"8": 2, "4": 1, "1": 1}


def test_loop_ops_by_opcode_counts_a_known_loop_body():
    """Per vehicle one multiply, one add and one maximum on a (B,) array,
    and a multiply on a (4, B) array (4 wheels): multiply 1 + 4, add 1, maximum 1."""
    b = 1000

    def body(i, carry):
        y, w = carry
        return jnp.maximum(y * 1.5 + 0.5, 0.25), w * 0.75

    def f(y, w):
        return jax.lax.fori_loop(0, 10, body, (y, w))

    hlo = jax.jit(f).lower(jnp.ones((b,)), jnp.ones((4, b))).compile().as_text()
    counts = step_census.bm.loop_ops_by_part(hlo, b, by_opcode=True)
    assert list(counts.values()) == [{"multiply": 5.0, "add": 1.0, "maximum": 1.0}]
