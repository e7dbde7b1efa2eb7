"""Training LiftNet: the `Task` of `python train.py --model=liftnet`.

Data (`config.data`): the lifting data of `data.pipeline.make_lifting_data` (2D poses rendered
from 3D poses through cameras), or with `data.input = "regnet"` RegNet's estimated 2D poses and
cameras on its image set (`regnet_inputs`, the paper's "Pred" rows). The step reads `x2d`
(px) and `cam`; the ground-truth `y3d` is only read by the supervised baseline
(`config.supervision = "full"`) and by the metrics.

Step (`train_step`): one rotation angle per pose, U[`config.cycle.angle_range_deg`]; the cycle
of `epoch_jax.objectives.cycle` with the camera model `config.model.camera_model` ('full' or
'weak', the ablation's W row) and `config.cycle.second_lift_root`; `losses.liftnet_loss` with
the weights `config.loss.w_*` (each ablation row is a config). Unsupervised (`supervision =
"none"`, the default) nothing but the 2D poses and the cameras enters the loss; `"full"` trains on
`w_3d * supervised_loss(y_hat, y3d)` alone. Metrics: `loss`, every term, `grad_norm`, and the
training batch's `mpjpe_mm` / `pa_mpjpe_mm` (monitoring only, no gradient).

The NF prior (`config.flow`): `workdir` names a flow run (`python train.py --model=flow`) whose
`flow_prior.npz` is loaded. With an empty workdir a stand-in flow is fitted in memory first
(`flow.quick_steps`, a warning says so; about a minute on a 2-core CPU for the default's) on the
training 2D poses, or on random-camera views of a fixed rig's training split
(`LiftNetTask.prior_views`), and with `quick_steps = 0` (or `loss.w_nf = 0`) the NF term is off.

The bone-ratio target (`config.loss.bone_prior`): "h36m" (ElePose's Human3.6M prior,
`skeleton.BONE_RATIO_PRIOR`), "data" (the mean ratios of the training set's 3D poses, computed
once; this is how ElePose's prior was obtained for Human3.6M, and it suits datasets with other
skeleton conventions), "range" (zero inside the central `BONE_RANGE_COVERAGE` of each bone's
ratios over the training poses, quadratic outside: a population of bodies, for data whose
proportions are augmented, `config.data.proportions`) or "batch" (the batch's own mean
ratios, no external prior). "data" and "range" read the training set's 3D poses, or with
`config.loss.bone_prior_data` a path, the training role of that mocap npz through the same
data config (its `path` swapped: the same split, label and subject balance and augmentation,
no rig balance), e.g. the dev mocap's proportions while training on a mixture of other
skeletons.

State: `training.state.TrainState` with `params` = LiftNet's Flax params and
`extra = {"flow_prior": {"params", "low", "span"} | None, "bone_prior": (16,) | None}`.

The step and the objective are pure module-level functions of the network and the resolved
`Settings` (`train_step(model, settings, state, batch, key)`, `loss(model, settings, ...)`,
`predict(model, params, x2d, cam)`); `LiftNetTask.init_state` returns the step bound to
them (`functools.partial`), `evaluate` and `finalize` rebuild the network from the config
(`make_model`).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from epoch_jax.data import pipeline
from epoch_jax.drawing import viz
from epoch_jax.geometry import camera, keypoints, normalization, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter, regnet_inputs
from epoch_jax.models import liftnet
from epoch_jax.models.loaded import LoadedNetwork
from epoch_jax.objectives import cycle, flows, losses, metrics
from epoch_jax.runtime import precision
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.training.flow_task import frame_points, make_optimizer, prepare_prior, prior_for
from epoch_jax.training.state import TrainState

LIFTED_PNG = "liftnet_lifted.png"
SUPERVISIONS = ("none", "full")
BONE_PRIORS = ("h36m", "data", "range", "batch")
BONE_PRIORS_FROM_POSES = ("data", "range")  # the kinds `loss.bone_prior_data` may feed
# `config.data.noise_2d.joint_profile`: the same std for every joint, or a detector's
# (`keypoints.detector_noise_profile`: wrists and ankles noisiest).
JOINT_PROFILES = ("uniform", "detector")
BONE_RANGE_COVERAGE = 0.95  # the "range" prior: the central 95% of each bone's training ratios
_NUM_PNG_ROWS = 4
_BONE_PRIOR_POSES = 20_000  # poses for the "data" bone-ratio prior (a mean: plenty)

_log = logging.getLogger(__name__)


class Settings(NamedTuple):
    """What the step needs from the config, resolved once (static under jit)."""

    camera_model: str
    supervised: bool
    weights: dict
    angle_range_deg: tuple[float, float]
    # (std, outlier_prob, outlier_std, swap_prob): `augment_2d`
    noise_2d: tuple[float, float, float, float]
    joint_noise: tuple[float, ...] | None  # (17,) relative std per joint; None: the same
    second_lift_root: str  # `cycle.SECOND_LIFT_ROOTS`
    l2d_unit: str  # `losses.L2D_UNITS`
    limbs: str  # `losses.LIMBS_FORMS`
    bone_symmetry: float = 1.0  # the band bone prior's left-right term (`loss.bone_symmetry`)
    prior_frame: str = "image"  # the flow prior's coordinates (set from the prior itself)


def settings_for(config: ml_collections.ConfigDict, prior: dict | None) -> Settings:
    """The step's settings for a config and its flow prior (None: no L_NF), whose frame
    says in which coordinates L_NF scores the poses."""
    frame = flows.prior_frame(prior) if prior is not None else "image"
    return settings_from_config(config)._replace(prior_frame=frame)


def settings_from_config(config: ml_collections.ConfigDict) -> Settings:
    if config.supervision not in SUPERVISIONS:
        raise ConfigError(
            f"config.supervision: expected one of {SUPERVISIONS}, got {config.supervision!r}"
        )
    spec = liftnet.model_spec(config)
    camera.projection_fns(spec["camera_model"])  # validates the name
    if config.loss.bone_prior not in BONE_PRIORS:
        raise ConfigError(
            f"config.loss.bone_prior: expected one of {BONE_PRIORS}, got {config.loss.bone_prior!r}"
        )
    weights = {k: float(config.loss[k]) for k in losses.DEFAULT_WEIGHTS}
    low, high = (float(a) for a in config.cycle.angle_range_deg)
    nz = config.data.noise_2d
    noise = (float(nz.std), float(nz.outlier_prob), float(nz.outlier_std), float(nz.swap_prob))
    if min(noise) < 0.0 or noise[1] > 1.0 or noise[3] > 1.0:
        raise ConfigError(
            "config.data.noise_2d: expected std >= 0, 0 <= outlier_prob <= 1, outlier_std >= 0, "
            f"0 <= swap_prob <= 1, got {nz.to_dict()}"
        )
    if nz.joint_profile not in JOINT_PROFILES:
        raise ConfigError(
            f"config.data.noise_2d.joint_profile: expected one of {JOINT_PROFILES}, "
            f"got {nz.joint_profile!r}"
        )
    joint_noise = None
    if nz.joint_profile == "detector":
        joint_noise = tuple(float(v) for v in keypoints.detector_noise_profile())
    for name, value, allowed in (
        ("cycle.second_lift_root", config.cycle.second_lift_root, cycle.SECOND_LIFT_ROOTS),
        ("loss.l2d_unit", config.loss.l2d_unit, losses.L2D_UNITS),
        ("loss.limbs", config.loss.limbs, losses.LIMBS_FORMS),
    ):
        if value not in allowed:
            raise ConfigError(f"config.{name}: expected one of {allowed}, got {value!r}")
    return Settings(
        spec["camera_model"],
        config.supervision == "full",
        weights,
        (low, high),
        noise,
        joint_noise,
        config.cycle.second_lift_root,
        config.loss.l2d_unit,
        config.loss.limbs,
        float(config.loss.bone_symmetry),
    )


def augment_2d(
    key: jax.Array,
    x2d: jax.Array,
    noise: tuple[float, float, float, float],
    joint_noise: tuple[float, ...] | None = None,
) -> jax.Array:
    """Detector-like 2D noise (`config.data.noise_2d`), in units of each pose's 2D size.

    Each pose draws its own Gaussian std uniformly from [0, std] (detections are sometimes
    sharp, sometimes not), times each joint's relative std `joint_noise` (17,) when given
    (`keypoints.detector_noise_profile`: wrists and ankles noisier than hips and shoulders);
    each joint is, with probability `outlier_prob`, moved by a further N(0, outlier_std^2)
    per axis (a joint put on the wrong limb or the background); with probability `swap_prob`
    a pose has the left and right of its arms or of its legs exchanged (a detector's
    left-right confusion, one pair of limbs at a time). The unit is the pose's mean
    root-to-joint distance in pixels (`normalization.pose_scale`), so the noise is the same
    for a person 100 px or 2,000 px tall; for a person ~400 px tall that unit is ~110 px,
    so 5 px of noise is ~0.045 of it.

    The noisy copy is what the network *sees* in the first lift (`cycle.run_cycle`'s
    `seen_x2d`); the cycle's geometry (the rays the depths apply to, the rotation, the second
    lift) stays the clean 2D. With the noise in the geometry, the consistency terms pulled the
    lifts flat and the clean val error rose as the noise grew (BENCHMARKS.md); this way the
    network learns to give a noisy detection the depths of the clean pose.

    Args:
      x2d: (B, J, 2) px. Returns: (B, J, 2) px.
    """
    std, p_out, out_std, p_swap = noise
    k_std, k_gauss, k_pick, k_out = jax.random.split(key, 4)
    # The swaps draw from a key of their own, so runs without them keep their noise.
    k_swap, k_limb = jax.random.split(jax.random.fold_in(key, 7))
    scale = jax.lax.stop_gradient(normalization.pose_scale(x2d))[:, None, None]
    per_pose = std * jax.random.uniform(k_std, (x2d.shape[0], 1, 1))
    if joint_noise is not None:
        per_pose = per_pose * jnp.asarray(joint_noise, x2d.dtype)[None, :, None]
    if p_swap > 0.0:
        x2d = _swap_limbs(k_swap, k_limb, x2d, p_swap)
    x2d = x2d + scale * per_pose * jax.random.normal(k_gauss, x2d.shape)
    outlier = jax.random.bernoulli(k_pick, p_out, x2d.shape[:-1])[..., None]
    return x2d + outlier * scale * out_std * jax.random.normal(k_out, x2d.shape)


# Limb joints a detector's left-right confusion exchanges (`augment_2d`), H36M-17 indices:
# the elbows and wrists, or the knees and ankles.
_SWAP_ARMS = ((12, 15), (13, 16))
_SWAP_LEGS = ((5, 2), (6, 3))


def _swap_limbs(k_swap, k_limb, x2d: jax.Array, prob: float) -> jax.Array:
    """(B, 17, 2) with, per pose with probability `prob`, the arms' or the legs' left and
    right joints exchanged."""
    swap = jax.random.bernoulli(k_swap, prob, x2d.shape[:1])
    arms = jax.random.bernoulli(k_limb, 0.5, x2d.shape[:1])
    perm_arms = np.arange(skeleton.NUM_JOINTS)
    perm_legs = np.arange(skeleton.NUM_JOINTS)
    for perm, pairs in ((perm_arms, _SWAP_ARMS), (perm_legs, _SWAP_LEGS)):
        for a, b in pairs:
            perm[a], perm[b] = b, a
    swapped = jnp.where(arms[:, None, None], x2d[:, perm_arms], x2d[:, perm_legs])
    return jnp.where(swap[:, None, None], swapped, x2d)


def make_model(config: ml_collections.ConfigDict, dtype=None) -> liftnet.LiftNet:
    """The LiftNet of a config (`dtype`: the compute dtype; default from `config.dtype`):
    `config.model` is its constructor arguments (`liftnet.model_spec`)."""
    dtype = precision.compute_dtype(config.dtype) if dtype is None else dtype
    return liftnet.LiftNet(**liftnet.model_spec(config), dtype=dtype)


# ---------------------------------------------------------------------- the pure step
def loss(model: liftnet.LiftNet, settings: Settings, params, extra: dict, batch: dict, angle):
    """(total, (terms, cycle outputs)) of one batch (the step's objective)."""
    s = settings
    # The confidences go with the noisy 2D of the first lift (`liftnet.depth_fn`).
    lift_fn = liftnet.depth_fn(model, {"params": params}, batch.get("seen_conf"))
    out = cycle.run_cycle(
        lift_fn,
        batch["x2d"],
        batch["cam"],
        angle,
        s.camera_model,
        seen_x2d=batch.get("seen_x2d"),
        second_lift_root=s.second_lift_root,
    )
    total, terms = losses.liftnet_loss(
        out,
        extra["flow_prior"],
        s.weights,
        bone_prior=extra["bone_prior"],
        bone_symmetry=s.bone_symmetry,
        y_gt=batch["y3d"] if s.supervised else None,
        cam=batch["cam"],
        prior_frame=s.prior_frame,
        l2d_unit=s.l2d_unit,
        limbs=s.limbs,
    )
    return total, (terms, out)


def train_step(
    model: liftnet.LiftNet, settings: Settings, state: TrainState, batch: dict, key: jax.Array
):
    """One AdamW step on L_lift (module docstring)."""
    key = jax.random.fold_in(key, state.step)
    if any(settings.noise_2d):  # a separate key, so noise-free runs keep their angles
        # The network sees noisy 2D; the cycle's geometry stays the clean 2D, so the noise
        # does not corrupt the self-supervision (augment_2d).
        seen = augment_2d(
            jax.random.fold_in(key, 1), batch["x2d"], settings.noise_2d, settings.joint_noise
        )
        batch = {**batch, "seen_x2d": seen}
        if model.confidence_input:  # what a detector would say of each noisy joint
            conf = keypoints.simulated_confidence(jax.random.fold_in(key, 2), seen, batch["x2d"])
            batch["seen_conf"] = conf
    angle = cycle.sample_angles(key, batch["x2d"].shape[:1], settings.angle_range_deg)
    grad_fn = jax.value_and_grad(functools.partial(loss, model, settings), has_aux=True)
    (total, (terms, out)), grads = grad_fn(state.params, state.extra, batch, angle)
    state = state.apply_gradients(grads=grads)
    y_hat, y3d = jax.lax.stop_gradient(out.y_hat), batch["y3d"]
    return state, {
        "loss": total,
        **terms,
        "grad_norm": optax.tree.norm(grads),
        # Batch monitors only; no PA-MPJPE here: batched SVDs inside the step can deadlock
        # jaxlib 0.10's CPU runtime (metrics.METRIC_CHUNK) and cost step time.
        "mpjpe_mm": jnp.mean(metrics.mpjpe(y_hat, y3d)),
        "n_mpjpe_mm": jnp.mean(metrics.n_mpjpe(y_hat, y3d, scale="frobenius")),
        # Share of poses whose rotated views stay in front of the camera (cycle.py).
        "visible_frac": jnp.mean(out.visible),
    }


def predict(model: liftnet.LiftNet, params, x2d: jax.Array, cam: Camera) -> jax.Array:
    """(B, 17, 2) px + Camera -> (B, 17, 3) world mm (jittable)."""
    return liftnet.lift(model, {"params": params}, x2d, cam)


def _lifting_split(data: Any, split: str) -> dict:
    """The fields LiftNet trains and evaluates on, as float32 host arrays."""
    for key in ("x2d", "y3d", "cam"):
        if key not in data:
            raise ValueError(f"data[{split!r}]: expected a {key!r} entry (lifting data)")
    x2d = np.asarray(data["x2d"], np.float32)
    n = x2d.shape[0]
    if x2d.ndim != 3 or x2d.shape[1:] != (skeleton.NUM_JOINTS, 2) or n == 0:
        raise ValueError(f"data[{split!r}]['x2d']: expected shape (N>0, 17, 2), got {x2d.shape}")
    y3d = np.asarray(data["y3d"], np.float32)
    if y3d.shape != (n, skeleton.NUM_JOINTS, 3):
        raise ValueError(f"data[{split!r}]['y3d']: expected shape ({n}, 17, 3), got {y3d.shape}")
    cam = data["cam"]
    if not isinstance(cam, Camera):
        raise TypeError(f"data[{split!r}]['cam']: expected a Camera, got {type(cam).__name__}")
    cam = cam.broadcast_to((n,))
    cam = Camera(*(np.asarray(a, np.float32) for a in (cam.f, cam.c, cam.R, cam.t, cam.s)))
    bad = ~(np.isfinite(x2d).all(axis=(1, 2)) & np.isfinite(y3d).all(axis=(1, 2)))
    if bad.any():
        raise ValueError(f"data[{split!r}]: {int(bad.sum())} poses with NaN/inf coordinates")
    return {"x2d": x2d, "y3d": y3d, "cam": cam}


def initial_params(config, source: str) -> Any:
    """The params a fine-tuning run starts from (`config.train.init_from`): the bundled
    model's ("bundled") or a LiftNet run's (its newest checkpoint), after checking that they
    are a network of `config.model` (the reader checks they fit their own model config; the
    loop copies the state before it donates it, so the bundle's cached arrays stay intact)."""
    try:
        network, meta = lifter.load_liftnet(None if source == "bundled" else source)
    except FileNotFoundError as err:
        raise ConfigError(f"config.train.init_from={source!r}: {err}") from None
    want = liftnet.model_spec(config)
    if meta["model_config"] != want:
        diff = sorted(k for k in want if meta["model_config"].get(k) != want[k])
        raise ConfigError(
            f"config.train.init_from={source!r}: its model differs from config.model in {diff} "
            f"({ {k: meta['model_config'].get(k) for k in diff} } against "
            f"{ {k: want[k] for k in diff} }); set those config.model fields to match"
        )
    _log.info("LiftNet: starting from %s (step %s)", source, meta.get("step"))
    return network.variables["params"]


def bone_prior_source(config: ml_collections.ConfigDict) -> str:
    """`config.loss.bone_prior_data`, checked: '' (the training set: configs written before
    the field have none), or a mocap npz for a "data" / "range" target of a mocap run.

    Raises:
      ConfigError: a path with another bone prior or dataset, or a path that is no file.
    """
    path = str(config.loss.get("bone_prior_data", "") or "")
    if not path:
        return ""
    kind, name = config.loss.bone_prior, config.data.get("name", "synthetic")
    if kind not in BONE_PRIORS_FROM_POSES:
        raise ConfigError(
            f"config.loss.bone_prior_data={path!r}: only the {BONE_PRIORS_FROM_POSES} bone "
            f"priors are computed from poses; config.loss.bone_prior is {kind!r}"
        )
    if name != "mocap":
        raise ConfigError(
            f"config.loss.bone_prior_data={path!r}: a mocap npz, for config.data.name='mocap' "
            f"runs; config.data.name is {name!r}"
        )
    if not Path(path).is_file():
        raise ConfigError(
            f"config.loss.bone_prior_data: no such file {path!r} (a mocap npz, as "
            "config.data.path; '' computes the target from the training set)"
        )
    return path


def bone_prior_data(config: ml_collections.ConfigDict) -> dict:
    """The training role of `config.loss.bone_prior_data`'s npz, as `make_lifting_data` makes
    it with `config.data` and that path: {"y3d": (M, 17, 3) mm, ...}. The COCO route is off
    (it changes the 2D only), so its `y3d` are the ones that file would train on; so is the
    rig balance (`data.balance_rigs`): the file was chosen for its skeletons' proportions, and
    reweighting its rigs (the dev mocap has three) would move the target off them."""
    data = config.data.to_dict()
    data.update(path=bone_prior_source(config), coco_fraction=0.0, balance_rigs=0.0)
    return pipeline.make_lifting_data(data, "train")


class LiftNetTask:
    """LiftNet as a `training.task.Task` (stateless)."""

    name = "liftnet"

    # ------------------------------------------------------------------ data
    def load_data(self, config: ml_collections.ConfigDict):
        """(train, val) lifting data `{"x2d", "y3d", "cam"}` (`data.pipeline`)."""
        source = config.data.input
        if source not in regnet_inputs.INPUTS:
            raise ConfigError(
                f"config.data.input: expected one of {regnet_inputs.INPUTS}, got {source!r}"
            )
        val_split = config.data.val_split
        splits = ["train", val_split] if val_split else ["train"]
        if source == "regnet":  # one restore of the RegNet run for every split
            raw = regnet_inputs.lifting_splits(config.data.regnet_workdir, splits, progress=True)
        else:
            raw = {split: pipeline.make_lifting_data(config.data, split) for split in splits}
        train = _lifting_split(raw["train"], "train")
        val = _lifting_split(raw[val_split], val_split) if val_split else None
        n = train["x2d"].shape[0]
        _log.info(
            "LiftNet: %d training poses; %d steps of %d = %.1f epochs",
            n, config.train.steps, config.train.batch_size,
            config.train.steps * config.train.batch_size / n,
        )  # fmt: skip
        return train, val

    # ------------------------------------------------------------------ state
    def flow_prior(self, config: ml_collections.ConfigDict, key: jax.Array, train: dict):
        """The frozen prior for L_NF, or None when the term is off (module docstring)."""
        views = lambda: frame_points(self.prior_views(config, train), config.flow.frame)
        return prior_for(config, key, views, "LiftNet", warn=False)

    @staticmethod
    def prior_views(config: ml_collections.ConfigDict, train: dict) -> dict:
        """`{"x2d" (N, J, 2) px, "cam"}`: the 2D poses the quick stand-in prior is fitted on.

        L_NF scores the lifts rotated to every azimuth (`cycle.angle_range_deg`), so the prior
        must know every view of a body. A fixed rig does not show them when the subjects keep
        their heading (the CMU dev subjects walk along one line: through the four H36M cameras
        the side views are rare, a prior fitted on those 2D poses gives the true poses seen
        from the side 2.6x the scaled NF loss of the frontal view, and LiftNet learns to
        flatten the legs' depth to avoid side views; BENCHMARKS.md). So with
        `flow.quick_rig = "random"` the training split of a rendered dataset (synthetic,
        mocap) is rendered again through random cameras, `flow.quick_cameras_per_pose` per
        pose, for the prior: the training split's 3D poses, as for LiftNet's own 2D, no val
        data, and LiftNet's loss still sees only its own 2D. Data already rendered through
        random cameras, datasets with their own 2D (h36m, 3dhp, 3dpw, RegNet inputs) and
        `quick_rig = ""` use the training 2D poses as they are.
        """
        quick_rig = config.flow.quick_rig
        if quick_rig not in ("", "random"):
            raise ConfigError(f"config.flow.quick_rig: expected '' or 'random', got {quick_rig!r}")
        rig = pipeline.rig_of(config.data)
        # Random rigs already show every view; loaded datasets cannot be re-rendered.
        views_all = (None, "random", "any")
        if not quick_rig or config.data.input != "gt" or rig in views_all:
            return {"x2d": train["x2d"], "cam": train["cam"]}
        data = config.data.to_dict()
        data.update(rig="random", cameras_per_pose=int(config.flow.quick_cameras_per_pose))
        views = pipeline.make_lifting_data(data, "train")
        _log.info("LiftNet: the quick prior's poses: %d random-camera views", len(views["x2d"]))
        return {"x2d": views["x2d"], "cam": views["cam"]}

    @staticmethod
    def bone_prior(config: ml_collections.ConfigDict, train: dict) -> jax.Array | None:
        """The bone-ratio target of `config.loss.bone_prior`: (16,) ratios, a (2, 16) band
        ("range"), or None (the batch mean). "data" and "range" are computed from `train`'s
        `y3d`, or from `bone_prior_data(config)`'s when `config.loss.bone_prior_data` is set."""
        kind, source = config.loss.bone_prior, bone_prior_source(config)
        if kind == "h36m":
            return jnp.asarray(skeleton.BONE_RATIO_PRIOR)
        if kind == "batch":
            return None
        if source:
            train = bone_prior_data(config)
            _log.info("LiftNet: the %s bone-ratio target from %s", kind, source)
        y3d = np.asarray(train["y3d"])
        pick = np.linspace(0, len(y3d) - 1, min(len(y3d), _BONE_PRIOR_POSES)).astype(int)
        poses = jnp.asarray(y3d[pick])
        if kind == "range":
            return losses.bone_ratio_band(poses, BONE_RANGE_COVERAGE).astype(jnp.float32)
        ratios = jax.jit(losses.bone_ratios)(poses)
        return jnp.mean(ratios, axis=0).astype(jnp.float32)

    def prepare(self, config, workdir, key, train) -> ml_collections.ConfigDict:
        """The run's stand-in prior, fitted once into the workdir (`flow_task.prepare_prior`);
        `key` is `init_state`'s, so the prior is the one `init_state` alone would fit."""
        bone_prior_source(config)  # a bad path fails before the prior's fit, not after
        _, k_flow = jax.random.split(key)
        views = lambda: frame_points(self.prior_views(config, train), config.flow.frame)
        return prepare_prior(config, workdir, k_flow, views, "LiftNet", warn=False)

    def init_state(
        self, config, key, train, *, resuming: bool = False
    ) -> tuple[TrainState, Callable]:
        """(state, step): a fresh LiftNet, optimizer, flow prior and bone prior, and the
        `train_step` bound to the network and settings. After `prepare` (as `loop.fit` calls
        it) the prior is a file read; without it (an in-memory fit) the stand-in is fitted.
        `train.init_from`'s params are read for a new run only: a resumed one restores its
        own (and its source run may be gone)."""
        k_init, k_flow = jax.random.split(key)
        prior = self.flow_prior(config, k_flow, train)
        state, step = self.make_state(config, k_init, prior, self.bone_prior(config, train))
        source = str(config.train.init_from)
        if source and not resuming:
            state = state.replace(params=initial_params(config, source))
        return state, step

    @staticmethod
    def make_state(config, key, prior, bone_prior) -> tuple[TrainState, Callable]:
        """(state, step) from their parts (also used by benchmarks/liftnet_step.py)."""
        model = make_model(config)
        params = liftnet.init(model, key)["params"]
        extra = {"flow_prior": None, "bone_prior": bone_prior}
        if prior is not None:
            extra["flow_prior"] = {
                "params": prior["params"],
                "low": jnp.float32(prior["low"]),
                "span": jnp.float32(prior["span"]),
            }
        state = TrainState.create(
            apply_fn=model.apply, params=params, tx=make_optimizer(config), extra=extra
        )
        return state, functools.partial(train_step, model, settings_for(config, prior))

    # ------------------------------------------------------------------ eval
    @staticmethod
    def predict_dataset(
        model: liftnet.LiftNet, state: TrainState, data: dict, batch_size: int
    ) -> np.ndarray:
        """Lifted poses of a whole dataset, in fixed-size (padded) jitted batches: the
        readers' lift (`lifter.lift_batches`; one compilation per network and batch size,
        the network being the jitted function's static part)."""
        n = data["x2d"].shape[0]
        network = LoadedNetwork(model, {"params": state.params})
        return lifter.lift_batches(
            network, data["x2d"], data["cam"], max(1, min(int(batch_size), n))
        )

    def evaluate(self, state: TrainState, data: dict, config: ml_collections.ConfigDict):
        """PA-MPJPE, N-MPJPE (ElePose norm-ratio scale, as `evaluate.py`; least-squares beside it)
        and root-relative MPJPE in mm (means)."""
        model = make_model(config)
        pred = self.predict_dataset(model, state, data, int(config.train.eval_batch_size))
        per = _pose_errors(jnp.asarray(pred), jnp.asarray(data["y3d"]))
        return {k: float(np.mean(v)) for k, v in per.items()}

    # ------------------------------------------------------------------ artefacts
    def finalize(self, state, workdir, config, train, val) -> None:
        """Write `liftnet_lifted.png`: a few lifted poses (2D input, 3D front and side views,
        the ground truth dashed) from the validation set (the training set without one)."""
        data = val if val is not None else train
        n = data["x2d"].shape[0]
        pick = np.linspace(0, n - 1, min(_NUM_PNG_ROWS, n)).astype(int)
        sub = jax.tree.map(lambda a: a[pick], data)
        pred = self.predict_dataset(make_model(config), state, sub, len(pick))
        per = _pose_errors(jnp.asarray(pred), jnp.asarray(sub["y3d"]))
        centres = np.asarray(sub["cam"].center)
        viz.lifted_grid_png(
            Path(workdir) / LIFTED_PNG,
            sub["x2d"],
            pred,
            sub["y3d"],
            titles=[f"PA-MPJPE {e:.0f} mm" for e in np.asarray(per["pa_mpjpe_mm"])],
            azimuths=[viz.front_azimuth(y, c) for y, c in zip(sub["y3d"], centres, strict=True)],
        )
        _log.info("LiftNet: wrote %s", Path(workdir) / LIFTED_PNG)


def _pose_errors(pred: jax.Array, gt: jax.Array) -> dict[str, jax.Array]:
    """Per-pose errors in mm with the conventions of `evaluate.py` (one implementation:
    `metrics.pose_metrics`, chunked to avoid the jaxlib CPU SVD deadlock it documents)."""
    per = metrics.pose_metrics(pred, gt)
    names = ("pa_mpjpe", "n_mpjpe", "n_mpjpe_lstsq", "mpjpe")
    return {f"{k}_mm": per[k] for k in names}
