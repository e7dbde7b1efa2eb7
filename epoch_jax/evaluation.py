"""Evaluation: a lifting model on a dataset -> the metrics tables of the papers, JSON and PNGs.

The core is model-agnostic: `evaluate(predict_fn, data, protocol)` runs a jitted
`predict_fn(x2d, cam) -> y3d` over the dataset in fixed-size batches (the last one padded, so
it compiles once), computes the per-sample metrics of `pose_metrics` in the same jitted step,
and reduces them overall, per joint set and per group (action, subject, sequence, activity).
LiftNet's training validation calls `pose_metrics` too, so training and `evaluate.py` report
the same numbers.

Frame. `data["y3d"]` and the prediction are both in the canonical world frame (mm, z up):
LiftNet returns world-frame poses and every loader stores world-frame ground truth. All
metrics root-centre (or Procrustes-align) both poses first, so they compare root-relative
poses *in one frame*. A rigid map applied to both (world -> camera, `Xc = R X + t`) leaves every
per-joint distance unchanged, so these are also the camera-frame numbers of the papers. Never
compare a world-frame prediction with a camera-frame ground truth: root-relative errors are
not invariant to a rotation applied to only one of the poses.

Conventions (the `Protocol` of each dataset; see `PROTOCOLS`):
- MPJPE: root-relative (pelvis), mean over the joint set (Human3.6M protocol #1).
- N-MPJPE: root-centred, the prediction scaled by the norm ratio s = ||g||_F / ||p||_F
  (`n_scale="frobenius"`): ElePose's evaluation, the protocol the EPOCH paper follows
  (`../shared/reference/prior-work-elepose.md` §1.10). `n_mpjpe_lstsq` is Rhodin's
  least-squares scale s = <p,g>/<p,p>, reported beside it.
- PA-MPJPE: similarity Procrustes with proper rotations only (no reflections).
- PCK@150 mm and AUC over 0:5:150 mm: root-centred, no scale (MPI-INF-3DHP's official
  protocol); N-PCK / N-AUC: with the `n_scale` scale (ElePose; the paper's "N-PCK" and
  "AUC" columns). A joint counts as correct when its error is *strictly* below the threshold,
  so even a perfect prediction has PCK 0 at the 0 mm threshold and an AUC of 100 * 30/31.
- MPI-INF-3DHP joint sets: "17" (all 17 joints incl. the zero-error root, the unmodified
  `mpii_get_pck_auc_joint_groups.m` and ElePose; the default, as the paper's table) and "14"
  (no pelvis, spine, head; the P-STMO/PoseFormerV2 variant). Both are reported.
- Overall numbers are means over frames; `breakdown_means` gives the unweighted mean over
  groups (e.g. VideoPose3D's "action-wise average" on Human3.6M).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
import types
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from epoch_jax import camera, metrics, skeleton
from epoch_jax.data.mpi_inf_3dhp import ACTIVITY_NAMES as MPI_INF_3DHP_ACTIVITIES

METRIC_NAMES: tuple[str, ...] = (
    "mpjpe", "n_mpjpe", "n_mpjpe_lstsq", "pa_mpjpe", "pck", "auc", "n_pck", "n_auc",
)  # fmt: skip
# Headline units: errors in mm, PCK / AUC in percent.
METRIC_UNITS = types.MappingProxyType(
    {m: "%" if m.endswith(("pck", "auc")) else "mm" for m in METRIC_NAMES}
)
METRIC_LABELS = types.MappingProxyType(
    {
        "mpjpe": "MPJPE",
        "n_mpjpe": "N-MPJPE",
        "n_mpjpe_lstsq": "N-MPJPE(lsq)",
        "pa_mpjpe": "PA-MPJPE",
        "pck": "PCK@150",
        "auc": "AUC",
        "n_pck": "N-PCK@150",
        "n_auc": "N-AUC",
    }
)
# Metrics where larger is better (used to pick the "worst" cases).
HIGHER_IS_BETTER = frozenset({"pck", "auc", "n_pck", "n_auc"})
# Per-joint error curves of the bar chart: label -> (per_joint_error align, scale).
PER_JOINT_ALIGNMENTS: tuple[tuple[str, str], ...] = (
    ("mpjpe", "root"),
    ("n_mpjpe", "scale"),
    ("pa_mpjpe", "procrustes"),
)
DEFAULT_BATCH_SIZE = 1024
# Frames per metric evaluation inside a jitted program. jaxlib 0.10.2's CPU LAPACK kernels
# (the SVD and LU of PA-MPJPE) split a large batch over XLA's intra-op thread pool and block
# waiting for the pieces; two such calls running at once on a 2-core machine (a pool of 2
# threads) wait on each other forever. Measured here (2 cores): a 1024-frame step hangs
# within ~30 calls, 512-frame steps ran 400 calls and 128..256-frame steps 1500+ calls without
# a hang. Metrics therefore run over chunks of this many frames (`jax.lax.map`, one chunk at a
# time); on GPU the loop costs a few sequential iterations per batch.
METRIC_CHUNK = 128

# MPI-INF-3DHP test scenes (Mehta et al. 2017): TS1-2 green screen, TS3-4 studio without
# green screen, TS5-6 outdoor.
MPI_INF_3DHP_SCENES = types.MappingProxyType(
    {"TS1": "GS", "TS2": "GS", "TS3": "noGS", "TS4": "noGS", "TS5": "Outdoor", "TS6": "Outdoor"}
)

JOINTS_ALL: tuple[int, ...] = tuple(range(skeleton.NUM_JOINTS))


# ----------------------------------------------------------------------------- protocols
def _label_identity(value) -> str:
    return str(value)


def _label_h36m_action(value) -> str:
    """'Directions 1' -> 'Directions': the two takes of an action form one group."""
    return re.sub(r"[\s_]+\d+$", "", str(value))


def _label_camera(value) -> str:
    return f"camera {value}"


def _label_3dhp_sequence(value) -> str:
    """1 / 'TS1' / b'TS1' -> 'TS1'."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, (int, np.integer)):
        return f"TS{int(value)}"
    return str(value)


def _label_3dhp_activity(value) -> str:
    if isinstance(value, (int, np.integer, float, np.floating)):
        return MPI_INF_3DHP_ACTIVITIES.get(int(value), str(int(value)))
    return str(value)


def _label_3dhp_scene(value) -> str:
    sequence = _label_3dhp_sequence(value)
    return MPI_INF_3DHP_SCENES.get(sequence, sequence)


@dataclasses.dataclass(frozen=True)
class Group:
    """One breakdown: `name` of the table, the data field it reads, and how values are named."""

    name: str
    key: str
    label: Callable[[Any], str] = _label_identity


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How one dataset is evaluated (hashable, so it can be a static jit argument).

    Attributes:
      name: the dataset name of `evaluate.py --dataset`.
      description: one line naming the test set and the reference protocol.
      split: the split to evaluate by default (None: the whole file).
      table: metrics printed in the table, in order (`METRIC_NAMES`); all are computed.
      joint_sets: (name, H36M joint indices) pairs; the first is the default (headline).
      groups: the breakdowns (fields of the data that are absent are skipped).
      primary: the metric that ranks the worst / median cases of the picture.
      n_scale: the scale of N-MPJPE / N-PCK / N-AUC (`metrics.optimal_scale`).
      allow_reflection: PA-MPJPE with improper rotations (ElePose's MATLAB port does).
      pck_threshold: mm.
      auc_thresholds: mm.
    """

    name: str
    description: str
    split: str | None
    table: tuple[str, ...]
    joint_sets: tuple[tuple[str, tuple[int, ...]], ...] = (("17", JOINTS_ALL),)
    groups: tuple[Group, ...] = ()
    primary: str = "pa_mpjpe"
    n_scale: str = "frobenius"
    allow_reflection: bool = False
    pck_threshold: float = metrics.PCK_THRESHOLD_MM
    auc_thresholds: tuple[float, ...] = tuple(float(t) for t in metrics.AUC_THRESHOLDS_MM)

    def __post_init__(self):
        for m in (*self.table, self.primary):
            if m not in METRIC_NAMES:
                raise ValueError(f"Protocol {self.name}: unknown metric {m!r}; know {METRIC_NAMES}")
        if not self.joint_sets:
            raise ValueError(f"Protocol {self.name}: joint_sets: expected at least one set")

    @property
    def default_joint_set(self) -> str:
        return self.joint_sets[0][0]

    @property
    def metric_options(self) -> MetricOptions:
        """What the metrics depend on (the jit cache key: protocols that agree share one
        compilation)."""
        return MetricOptions(
            self.joint_sets,
            self.n_scale,
            self.allow_reflection,
            self.pck_threshold,
            self.auc_thresholds,
        )


@dataclasses.dataclass(frozen=True)
class MetricOptions:
    """The metric settings of a `Protocol` (see there)."""

    joint_sets: tuple[tuple[str, tuple[int, ...]], ...]
    n_scale: str
    allow_reflection: bool
    pck_threshold: float
    auc_thresholds: tuple[float, ...]
    chunk: int | None = METRIC_CHUNK  # frames per metric evaluation (`METRIC_CHUNK`)


_MPI_14 = tuple(skeleton.MPI_INF_3DHP_14_JOINTS_H36M)
_ERRORS = ("pa_mpjpe", "n_mpjpe", "mpjpe")

PROTOCOLS: Mapping[str, Protocol] = types.MappingProxyType(
    {
        "h36m": Protocol(
            name="h36m",
            description="Human3.6M test subjects S9, S11, all cameras (ElePose / EPOCH "
            "protocol): MPJPE, N-MPJPE, PA-MPJPE on 17 joints, overall and per action",
            split="test",
            table=_ERRORS,
            groups=(Group("action", "action", _label_h36m_action), Group("subject", "subject")),
        ),
        "mpi_inf_3dhp": Protocol(
            name="mpi_inf_3dhp",
            description="MPI-INF-3DHP test set TS1-TS6, valid frames, univ_annot3 (Mehta et "
            "al. 2017; ElePose): PCK@150 mm, AUC 0:5:150 mm, N-PCK, PA-MPJPE per sequence "
            "and activity; joint set 17 (all, incl. root; the paper's table) and 14",
            split="test",
            table=("pa_mpjpe", "n_pck", "n_auc", "pck", "auc", "mpjpe"),
            joint_sets=(("17", JOINTS_ALL), ("14", _MPI_14)),
            groups=(
                Group("sequence", "sequence", _label_3dhp_sequence),
                Group("scene", "sequence", _label_3dhp_scene),
                Group("activity", "activity", _label_3dhp_activity),
            ),
        ),
        "3dpw": Protocol(
            name="3dpw",
            description="3DPW test set (generalisation, unseen data): PA-MPJPE on the "
            "17 H36M joints",
            split="test",
            table=_ERRORS,
            groups=(Group("sequence", "sequence"),),
        ),
        "mocap": Protocol(
            name="mocap",
            description="mocap npz, 3D poses rendered to 2D through a camera rig "
            "(config.data.rig: the Human3.6M cameras or random ones): PA-MPJPE, N-MPJPE, "
            "MPJPE on 17 joints; the whole file unless a split is named",
            split=None,
            table=_ERRORS,
            groups=(
                Group("sequence", "sequence"),
                Group("subject", "subject"),
                Group("camera", "camera_index", _label_camera),
            ),
        ),
        "synthetic_images": Protocol(
            name="synthetic_images",
            description="procedural synthetic images (`data.synthetic_images`, its val "
            "split): RegNet / EPOCH from the image, PA-MPJPE, N-MPJPE, MPJPE on 17 joints "
            "(camera-frame errors, see `load_image_data`)",
            split="val",
            table=_ERRORS,
        ),
        "synthetic": Protocol(
            name="synthetic",
            description="procedural synthetic poses (the embedded default data, its held-out "
            "test split): PA-MPJPE, N-MPJPE, MPJPE on 17 joints",
            split="test",
            table=_ERRORS,
        ),
    }
)


def plural(noun: str, count: int) -> str:
    """'activity' -> 'activities', 'action' -> 'actions' (unchanged for a count of 1)."""
    if count == 1:
        return noun
    if noun.endswith("y") and noun[-2:-1] not in tuple("aeiou"):
        return noun[:-1] + "ies"
    return noun + "s"


_INPUT_2D = {
    "gt": "the dataset's ground-truth 2D",
    "cpn": "CPN 2D detections",
    "projected": "the 3D ground truth projected through its cameras",
}


def describe_run(
    name: str,
    config_data,
    *,
    split: str | None = None,
    input: str = "gt",
    model: str = "liftnet",
) -> str:
    """The protocol line of what was actually run: the dataset and split, where the 2D and
    the cameras came from (the rig or random cameras for rendered data, the dataset's or
    RegNet's), then the protocol's metrics.

    Args:
      name: the dataset (a key of `PROTOCOLS`).
      config_data: the data config evaluated (`pipeline.default_data_config()` fields).
      split: the split evaluated ("all": the whole mocap file); None: the protocol's.
      input: "gt" (2D from the data) or "pred" (RegNet's 2D and camera from the image).
      model: the evaluated model (`evaluate.py --model`).
    """
    from epoch_jax.data import pipeline

    protocol = get_protocol(name)
    given = config_data.to_dict() if hasattr(config_data, "to_dict") else dict(config_data)
    cfg = pipeline.resolve_config(
        {k: v for k, v in given.items() if v is not None} | {"name": name}
    )
    split = split or protocol.split or "all"
    if model == "regnet":
        source = "RegNet's own 3D pose from the image"
    elif model == "epoch" or input == "pred":
        source = "2D pose and camera estimated by RegNet from the image, lifted by LiftNet"
    else:
        rig = pipeline.rig_of(cfg)
        if rig == "h36m":
            source = (
                f"2D rendered through the Human3.6M camera rig ({cfg['rig_subject']}'s four "
                "cameras) from the 3D ground truth"
            )
        elif rig == "random":
            source = (
                f"2D rendered through random cameras ({cfg['cameras_per_pose']} per pose) "
                "from the 3D ground truth"
            )
        elif name == "3dpw":  # it publishes no 17-joint 2D (`data.pw3d`)
            source = f"2D: {_INPUT_2D['projected']}"
        else:
            kind = cfg.get("input_2d") or "gt"
            source = f"2D: {_INPUT_2D.get(kind, repr(kind))}"
        noisy = {k: v for k, v in dict(cfg.get("camera_noise") or {}).items() if v}
        cams = "the dataset's" if rig is None else "the rendering ones"
        if noisy:
            cams = "perturbed (" + ", ".join(f"{k}={v}" for k, v in sorted(noisy.items())) + ")"
        source += f"; cameras given to the model: {cams}"
    if model == "oracle":
        source += "; model: the oracle (returns the ground truth)"
    return f"{protocol.description}. Run: split {split}, {source}"


def get_protocol(name: str) -> Protocol:
    """The protocol of dataset `name` (a key of `PROTOCOLS`)."""
    if name not in PROTOCOLS:
        raise ValueError(f"dataset: expected one of {sorted(PROTOCOLS)}, got {name!r}")
    return PROTOCOLS[name]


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
    from epoch_jax.data import mocap, pipeline
    from epoch_jax.data.errors import DatasetNotFoundError

    cfg = config_data.to_dict() if hasattr(config_data, "to_dict") else dict(config_data)
    # Unset options (None) and an empty path take the loaders' defaults; without a path the
    # loaders say "config.data.path unset" rather than "not found at '.'".
    cfg = {k: v for k, v in cfg.items() if v is not None and not (k == "path" and v == "")}
    protocol = get_protocol(cfg.get("name", "synthetic"))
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
    from epoch_jax.data import pipeline

    cfg = config_data.to_dict() if hasattr(config_data, "to_dict") else dict(config_data)
    protocol = get_protocol(cfg.get("name", "synthetic_images"))
    if protocol.name not in pipeline.IMAGE_DATASETS:
        raise ValueError(
            f"dataset {protocol.name!r} has no images here: expected one of "
            f"{pipeline.IMAGE_DATASETS} for a model that reads images"
        )
    split = protocol.split if split in (None, "") else split
    data = pipeline.make_image_data(ml_collections.ConfigDict(cfg), split)
    data["report"] = {"split": split, "n_frames": int(np.shape(data["y3d"])[0])}
    return data


# ----------------------------------------------------------------------------- metrics
def pose_metrics(
    pred: jax.Array,
    gt: jax.Array,
    *,
    joints: Sequence[int] | None = None,
    n_scale: str = "frobenius",
    allow_reflection: bool = False,
    pck_threshold: float = metrics.PCK_THRESHOLD_MM,
    auc_thresholds=metrics.AUC_THRESHOLDS_MM,
    chunk: int | None = METRIC_CHUNK,
) -> dict[str, jax.Array]:
    """Every evaluation metric per sample: (..., J, 3), (..., J, 3) mm -> {name: (...)}.

    Both poses in the same frame (see the module docstring). Keys `METRIC_NAMES`: `mpjpe`,
    `n_mpjpe` (scale `n_scale`), `n_mpjpe_lstsq`, `pa_mpjpe` (mm) and `pck`, `auc` (no scale),
    `n_pck`, `n_auc` (scale `n_scale`) in percent. `joints` restricts every metric to a joint
    subset (H36M indices). Pure jnp; the keyword options are static under jit. More than
    `chunk` poses are evaluated `chunk` at a time (`METRIC_CHUNK`: avoids a jaxlib CPU
    deadlock of large batched SVDs); None evaluates all at once.
    """
    fn = functools.partial(
        _pose_metrics,
        joints=None if joints is None else tuple(joints),
        n_scale=n_scale,
        allow_reflection=allow_reflection,
        pck_threshold=pck_threshold,
        auc_thresholds=auc_thresholds,
    )
    return map_chunks(fn, (pred, gt), chunk)


def _pose_metrics(pred, gt, *, joints, n_scale, allow_reflection, pck_threshold, auc_thresholds):
    kw = {"joints": joints}
    return {
        "mpjpe": metrics.mpjpe(pred, gt, **kw),
        "n_mpjpe": metrics.n_mpjpe(pred, gt, scale=n_scale, **kw),
        "n_mpjpe_lstsq": metrics.n_mpjpe(pred, gt, scale="lstsq", **kw),
        "pa_mpjpe": metrics.pa_mpjpe(pred, gt, allow_reflection=allow_reflection, **kw),
        "pck": metrics.pck(pred, gt, threshold=pck_threshold, **kw),
        "auc": metrics.auc(pred, gt, thresholds=auc_thresholds, **kw),
        "n_pck": metrics.pck(pred, gt, threshold=pck_threshold, scale=n_scale, **kw),
        "n_auc": metrics.auc(pred, gt, thresholds=auc_thresholds, scale=n_scale, **kw),
    }


def map_chunks(fn: Callable, poses: tuple[jax.Array, ...], chunk: int | None):
    """Apply `fn` to (..., J, 3) pose arrays `chunk` poses at a time; same result as `fn`.

    The leading dimensions of `poses` broadcast and are flattened; the last chunk is padded
    with copies of the last pose (dropped again). `fn` maps (C, J, 3) arrays to a pytree of
    (C, ...) arrays; the result has the leading dimensions of `poses` in front.
    """
    poses = jnp.broadcast_arrays(*(jnp.asarray(p) for p in poses))
    lead, tail = poses[0].shape[:-2], poses[0].shape[-2:]
    n = math.prod(lead)
    if chunk is None or n <= chunk:
        return fn(*poses)
    if chunk < 1:
        raise ValueError(f"chunk: expected a positive integer or None, got {chunk}")
    num = -(-n // chunk)
    flat = [p.reshape(n, *tail) for p in poses]
    padded = [jnp.pad(p, ((0, num * chunk - n), (0, 0), (0, 0)), mode="edge") for p in flat]
    out = jax.lax.map(lambda ps: fn(*ps), tuple(p.reshape(num, chunk, *tail) for p in padded))
    return jax.tree.map(
        lambda a: a.reshape(num * chunk, *a.shape[2:])[:n].reshape(*lead, *a.shape[2:]), out
    )


def pck_curve(pred, gt, thresholds, *, scale=None, joints=None) -> jax.Array:
    """PCK at each threshold: (..., J, 3) x2, (T,) mm -> (..., T) percent (`metrics.pck`)."""
    thresholds = jnp.asarray(thresholds, jnp.float32)
    fn = lambda t: metrics.pck(pred, gt, threshold=t, scale=scale, joints=joints)
    return jnp.moveaxis(jax.vmap(fn)(thresholds), 0, -1)


def protocol_metrics(
    pred, gt, protocol: Protocol | MetricOptions, *, chunk: int | None = METRIC_CHUNK
) -> dict[str, dict[str, jax.Array]]:
    """`pose_metrics` for every joint set of `protocol`: (B, J, 3) x2 -> {set: {metric: (B,)}}."""
    return {
        name: pose_metrics(
            pred,
            gt,
            joints=joints,
            n_scale=protocol.n_scale,
            allow_reflection=protocol.allow_reflection,
            pck_threshold=protocol.pck_threshold,
            auc_thresholds=np.asarray(protocol.auc_thresholds),
            chunk=chunk,
        )
        for name, joints in protocol.joint_sets
    }


# ----------------------------------------------------------------------------- batching
def _num_frames(data: Mapping) -> int:
    if "y3d" not in data:
        raise ValueError(f"data: expected a 'y3d' (N, 17, 3) field, got keys {sorted(data)}")
    y3d = data["y3d"]
    if np.ndim(y3d) != 3 or np.shape(y3d)[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"data['y3d']: expected shape (N, 17, 3), got {np.shape(y3d)}")
    return int(np.shape(y3d)[0])


def _take(tree, index):
    # Index first: a lazy image set (`data.images.ImageCrops`) reads only these frames.
    return jax.tree.map(lambda a: np.asarray(a[index]), tree)


def _batches(n: int, batch_size: int):
    """Yield (index array of length batch_size, number of real rows): the last batch repeats
    its final frame so every batch has one shape (one compilation)."""
    for start in range(0, n, batch_size):
        stop = min(start + batch_size, n)
        index = np.minimum(np.arange(start, start + batch_size), n - 1)
        yield index, stop - start


@functools.partial(jax.jit, static_argnames=("options",))
def _eval_step(fn, inputs, gt, weight, options: MetricOptions):
    """One batch: predict, then (chunk by chunk, see `METRIC_CHUNK`) every metric of the
    protocol per frame and the weighted sums of the per-joint errors and PCK curves
    (`weight` (B,) is 0 on padding rows)."""
    pred = fn(*inputs)
    if pred.shape != gt.shape:
        raise ValueError(
            f"predict_fn: expected a (B, J, 3) = {tuple(gt.shape)} world-mm output, got "
            f"{tuple(pred.shape)}"
        )
    pred = pred.astype(jnp.float32)
    gt = gt.astype(jnp.float32)

    def chunk_metrics(pred, gt, weight):
        # (C, ...) per-frame values; the weighted ones are summed over the batch below.
        weight = weight[:, 0, 0]  # carried as a broadcast "pose" to share the chunking

        def weighted(x):
            return weight.reshape(-1, *([1] * (x.ndim - 1))) * x

        sums = {
            "per_joint": {
                name: weighted(
                    metrics.per_joint_error(pred, gt, align=align, scale=options.n_scale)
                )
                for name, align in PER_JOINT_ALIGNMENTS
            },
            "pck_curve": {},
            "n_pck_curve": {},
        }
        for name, joints in options.joint_sets:
            curve = pck_curve(pred, gt, options.auc_thresholds, joints=joints)
            n_curve = pck_curve(
                pred, gt, options.auc_thresholds, scale=options.n_scale, joints=joints
            )
            sums["pck_curve"][name] = weighted(curve)
            sums["n_pck_curve"][name] = weighted(n_curve)
        return protocol_metrics(pred, gt, options, chunk=None), sums

    per_frame, sums = map_chunks(chunk_metrics, (pred, gt, weight[:, None, None]), options.chunk)
    return pred, per_frame, jax.tree.map(lambda a: jnp.sum(a, axis=0), sums)


def evaluate(
    predict_fn: Callable[..., jax.Array],
    data: Mapping[str, Any],
    protocol: Protocol | str,
    *,
    batch_size: int = DEFAULT_BATCH_SIZE,
    input_keys: Sequence[str] = ("x2d", "cam"),
    progress: bool = False,
    keep_predictions: bool = True,
    meta: Mapping[str, Any] | None = None,
    metric_chunk: int | None = METRIC_CHUNK,
) -> dict[str, Any]:
    """Evaluate a lifting model on a dataset by the dataset's protocol.

    Args:
      predict_fn: `predict_fn(x2d, cam) -> y3d`, (B, 17, 2) px and a `Camera` with batch (B,)
        -> (B, 17, 3) world mm; pure and traceable (it is jitted here). Pass a
        `jax.tree_util.Partial` to give it arrays (network parameters) as traced arguments
        rather than compile-time constants.
      data: `pipeline.make_lifting_data` output: `y3d` (N, 17, 3) world mm, the fields named
        by `input_keys` (default `x2d` (N, 17, 2) px and `cam`), optional group fields
        (`action`, `subject`, `sequence`, `activity`), optional `valid` (N,) bool (frames
        with False are not evaluated and are counted) and `report`.
      protocol: a `Protocol` or a key of `PROTOCOLS`.
      batch_size: frames per jitted call; the last batch is padded (with copies of its last
        frame) to this size, so every call has one shape and the step compiles once per
        (predict_fn, batch_size, metric options).
      input_keys: the data fields passed positionally to `predict_fn` (e.g. `("y3d",)` for
        an oracle that sees the ground truth).
      progress: show a tqdm bar over the frames (on stderr).
      keep_predictions: keep the (N, 17, 3) predictions in `per_sample` (for the pictures).
      meta: extra JSON-able fields copied into the result (model, input, workdir, ...).
      metric_chunk: frames per metric evaluation inside a batch (`METRIC_CHUNK`; None: the
        whole batch at once).

    Returns:
      A dict: the JSON summary (`SUMMARY_SCHEMA`, `json_summary`) and `per_sample`
      (numpy arrays: `index` (N,) into `data`, `pred`, and every metric of the default joint
      set, (N,)).
    """
    protocol = get_protocol(protocol) if isinstance(protocol, str) else protocol
    if batch_size < 1:
        raise ValueError(f"batch_size: expected a positive integer, got {batch_size}")
    n_total = _num_frames(data)
    for key in input_keys:
        if key not in data:
            raise ValueError(f"input_keys: data has no field {key!r}; it has {sorted(data)}")
    valid = np.ones(n_total, bool) if data.get("valid") is None else np.asarray(data["valid"])
    if valid.shape != (n_total,) or valid.dtype != bool:
        raise ValueError(f"data['valid']: expected (N,) = ({n_total},) bool, got {valid.shape}")
    index_all = np.flatnonzero(valid)
    n = int(index_all.size)
    if n == 0:
        raise ValueError(f"data: no frames to evaluate ({n_total} frames, none valid)")

    fn = (
        predict_fn
        if isinstance(predict_fn, jax.tree_util.Partial)
        else jax.tree_util.Partial(predict_fn)
    )
    inputs_all = tuple(data[k] for k in input_keys)
    gt_all = np.asarray(data["y3d"], np.float32)
    options = dataclasses.replace(protocol.metric_options, chunk=metric_chunk)
    preds, per_frame, sums = [], [], []

    def collect(out, count):
        pred, metrics_b, sums_b = jax.device_get(out)
        preds.append(pred[:count] if keep_predictions else None)
        per_frame.append(jax.tree.map(lambda a: a[:count], metrics_b))
        sums.append(sums_b)

    bar = _progress_bar(n, protocol.name, progress)
    pending = None
    try:
        for local, count in _batches(n, batch_size):
            index = index_all[local]
            weight = (np.arange(batch_size) < count).astype(np.float32)
            out = _eval_step(fn, _take(inputs_all, index), gt_all[index], weight, options)
            # Fetch the previous batch while this one runs: the device never waits for the
            # host, and the bar follows the computation, not the dispatch.
            if pending is not None:
                collect(*pending)
                bar.update(pending[1])
            pending = (out, count)
        collect(*pending)
        bar.update(pending[1])
    finally:
        bar.close()
    per_set = jax.tree.map(lambda *a: np.concatenate(a), *per_frame)
    sums = jax.tree.map(lambda *a: np.sum(a, axis=0, dtype=np.float64), *sums)
    means = jax.tree.map(lambda a: a / n, sums)

    results = _summarize(per_set, means, data, index_all, protocol)
    results["n_frames_total"] = n_total
    results["n_frames_invalid"] = n_total - n
    if meta:
        results.update({k: _to_json(v) for k, v in meta.items()})
    default = per_set[protocol.default_joint_set]
    per_sample = {"index": index_all, **{m: default[m] for m in METRIC_NAMES}}
    if keep_predictions:
        per_sample["pred"] = np.concatenate(preds)
    results["per_sample"] = per_sample
    return results


def _progress_bar(total: int, name: str, enabled: bool):
    from tqdm.auto import tqdm  # imported here: only the CLI shows a bar

    return tqdm(total=total, desc=f"evaluate {name}", unit="frame", disable=not enabled)


# ----------------------------------------------------------------------------- reduction
def _means(per_sample: Mapping[str, np.ndarray]) -> dict[str, float]:
    return {m: float(np.mean(per_sample[m], dtype=np.float64)) for m in METRIC_NAMES}


def _summarize(per_set, means, data, index_all, protocol: Protocol) -> dict[str, Any]:
    """The JSON summary from the per-frame metrics and the means of the curves / per-joint
    errors."""
    default = per_set[protocol.default_joint_set]
    thresholds = [float(t) for t in protocol.auc_thresholds]
    joint_sets = {}
    for name, joints in protocol.joint_sets:
        joint_sets[name] = {
            "joints": [skeleton.JOINT_NAMES[j] for j in joints],
            **_means(per_set[name]),
            "pck_curve": {
                "thresholds_mm": thresholds,
                "pck": means["pck_curve"][name].tolist(),
                "n_pck": means["n_pck_curve"][name].tolist(),
            },
        }
    breakdowns, breakdown_means, skipped = {}, {}, []
    for group in protocol.groups:
        if group.key not in data or data[group.key] is None:
            skipped.append(group.name)
            continue
        values = np.asarray(data[group.key])[index_all]
        if values.shape != index_all.shape:
            raise ValueError(
                f"data[{group.key!r}]: expected shape ({len(index_all)},) of group values, "
                f"got {np.shape(data[group.key])}"
            )
        # Label each unique value once (cheap for 500k frames), in the values' natural order
        # (activity codes 1..7, TS1..TS6), merging values with one label (the two takes of a
        # Human3.6M action); then per-label sums with bincount.
        uniques, inverse = np.unique(values, return_inverse=True)
        order = sorted(range(len(uniques)), key=lambda i: _natural_key(str(uniques[i])))
        labels = list(dict.fromkeys(group.label(uniques[i]) for i in order))
        label_id = {label: i for i, label in enumerate(labels)}
        frame_ids = np.array([label_id[group.label(u)] for u in uniques])[inverse.reshape(-1)]
        counts = np.bincount(frame_ids, minlength=len(labels))
        group_sums = {
            m: np.bincount(frame_ids, weights=default[m].astype(np.float64), minlength=len(labels))
            for m in METRIC_NAMES
        }
        table = {
            label: {
                "n_frames": int(counts[i]),
                **{m: float(group_sums[m][i] / counts[i]) for m in METRIC_NAMES},
            }
            for i, label in enumerate(labels)
        }
        breakdowns[group.name] = table
        breakdown_means[group.name] = {
            m: float(np.mean([g[m] for g in table.values()])) for m in METRIC_NAMES
        }
    return {
        "dataset": protocol.name,
        "protocol": protocol.description,
        "split": protocol.split,
        "n_frames": int(index_all.size),
        "joint_set": protocol.default_joint_set,
        "joints": joint_sets[protocol.default_joint_set]["joints"],
        **_means(default),
        "units": dict(METRIC_UNITS),
        "joint_sets": joint_sets,
        "pck_curve": joint_sets[protocol.default_joint_set]["pck_curve"],
        "per_joint": {
            "joint_names": list(skeleton.JOINT_NAMES),
            **{name: means["per_joint"][name].tolist() for name, _ in PER_JOINT_ALIGNMENTS},
        },
        "breakdowns": breakdowns,
        "breakdown_means": breakdown_means,
        "breakdowns_missing": skipped,
        "conventions": {
            "frame": "prediction and ground truth in the same (world) frame, root-relative",
            "root_joint": skeleton.JOINT_NAMES[skeleton.ROOT],
            "n_scale": protocol.n_scale,
            "pa_allow_reflection": protocol.allow_reflection,
            "pck_threshold_mm": protocol.pck_threshold,
            "pck_correct": "error < threshold (strict)",
        },
        "report": _to_json(data.get("report")),
    }


def _natural_key(s: str):
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", s)]


# ----------------------------------------------------------------------------- outputs
def json_summary(results: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON-able part of `evaluate`'s result (everything but `per_sample`)."""
    return {k: _to_json(v) for k, v in results.items() if k != "per_sample"}


def _to_json(value):
    if isinstance(value, Mapping):
        return {str(k): _to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return _to_json(value.tolist())
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None  # JSON has no NaN / inf
    if value is None or isinstance(value, (str, int, bool)):
        return value
    return str(value)


# Required top-level keys of `DIR/eval/<dataset>.json` and their JSON types (the schema the
# tests check; every metric in its unit of `units`).
SUMMARY_SCHEMA = types.MappingProxyType(
    {
        "dataset": str,
        "protocol": str,
        "n_frames": int,
        "joint_set": str,
        "joints": list,
        **dict.fromkeys(METRIC_NAMES, float),
        "units": dict,
        "joint_sets": dict,
        "pck_curve": dict,
        "per_joint": dict,
        "breakdowns": dict,
        "breakdown_means": dict,
        "conventions": dict,
    }
)


def check_summary(summary: Mapping[str, Any]) -> None:
    """Raise ValueError unless `summary` has every key of `SUMMARY_SCHEMA` with its type."""
    for key, kind in SUMMARY_SCHEMA.items():
        if key not in summary:
            raise ValueError(f"summary: missing key {key!r}")
        ok = isinstance(summary[key], kind) or (kind is float and isinstance(summary[key], int))
        if not ok:
            raise ValueError(
                f"summary[{key!r}]: expected {kind.__name__}, got {type(summary[key]).__name__}"
            )


def format_table(results: Mapping[str, Any], *, max_groups: int = 40) -> str:
    """A plain-text table: the headline metrics, every joint set, and the breakdowns."""
    protocol = get_protocol(results["dataset"])
    cols = protocol.table
    width = 28
    head = f"{'':<{width}}" + "".join(f"{METRIC_LABELS[m]:>13}" for m in cols) + f"{'frames':>9}"

    def row(label, m, n=None):
        frames = "" if n is None else str(n)
        return (
            f"{label[:width]:<{width}}" + "".join(f"{m[c]:>13.2f}" for c in cols) + f"{frames:>9}"
        )

    lines = [
        f"{results['dataset']}: {results['protocol']}",
        f"errors in mm, PCK / AUC in %; N-* scale: {protocol.n_scale}; overall: mean over frames",
        head,
    ]
    for name, m in results["joint_sets"].items():
        tag = " (default)" if name == results["joint_set"] else ""
        lines.append(row(f"all, {name} joints{tag}", m, results["n_frames"]))
    for group, table in results["breakdowns"].items():
        lines.append(f"per {group} ({results['joint_set']} joints):")
        for i, (label, m) in enumerate(table.items()):
            if i == max_groups:
                lines.append(f"  ... {len(table) - max_groups} more in the JSON")
                break
            lines.append(row("  " + label, m, m["n_frames"]))
        mean_label = f"  mean of {len(table)} {plural(group, len(table))}"
        lines.append(row(mean_label, results["breakdown_means"][group]))
    return "\n".join(lines)


def select_cases(
    per_sample: Mapping[str, np.ndarray], metric: str, *, worst: int = 4, median: int = 2
) -> list[tuple[str, int]]:
    """Pick the worst and the median frames by `metric`: [(label, row in per_sample)]."""
    values = np.asarray(per_sample[metric], np.float64)
    order = np.argsort(values, kind="stable")
    if metric not in HIGHER_IS_BETTER:
        order = order[::-1]  # worst first
    n = len(order)
    picked: list[tuple[str, int]] = []
    for k in range(min(worst, n)):
        picked.append((f"worst {k + 1}", int(order[k])))
    mid = n // 2
    for k, pos in enumerate(range(max(mid - median // 2, 0), min(mid - median // 2 + median, n))):
        if int(order[pos]) not in [i for _, i in picked]:
            picked.append((f"median {k + 1}", int(order[pos])))
    return picked


def write_outputs(
    results: Mapping[str, Any],
    data: Mapping[str, Any],
    out_dir,
    *,
    name: str | None = None,
    worst: int = 4,
    median: int = 2,
) -> dict[str, Path]:
    """Write `<name>.json` and the PNGs (per-joint errors, PCK curve, worst / median cases).

    Args:
      results: `evaluate`'s result (with `per_sample`, and `pred` in it for the case grid).
      data: the evaluated data (the 2D input, the ground truth and the cameras of the cases).
      out_dir: the folder, e.g. `workdir/eval`.
      name: file stem; the dataset name by default.
    Returns:
      {"json": ..., "per_joint": ..., "pck_curve": ..., "cases": ...} paths (no "cases"
      without predictions).
    """
    from epoch_jax import viz  # matplotlib only when pictures are written

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = name or results["dataset"]
    summary = json_summary(results)
    check_summary(summary)
    paths = {"json": out_dir / f"{name}.json"}
    paths["json"].write_text(json.dumps(summary, indent=1) + "\n")
    labels = {k: METRIC_LABELS[k] for k, _ in PER_JOINT_ALIGNMENTS}
    paths["per_joint"] = viz.per_joint_error_png(
        out_dir / f"{name}_per_joint.png",
        {labels[k]: np.asarray(results["per_joint"][k]) for k, _ in PER_JOINT_ALIGNMENTS},
        title=f"{name}: per-joint error ({results['n_frames']} frames)",
    )
    curve = results["pck_curve"]
    paths["pck_curve"] = viz.pck_curve_png(
        out_dir / f"{name}_pck.png",
        curve["thresholds_mm"],
        {"PCK": np.asarray(curve["pck"]), "N-PCK": np.asarray(curve["n_pck"])},
        title=f"{name}: PCK vs threshold ({results['joint_set']} joints)",
        mark=get_protocol(results["dataset"]).pck_threshold,
    )
    per_sample = results.get("per_sample", {})
    if "pred" in per_sample:
        metric = get_protocol(results["dataset"]).primary
        cases = select_cases(per_sample, metric, worst=worst, median=median)
        rows = np.array([i for _, i in cases])
        frames = np.asarray(per_sample["index"])[rows]
        gt = np.asarray(data["y3d"])[frames]
        azimuths = None
        if isinstance(data.get("cam"), camera.Camera):
            centers = np.asarray(_take(data["cam"], frames).center)
            azimuths = [viz.front_azimuth(g, c) for g, c in zip(gt, centers)]
        paths["cases"] = viz.lifted_grid_png(
            out_dir / f"{name}_cases.png",
            np.asarray(data["x2d"])[frames],
            np.asarray(per_sample["pred"])[rows],
            gt,
            titles=[
                f"{label}: {METRIC_LABELS[metric]} {per_sample[metric][r]:.1f}"
                f" {METRIC_UNITS[metric]} (frame {f})"
                for (label, r), f in zip(cases, frames)
            ],
            azimuths=azimuths,
        )
    return paths
