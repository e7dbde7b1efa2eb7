"""Detector keypoints (COCO-17, OpenPose BODY_25 / COCO-18) to and from the H36M-17 skeleton.

Two directions, one geometry:

- **Detector -> lifter** (`h36m_from_coco17`, `h36m_from_body25`): the 2D keypoints of a
  COCO-style detector (mmpose, detectron2, ultralytics, OpenPose) become the H36M-17 2D pose
  LiftNet lifts, with per-joint confidence and a mask of the joints that were filled in.
- **Mocap -> training data** (`coco17_from_h36m`, `coco_like_h36m_2d`): COCO-17 keypoints
  built in 3D from an H36M-17 mocap pose, projected and converted back, give the 2D a
  detector-fed LiftNet sees, so it can be trained on what it will be given.

Construction (`H36M_FROM_COCO17`). Every H36M joint is a fixed affine combination of COCO
keypoints (each row of the (17, 17) matrix sums to 1), so the same formulas act on 2D pixels
and on 3D points: `h36m_joints_from_coco17` takes (..., 17, D) for any D. In 2D an affine
combination of projections equals the projection of the combination only up to perspective
(exact for a weak-perspective camera; sub-pixel for people a few metres away).

- Shoulders, elbows, wrists, knees, ankles: the COCO keypoints themselves.
- Hips. COCO's hip keypoints are not the hip-joint centres of H36M / mocap skeletons: pose
  estimators trained on COCO-style labels place the hips with a systematic 30-50 mm offset
  from marker-based hip-joint centres (Needham et al., "The accuracy of several pose
  estimation methods for 3D joint centre localisation", Sci. Rep. 11:20673, 2021), and
  SMPL-fitting codes (SPIN's SMPLify) leave the detector hips out for that reason. The
  direction is our assumption (not measured here): the labels sit higher and wider (on
  the body's outline, over the greater trochanter) than the joint centre. We model it as
  `COCO hip = hip + HIP_WIDEN (hip - other hip) + HIP_RAISE (thorax - pelvis)` (10 % of the
  hip width outwards, 6 % of the torso upwards: 19 mm + 29 mm, 35 mm in all on the CMU
  skeleton, inside Needham's range) and invert it exactly here. VideoPose3D / MotionBERT-style
  converters use the COCO hips as they are.
- Pelvis = midpoint of the (corrected) hips and thorax = midpoint of the shoulders, as the
  mocap conversion builds them (`data/mocap.py`); spine = pelvis + SPINE_FRACTION (thorax -
  pelvis) with SPINE_FRACTION = 0.5: on the CMU dev data's train split the spine joint lies
  at 0.5000 of the pelvis-thorax segment (std 1e-7, 7,180 frames) because its conversion
  put it there.
- Neck/Nose (H36M 9) and Head (H36M 10) from the face: affine combinations of the nose, the
  eye midpoint, the ear midpoint and the shoulder midpoint (`NECK_FROM_FACE`,
  `HEAD_FROM_FACE`), least-squares fits on the train split of the CMU dev data through the
  face model below, with a ridge penalty chosen to minimise bias^2 + detector noise^2: the
  exact inverse of the face model (weights up to +-2) turns detector noise on the face
  into 40 mm of head-top noise, the ridge fit into 28 mm at a 12 mm bias (noise model: COCO's
  per-keypoint annotation spread, the OKS sigmas, at a 600 mm
  person scale). `benchmarks/keypoint_construction.py` reproduces the fit and the table.

Face model (`coco17_from_h36m`). In the mocap data (`data/mocap.py`), H36M 9 is the start
of the head bone (the top of the neck) and H36M 10 the end of the head bone, 100 mm further.
The head frame: up = the head-neck axis (9 -> 10); forward = the shoulders' left-right
direction crossed with it (the face turns with the shoulders: the skeleton has no head yaw);
left = up x forward. The mocap head axis leans back from the anatomical vertical: on the
train split it points 23.0 deg behind the torso axis on average (median 22.1 deg), so the
face is placed in that frame turned forwards by HEAD_AXIS_TILT_DEG. Offsets, in head-bone
lengths h from H36M 9 in the upright face (up, forward, left), anthropometric round numbers:
ears (0.25, 0, +-0.72) (the ear canal a little above the top of the neck, head breadth
~145 mm), eyes (0.45, 0.80, +-0.32) (20 mm above the ears, interpupillary ~64 mm), nose tip
(0.12, 1.05, 0) (33 mm below the eyes, in front).

Measured construction error (3D, mm, `h36m_joints_from_coco17(coco17_from_h36m(y))` against
the mocap joints `y`; val split of ../shared/data/cmu_mocap17_dev.npz, 729 frames; the
fitted constants come from the train split):

    joint        mean   p95    max  | naive route (COCO hips as they are; nose; mid-eyes)
    pelvis        0.0   0.0    0.0  |  29.5
    hips          0.0   0.0    0.0  |  35.3
    spine         0.0   0.0    0.0  |  14.8
    thorax        0.0   0.0    0.0  |   0.0
    neck/nose     2.6   4.2    6.2  | 105.7
    head         12.1  15.0   16.8  | 128.0
    limbs         0.0   0.0    0.0  |   0.0

In 2D (`coco_like_h36m_2d` against `camera.project` of the mocap joints, val split through
the four Human3.6M cameras, sequences placed as the renderer does) the built joints differ
by perspective only, on top of the head's bias: mean / max px pelvis 0.32 / 1.9, hips
0.21 / 1.7, spine 0.84 / 5.3, thorax 0.69 / 3.1, neck/nose 0.49 / 1.8, head 2.0 / 6.9; limbs
0 (exact).

The pelvis, hips and spine are exact because the hip model is inverted exactly; on real
detector keypoints their error is what the hip model misses. The naive route (the mapping of
VideoPose3D / MotionBERT-style converters applied to our COCO keypoints) shows what the
corrections are worth.

Missing / low-confidence joints (`missing_keypoints`, `fill_missing`). A keypoint is missing
when its confidence is below `min_conf` (default 0.3; NaN counts as missing) or its
coordinates are not finite or exactly (0, 0) (how OpenPose and several COCO exporters write
an undetected joint). The lifter needs a full pose, so missing keypoints get a plausible fill,
in COCO space before the construction:

1. A mean frontal COCO-17 pose (`COCO17_TEMPLATE`, from the train split) is fitted to the
   visible keypoints by a 2D similarity (scale, rotation, translation; mirrored too, for a
   person seen from behind; the better of the two fits is kept), closed form.
2. A missing left/right keypoint whose partner is visible is the partner mirrored about the
   body's midline (through the mid-shoulders and mid-hips; the fitted template's axis of
   symmetry where those are missing): it keeps the pose's own limb.
   Otherwise (the nose, or both sides missing) it is the fitted template's keypoint; a limb
   keypoint (elbow, wrist, knee, ankle) then hangs from its visible or filled parent by the
   template's bone, so the limb stays attached.

Outputs mark it: `filled` (..., 17) is True for every H36M joint built from a filled
keypoint, and a filled keypoint's confidence counts as 0. A built joint's confidence is the
*minimum* of its sources' confidences (as reliable as its least reliable source; a product
would make joints built from many sources look worse than their sources). A pose with fewer
than `MIN_VISIBLE` visible keypoints cannot be placed: its x2d is NaN and `filled` is all
True; callers drop such poses.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from epoch_jax.geometry import camera, normalization, skeleton

# ----------------------------------------------------------------------------- joint tables
# COCO-17 person keypoints, in the order of the COCO annotation files'
# `categories[0]["keypoints"]` (person_keypoints_*2017.json, cocodataset.org/#format-data).
# Left / right are the person's own.
COCO17_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
NUM_COCO17 = 17
C_NOSE, C_LEYE, C_REYE, C_LEAR, C_REAR = 0, 1, 2, 3, 4
C_LSHO, C_RSHO, C_LELB, C_RELB, C_LWRI, C_RWRI = 5, 6, 7, 8, 9, 10
C_LHIP, C_RHIP, C_LKNE, C_RKNE, C_LANK, C_RANK = 11, 12, 13, 14, 15, 16
# COCO's left/right swap (the annotation files' flip pairs); the nose is its own partner.
COCO17_FLIP: tuple[int, ...] = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)

# (COCO keypoint, H36M joint) pairs that are the same joint: shoulders, elbows, wrists, knees
# and ankles.
COCO17_LIMBS_TO_H36M: tuple[tuple[int, int], ...] = (
    (C_LSHO, 11), (C_RSHO, 14), (C_LELB, 12), (C_RELB, 15), (C_LWRI, 13), (C_RWRI, 16),
    (C_LKNE, 5), (C_RKNE, 2), (C_LANK, 6), (C_RANK, 3),
)  # fmt: skip

# (limb keypoint, parent) of COCO's limb chains, parents first: the template fill hangs a
# missing limb keypoint from its parent.
COCO17_LIMB_PARENTS: tuple[tuple[int, int], ...] = (
    (C_LELB, C_LSHO), (C_RELB, C_RSHO), (C_LKNE, C_LHIP), (C_RKNE, C_RHIP),
    (C_LWRI, C_LELB), (C_RWRI, C_RELB), (C_LANK, C_LKNE), (C_RANK, C_RKNE),
)  # fmt: skip

# OpenPose BODY_25 (doc/02_output.md, "Pose Output Format (BODY_25)").
BODY25_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar",
    "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
# OpenPose's COCO model, 18 keypoints (doc/02_output.md, "Pose Output Format (COCO)").
COCO18_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "RHip",
    "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
)  # fmt: skip
# coco17[..., i, :] = body25[..., BODY25_TO_COCO17[i], :]. BODY_25's Neck and MidHip (the
# shoulders' and hips' midpoints in OpenPose's training labels) and the feet are not used:
# the construction builds its own midpoints, the same way for every detector.
BODY25_TO_COCO17: tuple[int, ...] = (0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11)
# coco17[..., i, :] = coco18[..., COCO18_TO_COCO17[i], :] (the Neck is not used).
COCO18_TO_COCO17: tuple[int, ...] = (0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10)

# ----------------------------------------------------------------------------- constants
# Spine joint position on the pelvis -> thorax segment (CMU dev train split: 0.5000, see the
# module docstring).
SPINE_FRACTION = 0.5
# COCO hip = hip + HIP_WIDEN (hip - other hip) + HIP_RAISE (thorax - pelvis); module docstring.
HIP_WIDEN = 0.10
HIP_RAISE = 0.06
# Mean backward lean of the mocap head axis (H36M 9 -> 10) from the torso axis (pelvis ->
# thorax) in the body's sagittal plane, CMU dev train split (mean 23.0 deg, median 22.1 deg).
HEAD_AXIS_TILT_DEG = 23.0
# Face keypoints in the upright face frame, (up, forward, left) in head-bone lengths from
# H36M joint 9 (module docstring; the left entry is mirrored for the right side).
FACE_EAR = (0.25, 0.0, 0.72)
FACE_EYE = (0.45, 0.80, 0.32)
FACE_NOSE = (0.12, 1.05, 0.0)
# Weights of (nose, eye midpoint, ear midpoint, shoulder midpoint) for H36M 9 and 10: ridge
# least squares (lambda = 0.01 of the mean source variance, the minimum of bias^2 + noise^2)
# on the CMU dev train split through the face model above; benchmarks/keypoint_construction.py
# reproduces them. Each sums to 1 (the last entry is set so), which keeps the construction
# affine.
NECK_FROM_FACE = (0.036, 0.066, 0.727, 0.172)
HEAD_FROM_FACE = (-0.861, 0.617, 1.474, -0.230)

# Per-joint accuracy of a modern 2D detector: HRNet-W32 on the MPII validation set, PCKh@0.5
# in percent (Sun et al., "Deep High-Resolution Representation Learning for Human Pose
# Estimation", CVPR 2019, Table 3): the joints' relative noise in `detector_noise_profile`.
DETECTOR_PCKH = {
    "head": 97.1,
    "shoulder": 95.9,
    "elbow": 90.3,
    "wrist": 86.4,
    "hip": 89.1,
    "knee": 87.1,
    "ankle": 83.3,
}
# The H36M-17 joint each detector part gives; the pelvis, spine and thorax are midpoints of
# two (hips, shoulders) or four (spine) detections, so their noise is the part's / sqrt(n).
_H36M_NOISE_SOURCE = (
    ("hip", 2), ("hip", 1), ("knee", 1), ("ankle", 1), ("hip", 1), ("knee", 1), ("ankle", 1),
    ("hip_shoulder", 4), ("shoulder", 2), ("head", 1), ("head", 1), ("shoulder", 1),
    ("elbow", 1), ("wrist", 1), ("shoulder", 1), ("elbow", 1), ("wrist", 1),
)  # fmt: skip


def detector_noise_profile() -> np.ndarray:
    """(17,) relative 2D noise std of each H36M-17 joint for detector keypoints, mean 1.

    A detection within a radius r of the truth has probability 1 - exp(-r^2 / (2 sigma^2))
    under isotropic 2D Gaussian noise, so a PCKh of P at one threshold gives sigma
    proportional to 1 / sqrt(-2 ln(1 - P)) (`DETECTOR_PCKH`): wrists and ankles noisiest,
    then knees, hips and elbows, shoulders and the head least. Midpoint joints average their
    sources (`_H36M_NOISE_SOURCE`).
    """
    sigma = {k: 1.0 / np.sqrt(-2.0 * np.log(1.0 - v / 100.0)) for k, v in DETECTOR_PCKH.items()}
    sigma["hip_shoulder"] = float(np.hypot(sigma["hip"], sigma["shoulder"]) / np.sqrt(2.0))
    profile = np.array([sigma[part] / np.sqrt(n) for part, n in _H36M_NOISE_SOURCE])
    return (profile / profile.mean()).astype(np.float32)


# `simulated_confidence`: a calibrated keypoint detector's score says how well it placed the
# keypoint, and COCO scores a placement by its object keypoint similarity, exp(-d^2 / (2 s^2
# k^2)) (cocodataset.org/#keypoints-eval: s^2 the person's area, k per keypoint, from 0.052
# for the nose to 0.214 for the hips). The same form here, with the scale in units of the
# pose's 2D size (`normalization.pose_scale`, ~100 px for a person ~400 px tall, whose s is
# ~200-250 px): 0.1 of it (~10 px) is COCO's scale for its most precisely placed keypoints
# (0.052 s), our choice, so that the score tells 2 px of error from 10 px and an outlier
# (tens of pixels off) scores near 0.
CONFIDENCE_SCALE = 0.1
# The score's own error (our choice): it sees the displacement times exp(N(0, 0.5^2)), a
# factor of ~1.6 either way at one standard deviation, so it is informative, not an oracle.
CONFIDENCE_JITTER = 0.5


def simulated_confidence(
    key: jax.Array,
    seen: jax.Array,
    true: jax.Array,
    scale: float = CONFIDENCE_SCALE,
    jitter: float = CONFIDENCE_JITTER,
) -> jax.Array:
    """The per-joint confidence a detector could give the 2D `seen` of a pose at `true`.

    `c = exp(-(d e^(jitter z))^2 / (2 scale^2))`, d = |seen - true| / pose_scale(true) the
    joint's displacement in units of the pose's 2D size, z ~ N(0, 1) per joint (the constants'
    comment): 1 for a joint where it is, ~0.6 for one a tenth of the pose's size off, ~0 for
    an outlier or a joint on the other limb. Training draws it with the 2D noise it describes
    (`training.liftnet_task.augment_2d`); `benchmarks/bodies.py` with its noise rows.

    Args:
      key: PRNG key (z); seen, true: (..., J, 2) px.
    Returns:
      (..., J) float32 in [0, 1].
    """
    seen = jnp.asarray(seen, jnp.float32)
    true = jnp.asarray(true, jnp.float32)
    size = jax.lax.stop_gradient(normalization.pose_scale(true))[..., None]
    d = jnp.linalg.norm(seen - true, axis=-1) / (size + 1e-6)
    d = d * jnp.exp(jitter * jax.random.normal(key, d.shape))
    return jax.lax.stop_gradient(jnp.exp(-0.5 * jnp.square(d / scale)))


def coco_like_h36m_2d_missing(y3d_world, cam: camera.Camera, missing) -> jax.Array:
    """`coco_like_h36m_2d` with the COCO-17 keypoints `missing` (..., 17) bool dropped and
    filled as a detector's are (`fill_missing`): (..., 17, 3) world mm -> (..., 17, 2) px."""
    y3d_world = _points("y3d_world", y3d_world, skeleton.NUM_JOINTS, (3,))
    camera.check_camera(cam, "y3d_world", y3d_world.shape[:-2])
    return _coco_missing_jit(y3d_world, cam, jnp.asarray(missing, bool))


@jax.jit
def _coco_missing_jit(y3d_world, cam, missing):
    coco = camera.project(coco17_from_h36m(y3d_world), cam)
    return h36m_joints_from_coco17(fill_missing(coco, missing))


# Missing-keypoint policy (module docstring).
DEFAULT_MIN_CONF = 0.3
MIN_VISIBLE = 3

# Mean frontal COCO-17 pose (image coordinates: x to the image right = the person's left,
# y down), pelvis at the origin, pelvis-thorax length 1, left/right symmetrised:
# `coco17_from_h36m` over the CMU dev train split seen from the front, face and torso at their
# mean, each limb keypoint its parent plus the bone's mean length along its mean direction
# (benchmarks/keypoint_construction.py `template` prints it).
COCO17_TEMPLATE = np.array(
    [[0.0, -1.302], [0.068, -1.365], [-0.068, -1.365], [0.153, -1.325], [-0.153, -1.325],
     [0.396, -1.0], [-0.396, -1.0], [0.59, -0.562], [-0.59, -0.562], [0.725, -0.162],
     [-0.725, -0.162], [0.242, 0.0], [-0.242, 0.0], [0.212, 0.935], [-0.212, 0.935],
     [0.15, 1.866], [-0.15, 1.866]],
    dtype=np.float32,
)  # fmt: skip


def _face_sum_to_one(w: tuple[float, ...]) -> tuple[float, ...]:
    return (*w[:-1], 1.0 - sum(w[:-1]))


def _construction_matrix() -> np.ndarray:
    """H36M_FROM_COCO17, (17, 17): h36m = W @ coco, every row summing to 1."""
    W = np.zeros((skeleton.NUM_JOINTS, NUM_COCO17), np.float64)
    # Thorax and the uncorrected hip midpoint.
    thorax = np.zeros(NUM_COCO17)
    thorax[[C_LSHO, C_RSHO]] = 0.5
    hip_mid = np.zeros(NUM_COCO17)
    hip_mid[[C_LHIP, C_RHIP]] = 0.5
    # Inverse of the hip model: mid(COCO hips) = pelvis + HIP_RAISE (thorax - pelvis), and
    # COCO right - left = (1 + 2 HIP_WIDEN) (right - left).
    pelvis = (hip_mid - HIP_RAISE * thorax) / (1.0 - HIP_RAISE)
    half = np.zeros(NUM_COCO17)  # (right - left) / 2 of the H36M hips
    half[C_RHIP], half[C_LHIP] = 0.5, -0.5
    half /= 1.0 + 2.0 * HIP_WIDEN
    W[skeleton.ROOT] = pelvis
    W[1] = pelvis + half  # RHip
    W[4] = pelvis - half  # LHip
    W[skeleton.SPINE] = pelvis + SPINE_FRACTION * (thorax - pelvis)
    W[skeleton.THORAX] = thorax
    for coco, h36m in COCO17_LIMBS_TO_H36M:
        W[h36m, coco] = 1.0
    for h36m, weights in ((skeleton.NECK, NECK_FROM_FACE), (skeleton.HEAD, HEAD_FROM_FACE)):
        w_nose, w_eyes, w_ears, w_sho = _face_sum_to_one(weights)
        W[h36m, C_NOSE] = w_nose
        W[h36m, [C_LEYE, C_REYE]] = w_eyes / 2
        W[h36m, [C_LEAR, C_REAR]] = w_ears / 2
        W[h36m, [C_LSHO, C_RSHO]] = w_sho / 2
    assert np.allclose(W.sum(axis=1), 1.0)
    return W.astype(np.float32)


# h36m[..., i, :] = sum_c H36M_FROM_COCO17[i, c] coco[..., c, :]
H36M_FROM_COCO17: np.ndarray = _construction_matrix()
# Which COCO keypoints each H36M joint is built from (its confidence and `filled` sources).
H36M_SOURCES: np.ndarray = H36M_FROM_COCO17 != 0.0


# ----------------------------------------------------------------------------- checks
def _points(name: str, a, joints: int, dims: tuple[int, ...] = (2, 3)) -> jax.Array:
    if a is None or isinstance(a, str | bytes):
        raise TypeError(f"{name}: expected a real (float or int) array, got {a!r}")
    a = jnp.asarray(a)
    if a.dtype == jnp.bool_ or not (
        jnp.issubdtype(a.dtype, jnp.integer) or jnp.issubdtype(a.dtype, jnp.floating)
    ):
        raise TypeError(f"{name}: expected a real (float or int) array, got dtype {a.dtype}")
    if a.ndim < 2 or a.shape[-2] != joints or a.shape[-1] not in dims:
        want = " or ".join(f"(..., {joints}, {d})" for d in dims)
        raise ValueError(f"{name}: expected shape {want}, got {tuple(a.shape)}")
    return a.astype(jnp.promote_types(a.dtype, jnp.float32))


def _confidence(conf, kp: jax.Array, name: str = "conf", xp=jnp) -> jax.Array:
    if conf is None:
        return xp.ones(kp.shape[:-1], kp.dtype)
    conf = xp.asarray(conf)
    if conf.shape != kp.shape[:-1]:
        raise ValueError(
            f"{name}: expected shape {tuple(kp.shape[:-1])} (one per keypoint), "
            f"got {tuple(conf.shape)}"
        )
    return conf.astype(kp.dtype)


# ----------------------------------------------------------------------------- construction
def h36m_joints_from_coco17(points) -> jax.Array:
    """The H36M-17 joints built from complete COCO-17 keypoints: (..., 17, D) -> (..., 17, D).

    `H36M_FROM_COCO17 @ points` for any D (2D pixels or 3D points). No missing-keypoint
    handling: use `h36m_from_coco17` for detector output.
    """
    points = _points("points", points, NUM_COCO17, (2, 3))
    return jnp.einsum("hc,...cd->...hd", jnp.asarray(H36M_FROM_COCO17, points.dtype), points)


def _unit(v: jax.Array) -> jax.Array:
    # eps keeps a degenerate pose (coincident shoulders) finite instead of NaN.
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-6)


def coco17_from_h36m(y3d) -> jax.Array:
    """COCO-17 3D keypoints from an H36M-17 mocap pose: (..., 17, 3) world mm -> (..., 17, 3).

    Limbs are the H36M joints, the hips follow the hip model and the face the face model of
    the module docstring (the face frame from the head-neck axis and the shoulders). Works in
    any right-handed frame (world or camera).
    """
    y = _points("y3d", y3d, skeleton.NUM_JOINTS, (3,))
    j = lambda i: y[..., i, :]
    pelvis, thorax = j(skeleton.ROOT), j(skeleton.THORAX)
    rhip, lhip = j(1), j(4)
    raise_ = HIP_RAISE * (thorax - pelvis)
    c_rhip = rhip + HIP_WIDEN * (rhip - lhip) + raise_
    c_lhip = lhip + HIP_WIDEN * (lhip - rhip) + raise_

    neck, head = j(skeleton.NECK), j(skeleton.HEAD)
    axis = head - neck
    h = jnp.linalg.norm(axis, axis=-1, keepdims=True)
    up = _unit(axis)
    # (left - right) x up points forwards in a right-handed frame (skeleton.HIPS comment).
    fwd = _unit(jnp.cross(j(11) - j(14), up))
    left = jnp.cross(up, fwd)
    tilt = np.radians(HEAD_AXIS_TILT_DEG)
    face_up = np.cos(tilt) * up + np.sin(tilt) * fwd
    face_fwd = np.cos(tilt) * fwd - np.sin(tilt) * up

    def face(offset, side):
        u, f, s = offset
        return neck + h * (u * face_up + f * face_fwd + side * s * left)

    out = [None] * NUM_COCO17
    out[C_NOSE] = face(FACE_NOSE, 0.0)
    out[C_LEYE], out[C_REYE] = face(FACE_EYE, 1.0), face(FACE_EYE, -1.0)
    out[C_LEAR], out[C_REAR] = face(FACE_EAR, 1.0), face(FACE_EAR, -1.0)
    out[C_LHIP], out[C_RHIP] = c_lhip, c_rhip
    for coco, h36m in COCO17_LIMBS_TO_H36M:
        out[coco] = j(h36m)
    return jnp.stack(out, axis=-2)


def coco_like_h36m_2d(y3d_world, cam: camera.Camera) -> jax.Array:
    """The H36M-17 2D pose a COCO detector route gives for a mocap pose: (..., 17, 3) world
    mm + Camera -> (..., 17, 2) px.

    `h36m_joints_from_coco17(camera.project(coco17_from_h36m(y3d_world), cam))`: the training
    input of a LiftNet fed by COCO-17 detectors (no noise, no missing keypoints; add those
    on top). Points behind the camera are clamped as in `camera.project`.
    """
    y3d_world = _points("y3d_world", y3d_world, skeleton.NUM_JOINTS, (3,))
    camera.check_camera(cam, "y3d_world", y3d_world.shape[:-2])
    return _coco_like_h36m_2d_jit(y3d_world, cam)


@jax.jit
def _coco_like_h36m_2d_jit(y3d_world: jax.Array, cam: camera.Camera) -> jax.Array:
    return h36m_joints_from_coco17(camera.project(coco17_from_h36m(y3d_world), cam))


# ----------------------------------------------------------------------------- missing joints
class H36MKeypoints(NamedTuple):
    """Detector keypoints on the H36M-17 skeleton (a pytree).

    x2d: (..., 17, 2) px, missing keypoints filled (NaN for a pose that cannot be placed).
    conf: (..., 17) the minimum confidence of each joint's sources (filled sources count 0).
    filled: (..., 17) bool, the joint was built from at least one filled keypoint.
    """

    x2d: jax.Array
    conf: jax.Array
    filled: jax.Array


def missing_keypoints(kp, conf=None, min_conf: float = DEFAULT_MIN_CONF, xp=jnp) -> jax.Array:
    """(..., K, 2), (..., K) | None -> (..., K) bool: confidence below `min_conf` (or NaN),
    non-finite coordinates, or coordinates exactly (0, 0) (detectors' "not found").
    `xp=np` computes it in numpy: a caller per person and frame then dispatches no small
    JAX ops (0.5 ms each call: 5 s of `lift_video` on 10,000 frames)."""
    kp = xp.asarray(kp)
    conf = _confidence(conf, kp, xp=xp)
    bad_xy = ~xp.isfinite(kp).all(axis=-1) | (kp == 0).all(axis=-1)
    return bad_xy | ~(conf >= min_conf)


def _fit_template(kp: jax.Array, visible: jax.Array):
    """Least-squares 2D similarity (with or without mirroring) taking COCO17_TEMPLATE to the
    visible keypoints. Returns (A (..., 2, 2), b (..., 2)) with kp ~ template @ A^T + b."""
    tmpl = jnp.asarray(COCO17_TEMPLATE, kp.dtype)
    w = visible.astype(kp.dtype)
    wsum = jnp.maximum(w.sum(-1, keepdims=True), 1.0)
    x = jnp.where(visible[..., None], kp, 0.0)
    mx = (w[..., None] * x).sum(-2) / wsum
    mt = (w[..., None] * tmpl).sum(-2) / wsum  # (..., 2)
    xc = x - mx[..., None, :]
    tc = tmpl - mt[..., None, :]
    # Complex form: x = z t (a rotation and scale) or z conj-mirror(t); z = sum w conj(t) x /
    # sum w |t|^2, and the residual falls as |z| grows, so the larger |z| fits better.
    xz = xc[..., 0] + 1j * xc[..., 1]
    tz = tc[..., 0] + 1j * tc[..., 1]
    tm = -tc[..., 0] + 1j * tc[..., 1]  # mirrored template (x -> -x)
    denom = jnp.maximum((w * jnp.abs(tz) ** 2).sum(-1), 1e-12)
    z = (w * jnp.conj(tz) * xz).sum(-1) / denom
    zm = (w * jnp.conj(tm) * xz).sum(-1) / denom
    mirror = jnp.abs(zm) > jnp.abs(z)
    zz = jnp.where(mirror, zm, z)
    a, bb = jnp.real(zz), jnp.imag(zz)
    rot = jnp.stack([jnp.stack([a, -bb], -1), jnp.stack([bb, a], -1)], -2)  # (..., 2, 2)
    flip = jnp.where(mirror, -1.0, 1.0).astype(kp.dtype)
    one = jnp.ones_like(flip)
    zero = jnp.zeros_like(flip)
    F = jnp.stack([jnp.stack([flip, zero], -1), jnp.stack([zero, one], -1)], -2)
    A = (rot @ F).astype(kp.dtype)
    b = mx - jnp.einsum("...ij,...j->...i", A, mt)
    return A, b


def _reflect_about_midline(kp: jax.Array, visible: jax.Array, A: jax.Array, b: jax.Array):
    """(..., 17, 2) keypoints mirrored about the body's midline.

    The midline runs through the mid-hips and mid-shoulders when both pairs are visible;
    through the one visible pair's midpoint along the fitted template's vertical otherwise;
    and is the fitted template's axis of symmetry (template x = 0) when neither pair is.
    """
    mids, oks = [], []
    for left, right in ((C_LSHO, C_RSHO), (C_LHIP, C_RHIP)):
        mids.append((kp[..., left, :] + kp[..., right, :]) / 2)
        oks.append(visible[..., left] & visible[..., right])
    sho, hip = mids
    sho_ok, hip_ok = oks
    n = sho_ok.astype(kp.dtype) + hip_ok.astype(kp.dtype)
    centre = (sho_ok[..., None] * sho + hip_ok[..., None] * hip) / jnp.maximum(n, 1.0)[..., None]
    centre = jnp.where((n > 0)[..., None], centre, b)
    template_up = _unit(A[..., :, 1])  # image direction of the template's vertical axis
    d = jnp.where((sho_ok & hip_ok)[..., None], _unit(hip - sho), template_up)
    # Reflection about the line through `centre` along d: x -> c + (2 d d^T - I)(x - c).
    rel = kp - centre[..., None, :]
    along = jnp.sum(rel * d[..., None, :], axis=-1, keepdims=True)
    return centre[..., None, :] + 2.0 * along * d[..., None, :] - rel


def fill_missing(kp, missing) -> jax.Array:
    """COCO-17 keypoints with the missing ones filled: (..., 17, 2), (..., 17) bool -> (..., 17, 2).

    A missing left/right keypoint whose partner is visible is the partner mirrored about the
    body's midline (`_reflect_about_midline`); otherwise the keypoint of the template fitted
    to the visible keypoints (module docstring). Poses with fewer than MIN_VISIBLE visible
    keypoints come back NaN.
    """
    kp = _points("kp", kp, NUM_COCO17, (2,))
    missing = jnp.asarray(missing, bool)
    if missing.shape != kp.shape[:-1]:
        raise ValueError(f"missing: expected shape {tuple(kp.shape[:-1])}, got {missing.shape}")
    visible = ~missing
    A, b = _fit_template(kp, visible)
    tmpl = jnp.asarray(COCO17_TEMPLATE, kp.dtype)
    from_template = jnp.einsum("...ij,cj->...ci", A, tmpl) + b[..., None, :]
    flip = np.asarray(COCO17_FLIP, np.int32)
    mirrored = _reflect_about_midline(jnp.where(visible[..., None], kp, 0.0), visible, A, b)
    mirrored = mirrored[..., flip, :]
    partner_ok = visible[..., flip] & (np.arange(NUM_COCO17) != flip)
    out = jnp.where(
        missing[..., None], jnp.where(partner_ok[..., None], mirrored, from_template), kp
    )
    # A limb keypoint missing on both sides hangs from its (visible or filled) parent by the
    # template's bone, so the limb stays attached to the body (parents come first).
    for child, parent in COCO17_LIMB_PARENTS:
        hang = out[..., parent, :] + jnp.einsum("...ij,j->...i", A, tmpl[child] - tmpl[parent])
        use = missing[..., child] & ~partner_ok[..., child]
        out = out.at[..., child, :].set(jnp.where(use[..., None], hang, out[..., child, :]))
    placeable = visible.sum(-1) >= MIN_VISIBLE
    return jnp.where(placeable[..., None, None], out, jnp.nan)


def h36m_from_coco17(kp, conf=None, *, min_conf: float = DEFAULT_MIN_CONF) -> H36MKeypoints:
    """COCO-17 detector keypoints -> the H36M-17 2D pose for the lifter.

    Args:
      kp: (..., 17, 2) px in the COCO-17 order (`COCO17_NAMES`).
      conf: (..., 17) per-keypoint confidence, or None (all 1).
      min_conf: keypoints below this confidence are missing (module docstring).
    Returns:
      `H36MKeypoints(x2d (..., 17, 2), conf (..., 17), filled (..., 17) bool)`: missing
      keypoints filled, joints built by `H36M_FROM_COCO17`, a joint's confidence the minimum
      of its sources' (0 for a filled source).
    """
    kp = _points("kp", kp, NUM_COCO17, (2,))
    conf = _confidence(conf, kp)
    # Jitted once per shape: eagerly, the fill's many small ops would each compile.
    return _h36m_from_coco17_jit(kp, conf, jnp.asarray(min_conf, kp.dtype))


@jax.jit
def _h36m_from_coco17_jit(kp: jax.Array, conf: jax.Array, min_conf: jax.Array) -> H36MKeypoints:
    missing = missing_keypoints(kp, conf, min_conf)
    filled_kp = fill_missing(kp, missing)
    x2d = h36m_joints_from_coco17(filled_kp)
    src_conf = jnp.where(missing, 0.0, jnp.nan_to_num(conf))
    sources = jnp.asarray(H36M_SOURCES)
    h_conf = jnp.min(jnp.where(sources, src_conf[..., None, :], jnp.inf), axis=-1)
    h_filled = jnp.any(sources & missing[..., None, :], axis=-1)
    placeable = (~missing).sum(-1) >= MIN_VISIBLE
    h_filled = h_filled | ~placeable[..., None]
    h_conf = jnp.where(placeable[..., None], h_conf, 0.0)
    return H36MKeypoints(x2d, h_conf.astype(kp.dtype), h_filled)


def coco17_from_body25(points):
    """(..., 25, D) OpenPose BODY_25 -> (..., 17, D) COCO-17 order (also for (..., 25) confs
    given as (..., 25, 1))."""
    return _take("points", points, BODY25_TO_COCO17, 25)


def coco17_from_coco18(points):
    """(..., 18, D) OpenPose COCO-18 -> (..., 17, D) COCO-17 order."""
    return _take("points", points, COCO18_TO_COCO17, 18)


def _take(name: str, points, index, expected: int):
    points = jnp.asarray(points)
    if points.ndim < 2 or points.shape[-2] != expected:
        raise ValueError(f"{name}: expected shape (..., {expected}, D), got {points.shape}")
    return points[..., np.asarray(index, np.int32), :]


def h36m_from_body25(kp, conf=None, *, min_conf: float = DEFAULT_MIN_CONF) -> H36MKeypoints:
    """OpenPose BODY_25 keypoints (..., 25, 2), confidences (..., 25) | None -> `H36MKeypoints`
    (the COCO-17 subset through `h36m_from_coco17`)."""
    kp = coco17_from_body25(kp)
    if conf is not None:
        conf = coco17_from_body25(jnp.asarray(conf)[..., None])[..., 0]
    return h36m_from_coco17(kp, conf, min_conf=min_conf)
