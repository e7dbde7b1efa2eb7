"""The commands' persistent compilation cache (epoch_jax.runtime.compile_cache)."""

import os
import subprocess
import sys
from pathlib import Path

from epoch_jax.runtime import compile_cache

REPO = Path(__file__).resolve().parents[1]


def test_settings_folder_and_opt_out(tmp_path):
    env = {"HOME": str(tmp_path / "home")}
    folder = compile_cache.settings(env)["jax_compilation_cache_dir"]
    assert folder == str(tmp_path / "home" / ".cache" / "epoch_jax" / "xla")
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    got = compile_cache.settings(env)
    assert got["jax_compilation_cache_dir"] == str(tmp_path / "xdg" / "epoch_jax" / "xla")
    # Every compilation is kept: ours take ~0.1 s, under JAX's 1 s default.
    assert got["jax_persistent_cache_min_compile_time_secs"] == 0.0
    env[compile_cache.ENV] = str(tmp_path / "mine")
    assert compile_cache.settings(env)["jax_compilation_cache_dir"] == str(tmp_path / "mine")
    for off in ("0", "off", "", "None"):
        assert compile_cache.settings({**env, compile_cache.ENV: off}) is None
    # The user's own JAX variable wins: JAX reads it itself.
    assert compile_cache.settings({**env, compile_cache.JAX_ENV: str(tmp_path)}) is None


def test_a_folder_that_cannot_be_made_is_no_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert compile_cache.enable({compile_cache.ENV: str(blocker / "xla")}) is None


def test_a_command_process_writes_its_compilations(tmp_path):
    """In a fresh process (JAX's cache starts once per process), as an entry point does."""
    folder = tmp_path / "xla"
    env = {k: v for k, v in os.environ.items() if k != compile_cache.JAX_ENV}
    env.update({compile_cache.ENV: str(folder), "JAX_PLATFORMS": "cpu"})
    code = (
        "from epoch_jax.runtime import compile_cache; import jax, jax.numpy as jnp; "
        "print(compile_cache.enable()); jax.jit(lambda x: jnp.sin(x) * 3.0)(jnp.ones(5))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(folder)
    assert any(folder.iterdir()), "no executable was written"
