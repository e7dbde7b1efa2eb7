"""The evaluation data of a dataset, read by its protocol's split: 2D poses and cameras for a
lifting model (`load_data`), image crops for a model that reads images (`load_image_data`)."""

from __future__ import annotations

from typing import Any

import ml_collections
import numpy as np

from epoch_jax.data import mocap, pipeline
from epoch_jax.data.errors import DatasetNotFoundError
from epoch_jax.evaluation.protocols import get_protocol


def load_data(config_data, split: str | None = None) -> dict[str, Any]:
    """Load the evaluation data of dataset `config_data.name` by its protocol.

    Args:
      config_data: the data config (`pipeline.default_data_config()` fields; a ConfigDict or
        a mapping). Its `split` field is ignored: the split is `split`.
      split: None for the protocol's split (`Protocol.split`: the test subjects / sequences;
        the whole file for mocap); else the loader's split ("train", "val", "test") or, for
        mocap, the npz's `split` value(s).

    Returns:
      `pipeline.make_lifting_data`'s dict with `report` (the pipeline's report: the split
      evaluated, drops by reason, and the loader's own under "loader"); for mocap also per-frame
      `sequence` and `subject` names (from the npz, so the table can break down by them).
    Raises:
      `epoch_jax.data.errors.DatasetNotFoundError` / `DatasetFormatError` from the loaders.
    """
    cfg = config_data.to_dict() if hasattr(config_data, "to_dict") else dict(config_data)
    # Unset options (None) and an empty path take `pipeline.default_data_config()`'s values;
    # without a path the mocap reader says "config.data.path unset" (below).
    cfg = {k: v for k, v in cfg.items() if v is not None and not (k == "path" and v == "")}
    protocol = get_protocol(pipeline.resolve_config(cfg)["name"])
    split = protocol.split if split in (None, "") else split
    if protocol.name == "mocap":
        if "path" not in cfg:
            raise DatasetNotFoundError(
                "mocap npz", "<config.data.path unset>", mocap.NPZ_LAYOUT, mocap.NPZ_SOURCE
            )
        # The pipeline maps a role to npz split names through `split[role]`; read the file's
        # names here so that "the whole file" can be asked for (every name present), and the
        # sequence names for the breakdowns (the same selection, so `seq_index` agrees).
        nan_policy = pipeline.resolve_config(cfg)["nan_policy"]  # as the pipeline will read it
        mo = mocap.load_npz(cfg["path"], split, nan_policy=nan_policy)
        names = tuple(sorted(set(mo.split.tolist()))) if split is None else split
        cfg["split"] = {"test": names}
        data, report = pipeline.make_lifting_data(cfg, "test", return_report=True)
        data["sequence"] = mo.seq_name[data["seq_index"]]
        data["subject"] = mo.subject[data["seq_index"]]
    else:
        cfg.pop("split", None)
        data, report = pipeline.make_lifting_data(cfg, split, return_report=True)
    loader_report = data.get("report")
    report = {**report, "split": "all" if split is None else split}
    data["report"] = report if loader_report is None else {**report, "loader": loader_report}
    return data


def load_image_data(config_data, split: str | None = None) -> dict[str, Any]:
    """Load an image dataset (`data.pipeline.IMAGE_DATASETS`) for a model that reads images
    (`evaluate.py --model=regnet|epoch`).

    Args:
      config_data: the data config (`configs/regnet.py`'s fields: `name`, `crop_size`,
        `path`, `image_root`, ...).
      split: None for the protocol's split.
    Returns:
      `data.pipeline.make_image_data`'s pytree (`image` (N, S, S, 3) uint8 crops, possibly lazy,
      `box`, `image_size`, `x2d` full-image px, `y3d` world mm, `cam` the ground-truth
      cameras) with `report`.

    Frames: a model that sees only the image knows its pose in its *own* camera's frame. Its
    prediction is mapped into the dataset's world through the ground-truth extrinsics
    (`camera.from_camera_frame(pred_camera_frame, cam)`), which makes every world-frame error
    of the protocol the camera-frame error (a rigid map; the root-relative metrics do not see
    the translation), the convention of Human3.6M's camera-frame MPJPE. The ground-truth
    camera only chooses the frame in which errors are reported; nothing of it enters the
    prediction.
    """
    cfg = config_data.to_dict() if hasattr(config_data, "to_dict") else dict(config_data)
    protocol = get_protocol(pipeline.resolve_image_config(cfg).name)
    if protocol.name not in pipeline.IMAGE_DATASETS:
        raise ValueError(
            f"dataset {protocol.name!r} has no images here: expected one of "
            f"{pipeline.IMAGE_DATASETS} for a model that reads images"
        )
    split = protocol.split if split in (None, "") else split
    data = pipeline.make_image_data(ml_collections.ConfigDict(cfg), split)
    data["report"] = {"split": split, "n_frames": int(np.shape(data["y3d"])[0])}
    return data
