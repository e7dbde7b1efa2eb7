"""LiftNet inference: `lift(x2d, cam, params=None)` and `load_liftnet(workdir=None)`.

Without `params` / `workdir`, the LiftNet bundled with the package (`epoch_jax.pretrained`,
read once). `load_liftnet(workdir)` reads a training run (`python train.py --model=liftnet
--workdir=W`): the model config from `W/config.json` and the parameters of the newest
checkpoint in `W/checkpoints/`. It returns a `LiftNetParams` (`models.loaded.LoadedNetwork`),
a pytree whose leaves are the network's variables and whose static part is the float32
`LiftNet`, so `lift` is jit/vmap/grad-able
with the parameters as traced arguments (`jax.tree_util.Partial(lift_fn, params)` keeps them
out of the compiled constants). Inference computes in float32 whatever the training's compute
dtype was.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from epoch_jax import pretrained
from epoch_jax.geometry import camera
from epoch_jax.geometry.camera import Camera
from epoch_jax.models import liftnet
from epoch_jax.models.loaded import LoadedNetwork
from epoch_jax.runtime import padded_batches
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.runtime.run_files import restore_run

# LiftNet's parameters as a reader returns them: the float32 `LiftNet` (static) and its
# variables `{"params": ...}` (models/loaded.py, the one parameter pytree of a loaded network).
LiftNetParams = LoadedNetwork

# Poses per compiled batch where the readers lift host data (`lift_batches`): one compiled
# shape for a photo and a long video alike. Larger batches dispatch less but round the lifts
# differently, which the video refinement's solve can amplify (BENCHMARKS.md, "lift_video's
# speed"): a change here is a change of the refined results.
HOST_BATCH = 128


def liftnet_params(params: Any, model_config: dict) -> LoadedNetwork:
    """The `LiftNetParams` of a `params` collection (nested dicts of arrays) and `LiftNet`
    keyword arguments (`liftnet.model_spec`'s, or a subset with the module's defaults)."""
    return LoadedNetwork(liftnet.LiftNet(**model_config, dtype=jnp.float32), {"params": params})


def lift(
    x2d: jax.Array,
    cam: Camera,
    params: LiftNetParams | None = None,
    *,
    conf: jax.Array | None = None,
) -> jax.Array:
    """LiftNet inference: (..., J, 2) pixels + `Camera` -> (..., J, 3) world mm.

    `conf` (..., J): the detector's per-joint confidences in [0, 1], for a network trained
    with them (`config.model.confidence_input`, docs/liftnet.md); None: 1 for every joint. A
    network without that input (the bundled one) ignores `conf`, so callers can pass a
    detector's scores whatever the network.

    The camera broadcasts against the pose's leading dimensions. The result projects back
    onto `x2d` exactly (the lift only chooses depths); its size follows the run's population
    bone length (docs/liftnet.md, "Scale"). Without `params`, the LiftNet bundled with the
    package (`epoch_jax/pretrained/`, trained for any camera; read on first use). jit, vmap
    and grad work with either (the bundled parameters become constants of a jitted call).

    Bad input outside jit is a `ValueError`: 2D not of shape (..., J, 2), a camera whose batch
    does not broadcast with the pose's, non-finite 2D or camera values, f <= 0. Under jit
    (values unknown) only the shapes are checked; a NaN coordinate then gives NaN joints for
    that pose (and only that pose), and a non-positive focal length gives meaningless lifts.
    """
    if params is None:
        params = load_liftnet()[0]
    if not (isinstance(params, LoadedNetwork) and isinstance(params.module, liftnet.LiftNet)):
        raise TypeError(
            f"params: expected the LiftNetParams of `load_liftnet`, got {type(params).__name__}"
        )
    _check_values(x2d, cam)
    conf = _used_conf(params, conf, x2d)
    return _lift_jit(x2d, cam, params, conf)


@jax.jit
def _lift_jit(x2d, cam, params: LiftNetParams, conf=None) -> jax.Array:
    # One compiled program instead of ~200 eagerly dispatched (and each compiled) ops: the
    # first call in a fresh process costs one compilation. Under an outer jit, vmap or grad it
    # is traced into the caller's program as usual.
    return liftnet.lift(params.module, params.variables, x2d, cam, conf=conf)


def _used_conf(params: LiftNetParams, conf, x2d):
    """`conf` as the network reads it: None for a network without the confidence input (so
    its compiled lift is the same with or without), else checked: (..., J) finite values."""
    if conf is None or not params.module.confidence_input:
        return None
    shape = np.shape(x2d)[:-1]
    if np.shape(conf)[-1:] != shape[-1:] or len(np.shape(conf)) > len(shape):
        raise ValueError(
            f"conf: expected shape {tuple(shape)} (one per joint), got {np.shape(conf)}"
        )
    if not isinstance(conf, jax.core.Tracer) and not np.isfinite(np.asarray(conf)).all():
        raise ValueError("conf: expected finite per-joint confidences")
    return conf


def lift_batches(
    params: LiftNetParams,
    x2d,
    cam: Camera,
    batch_size: int,
    *,
    on_batch: Callable[[int], None] | None = None,
    conf=None,
) -> np.ndarray:
    """LiftNet over a dataset: (N, J, 2) px + `Camera` (unbatched or (N,)) -> (N, J, 3) world
    mm (numpy), in padded batches of `batch_size` (`padded_batches.map_batches`: one
    compilation of the same jitted lift as `lift`). `on_batch(k)` after each batch of k rows.

    The one batched lift of the readers and the training task (`in_the_wild.lift_batched`,
    `liftnet_task.LiftNetTask.predict_dataset`); values are checked once, as by `lift`.
    `conf`: (N, J) per-joint confidences or None, as `lift`'s.
    """
    if not (isinstance(params, LoadedNetwork) and isinstance(params.module, liftnet.LiftNet)):
        raise TypeError(
            f"params: expected the LiftNetParams of `load_liftnet`, got {type(params).__name__}"
        )
    x2d = np.asarray(x2d, np.float32)
    _check_values(x2d, cam)
    n = x2d.shape[0]
    if n == 0:
        return np.zeros((0, *x2d.shape[1:-1], 3), np.float32)
    cam = cam.broadcast_to((n,))
    cam = Camera(*(np.asarray(a, np.float32) for a in (cam.f, cam.c, cam.R, cam.t, cam.s)))
    data = {"x2d": x2d, "cam": cam}
    conf = _used_conf(params, conf, x2d)
    if conf is not None:
        data["conf"] = np.broadcast_to(np.asarray(conf, np.float32), x2d.shape[:-1])
    return padded_batches.map_batches(
        lambda b: _lift_jit(b["x2d"], b["cam"], params, b.get("conf")),
        data,
        batch_size,
        on_batch=on_batch,
    )


def _check_values(x2d, cam) -> None:
    """Finite 2D and camera values, positive focal lengths: checked where they are known
    (outside jit; under a trace they are not, see `lift`)."""
    if not isinstance(cam, Camera):
        raise TypeError(f"cam: expected an epoch_jax.Camera, got {type(cam).__name__}")
    # camera.check_values checks the host fields: hand it the concrete ones as numpy.
    fields = (cam.f, cam.c, cam.R, cam.t, cam.s)
    camera.check_values(
        Camera(*(a if isinstance(a, jax.core.Tracer) else np.asarray(a) for a in fields)), "cam"
    )
    if not isinstance(x2d, jax.core.Tracer):
        values = np.asarray(x2d)
        if values.dtype.kind in "fc" and not np.isfinite(values).all():
            bad = ~np.isfinite(values)
            raise ValueError(
                f"x2d: expected finite pixel coordinates, got {int(bad.sum())} NaN/inf values "
                "(drop or fill missing joints first, e.g. epoch_jax.geometry.keypoints)"
            )


def load_liftnet(workdir: str | os.PathLike | None = None, step: int | None = None):
    """The parameters of a LiftNet training run, or of the bundled model.

    Args:
      workdir: the run's directory (`config.json`, `checkpoints/<step>/`); None: the LiftNet
        bundled with the package (`epoch_jax/pretrained/`, read once and kept).
      step: the checkpoint to load; None for the newest.
    Returns:
      (params, meta): a `LiftNetParams` for `lift`, and {"step", "model_config", "workdir"}
      (for the bundled model, "workdir" is its folder and "training" says how it was made).
    Raises:
      FileNotFoundError: no config.json or no checkpoint.
      run_files.CheckpointError: no checkpoint of the run can be restored (a
        corrupt newer one is reported with a `CorruptCheckpointWarning` and the previous one
        used; the run's directory is not modified).
      ValueError: the run is not a LiftNet run, or its parameters do not fit its config.
    """
    if workdir is None:
        if step is not None:
            raise ConfigError("step: the bundled model has one set of weights (pass workdir)")
        return _bundled()
    workdir = Path(workdir)
    # Target-less (the optimizer and the flow prior, whose structure depends on the run, are
    # read but not needed), checksum-verified, falling back from a corrupt newest step.
    run, loaded = restore_run(workdir, "liftnet", step)
    model_config = liftnet.model_spec(run.get("config", {}))
    step, restored = loaded.step, loaded.state
    variables = jax.tree.map(jnp.asarray, restored["params"])
    params = liftnet_params(variables, model_config)
    _check_params(params, workdir)
    return params, {"step": int(step), "model_config": model_config, "workdir": str(workdir)}


@functools.lru_cache(maxsize=1)
def _bundled() -> tuple[LiftNetParams, dict]:
    """The bundled LiftNet (`epoch_jax.pretrained`), checked against its config, read once."""
    raw, manifest = pretrained.cached_liftnet()
    path = pretrained.BUNDLE_DIR / pretrained.MODEL_JSON
    try:
        # The manifest's "model_config" is the run's `config.model` (older bundles: without
        # the fields that `model_spec` fills in).
        model_config = liftnet.model_spec({"model": manifest["model_config"]})
    except (KeyError, TypeError, ValueError) as err:
        raise pretrained.PretrainedModelError(path, "model_config", str(err)) from None
    params = liftnet_params(jax.tree.map(jnp.asarray, raw), model_config)
    try:
        _check_params(params, pretrained.BUNDLE_DIR)
    except ValueError as err:
        raise pretrained.PretrainedModelError(path, "<file>", str(err)) from None
    meta = {
        "step": int(manifest.get("training", {}).get("steps", 0)),
        "model_config": model_config,
        "workdir": str(pretrained.BUNDLE_DIR),
        "training": manifest.get("training", {}),
    }
    return params, meta


def _check_params(params: LiftNetParams, workdir: Path) -> None:
    expected = jax.eval_shape(lambda: liftnet.init(params.module, jax.random.key(0)))
    got = jax.tree.map(lambda a: a.shape, params.variables)
    want = jax.tree.map(lambda a: a.shape, expected)
    if got != want:
        raise ConfigError(
            f"{workdir}: the checkpoint's LiftNet parameters do not match its config.json "
            f"(model {params.model_config})"
        )
