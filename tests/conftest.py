"""Test configuration: fake CPU devices for the sharding tests, fp32 matmuls.

The device count must be set before JAX initialises its backend, so it happens here, at
collection time, before any test module touches JAX.
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=8")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax

jax.config.update("jax_default_matmul_precision", "highest")
