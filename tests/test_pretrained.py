"""The bundled LiftNet (epoch_jax/pretrained/): the file format, its checks, `lift` without
params, bad input, and the wheel carrying it."""

import json
import os
import re
import subprocess
import sys
import textwrap
import venv
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import epoch_jax
from epoch_jax import pretrained
from epoch_jax.data import cameras, mocap, render
from epoch_jax.geometry import camera
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter
from epoch_jax.models import liftnet
from epoch_jax.objectives import metrics
from epoch_jax.runtime import errors, fileio
from tests.committed_data import MOCAP_NPZ

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = (pretrained.BUNDLE_DIR / pretrained.MODEL_JSON).is_file()
needs_bundle = pytest.mark.skipif(not BUNDLED, reason="no bundled model in this checkout")


def _small_bundle(tmp_path):
    model_config = {
        "dim_l": 16, "num_blocks": 1, "negative_slope": 0.01, "bone_length_mm": 264.0,
        "scale_correction": 0.0, "camera_input": "invariant", "max_depth_offset": 8.0,
        "camera_model": "full",
    }  # fmt: skip
    model = liftnet.LiftNet(**model_config)
    params = liftnet.init(model, jax.random.key(0))["params"]
    manifest = pretrained.write_bundle(tmp_path, params, model_config, training={"steps": 3})
    return params, manifest


def _scene(n=4):
    """Poses 4 m in front of level cameras (numpy)."""
    rng = np.random.default_rng(0)
    y = rng.normal(0, 150, (n, 17, 3)).astype(np.float32) + np.array([0, 0, 1000], np.float32)
    R = np.array([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]], np.float32)
    t = -R @ np.array([0.0, 4000.0, 1000.0], np.float32)
    cam = Camera(
        np.full((n, 2), 1100.0, np.float32), np.full((n, 2), 500.0, np.float32),
        np.broadcast_to(R, (n, 3, 3)), np.broadcast_to(t, (n, 3)),
    )  # fmt: skip
    return y, cam


def test_bundle_round_trip_in_float16(tmp_path):
    params, manifest = _small_bundle(tmp_path)
    assert manifest["storage_dtype"] == "float16"
    raw, read = pretrained.read_liftnet(tmp_path)
    assert read["sha256"] == manifest["sha256"]
    chex.assert_trees_all_close(raw, jax.device_get(params), atol=1e-3, rtol=1e-3)
    assert all(a.dtype == np.float32 for a in jax.tree.leaves(raw))


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete", "manifest", "not_json"])
def test_damaged_bundle_names_the_file(tmp_path, damage):
    _small_bundle(tmp_path)
    path = tmp_path / pretrained.LIFTNET_FILE
    if damage == "flip":
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "delete":
        path.unlink()
    elif damage == "not_json":
        path = tmp_path / pretrained.MODEL_JSON
        path.write_text('{"format": ')
    else:
        path = tmp_path / pretrained.MODEL_JSON
        path.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(pretrained.PretrainedModelError, match=re.escape(path.name)) as info:
        pretrained.read_liftnet(tmp_path)
    assert "reinstall" in str(info.value)
    # The bundle's own family, not a dataset's; still the user's to fix (exit 2).
    assert not isinstance(info.value, fileio.DatasetFormatError)
    assert isinstance(info.value, errors.UserError)


@needs_bundle
def test_bundled_lift_without_params():
    """`lift(x2d, cam)` uses the bundled model: the same as its explicit params, reprojecting
    onto the input, jit/vmap/grad-able."""
    params, meta = epoch_jax.load_liftnet()
    assert meta["model_config"]["camera_input"] == "invariant"
    assert epoch_jax.load_liftnet()[0] is params  # read once
    y, cam = _scene()
    x2d = np.asarray(camera.project(y, cam))
    out = epoch_jax.lift(x2d, cam)
    chex.assert_shape(out, (4, 17, 3))
    chex.assert_trees_all_close(out, epoch_jax.lift(x2d, cam, params), atol=1e-4)
    chex.assert_trees_all_close(camera.project(out, cam), x2d, atol=1e-2)
    jitted = jax.jit(lambda x, c: epoch_jax.lift(x, c))(x2d, cam)
    chex.assert_trees_all_close(jitted, out, atol=1e-2)
    per_pose = jax.vmap(lambda x, c: epoch_jax.lift(x, c))(x2d, cam)
    chex.assert_trees_all_close(per_pose, out, atol=1e-2)
    g = jax.grad(lambda x: jnp.sum(epoch_jax.lift(x, cam)[..., 2]))(jnp.asarray(x2d))
    chex.assert_tree_all_finite(g)


# The shipped weights' mean PA-MPJPE (mm) on the committed CMU excerpt's val split (subject 7,
# every 2nd frame, 247 poses, ground-truth 2D), measured when this bundle was committed
# (issue 33's retrain on more motion, stage 2 with a quarter of the copies plain; the earlier
# bundles 22.33 / 17.66 and 20.34 / 18.48): the Human3.6M rig's four cameras (sequences
# placed as in training) and one any-camera rig draw per pose (seed 0). A retrained bundle
# more than 10% worse fails.
_BUNDLE_PA_MPJPE_MM = {"h36m_rig": 17.42, "any_cameras": 13.86}


@needs_bundle
def test_bundled_model_accuracy_on_real_poses():
    """A regression test of the shipped weights: real poses through fixed cameras, the
    PA-MPJPE within 10% of what this bundle measured (`_BUNDLE_PA_MPJPE_MM`)."""
    data = mocap.load_npz(MOCAP_NPZ, "val")
    placed = jnp.asarray(render.place_sequences(data.poses, data.seq_index)[::2])
    rig = cameras.h36m_rig("S1")
    per_camera = []
    for k in range(4):
        cam = jax.tree.map(lambda a, k=k: a[k], rig)
        lifted = epoch_jax.lift(camera.project(placed, cam), cam)
        per_camera.append(float(metrics.pa_mpjpe(lifted, placed).mean()))
    poses = data.poses[::2]
    cam, _ = cameras.any_cameras(
        np.random.default_rng(0), poses, cameras.default_any_camera_config()
    )
    lifted = epoch_jax.lift(camera.project(jnp.asarray(poses), cam), cam)
    got = {
        "h36m_rig": float(np.mean(per_camera)),
        "any_cameras": float(metrics.pa_mpjpe(lifted, poses).mean()),
    }
    for key, want in _BUNDLE_PA_MPJPE_MM.items():
        assert got[key] <= 1.10 * want, (key, got[key], want)


def test_lift_bad_input_is_a_value_error(tmp_path, monkeypatch):
    params, _ = _small_bundle(tmp_path)
    lp = lifter.liftnet_params(
        params, json.loads((tmp_path / "model.json").read_text())["model_config"]
    )
    y, cam = _scene()
    x2d = np.asarray(camera.project(y, cam))
    nan = x2d.copy()
    nan[1, 3] = np.nan
    with pytest.raises(ValueError, match="x2d: expected finite"):
        lifter.lift(nan, cam, lp)
    with pytest.raises(ValueError, match=r"cam\.f: expected positive"):
        lifter.lift(x2d, Camera(-cam.f, cam.c, cam.R, cam.t), lp)
    with pytest.raises(ValueError, match="x2d"):
        lifter.lift(x2d[:, :16], cam, lp)
    with pytest.raises(ValueError, match="broadcast"):
        lifter.lift(x2d, cam[:3], lp)
    # Under jit the values are unknown: a NaN joint gives NaN for its pose only (documented).
    out = np.asarray(jax.jit(lifter.lift)(nan, cam, lp))
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2, 3]]).all()


def test_missing_bundle_is_one_clear_error(tmp_path, monkeypatch):
    """A package without its bundle never falls back to a random model."""
    monkeypatch.setattr(pretrained, "BUNDLE_DIR", tmp_path)
    pretrained.cached_liftnet.cache_clear()
    lifter._bundled.cache_clear()
    try:
        with pytest.raises(pretrained.PretrainedModelError, match=r"model\.json"):
            lifter.load_liftnet()
    finally:
        pretrained.cached_liftnet.cache_clear()
        lifter._bundled.cache_clear()


@needs_bundle
def test_the_wheel_carries_the_bundled_model_and_the_commands(tmp_path):
    """Build the wheel, install it into a fresh venv outside the checkout (dependencies taken
    from this environment), lift there with the bundled model, and run its console script
    (`epoch-jax`, with the configs it carries)."""
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", wheels, ROOT],
        check=True, capture_output=True, cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = wheels.glob("epoch_jax-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    site = next(env_dir.glob("lib/python*/site-packages"))
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", env_dir / "bin" / "python", "install",
         "--no-deps", "-q", wheel],
        check=True, capture_output=True,
    )  # fmt: skip
    # The dependencies (jax, flax, ...) from this environment, after the wheel's own files.
    deps = [p for p in sys.path if p.endswith("site-packages")]
    (site / "zz_deps.pth").write_text("\n".join(deps) + "\n")
    # One Python process of the fresh venv: the bundled lift, every subcommand's help and a
    # user error, through the installed console script's own entry point (each a process of
    # its own would import jax again: the test's cost, not its meaning).
    script = textwrap.dedent(
        """
        import contextlib, io, sys
        from importlib.metadata import entry_points
        import numpy as np, epoch_jax
        from epoch_jax import camera
        assert "site-packages" in epoch_jax.__file__ and "{root}" not in epoch_jax.__file__
        R = np.array([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]], np.float32)
        cam = epoch_jax.Camera(np.full(2, 1100.0, np.float32), np.full(2, 500.0, np.float32), R,
                               -R @ np.array([0.0, 4000.0, 1000.0], np.float32))
        y = np.random.default_rng(0).normal(0, 150, (17, 3)).astype(np.float32) + [0, 0, 1000]
        out = epoch_jax.lift(np.asarray(camera.project(y, cam)), cam)
        assert out.shape == (17, 3) and np.isfinite(out).all()
        (script,) = entry_points(group="console_scripts", name="epoch-jax")
        main = script.load()

        def run(*args):
            stdout, stderr = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                try:
                    main(list(args))
                    code = 0
                except SystemExit as exit:
                    code = exit.code
            return code, stdout.getvalue(), stderr.getvalue()

        for sub in ("train", "evaluate", "demo", "lift-video", "export"):
            code, text, err = run(sub, "--help")
            assert code == 0 and f"usage: epoch-jax {{sub}}" in text, (sub, code, err)
        code, _, err = run("evaluate", "--dataset=h36m", "--config.data.path={none}")
        assert code == 2 and "Dataset not found" in err, (code, err)
        print("ok", epoch_jax.__file__)
        """
    ).format(root=ROOT, none=tmp_path / "none")
    python = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    res = subprocess.run(
        [python, "-c", script], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.startswith("ok")
    # The installed executable itself; the model's default config comes from the wheel: a
    # misspelt field of it is refused.
    res = subprocess.run(
        [env_dir / "bin" / "epoch-jax", "train", "--model=liftnet", "--config.train.stepz=1"],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr[-2000:]
    assert "config.train has no field 'stepz'; Did you mean \"steps\"" in res.stderr
