"""models.loaded.LoadedNetwork: one parameter pytree for a loaded network."""

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax.models.loaded import LoadedNetwork


class _Affine(nn.Module):
    features: int = 3
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        return nn.Dense(self.features, dtype=self.dtype)(x)


def _network(settings=None, features=3):
    module = _Affine(features=features)
    variables = module.init(jax.random.key(0), jnp.ones((1, 2)))
    return LoadedNetwork(module, variables, settings)


def test_variables_are_the_leaves_and_module_and_settings_static():
    net = _network({"crop_size": 8, "attention": True})
    leaves, treedef = jax.tree.flatten(net)
    assert len(leaves) == 2  # the Dense kernel and bias
    again = jax.tree.unflatten(treedef, leaves)
    assert again.module == net.module
    assert again.settings == {"attention": True, "crop_size": 8}
    chex.assert_trees_all_equal(again.variables, net.variables)
    # Another setting or another module is another tree structure (another compilation).
    other = net.replace(settings={"crop_size": 16, "attention": True})
    assert jax.tree.structure(other) != treedef
    assert jax.tree.structure(_network(net.settings, features=4)) != treedef


def test_jit_traces_the_variables_and_reads_the_static_parts():
    net = _network({"scale": 2.0})
    traces = []

    @jax.jit
    def run(n, x):
        traces.append(1)
        return n.apply(x) * n.settings["scale"]

    x = jnp.ones((1, 2))
    np.testing.assert_allclose(run(net, x), net.apply(x) * 2.0, rtol=1e-6)
    shifted = net.replace(variables=jax.tree.map(lambda a: a + 1.0, net.variables))
    run(shifted, x)  # new arrays, same structure: no retrace
    assert len(traces) == 1
    run(net.replace(settings={"scale": 3.0}), x)
    assert len(traces) == 2


def test_model_config_is_the_constructor_arguments_but_dtype():
    net = _network()
    assert net.model_config == {"features": 3}
    assert "_Affine" in repr(net) and "settings" not in repr(net)
    assert "'crop_size': 8" in repr(_network({"crop_size": 8}))


def test_replace_refuses_unknown_fields_and_keeps_the_rest():
    net = _network({"a": 1})
    bf16 = net.replace(module=net.module.clone(dtype=jnp.bfloat16))
    assert bf16.module.dtype == jnp.bfloat16 and bf16.settings == {"a": 1}
    assert bf16.variables is net.variables
    with pytest.raises(TypeError, match="unknown fields"):
        net.replace(params=1)
