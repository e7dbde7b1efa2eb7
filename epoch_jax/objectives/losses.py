"""The LiftNet losses (paper Sec. 3.1-3.2, supplementary "Optimization of Loss Function Weights").

One function per term, each pure `jnp` on (..., J, 2|3) poses and reduced to a scalar mean over
every leading (batch) dimension:

- `l2d(x_hat, x_tilde)`: L1 between the input 2D pose and its version after the cycle, per
  coordinate, in units of the pose's 2D size (`normalization.pose_scale` of x_hat): a pixel
  error means nothing without the pose's size in pixels, and this keeps the term independent of
  the image resolution and of the subject's distance. `unit="px"` is the paper's ||x - x~||_1
  on pixels (Sec. 3.2), as a mean per coordinate.
- `l3d(y_a, y_b)`: mean per-joint L2 distance in metres (ElePose and the PyTorch reference).
- `nf_loss(x2d, flow_prior)`: -log p of the normalised 2D pose under the frozen flow, scaled
  to ~[0, 1] by the flow's (low, span) (`flows.nf_loss`).
- `bone_ratio_loss(y)`: ElePose's prior on the ratios of the 16 bone lengths to their mean,
  sum over bones of the squared difference, scale-free; or, given a band (`bone_ratio_band`),
  zero inside a population's range of ratios and quadratic outside it.
- `limbs_loss(y)`: the paper's fold constraint on knees and elbows (eq. 3), on the cosines of
  the limb segments with the body normal and with the fold direction per limb from
  `skeleton.LIMB_FOLD_SIGN`; `form="paper"` is eq. 3 as written (`limb_fold_paper`).
- `deformation_loss(y_hat, y_tilde)`: pairs of poses of the batch (each with its neighbour,
  `jnp.roll` by one) must have been deformed alike by the cycle, in metres.

`liftnet_loss` combines them with the weights of the supplementary (lambda = 10 on L2D and
L_bone, 0.1 on L_limbs, 1 elsewhere; `DEFAULT_WEIGHTS`), each weight a config field.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from epoch_jax.geometry import camera, normalization, skeleton
from epoch_jax.objectives import flows
from epoch_jax.objectives.rle import rle_loss  # noqa: F401  (L_RLE lives with its flow in rle.py)

MM_PER_M = 1000.0  # 3D terms are in metres, so a 5 cm error costs 0.05
_EPS = 1e-8

# Supplementary: lambda = 10 on L2D and L_bone, 0.1 on L_limbs (a regulariser), NF scaled to
# [0, 1] with weight 1, L3D and L_def weight 1.
DEFAULT_WEIGHTS: Mapping[str, float] = {
    "w_2d": 10.0,
    "w_3d": 1.0,
    "w_nf": 1.0,
    "w_bone": 10.0,
    "w_limbs": 0.1,
    "w_def": 1.0,
}
TERMS = ("l2d", "l3d", "nf", "bone", "limbs", "def")  # metric names, in `DEFAULT_WEIGHTS` order
# The behind-camera barrier's metric name: weighted as L2D (`w_2d`), logged apart from it.
BARRIER_TERM = "behind"
L2D_UNITS = ("pose", "px")  # `l2d`'s unit: the pose's 2D size (default) or pixels (the paper)
LIMBS_FORMS = ("unit", "paper")  # `limbs_loss`: cosines + fold signs (default) or eq. 3 as written

# Joint indices as int32: jax caches the device constant of a numpy index array, and an int64
# one cached under `jax.enable_x64` (the float64 gradient checks) breaks later float32 gathers.
_BONE_CHILDREN = np.asarray(skeleton.BONE_CHILDREN, np.int32)
_BONE_PARENTS = np.asarray(skeleton.BONE_PARENTS, np.int32)
# The six left/right bone pairs (bone b ends at joint b + 1): hips, thighs, shins, shoulders,
# upper arms, forearms.
_LEFT_BONES = np.asarray([j - 1 for j in skeleton.JOINTS_LEFT], np.int32)
_RIGHT_BONES = np.asarray([j - 1 for j in skeleton.JOINTS_RIGHT], np.int32)
_LIMBS = np.asarray(skeleton.LIMBS, np.int32)  # (L, 3) proximal, middle, distal joints
_LEGS = np.asarray(skeleton.LEGS, np.int32)  # (2, 3) hip, knee, ankle


def _check(name: str, x: jax.Array, dim: int) -> jax.Array:
    x = jnp.asarray(x)
    if x.ndim < 2 or x.shape[-1] != dim:
        raise ValueError(f"{name}: expected shape (..., J, {dim}), got {tuple(x.shape)}")
    return x


def _check_same(name_a: str, a: jax.Array, name_b: str, b: jax.Array) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_b}: expected the shape of {name_a} {a.shape}, got {b.shape}")


def _safe_norm(v: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm with a finite gradient at 0."""
    return jnp.sqrt(jnp.sum(v * v, axis=axis) + _EPS)


def _unit(v: jax.Array) -> jax.Array:
    return v / _safe_norm(v)[..., None]


# ----------------------------------------------------------------------------- cycle terms
def _pose_mean(per_pose: jax.Array, weights: jax.Array | None) -> jax.Array:
    """Mean of (...) per-pose values, weighted by `weights` (...) when given (0 when every
    weight is 0: no pose counts)."""
    if weights is None:
        return jnp.mean(per_pose)
    weights = jnp.broadcast_to(jnp.asarray(weights, per_pose.dtype), per_pose.shape)
    return jnp.sum(weights * per_pose) / jnp.maximum(jnp.sum(weights), 1.0)


def l2d(
    x_hat: jax.Array,
    x_tilde: jax.Array,
    scale: jax.Array | None = None,
    weights: jax.Array | None = None,
    unit: str = "pose",
) -> jax.Array:
    """L1 2D cycle loss: mean over poses, joints and (u, v) of |x_hat - x_tilde| / scale.

    Args:
      x_hat, x_tilde: (..., J, 2) in the same unit (pixels).
      scale: (...) per-pose unit; default the 2D size of x_hat (`pose_scale`, no gradient).
      weights: (...) per-pose weights of the mean (e.g. 0 for poses left out), or None.
      unit: "pose" (divide by `scale`) or "px" (the paper's pixels; `scale` must be None).
    """
    x_hat, x_tilde = _check("x_hat", x_hat, 2), _check("x_tilde", x_tilde, 2)
    _check_same("x_hat", x_hat, "x_tilde", x_tilde)
    if unit not in L2D_UNITS:
        raise ValueError(f"unit: expected one of {L2D_UNITS}, got {unit!r}")
    if unit == "px":
        if scale is not None:
            raise ValueError("scale: must be None with unit='px'")
        scale = jnp.ones(x_hat.shape[:-2], x_hat.dtype)
    if scale is None:
        scale = jax.lax.stop_gradient(normalization.pose_scale(x_hat))
    err = jnp.abs(x_hat - x_tilde) / (jnp.asarray(scale)[..., None, None] + _EPS)
    return _pose_mean(jnp.mean(err, axis=(-1, -2)), weights)


def l3d(
    y_a: jax.Array, y_b: jax.Array, unit_mm: float = MM_PER_M, weights: jax.Array | None = None
) -> jax.Array:
    """L2 3D cycle loss: mean per-joint Euclidean distance, (..., J, 3) mm -> scalar in metres
    (`weights`: (...) per-pose weights of the mean, or None)."""
    y_a, y_b = _check("y_a", y_a, 3), _check("y_b", y_b, 3)
    _check_same("y_a", y_a, "y_b", y_b)
    return _pose_mean(jnp.mean(_safe_norm(y_a - y_b), axis=-1), weights) / unit_mm


def deformation_loss(
    y_hat: jax.Array,
    y_tilde: jax.Array,
    unit_mm: float = MM_PER_M,
    shift: int = 1,
    weights: jax.Array | None = None,
) -> jax.Array:
    """L_def: || (y_hat_a - y_hat_b) - (y_tilde_a - y_tilde_b) || for pairs of the batch.

    Each pose a is paired with b = the pose `shift` places before it along the batch axis (the
    axis in front of the joints, `jnp.roll`), so every pose is in two pairs. Mean per-joint
    distance in metres.

    Args:
      y_hat, y_tilde: (..., B, J, 3) mm, B >= 2.
      weights: (..., B) per-pose weights or None; a pair counts with the product of its two.
    """
    y_hat, y_tilde = _check("y_hat", y_hat, 3), _check("y_tilde", y_tilde, 3)
    _check_same("y_hat", y_hat, "y_tilde", y_tilde)
    if y_hat.ndim < 3 or y_hat.shape[-3] < 2:
        raise ValueError(
            f"y_hat: expected shape (..., B, J, 3) with B >= 2 poses, got {tuple(y_hat.shape)}"
        )
    e = y_hat - y_tilde  # (a - b) - (a~ - b~) = e_a - e_b
    per_pair = jnp.mean(_safe_norm(e - jnp.roll(e, shift, axis=-3)), axis=-1)
    if weights is not None:
        weights = jnp.asarray(weights, per_pair.dtype)
        weights = weights * jnp.roll(weights, shift, axis=-1)
    return _pose_mean(per_pair, weights) / unit_mm


def supervised_loss(y_hat: jax.Array, y_gt: jax.Array, unit_mm: float = MM_PER_M) -> jax.Array:
    """The supervised baseline's L3D: root-relative mean per-joint distance to the ground truth
    (metres). Root-relative because the absolute position of a lift is fixed by the size
    convention of `models/liftnet.py`, not learned."""
    y_hat, y_gt = _check("y_hat", y_hat, 3), _check("y_gt", y_gt, 3)
    _check_same("y_hat", y_hat, "y_gt", y_gt)
    root = slice(skeleton.ROOT, skeleton.ROOT + 1)
    return l3d(y_hat - y_hat[..., root, :], y_gt - y_gt[..., root, :], unit_mm)


def prior_points(x2d: jax.Array, cam: Any, frame: str) -> jax.Array:
    """(..., J, 2) px -> the coordinates a flow prior of `frame` scores (`flows.PRIOR_FRAMES`):
    the pixels themselves ("image") or the pose seen from its viewing frame ("viewing",
    `camera.viewing_coordinates`; `cam` is then the pose's camera)."""
    if frame == "image":
        return x2d
    if frame == "viewing":
        if cam is None:
            raise ValueError("cam: a 'viewing' flow prior needs the pose's camera (got None)")
        return camera.viewing_coordinates(x2d, cam)[0]
    raise ValueError(f"frame: expected one of {flows.PRIOR_FRAMES}, got {frame!r}")


def nf_loss(
    x2d: jax.Array, flow_prior: Mapping[str, Any], weights: jax.Array | None = None
) -> jax.Array:
    """L_NF: mean scaled -log p of (..., J, 2) poses (any unit) under the frozen flow prior.

    `flow_prior` is `{"params", "low", "span", "config"}` (`flows.make_prior` /
    `flows.load_prior`); the flow parameters get no gradient, the poses do.
    """
    x2d = _check("x2d", x2d, 2)
    return _pose_mean(flows.nf_loss(x2d.astype(jnp.float32), flow_prior), weights)


# ----------------------------------------------------------------------------- priors
def bone_lengths(y: jax.Array) -> jax.Array:
    """(..., J, 3) -> (..., 16) lengths of `skeleton.BONES`."""
    y = _check("y", y, 3)
    return _safe_norm(y[..., _BONE_CHILDREN, :] - y[..., _BONE_PARENTS, :])


def bone_ratios(y: jax.Array) -> jax.Array:
    """(..., J, 3) -> (..., 16) bone lengths divided by their mean (scale-free)."""
    lengths = bone_lengths(y)
    return lengths / jnp.mean(lengths, axis=-1, keepdims=True)


def bone_ratio_loss(
    y: jax.Array, prior: Any = skeleton.BONE_RATIO_PRIOR, symmetry: float = 1.0
) -> jax.Array:
    """L_bone: mean over poses of a per-bone penalty on r = `bone_ratios(y)`.

    Args:
      y: (..., J, 3).
      prior: the target, in `skeleton.BONES` order:
        - (16,) ratios: ElePose's sum_bones (r - prior)^2 (the Human3.6M prior by default);
        - (2, 16) a band (low, high) of plausible ratios: sum_bones of the squared distance
          of r outside [low, high], zero inside (`bone_ratio_band`: a population of people,
          not one body), plus `symmetry` x sum_pairs (r_left - r_right)^2 over the six
          left/right bone pairs (every person is symmetric);
        - None: the batch's own mean ratios (no gradient), which suits a dataset whose
          proportions differ from Human3.6M's.
    """
    r = bone_ratios(y)
    nb = len(skeleton.BONES)
    if prior is None:
        target = jax.lax.stop_gradient(jnp.mean(r.reshape(-1, r.shape[-1]), axis=0))
        return jnp.mean(jnp.sum((r - target) ** 2, axis=-1))
    target = jnp.asarray(prior, r.dtype)
    if target.shape == (2, nb):
        below = jax.nn.relu(target[0] - r)
        above = jax.nn.relu(r - target[1])
        # People differ, but each is symmetric: a band per bone alone would let a lift
        # trade a left bone's length against the right's (a depth error), so the left and
        # right bones of each pair must also be equal.
        asym = r[..., _LEFT_BONES] - r[..., _RIGHT_BONES]
        band = jnp.sum(below**2 + above**2, axis=-1)
        return jnp.mean(band + symmetry * jnp.sum(asym**2, axis=-1))
    if target.shape != (nb,):
        raise ValueError(f"prior: expected shape ({nb},) or (2, {nb}), got {target.shape}")
    return jnp.mean(jnp.sum((r - target) ** 2, axis=-1))


def bone_ratio_band(y: jax.Array, coverage: float = 0.95) -> jax.Array:
    """(2, 16) the central `coverage` interval of each bone's ratio over poses (N, J, 3): the
    band of `bone_ratio_loss` that a population's plausible proportions fill."""
    r = bone_ratios(y).reshape(-1, len(skeleton.BONES))
    tail = (1.0 - coverage) / 2.0
    return jnp.quantile(r, jnp.asarray([tail, 1.0 - tail]), axis=0)


def body_normal(y: jax.Array) -> jax.Array:
    """(..., J, 3) -> (..., 3) unit forward normal of the hips-spine plane.

    N = B x A with B = right hip -> left hip and A = pelvis -> thorax (`skeleton.HIPS`,
    `skeleton.SPINE_AXIS`): forward (the facing direction) in a right-handed frame. The paper
    writes N = A x B; only the sign differs, which `skeleton.LIMB_FOLD_SIGN` accounts for.
    """
    y = _check("y", y, 3)
    hips = y[..., skeleton.HIPS[1], :] - y[..., skeleton.HIPS[0], :]
    spine = y[..., skeleton.SPINE_AXIS[1], :] - y[..., skeleton.SPINE_AXIS[0], :]
    return _unit(jnp.cross(hips, spine))


def limb_fold(y: jax.Array) -> jax.Array:
    """(..., J, 3) -> (..., L) the signed fold violation of each limb of `skeleton.LIMBS`.

    P_l = N . unit(proximal), D_l = N . unit(distal) (cosines, so scale-free), and the
    violation is sign_l (P_l - D_l) with sign_l from `skeleton.LIMB_FOLD_SIGN`: positive for a
    knee whose shin points further forward than its thigh and for an elbow whose forearm points
    further backward than its upper arm.
    """
    n = body_normal(y)[..., None, :]
    a, b, c = (y[..., _LIMBS[:, k], :] for k in range(3))
    proximal = jnp.sum(n * _unit(b - a), axis=-1)
    distal = jnp.sum(n * _unit(c - b), axis=-1)
    return jnp.asarray(skeleton.LIMB_FOLD_SIGN, y.dtype) * (proximal - distal)


def knee_hyperextension(y: jax.Array) -> jax.Array:
    """(..., J, 3) -> (..., 2) how far each knee (right, left: `skeleton.LEGS`) bends the wrong
    way: the sine of its bend about the hip line, unit(thigh) x unit(shin) . unit(right hip ->
    left hip), negated. A knee bent the natural way (the shin behind the thigh) is negative, a
    straight one 0, one bent backwards positive.

    The knee is a hinge whose axis the hip's limited rotation keeps near the hip line, so the
    test holds in any posture: sitting, climbing, bending over. `limb_fold` measures the
    limbs against the hips-spine normal instead, which turns with the spine, and true poses
    of climbing and bending over break it (mostly at the elbows, whose hinge the upper arm's
    free twist can point anywhere); this test they keep (BENCHMARKS.md, "Video
    refinement")."""
    y = _check("y", y, 3)
    axis = _unit(y[..., skeleton.HIPS[1], :] - y[..., skeleton.HIPS[0], :])
    hip, knee, ankle = (y[..., _LEGS[:, k], :] for k in range(3))
    bend = jnp.cross(_unit(knee - hip), _unit(ankle - knee))
    return -jnp.sum(bend * axis[..., None, :], axis=-1)


def limb_fold_paper(y: jax.Array, unit_mm: float = MM_PER_M) -> jax.Array:
    """(..., J, 3) mm -> (..., L) eq. 3's `P_l - D_l` as the paper writes it, in metres.

    `P_l = N . p_l`, `D_l = N . d_l` with p_l, d_l the proximal and distal segment vectors
    themselves (not unit vectors) and N the unit normal along the walking direction
    (`body_normal`), one inequality for every limb. Applied to knees and elbows alike it
    penalises one of the two when bent the natural way (`skeleton.LIMB_FOLD_SIGN`); this is
    the paper's form for the ablation, not the default.
    """
    n = body_normal(y)[..., None, :]
    a, b, c = (y[..., _LIMBS[:, k], :] for k in range(3))
    return jnp.sum(n * ((b - a) - (c - b)), axis=-1) / unit_mm


def limbs_loss(y: jax.Array, form: str = "unit") -> jax.Array:
    """L_limbs (paper eq. 3): mean over poses and limbs of max(0, fold violation).

    `form`: "unit" (`limb_fold`, the default) or "paper" (`limb_fold_paper`)."""
    if form not in LIMBS_FORMS:
        raise ValueError(f"form: expected one of {LIMBS_FORMS}, got {form!r}")
    fold = limb_fold(y) if form == "unit" else limb_fold_paper(y)
    return jnp.mean(jax.nn.relu(fold))


# ----------------------------------------------------------------------------- total
def check_weights(
    weights: Mapping[str, Any], expected: Mapping[str, float], flow_prior: Any
) -> dict[str, float]:
    """A loss's weights as floats: every key of `expected` present, and a flow prior given
    unless `w_nf` is 0 (shared by `liftnet_loss` and `models.regnet.regnet_loss`)."""
    missing = [k for k in expected if k not in weights]
    if missing:
        raise ValueError(f"weights: missing {missing} (expected keys {list(expected)})")
    w = {k: float(weights[k]) for k in expected}
    if flow_prior is None and w.get("w_nf", 0.0) != 0.0:
        raise ValueError("flow_prior: required when weights['w_nf'] != 0 (got None)")
    return w


def liftnet_loss(
    out: Any,
    flow_prior: Mapping[str, Any] | None,
    weights: Mapping[str, float] = DEFAULT_WEIGHTS,
    *,
    bone_prior: Any = skeleton.BONE_RATIO_PRIOR,
    bone_symmetry: float = 1.0,
    y_gt: jax.Array | None = None,
    cam: Any = None,
    prior_frame: str = "image",
    l2d_unit: str = "pose",
    limbs: str = "unit",
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """L_lift = w_2d L2D + w_3d L3D + w_nf L_NF + w_bone L_bone + w_limbs L_limbs + w_def L_def.

    Args:
      out: `cycle.CycleOutputs`.
      flow_prior: the frozen flow (see `nf_loss`); None only when `weights["w_nf"] == 0`.
      weights: `w_2d, w_3d, w_nf, w_bone, w_limbs, w_def` (a config's `loss` block).
      bone_prior: the target of `bone_ratio_loss` (None: the batch mean); bone_symmetry: its
        left-right term's weight for a band prior.
      y_gt: (..., J, 3) ground truth: the supervised baseline, whose loss is
        `w_3d * supervised_loss(y_hat, y_gt)` alone; the unsupervised terms are still computed
        and returned as metrics (without gradient).
      cam, prior_frame: the cycle's camera and the coordinates the flow prior scores
        (`prior_points`; the camera is needed for a "viewing" prior).
      l2d_unit: `l2d`'s unit (`L2D_UNITS`); limbs: `limbs_loss`'s form (`LIMBS_FORMS`).
    Returns:
      (total, terms): terms holds every term unweighted ("l2d", "l3d", "nf", "bone", "limbs",
      "def", the barrier "behind" (0 without `out.behind`; weighted by `w_2d`), and "sup"
      when supervised).
    """
    w = check_weights(weights, DEFAULT_WEIGHTS, flow_prior)
    vis = out.visible
    if vis is None:  # every pose counts
        vis = jnp.ones(out.x_hat.shape[:-2], jnp.float32)
    # Poses whose rotated views put a joint at or behind the camera (`cycle.MIN_REL_DEPTH`)
    # are left out of the cycle terms (their projections are meaningless) and pushed back by
    # the barrier `out.behind`, weighted as L2D, so that leaving the view never pays.
    barrier = jnp.mean(out.behind) if out.behind is not None else jnp.zeros(())
    terms = {
        "l2d": l2d(out.x_hat, out.x_tilde, weights=vis, unit=l2d_unit),
        "l3d": l3d(out.y_hat_r, out.y_tilde_r, weights=vis),
        "nf": (
            nf_loss(prior_points(out.x_hat_r, cam, prior_frame), flow_prior, weights=vis)
            if flow_prior is not None
            else jnp.zeros(())
        ),
        "bone": bone_ratio_loss(out.y_hat, bone_prior, bone_symmetry),
        "limbs": limbs_loss(out.y_hat, limbs),
        "def": deformation_loss(out.y_hat, out.y_tilde, weights=vis),
        BARRIER_TERM: barrier,
    }
    if y_gt is not None:
        terms = {k: jax.lax.stop_gradient(v) for k, v in terms.items()}
        terms["sup"] = supervised_loss(out.y_hat, y_gt)
        return w["w_3d"] * terms["sup"], terms
    total = sum(w[k] * terms[t] for k, t in zip(DEFAULT_WEIGHTS, TERMS, strict=True))
    return total + w["w_2d"] * barrier, terms
