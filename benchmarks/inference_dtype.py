"""bf16-compute views of the inference parameters, for the benchmarks (GPU figures).

`inference.LiftNetParams.module` and `end_to_end.RegNetParams.model()` build their networks in
float32 ("inference computes in float32 whatever the training's compute dtype was"), and the
library has no other inference dtype. `with_compute_dtype` changes only that: the same fp32
variables, the networks' compute dtype from `precision.compute_dtype` (the policy of
training), so the bf16 parts are those of a bf16 training step: LiftNet's trunk and the ResNet
encoder; LiftNet's head and depths, RegNet's pooled features and capsule decoder, the crop and
the geometry stay float32. The views are pytrees like their parents (registered subclasses),
so `inference.lift` and `end_to_end.estimate_jit` take them unchanged (LiftNet's: its
`LoadedNetwork` with the module's dtype replaced).
"""

from __future__ import annotations

import jax

from epoch_jax import end_to_end, inference, precision


@jax.tree_util.register_pytree_node_class
class RegNetParamsAs(end_to_end.RegNetParams):
    """`RegNetParams` whose `model()` computes in `COMPUTE_DTYPE` (bfloat16)."""

    __slots__ = ()
    COMPUTE_DTYPE = "bfloat16"

    def model(self):
        return super().model().clone(dtype=precision.compute_dtype(self.COMPUTE_DTYPE))


def liftnet_params(params: inference.LiftNetParams, dtype: str) -> inference.LiftNetParams:
    """`params` computing in `dtype` ('float32': as they are; 'bfloat16': the bf16 view)."""
    if precision.compute_dtype(dtype).name == "float32":
        return params
    return params.replace(module=params.module.clone(dtype=precision.compute_dtype(dtype)))


def regnet_params(params: end_to_end.RegNetParams, dtype: str) -> end_to_end.RegNetParams:
    """As `liftnet_params`, for RegNet."""
    if precision.compute_dtype(dtype).name == "float32":
        return params
    return RegNetParamsAs(params.variables, params.model_config, params.settings)


def epoch_params(params: end_to_end.EpochParams, dtype: str) -> end_to_end.EpochParams:
    """Both networks of EPOCH inference computing in `dtype`."""
    return end_to_end.EpochParams(
        regnet_params(params.regnet, dtype), liftnet_params(params.liftnet, dtype)
    )
