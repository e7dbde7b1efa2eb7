"""XLA compiler options for one jitted program at a time (`jax.jit(..., compiler_options=)`).

jaxlib 0.10's XLA:CPU hands fused elementwise and reduction work to YNNPACK ("YNN fusions").
For arrays with a short minor axis, such as the video refinement's (T, P, 17, 3) joints, the
backward pass of a norm or a dot product over that axis then runs several times slower than
XLA's own loops (the refinement's step: BENCHMARKS.md, "lift_video's speed"). The LiftNet
training step, whose work is matrix products, is faster with them, so they are turned off
only for the programs that gain, never for the whole process.

`without_ynn_fusions` is empty where there is nothing to turn off: off the CPU, or on an XLA
that does not know the option (a later jaxlib may rename or drop it; an unknown option would
fail the compilation). It compiles a one-element probe the first time it is asked.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

# XLA's DebugOptions field (xla/xla.proto): the YNN fusion kinds to form; empty: none.
YNN_FUSION_OPTION = "xla_cpu_experimental_ynn_fusion_type"


@functools.lru_cache(maxsize=1)
def without_ynn_fusions() -> dict[str, str]:
    """`compiler_options` that turn XLA:CPU's YNN fusions off ({} where nothing to do)."""
    if jax.default_backend() != "cpu":
        return {}
    options = {YNN_FUSION_OPTION: ""}
    try:
        jax.jit(jnp.negative, compiler_options=options).lower(jnp.zeros(1)).compile()
    except (jax.errors.JaxRuntimeError, ValueError):  # not an option of this XLA
        return {}
    return dict(options)
