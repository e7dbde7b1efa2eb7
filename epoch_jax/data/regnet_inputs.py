"""LiftNet's data from a RegNet run's estimates (`--config.data.input=regnet`).

The paper's "Pred" rows train and evaluate LiftNet on what RegNet estimates from the images:
its 2D pose and its camera, instead of labelled 2D through the calibrated rig. Here a split of
the RegNet run's own image dataset (its `config.json` data block: the synthetic image set by
default, Human3.6M images with `data.image_root`) goes through the trained RegNet once
(`end_to_end.regnet_from_crops`, jitted, fixed-size batches) and becomes lifting data:

    x2d  (N, 17, 2)  RegNet's 2D pose, full-image px
    cam  Camera (N,) RegNet's camera as a full-image pixel camera (`end_to_end.full_image_camera`)
    y3d  (N, 17, 3)  the ground-truth pose, mm, expressed in the *estimated* camera's world

`y3d` is only read by the metrics (and the supervised baseline). LiftNet lifts into the world
of the camera it is given, so the ground truth is carried into that world through the camera
frame, `from_camera_frame(to_camera_frame(y_gt, cam_gt), cam_pred)`: a rigid map, so a
world-frame error against it is the camera-frame error, the usual convention for estimated
cameras. The "data" bone-ratio prior reads these poses too; ratios do not change under a
rigid map.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import jax
import ml_collections
import numpy as np

from epoch_jax import camera

INPUTS = ("gt", "regnet")  # config.data.input
DEFAULT_BATCH_SIZE = 64

_log = logging.getLogger(__name__)


def _regnet_run_data_config(workdir: Path) -> ml_collections.ConfigDict:
    from epoch_jax.training import loop

    run = loop.read_run_config(workdir)
    if run is None:
        raise FileNotFoundError(f"{workdir / loop.CONFIG_FILE}: no run config in this workdir")
    if run.get("model") != "regnet":
        raise ValueError(f"{workdir} holds a run of model {run.get('model')!r}, not 'regnet'")
    return ml_collections.ConfigDict(run["config"]["data"])


def lifting_data(
    regnet_workdir: str | os.PathLike,
    split: str,
    *,
    batch_size: int = DEFAULT_BATCH_SIZE,
    progress: bool = False,
) -> dict:
    """Lifting data `{"x2d", "y3d", "cam"}` (module docstring) for one split of a RegNet run's
    image dataset.

    Raises:
      ValueError: `regnet_workdir` is empty or not a RegNet run.
      FileNotFoundError: no run config or no checkpoint there.
    """
    from tqdm.auto import tqdm

    from epoch_jax import end_to_end
    from epoch_jax.data import images

    if not str(regnet_workdir):
        raise ValueError(
            "config.data.regnet_workdir: input 'regnet' needs a RegNet run (python train.py "
            "--model=regnet --workdir=DIR, then --config.data.regnet_workdir=DIR)"
        )
    workdir = Path(regnet_workdir)
    data_config = _regnet_run_data_config(workdir)
    params, meta = end_to_end.load_regnet(workdir)
    data = images.make_image_data(data_config, split)
    n = len(data["y3d"])
    if n == 0:
        raise ValueError(f"{workdir}: the RegNet run's {split!r} split has no images")
    batch_size = max(1, min(int(batch_size), n))
    fn = jax.jit(end_to_end.regnet_from_crops)
    x2d, y3d, cams = [], [], []
    bar = tqdm(total=n, desc=f"RegNet estimates ({split})", unit="img", disable=not progress)
    for start in range(0, n, batch_size):
        idx = np.arange(start, min(start + batch_size, n))
        m = len(idx)
        idx = np.concatenate([idx, np.full(batch_size - m, idx[-1])])  # one compilation
        cam_gt = jax.tree.map(lambda a, idx=idx: np.asarray(a)[idx], data["cam"])
        out = fn(
            np.asarray(data["image"][idx]),
            np.asarray(data["box"])[idx],
            np.asarray(data["image_size"])[idx],
            params,
        )
        gt = camera.from_camera_frame(camera.to_camera_frame(data["y3d"][idx], cam_gt), out.cam)
        x2d.append(np.asarray(out.x2d)[:m])
        y3d.append(np.asarray(gt)[:m])
        cams.append(jax.tree.map(lambda a, m=m: np.asarray(a)[:m], out.cam))
        bar.update(m)
    bar.close()
    cam = jax.tree.map(lambda *a: np.concatenate(a).astype(np.float32), *cams)
    _log.info("RegNet inputs: %d %s poses from %s (step %s)", n, split, workdir, meta.get("step"))
    return {
        "x2d": np.concatenate(x2d).astype(np.float32),
        "y3d": np.concatenate(y3d).astype(np.float32),
        "cam": cam,
    }
