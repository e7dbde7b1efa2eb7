"""One model spec: `config.model` is LiftNet's constructor arguments (`liftnet.model_spec`),
and runs written before that (top-level `camera_model`, `model.second_lift_root`, fewer
fields) still load and lift, migrated at read time."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from epoch_jax.geometry import camera
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter
from epoch_jax.models import liftnet
from epoch_jax.runtime import run_files
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.training import liftnet_task
from tests import script_modules

# A LiftNet run's config.json "config" as runs before issue 26 wrote it (the parts a reader
# reads): `camera_model` at the top level, the cycle's `second_lift_root` under `model`, no
# `num_joints`.
_OLD_FORMAT = {
    "seed": 0,
    "dtype": "auto",
    "camera_model": "weak",
    "supervision": "none",
    "model": {
        "dim_l": 8,
        "num_blocks": 1,
        "negative_slope": 0.01,
        "bone_length_mm": 250.0,
        "scale_correction": 0.0,
        "camera_input": "invariant",
        "max_depth_offset": 8.0,
        "scale": "bone",
        "second_lift_root": "estimate",
    },
    "cycle": {"angle_range_deg": [-180.0, 180.0]},
}


def _get_config(preset=None):
    return script_modules.config("liftnet", preset)


@pytest.mark.parametrize("preset", [None, "paper", "mocap", "release", "pred", "tiny"])
def test_config_model_is_exactly_the_constructor_arguments(preset):
    config = _get_config(preset)
    assert set(config.model) == set(liftnet.MODEL_ARGS)
    assert "camera_model" not in config and "second_lift_root" in config.cycle
    model = liftnet_task.make_model(config, dtype=jnp.float32)
    assert model == liftnet.LiftNet(**config.model.to_dict(), dtype=jnp.float32)
    assert liftnet.model_spec(config) == config.model.to_dict()


def test_model_spec_migrates_old_runs():
    spec = liftnet.model_spec({"model": "liftnet", "config": _OLD_FORMAT})
    assert set(spec) == set(liftnet.MODEL_ARGS)
    assert spec["camera_model"] == "weak" and spec["num_joints"] == 17
    assert spec["dim_l"] == 8 and isinstance(spec["dim_l"], int)
    # Runs from before the invariant input, the depth bound and the scale option.
    older = {"camera_model": "full", "model": {"dim_l": 8.0, "num_blocks": 1,
             "negative_slope": 0.01, "bone_length_mm": 250, "scale_correction": 0}}  # fmt: skip
    spec = liftnet.model_spec(older)
    assert (spec["camera_input"], spec["max_depth_offset"], spec["scale"]) == ("paper", 0.0, "bone")
    assert spec["confidence_input"] is False  # runs before the confidence input had none
    assert isinstance(spec["dim_l"], int) and isinstance(spec["bone_length_mm"], float)


def test_model_spec_errors():
    with pytest.raises(ConfigError, match=r"unknown \['width'\]"):
        liftnet.model_spec({"model": {**_OLD_FORMAT["model"], "width": 3}, "camera_model": "x"})
    with pytest.raises(ConfigError, match=r"missing \['camera_model'\]"):
        liftnet.model_spec({"model": _OLD_FORMAT["model"]})
    with pytest.raises(ConfigError, match=r"config\.model"):
        liftnet.model_spec({"seed": 0})


def test_an_old_format_run_loads_and_lifts(tmp_path):
    """A run whose config.json is in the old format (written as runs wrote it) and its
    checkpoint: `load_liftnet` rebuilds the network it trained (weak camera, 8 wide) and
    lifts with it."""
    run_files.write_run_config(tmp_path, "liftnet", ml_collections.ConfigDict(_OLD_FORMAT))
    model = liftnet.LiftNet(dim_l=8, num_blocks=1, bone_length_mm=250.0, camera_model="weak")
    variables = liftnet.init(model, jax.random.key(3))["params"]
    with run_files.Checkpointer(tmp_path / "checkpoints") as ckpt:
        state = {"params": variables, "step": jnp.asarray(7)}
        ckpt.save(7, state, metadata={"model": "liftnet"})
    params, meta = lifter.load_liftnet(tmp_path)
    assert meta["step"] == 7
    assert meta["model_config"] == liftnet.model_spec({"config": _OLD_FORMAT})
    assert params.module == model
    x2d = np.array(jnp.linspace(-40.0, 40.0, 34).reshape(17, 2) + 500.0, np.float32)
    f, c = np.full(2, 1000.0, np.float32), np.full(2, 500.0, np.float32)
    cam = Camera(f, c, np.eye(3, dtype=np.float32), np.array([0.0, 0.0, 4000.0], np.float32))
    got = lifter.lift(x2d, cam, params)
    expected = liftnet.lift(model, {"params": variables}, x2d, cam)
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-5, atol=1e-3)
    # The weak camera's lift reproduces its 2D through the weak projection.
    project, _ = camera.projection_fns("weak")
    np.testing.assert_allclose(np.asarray(project(got, cam)), x2d, atol=0.05)


def test_lift_batches_is_lift_in_padded_batches():
    """`lifter.lift_batches` (the readers' and the task's batched lift) gives `lift`'s
    poses for a dataset whose last batch is padded, through per-pose or one camera."""
    params = lifter.liftnet_params(
        liftnet.init(liftnet.LiftNet(dim_l=8, num_blocks=1), jax.random.key(0))["params"],
        {"dim_l": 8, "num_blocks": 1},
    )
    rng = np.random.default_rng(0)
    x2d = (500.0 + 60.0 * rng.standard_normal((5, 17, 2))).astype(np.float32)
    f, c = np.full(2, 1000.0, np.float32), np.full(2, 500.0, np.float32)
    cam = Camera(f, c, np.eye(3, dtype=np.float32), np.array([0.0, 0.0, 4000.0], np.float32))
    seen = []
    got = lifter.lift_batches(params, x2d, cam, 2, on_batch=seen.append)
    assert seen == [2, 2, 1] and got.shape == (5, 17, 3)
    np.testing.assert_allclose(got, np.asarray(lifter.lift(x2d, cam, params)), atol=1e-3)
    per_pose = lifter.lift_batches(params, x2d, cam.broadcast_to((5,)), 4)
    np.testing.assert_allclose(per_pose, got, atol=1e-3)
    assert lifter.lift_batches(params, x2d[:0], cam, 2).shape == (0, 17, 3)
