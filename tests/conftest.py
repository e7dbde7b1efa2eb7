"""Test configuration: fake CPU devices for the sharding tests, fp32 matmuls, XLA:CPU's
quick-compile flags (tests/suite_flags.py), one persistent compilation cache for the whole
run, and strict skips (`EPOCH_JAX_STRICT_SKIPS=1`: a skip that tests/skip_policy.py does not
allow fails).

The XLA flags must be set before JAX initialises its backend, so it happens here, when pytest
loads this file, before any test module touches JAX; pytest-xdist's workers and the
subprocesses of the tests inherit them. `XLA_FLAGS` already set is kept as it is.

The cache: many tests (and the `train.py` subprocesses they start) compile the same tiny
training and lift steps; one XLA compilation cache shared by every pytest-xdist worker and
subprocess of a run compiles each once. It is a fresh folder per run (keyed by xdist's run id),
so a run never reuses another's executables; `EPOCH_JAX_TEST_CACHE=0` turns it off, and a
`JAX_COMPILATION_CACHE_DIR` already set is kept.
"""

import os
import shutil
import tempfile
import uuid
from pathlib import Path

import pytest
from skip_policy import pytest_runtest_makereport  # noqa: F401  (the strict-skip hook)
from suite_flags import suite_xla_flags

# Set once, by the first process: xdist's workers and the tests' subprocesses inherit them.
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS") or suite_xla_flags()
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The commands' own cache in the user's home (epoch_jax.runtime.compile_cache): never from a
# test; the run's cache below is JAX's own variable, which the commands leave to JAX.
os.environ.setdefault("EPOCH_JAX_COMPILE_CACHE", "off")

import jax  # after the flags above: JAX reads them once, when it starts

jax.config.update("jax_default_matmul_precision", "highest")

# The compilation cache folder this process made and removes (`pytest_unconfigure`).
_OWNED_CACHE = pytest.StashKey[Path]()


def _cache_root() -> Path:
    return Path(tempfile.gettempdir()) / "epoch_jax_test_jax_cache"


def pytest_configure(config):
    if os.environ.get("EPOCH_JAX_TEST_CACHE", "1") == "0":
        return
    worker = getattr(config, "workerinput", None)
    if worker is None and getattr(config.option, "numprocesses", None):
        # The xdist controller runs no test: it fixes the run id its workers get (and
        # removes the folder at the end, `pytest_unconfigure`).
        if not getattr(config.option, "testrunuid", None):
            config.option.testrunuid = uuid.uuid4().hex
        config.stash[_OWNED_CACHE] = _cache_root() / config.option.testrunuid
        return
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        if worker is not None:
            folder = _cache_root() / worker["testrunuid"]
        else:  # one process: its own folder, removed at the end
            folder = _cache_root() / f"solo-{uuid.uuid4().hex}"
            config.stash[_OWNED_CACHE] = folder
        folder.mkdir(parents=True, exist_ok=True)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    # Every entry (the tiny steps compile in well under JAX's 1 s default threshold); the
    # environment carries the same to subprocesses.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs",
        float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
    )
    jax.config.update(
        "jax_persistent_cache_min_entry_size_bytes",
        int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]),
    )


def pytest_unconfigure(config):
    folder = config.stash.get(_OWNED_CACHE, None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
