"""LiftNet: the MLP that lifts a 2D pose and its camera to per-joint depths (paper Sec. 3.2).

Input 2J + 18 values (2D pose as rays, flattened [R|t], f, c, s: `input_features`, the
"paper" camera input) or 2J + 1 (`invariant_features`, the default: only what the image and
gravity determine, in the camera's viewing frame) -> Dense(dim_l) -> 3 residual blocks of two
Dense layers -> Dense(J), the per-joint depth parameters. The 3D pose is the back-projection
of the *input* 2D pose with those depths through the camera, so `project(lift(x2d)) == x2d`
by construction and the network only decides depths.

- `depths_from_outputs`: w_j = d_root (1 + sigma o_j), o_j = B tanh(a_j / B) a bounded depth
  offset in units of the pose's 2D size (B = `max_depth_offset`).
- Scale: a first lift (`root_depth=None`) is scaled about the camera centre to the mean bone
  length `bone_length_mm`; the cycle's second lift takes the first lift's root depth.
  `scale="free"` is the paper's formulation (slot 0 of the head is the root depth).

Per-joint confidence (`confidence_input`, off by default): the (..., J) confidences of the
detection, in [0, 1], appended to the input vector (J more values), so that the network can
tell which joints to trust. A missing confidence (`conf=None`) is 1 for every joint; a network
without the input ignores any `conf` it is given (the bundled one has none).

Why each choice (the units of the inputs, the viewing frame, the depth bound, the bone-length
scale against a free root depth): docs/liftnet.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from epoch_jax.geometry import camera, normalization, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.objectives import losses
from epoch_jax.runtime.errors import ConfigError

# Focal-length unit of the log-focal input: Human3.6M's cameras have f ~ 1145 px
# (../shared/reference/dataset-formats.md §2.2), so log(f / 1000) is ~0.1 for them.
F_REF_PX = 1000.0

# Mean bone length (over the 16 bones of `skeleton.BONES`) per mean pelvis-to-head-top
# distance: 264.0 mm / 700.5 mm on the train split of ../shared/data/cmu_mocap17_dev.npz
# (7,180 frames); Human3.6M S1's published bone lengths give ~259 mm. A ratio, so that the
# default follows `skeleton.MEAN_ROOT_HEAD_MM`.
MEAN_BONE_PER_ROOT_HEAD = 0.377
DEFAULT_BONE_LENGTH_MM = MEAN_BONE_PER_ROOT_HEAD * skeleton.MEAN_ROOT_HEAD_MM

# `1 + sigma o_j` (a joint's depth / the root's, in the network's own lift) is kept above this
# (smoothly) so that no joint reaches the camera. Not `cycle.MIN_REL_DEPTH`, the cycle's
# threshold for a rotated view's joints.
_LIFT_DEPTH_RATIO_FLOOR = 0.1
# Bound of the depth offsets o_j (module docstring, "Depth parametrisation").
DEFAULT_MAX_DEPTH_OFFSET = 8.0
_EPS = 1e-6

# `scale = "free"` (module docstring, "Scale"): the root depth at a zero head output, and the
# bound of its log (e^6 ~ 400: 2.5 mm to 400 m).
FREE_DEPTH_UNIT_MM = 1000.0
FREE_LOG_DEPTH_BOUND = 6.0
SCALES = ("bone", "free")

NUM_CAMERA_FEATURES = 18  # "paper" input: R (9) + t (3) + f (2) + c (2) + s (2)
NUM_INVARIANT_EXTRA = 1  # "invariant" input: log(sigma) beside the 2J shape (+ up in slot 0)
CAMERA_INPUTS = ("invariant", "paper")


def num_features(
    camera_input: str, num_joints: int = skeleton.NUM_JOINTS, confidence_input: bool = False
) -> int:
    """Width of LiftNet's input vector for a camera input (`CAMERA_INPUTS`), with the J
    per-joint confidences when `confidence_input` (module docstring)."""
    extra = num_joints if confidence_input else 0
    if camera_input == "paper":
        return 2 * num_joints + NUM_CAMERA_FEATURES + extra
    if camera_input == "invariant":
        return 2 * num_joints + NUM_INVARIANT_EXTRA + extra
    raise ValueError(f"camera_input: expected one of {CAMERA_INPUTS}, got {camera_input!r}")


def _broadcast(x2d: jax.Array, cam: Camera) -> tuple[jax.Array, Camera]:
    """Broadcast the pose's and the camera's batch dimensions against each other."""
    shape = jnp.broadcast_shapes(x2d.shape[:-2], cam.batch_shape)
    x2d = jnp.broadcast_to(x2d, (*shape, *x2d.shape[-2:]))
    cam = jax.tree.map(jnp.asarray, cam).broadcast_to(shape)
    return x2d, cam


def _check_x2d(x2d: jax.Array, num_joints: int) -> None:
    if x2d.ndim < 2 or x2d.shape[-2:] != (num_joints, 2):
        raise ValueError(f"x2d: expected shape (..., {num_joints}, 2), got {tuple(x2d.shape)}")


rays = camera.rays  # (..., J, 2) px -> (..., J, 2) `(x - c) / f`


def input_features(x2d: jax.Array, cam: Camera) -> tuple[jax.Array, jax.Array]:
    """The network input and the 2D size used by the depth parametrisation (module docstring).

    Args:
      x2d: (..., J, 2) pixels.
      cam: a `Camera` broadcastable against the pose's leading dimensions.
    Returns:
      features (..., 2J + 18) float32 and sigma (...) the mean root-to-joint ray distance.
    """
    x2d = jnp.asarray(x2d, jnp.float32)
    x2d, cam = _broadcast(x2d, cam)
    r = rays(x2d, cam)
    sigma = normalization.pose_scale(r)
    shape2d = normalization.normalize_2d(r, sigma)
    # Slot 0 is identically zero after root-centring: carry the root ray there instead.
    shape2d = shape2d.at[..., skeleton.ROOT, :].set(r[..., skeleton.ROOT, :])
    batch = x2d.shape[:-2]
    feats = jnp.concatenate(
        [
            normalization.flatten_2d(shape2d),
            cam.R.reshape(*batch, 9),
            cam.t / 1000.0,
            jnp.log(cam.f / F_REF_PX),
            cam.c / cam.f,
            jnp.log(cam.s),
        ],
        axis=-1,
    )
    return feats.astype(jnp.float32), sigma


def invariant_features(x2d: jax.Array, cam: Camera) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The "invariant" network input (module docstring, "Camera input").

    Args:
      x2d: (..., J, 2) pixels; cam: a `Camera` broadcastable against the pose.
    Returns:
      features (..., 2J + 1) float32, sigma (...) the viewing-frame 2D size, and the depth
      factor (..., J) `k_0 / k_j` that turns viewing-frame relative depths into camera ones.
    """
    x2d = jnp.asarray(x2d, jnp.float32)
    x2d, cam = _broadcast(x2d, cam)
    q, k, view = camera.viewing_coordinates(x2d, cam)
    sigma = normalization.pose_scale(q)
    shape2d = normalization.normalize_2d(q, sigma)
    up_view = jnp.einsum("...ik,...k->...i", view, camera.up_in_camera(cam))
    shape2d = shape2d.at[..., skeleton.ROOT, :].set(up_view[..., 1:])
    feats = jnp.concatenate(
        [normalization.flatten_2d(shape2d), jnp.log(sigma + _EPS)[..., None]], axis=-1
    )
    factor = k[..., skeleton.ROOT : skeleton.ROOT + 1] / k
    return feats.astype(jnp.float32), sigma, factor


def lift_inputs(x2d: jax.Array, cam: Camera, camera_input: str = "invariant"):
    """(features, sigma, depth factor | None) of a camera input (`CAMERA_INPUTS`)."""
    if camera_input == "invariant":
        return invariant_features(x2d, cam)
    if camera_input == "paper":
        return (*input_features(x2d, cam), None)
    raise ValueError(f"camera_input: expected one of {CAMERA_INPUTS}, got {camera_input!r}")


def _soft_floor(x: jax.Array, floor: float) -> jax.Array:
    """Identity above `floor`; `floor exp(x / floor - 1)` below (C1, positive)."""
    below = floor * jnp.exp(jnp.minimum(x, floor) / floor - 1.0)
    return jnp.where(x > floor, x, below)


def camera_frame_pose(
    x2d: jax.Array, depth: jax.Array, cam: Camera, camera_model: str = "full"
) -> jax.Array:
    """(..., J, 2) px, (..., J) mm -> (..., J, 3) camera-frame mm, as `back_project` does.

    The rotation R does not change lengths, so the size normalisation works in this frame.
    """
    r = rays(x2d, cam)
    lateral = depth if camera_model == "full" else depth[..., skeleton.ROOT : skeleton.ROOT + 1]
    return jnp.concatenate([r * lateral[..., None], depth[..., None]], axis=-1)


def mean_bone_length(points: jax.Array) -> jax.Array:
    """(..., J, 3) -> (...) mean length of the 16 bones of `skeleton.BONES`."""
    return jnp.mean(losses.bone_lengths(points), axis=-1)


def depths_from_outputs(
    outputs: jax.Array,
    x2d: jax.Array,
    cam: Camera,
    sigma: jax.Array,
    root_depth: jax.Array | None = None,
    *,
    camera_model: str = "full",
    bone_length_mm: float = DEFAULT_BONE_LENGTH_MM,
    scale_correction: float = 0.0,
    depth_factor: jax.Array | None = None,
    max_depth_offset: float = 0.0,
    scale: str = "bone",
) -> jax.Array:
    """Head outputs -> per-joint depths in mm (the parametrisation of the module docstring).

    Args:
      outputs: (..., J) raw head outputs a (slot 0: the optional size correction).
      x2d: (..., J, 2) pixels, cam: the camera (broadcast against x2d), sigma: (...).
      root_depth: (...) mm, the known root depth (the cycle's second lift), or None to fix the
        size so that the mean bone length is `bone_length_mm`.
      depth_factor: (..., J) `k_0 / k_j` of the invariant input (its offsets are along the
        viewing frame's axis), None for the paper input (offsets along the camera's z).
      max_depth_offset: > 0 bounds the offsets smoothly, `o = B tanh(a / B)` (module
        docstring); 0 leaves them free.
      scale: how a first lift gets its size (`SCALES`, module docstring "Scale"): "bone" fixes
        its mean bone length, "free" takes the root depth from slot 0 of the head.
    Returns:
      (..., J) float32 depths, with `depth[..., ROOT] == root_depth` when it is given.
    """
    outputs = outputs.astype(jnp.float32)
    o = outputs
    if max_depth_offset > 0.0:
        o = max_depth_offset * jnp.tanh(outputs / max_depth_offset)
    o = o.at[..., skeleton.ROOT].set(0.0)
    rel = _soft_floor(1.0 + sigma[..., None] * o, _LIFT_DEPTH_RATIO_FLOOR)  # depth / root depth
    if depth_factor is not None and camera_model == "full":
        # Viewing-frame depth ratios -> camera-frame ones (the weak camera's lateral offsets
        # use the root depth alone, so its depths stay as the network gives them).
        rel = rel * depth_factor
    if root_depth is not None:
        return jnp.asarray(root_depth, jnp.float32)[..., None] * rel
    if scale == "free":
        bound = FREE_LOG_DEPTH_BOUND
        log_depth = bound * jnp.tanh(outputs[..., skeleton.ROOT] / bound)
        return (FREE_DEPTH_UNIT_MM * jnp.exp(log_depth))[..., None] * rel
    # At root depth 1 / sigma the pose's 2D size is 1 (well scaled for the bone lengths); its
    # mean bone length b then gives the root depth that makes it `bone_length_mm`.
    inv_sigma = 1.0 / (sigma + _EPS)
    unit_pose = camera_frame_pose(x2d, rel * inv_sigma[..., None], cam, camera_model)
    d_root = bone_length_mm * inv_sigma / mean_bone_length(unit_pose)
    if scale_correction > 0.0:
        d_root = d_root * jnp.exp(scale_correction * jnp.tanh(outputs[..., skeleton.ROOT]))
    return d_root[..., None] * rel


class LiftNet(nn.Module):
    """2D pose + camera -> per-joint camera-frame depths w (..., J) in mm, float32.

    Attributes:
      dim_l: width of the embedding and of the residual blocks (the paper's dim_l, whose value it
        does not give; Martinez et al. 2017 and ElePose use 1024).
      num_blocks: residual blocks of two Dense layers each (paper: 3).
      num_joints: J.
      dtype: compute dtype of the trunk (bfloat16 on GPU); params, the head, the depths and the
        geometry stay float32.
      negative_slope: LeakyReLU slope (PyTorch's default 0.01, as ElePose and the reference).
      camera_model: 'full' (perspective) or 'weak' (the ablation's W row); used by the size
        normalisation of a first lift.
      bone_length_mm: the mean bone length of the population (the size of a first lift).
      scale_correction: bound of the learned log-size correction (0: off, the unsupervised
        default; see the module docstring).
      camera_input: "invariant" (default) or "paper" (the raw [R|t], f, c, s; module
        docstring, "Camera input").
      max_depth_offset: the bound B of the depth offsets (module docstring; 0: free).
      scale: "bone" (default) or "free", the paper's network-given root depth (module
        docstring, "Scale").
      confidence_input: the per-joint confidences are part of the input (module docstring,
        "Per-joint confidence"); False: the network has no such input and ignores `conf`.
    """

    dim_l: int = 1024
    num_blocks: int = 3
    num_joints: int = skeleton.NUM_JOINTS
    dtype: Any = jnp.float32
    negative_slope: float = 0.01
    camera_model: str = "full"
    bone_length_mm: float = DEFAULT_BONE_LENGTH_MM
    scale_correction: float = 0.0
    camera_input: str = "invariant"
    max_depth_offset: float = DEFAULT_MAX_DEPTH_OFFSET
    scale: str = "bone"
    confidence_input: bool = False

    def setup(self):
        if self.camera_model not in ("full", "weak"):
            raise ValueError(f"camera_model: expected 'full' or 'weak', got {self.camera_model!r}")
        if self.scale not in SCALES:
            raise ValueError(f"scale: expected one of {SCALES}, got {self.scale!r}")
        if self.scale == "free" and self.scale_correction > 0.0:
            raise ValueError("scale_correction: must be 0 with scale='free' (both use slot 0)")
        num_features(self.camera_input, self.num_joints)  # validates the name
        dense = lambda n, name: nn.Dense(
            n, dtype=self.dtype, param_dtype=jnp.float32, name=name
        )  # fmt: skip
        self.embed = dense(self.dim_l, "embed")
        self.blocks = [
            (dense(self.dim_l, f"block{i}_fc1"), dense(self.dim_l, f"block{i}_fc2"))
            for i in range(self.num_blocks)
        ]
        # The head runs in float32: a bf16 output (8 bits of mantissa) would quantise the depth
        # offsets to ~1% of the pose size. Small init: the lifts start near the 2D plane.
        self.head = nn.Dense(
            self.num_joints,
            dtype=jnp.float32,
            param_dtype=jnp.float32,
            kernel_init=nn.initializers.variance_scaling(0.01, "fan_in", "truncated_normal"),
            name="head",
        )

    def outputs(self, features: jax.Array) -> jax.Array:
        """(..., F) features (`num_features`) -> (..., J) raw head outputs (float32)."""
        act = lambda h: nn.leaky_relu(h, self.negative_slope)
        h = act(self.embed(features))
        for fc1, fc2 in self.blocks:
            h = h + act(fc2(act(fc1(h))))
        return self.head(h.astype(jnp.float32))

    def __call__(
        self,
        x2d: jax.Array,
        cam: Camera,
        root_depth: jax.Array | None = None,
        seen_x2d: jax.Array | None = None,
        conf: jax.Array | None = None,
    ):
        """Per-joint depths.

        Args:
          x2d: (..., J, 2) pixels.
          cam: `Camera`, broadcastable against the pose's leading dimensions.
          root_depth: (...) mm or None (see `depths_from_outputs`).
          seen_x2d: (..., J, 2) pixels the network sees instead of `x2d` (a noisy copy, for the
            2D-noise augmentation); the depths still apply to the rays of `x2d`. None: `x2d`.
          conf: (..., J) the confidences of the 2D the network sees (`seen_x2d`, else `x2d`),
            read with `confidence_input` only; None: 1 for every joint.
        Returns:
          (..., J) float32 camera-frame depths in mm; `back_project(x2d, w, cam)` is the pose.
        """
        x2d = jnp.asarray(x2d, jnp.float32)
        _check_x2d(x2d, self.num_joints)
        x2d, cam = _broadcast(x2d, cam)
        feats, sigma, factor = lift_inputs(x2d, cam, self.camera_input)
        if seen_x2d is not None:
            seen = jnp.broadcast_to(jnp.asarray(seen_x2d, jnp.float32), x2d.shape)
            feats = lift_inputs(seen, cam, self.camera_input)[0]
        if self.confidence_input:
            feats = jnp.concatenate([feats, _confidences(conf, x2d.shape[:-1])], axis=-1)
        return depths_from_outputs(
            self.outputs(feats),
            x2d,
            cam,
            sigma,
            root_depth,
            camera_model=self.camera_model,
            bone_length_mm=self.bone_length_mm,
            scale_correction=self.scale_correction,
            depth_factor=factor,
            max_depth_offset=self.max_depth_offset,
            scale=self.scale,
        )


def _confidences(conf: jax.Array | None, shape: tuple[int, ...]) -> jax.Array:
    """(..., J) float32 confidences broadcast to `shape`; None: 1 for every joint."""
    if conf is None:
        return jnp.ones(shape, jnp.float32)
    conf = jnp.asarray(conf, jnp.float32)
    if conf.shape[-1:] != shape[-1:]:
        raise ValueError(f"conf: expected shape (..., {shape[-1]}), got {tuple(conf.shape)}")
    return jnp.broadcast_to(conf, shape)


def depth_fn(model: LiftNet, params, seen_conf: jax.Array | None = None):
    """The `(x2d, cam, root_depth, seen_x2d) -> depth` callable that `cycle.run_cycle` takes
    (`seen_x2d`: what the network sees instead of `x2d`, or None; `LiftNet.__call__`).

    `seen_conf` (..., J): the confidences of `seen_x2d`, the detector-like 2D of the first
    lift, given with it. A lift without `seen_x2d` gets none (1 for every joint): in the cycle
    that is the second lift, whose input is the projection of a rotated lift, which no
    detector saw and whose joints are all where the lift put them; and a first lift of clean
    2D (the noise off), which is exact."""

    def fn(x2d, cam, root_depth=None, seen_x2d=None):
        conf = seen_conf if seen_x2d is not None else None
        return model.apply(params, x2d, cam, root_depth, seen_x2d, conf)

    return fn


def lift(
    model: LiftNet,
    params,
    x2d: jax.Array,
    cam: Camera,
    root_depth: jax.Array | None = None,
    conf: jax.Array | None = None,
) -> jax.Array:
    """(..., J, 2) px + Camera -> (..., J, 3) world mm: the back-projection at LiftNet's depths.

    `conf` (..., J): the detection's per-joint confidences (`LiftNet.confidence_input`; None:
    1 for every joint; ignored by a network without the input)."""
    x2d = jnp.asarray(x2d, jnp.float32)
    _check_x2d(x2d, model.num_joints)
    camera.check_camera(cam, "x2d", x2d.shape[:-2])
    x2d, cam = _broadcast(x2d, cam)
    _, back_project = camera.projection_fns(model.camera_model)
    return back_project(x2d, model.apply(params, x2d, cam, root_depth, None, conf), cam)


def init(model: LiftNet, key: jax.Array, batch: int = 1):
    """Parameters for `model` from a dummy batch (a standing pose in front of a camera)."""
    spread = jnp.linspace(-1.0, 1.0, model.num_joints)[:, None] * jnp.array([0.1, 0.2])
    x2d = jnp.broadcast_to(spread, (batch, model.num_joints, 2))
    cam = Camera(jnp.ones((batch, 2)), jnp.zeros((batch, 2)), jnp.eye(3), jnp.zeros(3))
    return jax.jit(model.init)(key, x2d, cam)  # jitted: eager init dispatches ~100 small ops


# `LiftNet`'s constructor arguments that a config's `model` block holds: every field but the
# compute dtype (a property of the machine, `config.dtype`) and Flax's own `parent` / `name`.
MODEL_ARGS = tuple(
    f.name
    for f in dataclasses.fields(LiftNet)
    if f.init and f.name not in ("dtype", "parent", "name")
)
# Fields that runs (and the bundle) written before they existed lack, with the value those
# runs were trained with: runs before the invariant camera input fed the raw [R|t] with
# unbounded depth offsets, all scaled their first lift by the bone length, all had 17
# joints and none had the confidence input.
_LEGACY_ARGS = {
    "camera_input": "paper",
    "max_depth_offset": 0.0,
    "scale": "bone",
    "num_joints": skeleton.NUM_JOINTS,
    "confidence_input": False,
}
# Options that older configs kept in `model` but that belong to the cycle
# (`config.cycle.second_lift_root`, `cycle.run_cycle`): not the network's.
_MOVED_OUT = ("second_lift_root",)


def model_spec(config: Any) -> dict:
    """`LiftNet` keyword arguments (`MODEL_ARGS`, all but dtype) of a LiftNet config.

    `config`: a config (`ml_collections.ConfigDict` or dict, `configs/liftnet.py`), a run's
    `config.json` (`{"model": "liftnet", "config": ...}`) or its "config", or a bundle's
    `{"model": model.json's "model_config"}`. The one place where older formats are migrated
    at read time: `camera_model` at the config's top level (before it moved into `model`),
    `model.second_lift_root` (now `cycle.second_lift_root`, dropped here) and the fields of
    `_LEGACY_ARGS` that runs written before them lack (filled with what those runs used).
    Values are cast to the fields' types (JSON has no int / float distinction).

    Raises:
      ConfigError: no `model` block, an unknown field in it, or no `camera_model`.
    """
    if hasattr(config, "to_dict"):
        config = config.to_dict()
    if not isinstance(config, Mapping):
        raise ConfigError(f"config: expected a LiftNet config, got {type(config).__name__}")
    if not isinstance(config.get("model"), Mapping) and isinstance(config.get("config"), Mapping):
        config = config["config"]  # a run's config.json: {"model": "liftnet", "config": {...}}
    model = config.get("model")
    if not isinstance(model, Mapping):
        raise ConfigError(
            f"config.model: expected the LiftNet fields {MODEL_ARGS}, got {model!r:.80}"
        )
    spec = {k: v for k, v in model.items() if k not in _MOVED_OUT}
    if "camera_model" not in spec and "camera_model" in config:
        spec["camera_model"] = config["camera_model"]  # before it moved into `model`
    for k, v in _LEGACY_ARGS.items():
        spec.setdefault(k, v)
    unknown = sorted(set(spec) - set(MODEL_ARGS))
    missing = [k for k in MODEL_ARGS if k not in spec]
    if unknown or missing:
        raise ConfigError(
            f"config.model: expected the LiftNet fields {MODEL_ARGS}; "
            f"unknown {unknown}, missing {missing}"
        )
    defaults = {f.name: f.default for f in dataclasses.fields(LiftNet)}
    try:
        return {k: type(defaults[k])(spec[k]) for k in MODEL_ARGS}
    except (TypeError, ValueError) as err:
        raise ConfigError(f"config.model: a field of the wrong type ({err})") from None
