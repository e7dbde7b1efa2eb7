"""epoch_jax.runtime.xla_options: the per-program compiler options."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax.runtime import xla_options


def _unit_grad(d):
    """The gradient of a sum of unit vectors: the (..., 3) pattern the YNN fusions slow (at
    (256, 16, 3) jaxlib 0.10.2 forms one by default; at (64, 16, 3) it does not)."""
    return jax.grad(lambda x: jnp.sum(x / jnp.linalg.norm(x, axis=-1, keepdims=True)))(d)


def test_without_ynn_fusions_forms_none_and_keeps_the_values():
    options = xla_options.without_ynn_fusions()
    x = jnp.asarray(np.random.default_rng(0).normal(size=(256, 16, 3)), jnp.float32)
    if not options:  # only where this XLA has no such option (or the backend is not the CPU)
        assert jax.default_backend() != "cpu" or not _accepts_option(x)
        return
    assert options == {xla_options.YNN_FUSION_OPTION: ""}
    compiled = jax.jit(_unit_grad, compiler_options=options).lower(x).compile()
    assert "__ynn_fusion" not in compiled.as_text()
    chex.assert_trees_all_close(compiled(x), jax.jit(_unit_grad)(x), rtol=1e-5, atol=1e-6)


def _accepts_option(x) -> bool:
    try:
        jax.jit(_unit_grad, compiler_options={xla_options.YNN_FUSION_OPTION: ""}).lower(x).compile()
    except jax.errors.JaxRuntimeError:
        return False
    return True


def test_an_unknown_option_fails_the_compilation():
    """Why the probe exists: XLA refuses an option it does not know, at compile time."""
    with pytest.raises(jax.errors.JaxRuntimeError, match="No such compile option"):
        jax.jit(jnp.negative, compiler_options={"xla_no_such_option_here": ""}).lower(
            jnp.zeros(1)
        ).compile()
