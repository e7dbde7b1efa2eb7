"""The XLA flags of the test suite (tests/conftest.py sets them before JAX starts).

The suite checks results, not speed, and about half of its CPU time is XLA compiling small
programs, so it compiles quickly: LLVM's optimisation off, and XLA:CPU's older elemental
emitters in place of its MLIR fusion emitters (BENCHMARKS.md, "The test suite"). Every test
passes either way.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable

# 8 fake CPU devices (the sharding tests).
DEVICE_FLAGS = ("--xla_force_host_platform_device_count=8",)
# A flag of XLA's for years first, then one of the MLIR emitters' era, which a later jaxlib
# may drop.
QUICK_COMPILE_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")


def xla_accepts(flags: str) -> bool:
    """Whether JAX starts on the CPU with `XLA_FLAGS=flags` (XLA aborts the process on a flag
    it does not know, so a child process tries them)."""
    probe = [sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"]
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    try:
        return subprocess.run(probe, env=env, capture_output=True, timeout=120).returncode == 0
    except subprocess.TimeoutExpired:  # a machine too busy to tell: the long-standing flags
        return False


def suite_xla_flags(accepts: Callable[[str], bool] = xla_accepts) -> str:
    """DEVICE_FLAGS and QUICK_COMPILE_FLAGS, less the newer flag where XLA refuses them."""
    every = " ".join(DEVICE_FLAGS + QUICK_COMPILE_FLAGS)
    return every if accepts(every) else " ".join(DEVICE_FLAGS + QUICK_COMPILE_FLAGS[:1])
