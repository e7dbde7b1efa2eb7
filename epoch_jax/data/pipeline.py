"""Datasets by name: lifting data (3D poses -> 2D through a camera rig) and RegNet's image sets.

`make_lifting_data(config_data, split)` is the one entry point. It dispatches on
`config_data.name`:
- "synthetic" (the default, no file needed): `synthetic.sample_poses` with `num_train` /
  `num_val` poses and a different seed per split, rendered through random cameras looking at
  the pelvis (`rig="random"`, the default for synthetic) or the four Human3.6M cameras.
- "mocap": `mocap.load_npz(path, split)`, the placement protocol
  (`render.place_sequences`), rendered through the Human3.6M rig (`rig="h36m"`, the default
  for mocap) or random cameras.
- "h36m", "mpi_inf_3dhp", "3dpw": the dataset loaders `epoch_jax.data.h36m`,
  `.mpi_inf_3dhp`, `.pw3d` (`load(config_data, split) -> dict` with the keys below), imported
  only when named.

The result is a dict of host numpy arrays with a common leading dimension M, ready for
`batching.EpochIterator`:
    x2d (M, 17, 2) px, y3d (M, 17, 3) world mm, cam: Camera (M,), image_size (M, 2),
    frame (M,) index of the 3D pose, camera_index (M,) index of the rig camera,
    seq_index (M,) sequence of the frame (mocap; the pose index for synthetic data).
Pose-camera pairs that cannot be rendered are dropped and reported (logged as a warning, and
returned with `return_report=True`).

`split` is a role ("train", "val", ...); `config_data.split[role]` names the dataset's split
for it (e.g. the mocap npz's "train" / "val"), the role itself when absent
(`splits.dataset_split`).

`make_image_data(config_data, split)` is the same entry point for RegNet's image sets
(`IMAGE_DATASETS`: `data.synthetic_images`, or the image readers of `data.images`).

Imports run one way: the pipeline imports the loaders, no loader imports the pipeline. The
real-dataset readers are imported by module name when `config_data.name` asks for one (a
registry, not a cycle workaround): a run on the synthetic or mocap data does not load the
readers' h5py, scipy.io and OpenCV image stack, and a test can stand a fake in for a reader
module (tests/test_pipeline.py).
"""

from __future__ import annotations

import importlib
import logging
import zlib
from collections.abc import Mapping
from typing import Any

import jax
import ml_collections
import numpy as np

from epoch_jax.data import augment, cameras, mocap, render, synthetic
from epoch_jax.data.splits import dataset_split
from epoch_jax.geometry import imaging, keypoints
from epoch_jax.geometry.camera import Camera
from epoch_jax.runtime.errors import ConfigError

log = logging.getLogger(__name__)

DATASETS: tuple[str, ...] = ("synthetic", "mocap", "h36m", "mpi_inf_3dhp", "3dpw")
RIGS: tuple[str, ...] = ("h36m", "random", "any")  # `config.data.rig` besides "auto"
# The real-dataset loaders by module name (`load(config_data, split) -> dict`), imported when
# `config.data.name` asks for one (module docstring).
_LOADER_MODULES = {
    "h36m": "epoch_jax.data.h36m",
    "mpi_inf_3dhp": "epoch_jax.data.mpi_inf_3dhp",
    "3dpw": "epoch_jax.data.pw3d",
}
# RegNet's image sets: (module, function(config_data, split) -> dict), imported the same way.
_IMAGE_READERS = {
    "synthetic_images": ("epoch_jax.data.synthetic_images", "make_image_set"),
    "h36m": ("epoch_jax.data.images", "load_h36m_images"),
    "mpi_inf_3dhp": ("epoch_jax.data.images", "load_3dhp_test_images"),
}
IMAGE_DATASETS: tuple[str, ...] = tuple(_IMAGE_READERS)
# Seed offsets that keep the splits' synthetic poses and cameras independent.
_SPLIT_IDS = {"train": 0, "val": 1, "test": 2}


def default_data_config() -> ml_collections.ConfigDict:
    """Every data field a model config includes as `config.data`."""
    cfg = ml_collections.ConfigDict()
    cfg.name = "synthetic"  # one of DATASETS
    cfg.path = ""  # dataset file / folder (mocap npz, dataset roots)
    # Dataset split name used for each role.
    cfg.split = ml_collections.ConfigDict({"train": "train", "val": "val", "test": "test"})
    cfg.val_split = "val"  # the role used for validation during training ("" or None: none)
    # "h36m", "random" (around the H36M geometry), "any" (cameras as people have them:
    # cameras.any_cameras), or "auto": random for synthetic, h36m for mocap.
    cfg.rig = "auto"
    cfg.rig_subject = "S1"  # whose H36M extrinsics (the reference baseline: S1)
    cfg.placement = "range"  # mocap placement: "range", "mean", "none" (render.place_sequences)
    cfg.placement_centre_xy = (0.0, 0.0)  # world mm (the H36M world origin)
    cfg.margin_px = 0.0  # a joint this far outside the image still counts as inside
    cfg.num_train = 100_000  # synthetic poses per split
    cfg.num_val = 10_000
    cfg.num_test = 10_000
    cfg.seed = 0
    cfg.cameras_per_pose = 1  # random rig: cameras drawn per pose
    # Fraction of the rendered pose-camera pairs whose 2D takes the COCO-detector route: the
    # COCO-17 keypoints built from the 3D pose, projected, and turned back into H36M-17 as a
    # detector's output would be (`keypoints.coco_like_h36m_2d`: other hips, a head built
    # from the face). 0: the mocap joints themselves (the paper presets).
    cfg.coco_fraction = 0.0
    # Of those COCO-route pairs, the probability that each COCO-17 keypoint is missing (a
    # detector's low-confidence joint), filled in as `keypoints.fill_missing` fills a real
    # detection's (`keypoints.coco_like_h36m_2d_missing`). 0: none.
    cfg.coco_missing_prob = 0.0
    # Ranges of the random cameras (not `cameras`: the H36M / 3DHP loaders read that field
    # as the list of camera indices to load).
    cfg.random_cameras = cameras.default_random_camera_config()
    cfg.any_cameras = cameras.default_any_camera_config()  # the "any" rig (any_cameras)
    cfg.camera_noise = cameras.default_camera_noise_config()  # "estimated cameras"
    cfg.nan_policy = "error"  # frames with NaN coordinates: "error" or "drop" (counted)
    cfg.synthetic = ml_collections.ConfigDict(
        {
            "height_mean_mm": synthetic.HEIGHT_MEAN_MM,
            "height_std_mm": synthetic.HEIGHT_STD_MM,
            "proportion_jitter": 1.0,
            "mode_weights": synthetic.DEFAULT_MODE_WEIGHTS,
        }
    )
    # 3D augmentation of the training role's poses before they are rendered (synthetic and
    # mocap; `data/augment.py`): postures, joint angles, mirror images, joint placement, mixed-in
    # procedural poses, and new body proportions. All off by default (and in the paper presets).
    cfg.augment = augment.default_augment_config()
    cfg.proportions = augment.default_proportions_config()
    # Mocap training role: repeat each motion label's sequences (the npz's per-sequence `label`,
    # `benchmarks/more_motion.py`) about (frames of the largest label / the label's) ** k
    # times, at most `balance_max_repeat` (`mocap.label_balanced_frames`). 0: off (a file
    # without labels is one label either way).
    cfg.balance_labels = 0.0
    # The same per performer (the npz's `subject`, across every rig that carries them),
    # multiplied in before the rounding and within the same cap, so that one person's many
    # trials (CMU subject 1's on two skeletons in the issue-33 mixture) do not crowd out the
    # others'. 0: off.
    cfg.balance_subjects = 0.0
    # The same per skeleton (the npz's `rig`: the dev character "base", the CMU subjects' own
    # "cmu_asfamc", ...), so that one rig's proportions do not outweigh the others'. 0: off.
    cfg.balance_rigs = 0.0
    cfg.balance_max_repeat = 20
    # The dataset readers' options (h36m, mpi_inf_3dhp, 3dpw; see their `load` docstrings).
    cfg.subsample = 1  # keep every k-th frame
    cfg.input_2d = "gt"  # Human3.6M 2D: "gt", "cpn" (detections), "projected" (h36m.py)
    cfg.subjects = None  # Human3.6M subjects to read; None: the split's (h36m.SPLIT_SUBJECTS)
    cfg.actions = None  # Human3.6M actions to keep; None: every action
    # Camera indices to read (Human3.6M 0..3, MPI-INF-3DHP training 0..13); None: the
    # dataset's default set (every H36M camera, mpi_inf_3dhp.DEFAULT_TRAIN_CAMERAS).
    cfg.cameras = None
    cfg.sequences = None  # MPI-INF-3DHP / 3DPW sequence names; None: the split's
    cfg.world_up = "auto"  # 3DHP training / 3DPW world up: "auto" (estimated) or "+z", "-y", ...
    cfg.up_snap_deg = 10.0  # 3DPW: an estimated up this close to a world axis is that axis
    cfg.univ = True  # MPI-INF-3DHP ground truth: univ_annot3 (True) or annot3
    cfg.test_up = "calib"  # MPI-INF-3DHP test up: "calib" or "pose" (mpi_inf_3dhp.py)
    cfg.test_intrinsics = "fit"  # MPI-INF-3DHP test intrinsics: "fit" or "calib"
    cfg.test_calib_dir = None  # folder of the test cameras' calibration; None: built in
    return cfg


def default_image_data_config() -> ml_collections.ConfigDict:
    """Every data field of RegNet's image sets (`make_image_data`, `configs/regnet.py`): the
    lifting data's (the readers of the labels) and the crops'."""
    cfg = default_data_config()
    cfg.name = "synthetic_images"  # one of IMAGE_DATASETS
    # Synthetic crops per split; 0: none (the split cannot be made).
    cfg.num_train, cfg.num_val, cfg.num_test = 0, 0, 0
    cfg.crop_size = 224  # S: the square crop fed to the encoder (the paper's)
    cfg.box_margin = imaging.DEFAULT_MARGIN  # box half side / the pose's extent
    cfg.num_threads = 4  # image decoding threads (images.ImageCrops)
    cfg.image_root = ""  # Human3.6M images: the folder holding images/ (data/images.py)
    cfg.image_layout = "mmpose"  # Human3.6M images: "mmpose" or a str.format template
    # The synthetic image set (`synthetic_images.default_config()` fields); None: those.
    cfg.synthetic_images = None
    return cfg


def _get(cfg: Any, name: str, default=None):
    if isinstance(cfg, Mapping | ml_collections.ConfigDict):
        return cfg.get(name, default)
    return getattr(cfg, name, default)


def resolve_config(config_data, defaults: ml_collections.ConfigDict | None = None) -> dict:
    """`defaults` (`default_data_config()` unless given) as a plain dict, overridden by the
    fields `config_data` has: the one place a data field gets its default.

    Model configs may carry only the fields they change (e.g. `name` and `val_split`);
    nested groups (`split`, `random_cameras`, `camera_noise`, `synthetic`) merge key by key.
    The loaders read the fields of the result (a missing one is a KeyError naming it); a
    caller of a loader that has only some fields resolves them here first.
    """
    resolved = (default_data_config() if defaults is None else defaults).to_dict()
    for key in list(resolved) + [k for k in _keys(config_data) if k not in resolved]:
        value = _get(config_data, key)
        if value is None:
            continue
        if isinstance(resolved.get(key), dict) and _is_mapping(value):
            resolved[key] = {**resolved[key], **{k: _get(value, k) for k in _keys(value)}}
        else:
            resolved[key] = (
                value.to_dict() if isinstance(value, ml_collections.ConfigDict) else value
            )
    return resolved


def _is_mapping(value) -> bool:
    return isinstance(value, Mapping | ml_collections.ConfigDict)


def _keys(cfg) -> list[str]:
    if cfg is None:
        return []
    if isinstance(cfg, ml_collections.ConfigDict | Mapping):
        return list(cfg.keys())
    return [k for k in vars(cfg) if not k.startswith("_")]


def _split_id(split: str) -> int:
    if split in _SPLIT_IDS:
        return _SPLIT_IDS[split]
    # Other roles get a stable id from their name (not Python's salted hash).
    return 3 + zlib.crc32(split.encode()) % 997


def rig_of(config_data) -> str | None:
    """The rig the 2D poses of `config_data` are rendered through: one of `RIGS` for the
    rendered datasets (synthetic, mocap; `rig = "auto"` resolved), None for the datasets that
    come with their own cameras and 2D (h36m, mpi_inf_3dhp, 3dpw)."""
    cfg = resolve_config(config_data)
    if cfg["name"] in _LOADER_MODULES:
        return None
    if cfg["rig"] == "auto":
        return "random" if cfg["name"] == "synthetic" else "h36m"
    return cfg["rig"]


def _render_through(poses: np.ndarray, cfg: dict, rig: str, rng: np.random.Generator) -> dict:
    if rig == "h36m":
        return render.render(
            poses,
            cameras.h36m_rig(cfg["rig_subject"]),
            image_size=cameras.H36M_IMAGE_SIZE,
            pairing="rig",
            margin_px=float(cfg["margin_px"]),
        )
    if rig not in RIGS:
        raise ConfigError(f"config.data.rig: expected one of {RIGS} or 'auto', got {rig!r}")
    k = int(cfg["cameras_per_pose"])
    if k < 1:
        raise ConfigError(f"config.data.cameras_per_pose: expected >= 1, got {k}")
    repeated = np.repeat(poses, k, axis=0)
    if rig == "any":
        cam, image_size = cameras.any_cameras(rng, repeated, cfg["any_cameras"])
    else:
        # NaN pelvis frames are dropped by `render`; any finite target will do for them.
        pelvis = np.nan_to_num(repeated[:, 0].astype(np.float64))
        cam = cameras.random_cameras(rng, len(repeated), cfg["random_cameras"], target=pelvis)
        image_size = np.asarray(cfg["random_cameras"]["image_size"], np.float32)
    out = render.render(
        repeated, cam, image_size=image_size, pairing="paired", margin_px=float(cfg["margin_px"])
    )
    # `frame` indexes the original poses; `camera_index` numbers the cameras drawn per pose.
    out["camera_index"] = out["frame"] % k
    out["frame"] = out["frame"] // k
    return out


def _augmented(
    poses: np.ndarray, seq_index: np.ndarray, cfg: dict, split: str, synthetic_seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The training role's 3D poses and their sequence ids after `cfg["augment"]` and
    `cfg["proportions"]` (`data.augment`); other roles, and configs with both off, unchanged.
    Procedural poses (`augment.synthetic_fraction`, mocap only) get sequence ids of their own."""
    a, b = cfg["augment"], cfg["proportions"]
    augment.check_configs(a, b)
    if split != "train":
        return poses, seq_index
    fraction = float(a["synthetic_fraction"])
    if fraction > 0.0 and cfg["name"] == "mocap":
        syn = cfg["synthetic"]
        extra = synthetic.sample_poses(
            synthetic_seed,
            max(1, round(fraction * poses.shape[0])),
            height_mean_mm=float(syn["height_mean_mm"]),
            height_std_mm=float(syn["height_std_mm"]),
            proportion_jitter=float(syn["proportion_jitter"]),
            mode_weights=tuple(syn["mode_weights"]),
        )
        first = int(seq_index.max()) + 1 if seq_index.size else 0
        poses = np.concatenate([poses, extra.astype(poses.dtype)])
        seq_index = np.concatenate([seq_index, first + np.arange(extra.shape[0])])
    if not augment.is_active(a, b):
        return poses, seq_index
    rng = np.random.default_rng([int(cfg["seed"]), _split_id(split), 4])
    out, source = augment.augment(rng, poses, a, b)
    log.info("%s/%s: %d 3D poses augmented to %d", cfg["name"], split, len(poses), len(out))
    return out, np.asarray(seq_index)[source]


def _coco_route(
    data: dict, fraction: float, rng: np.random.Generator, missing_prob: float = 0.0
) -> np.ndarray:
    """`data["x2d"]` with a random `fraction` of the pairs replaced by their COCO-route 2D,
    each COCO keypoint of those missing (and filled) with probability `missing_prob`."""
    for name, value in (("coco_fraction", fraction), ("coco_missing_prob", missing_prob)):
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"config.data.{name}: expected a fraction in [0, 1], got {value}")
    x2d = np.array(data["x2d"], np.float32)
    pick = np.flatnonzero(rng.random(len(x2d)) < fraction)
    if pick.size:
        cam = data["cam"][pick]
        if missing_prob > 0.0:
            missing = rng.random((pick.size, keypoints.NUM_COCO17)) < missing_prob
            route = keypoints.coco_like_h36m_2d_missing(data["y3d"][pick], cam, missing)
        else:
            route = jax.jit(keypoints.coco_like_h36m_2d)(data["y3d"][pick], cam)
        route = np.asarray(route, np.float32)
        # A pose with too few keypoints left cannot be placed (NaN): it keeps its clean 2D.
        placed = np.isfinite(route).all(axis=(1, 2))
        x2d[pick[placed]] = route[placed]
    return x2d


def _log_drops(name: str, split: str, drops: Mapping[str, int] | None) -> None:
    if not drops:
        return
    lost = {k: v for k, v in drops.items() if k not in ("total", "kept") and v}
    if lost:
        log.warning(
            "%s/%s: dropped %d of %d pose-camera pairs (%s)",
            name,
            split,
            drops.get("total", 0) - drops.get("kept", 0),
            drops.get("total", 0),
            ", ".join(f"{k}: {v}" for k, v in lost.items()),
        )


def _path_note(cfg: dict) -> str:
    return f", path {cfg['path']!r}" if cfg["path"] else ""


def make_lifting_data(config_data, split: str, *, return_report: bool = False):
    """Host numpy lifting data for one split (see the module docstring for the keys).

    Args:
      config_data: `config.data`: a ConfigDict or mapping with any subset of the fields of
        `default_data_config()` (missing ones take their defaults).
      split: the role, e.g. "train" or "val".
      return_report: also return {"dataset", "split", "num_poses", "drops"}: the pairs
        dropped by reason (they are also logged as a warning).
    Returns:
      data, or (data, report).
    Raises:
      ValueError: an unknown `config_data.name`, a bad field, or an empty result (no
        pose-camera pair left: an empty split, or every pair dropped).
      data.errors.DatasetNotFoundError / DatasetFormatError: from the dataset loaders.
    """
    cfg = resolve_config(config_data)
    name = cfg["name"]
    if name not in DATASETS:
        raise ConfigError(f"config.data.name: expected one of {DATASETS}, got {name!r}")
    seed = int(cfg["seed"])
    sid = _split_id(split)
    if name in _LOADER_MODULES:
        module = importlib.import_module(_LOADER_MODULES[name])
        data = dict(module.load(cfg, split))
        # Reports are not per-frame arrays: keep them out of the batched pytree.
        drops = data.pop("drops", None) or data.pop("report", None)
        data.pop("report", None)
        num_poses = int(np.shape(data["x2d"])[0]) if "x2d" in data else 0
    elif name == "synthetic":
        key = f"num_{split}"
        if cfg.get(key) is None:
            raise ConfigError(f"config.data.{key}: no synthetic pose count for split {split!r}")
        count = cfg[key]
        if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
            raise ConfigError(
                f"config.data.{key}: expected a number of synthetic poses >= 1, got {count!r}"
            )
        syn = cfg["synthetic"]
        poses = synthetic.sample_poses(
            seed * 1000 + sid,
            int(cfg[key]),
            height_mean_mm=float(syn["height_mean_mm"]),
            height_std_mm=float(syn["height_std_mm"]),
            proportion_jitter=float(syn["proportion_jitter"]),
            mode_weights=tuple(syn["mode_weights"]),
        )
        poses, seq = _augmented(poses, np.arange(poses.shape[0]), cfg, split, 0)
        data = _render_through(poses, cfg, rig_of(cfg), np.random.default_rng([seed, sid, 1]))
        data["seq_index"] = seq[data["frame"]]
        drops = data.pop("drops")
        num_poses = poses.shape[0]
    else:  # mocap; the split name "all": every sequence but the held-out ones (mocap.NOT_IN_ALL)
        names = dataset_split(cfg, split)
        mo = mocap.load_npz(cfg["path"], names, nan_policy=cfg["nan_policy"])
        poses = render.place_sequences(
            mo.poses,
            mo.seq_index,
            centre_xy=tuple(cfg["placement_centre_xy"]),
            mode=cfg["placement"],
        )
        seq = mo.seq_index
        # Configs written before the subject and rig balance have neither: 0. The label
        # balance is older than any config that loads here: required.
        labels = float(cfg["balance_labels"])
        subjects, rigs = (float(cfg.get(k, 0.0)) for k in ("balance_subjects", "balance_rigs"))
        if split == "train" and max(labels, subjects, rigs) > 0.0:
            frames, repeats = mocap.label_balanced_frames(
                mo,
                labels,
                int(cfg["balance_max_repeat"]),
                subject_strength=subjects,
                rig_strength=rigs,
            )
            poses, seq = poses[frames], seq[frames]
            log.info("%s/%s: label-balanced, frames repeated %s", name, split, repeats)
        poses, seq = _augmented(poses, seq, cfg, split, seed * 1000 + 500 + sid)
        data = _render_through(poses, cfg, rig_of(cfg), np.random.default_rng([seed, sid, 1]))
        data["seq_index"] = seq[data["frame"]]
        drops = {**data.pop("drops"), "nan_frames_at_load": int(mo.dropped.get("nan", 0))}
        num_poses = mo.num_frames
    if name not in _LOADER_MODULES and float(cfg["coco_fraction"]) > 0.0:
        data["x2d"] = _coco_route(
            data,
            float(cfg["coco_fraction"]),
            np.random.default_rng([seed, sid, 3]),
            float(cfg["coco_missing_prob"]),
        )
    noise = cfg["camera_noise"]
    if any(float(noise.get(k) or 0.0) for k in cameras.default_camera_noise_config().keys()):
        rng = np.random.default_rng([seed, sid, 2])
        data["cam"] = cameras.perturb_cameras(rng, data["cam"], noise)
    if not isinstance(data.get("cam"), Camera):
        raise TypeError(f"{name} loader: expected data['cam'] to be a Camera")
    _log_drops(name, split, drops)
    if int(np.shape(data["x2d"])[0]) == 0:
        # Fail here, naming the dataset, rather than in the batching or the evaluation.
        raise ConfigError(
            f"config.data: the {split!r} split of {name!r} (dataset split "
            f"{dataset_split(cfg, split)!r}{_path_note(cfg)}) has no pose-camera pairs: "
            f"{num_poses} poses, drops {drops}. Check config.data.path / .split / the camera "
            "rig, or set config.data.val_split='' to train without a validation set."
        )
    report = {"dataset": name, "split": split, "num_poses": num_poses, "drops": drops}
    return (data, report) if return_report else data


# ----------------------------------------------------------------------------- images


def resolve_image_config(config_data) -> ml_collections.ConfigDict:
    """`config_data` over `default_image_data_config()`, as a ConfigDict (what the image
    readers read)."""
    return ml_collections.ConfigDict(resolve_config(config_data, default_image_data_config()))


def make_image_data(config_data, split: str) -> dict:
    """RegNet's dataset for a split: `config_data.name` in `IMAGE_DATASETS`.

    Returns the pytree of `data.images` (module docstring, "Readers") with the "drops" report
    removed (logged).
    """
    cfg = resolve_image_config(config_data)
    name = cfg.name
    if name not in _IMAGE_READERS:
        raise ConfigError(f"config.data.name: expected one of {IMAGE_DATASETS}, got {name!r}")
    module, function = _IMAGE_READERS[name]
    data = getattr(importlib.import_module(module), function)(cfg, split)
    drops = data.pop("drops", None)
    if drops:
        log.info("%s/%s image set: %s", name, split, drops)
    return data
