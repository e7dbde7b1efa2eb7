"""A persistent XLA compilation cache for the short commands (`lift-video`, `demo`).

A short command compiles the same programs on every run: `lift_video` on 10,000 frames spends
~5 s of CPU in ~50 XLA compilations (the lifter's batches, the refinement's solve per padded
clip length, its floor and contact steps), about a sixth of the run without its skeleton video
(BENCHMARKS.md, "lift_video's speed"). JAX can keep compiled executables on disk, keyed by the
program, the JAX and XLA versions, the flags and the device, so a later run loads them
instead; a changed program or a new JAX never reuses a stale one.

The folder (`settings`): `$EPOCH_JAX_COMPILE_CACHE` where set (`0`, `off` or an empty value:
no cache), else `$XDG_CACHE_HOME/epoch_jax/xla` (`~/.cache/epoch_jax/xla`). A
`JAX_COMPILATION_CACHE_DIR` the user set already is left to JAX, which reads it itself. A
folder that cannot be made is no error: the cache only saves time. Every entry is kept (JAX's
default keeps only compilations over 1 s; ours take ~0.1 s each); a run's entries are under a
megabyte.

Only the entry points call `enable`, first thing, before anything compiles; library code never
changes JAX's configuration.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

ENV = "EPOCH_JAX_COMPILE_CACHE"
JAX_ENV = "JAX_COMPILATION_CACHE_DIR"  # JAX's own variable (jax._src.config)
_OFF = ("", "0", "off", "none", "false")


def default_dir(env: Mapping[str, str]) -> Path:
    """The cache folder when `ENV` is not set (module docstring)."""
    home = env.get("HOME") or os.path.expanduser("~")
    base = env.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    return Path(base) / "epoch_jax" / "xla"


def settings(env: Mapping[str, str]) -> dict | None:
    """The JAX options `enable` sets for this environment, or None for no change (module
    docstring): {option name: value}."""
    if env.get(JAX_ENV):
        return None
    value = env.get(ENV)
    if value is not None and value.strip().lower() in _OFF:
        return None
    folder = Path(value).expanduser() if value is not None else default_dir(env)
    return {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }


def enable(env: Mapping[str, str] | None = None) -> Path | None:
    """Turn the cache on for this process (module docstring); the folder, or None."""
    options = settings(os.environ if env is None else env)
    if options is None:
        return None
    folder = Path(options["jax_compilation_cache_dir"])
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK | os.X_OK):
        return None
    import jax  # on use: an entry point's first step, before anything compiles

    for name, value in options.items():
        jax.config.update(name, value)
    return folder
