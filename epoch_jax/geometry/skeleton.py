"""The Human3.6M 17-joint skeleton (VideoPose3D order) and conversions to other joint sets.

Every joint table of the project lives here, once. Indices refer to the VideoPose3D order:

    0 Hip (pelvis, root)  1 RHip  2 RKnee  3 RFoot  4 LHip  5 LKnee  6 LFoot  7 Spine
    8 Thorax  9 Neck/Nose  10 Head  11 LShoulder  12 LElbow  13 LWrist
    14 RShoulder  15 RElbow  16 RWrist
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "Hip", "RHip", "RKnee", "RFoot", "LHip", "LKnee", "LFoot", "Spine", "Thorax",
    "Neck/Nose", "Head", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist",
)  # fmt: skip
NUM_JOINTS = 17

# Kinematic tree (VideoPose3D `h36m_skeleton` after removing the static joints).
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)

ROOT = 0  # pelvis
SPINE = 7
THORAX = 8
NECK = 9
HEAD = 10  # head top in Human3.6M

# 16 bones as (child, parent), ordered by child index; the order of BONE_RATIO_PRIOR.
BONES: tuple[tuple[int, int], ...] = tuple((j, p) for j, p in enumerate(PARENTS) if p >= 0)
# int32: JAX caches numpy constants, and an int64 index array traced once under x64 breaks
# later float32 gathers.
BONE_CHILDREN = np.array([c for c, _ in BONES], dtype=np.int32)
BONE_PARENTS = np.array([p for _, p in BONES], dtype=np.int32)

JOINTS_LEFT: tuple[int, ...] = (4, 5, 6, 11, 12, 13)
JOINTS_RIGHT: tuple[int, ...] = (1, 2, 3, 14, 15, 16)


def _flip_permutation() -> tuple[int, ...]:
    perm = list(range(NUM_JOINTS))
    for left, right in zip(JOINTS_LEFT, JOINTS_RIGHT, strict=True):
        perm[left], perm[right] = right, left
    return tuple(perm)


# Index map that swaps left and right joints (for horizontal-flip augmentation).
FLIP_PERMUTATION: tuple[int, ...] = _flip_permutation()

# Limbs of the limbs (fold) loss as (proximal joint, middle joint, distal joint):
# right knee, left knee, left elbow, right elbow.
LIMBS: tuple[tuple[int, int, int], ...] = ((1, 2, 3), (4, 5, 6), (11, 12, 13), (14, 15, 16))
# Which way each limb may fold, relative to the forward body normal N (see `body_normal` in
# losses): a knee folds backwards (the shin's forward component must not exceed the thigh's),
# an elbow folds forwards (the forearm's forward component must not fall below the upper
# arm's). The paper writes max(0, P - D) for all limbs with N "along the walking direction";
# that is the elbow case, and applied unchanged it would penalise every normally bent knee, so
# the knees use the mirrored inequality. +1: penalise P - D > 0; -1: penalise D - P > 0.
LIMB_FOLD_SIGN: tuple[float, ...] = (-1.0, -1.0, 1.0, 1.0)

# The legs as (hip, knee, ankle), right and left: the knees' hinge test (`knee_hyperextension`
# in losses).
LEGS: tuple[tuple[int, int, int], ...] = LIMBS[:2]

# Joints spanning the hips-spine plane of the limbs loss. The paper writes its normal as
# N = A x B; with B = right hip -> left hip ("hips") and A = pelvis -> thorax ("spine") it is
# N = B x A that points forward
# for a right-handed world (see tests/test_skeleton.py).
HIPS: tuple[int, int] = (1, 4)  # (RHip, LHip)
SPINE_AXIS: tuple[int, int] = (ROOT, THORAX)

# Mean bone-length ratios (bone length / mean of the 16 bone lengths) on Human3.6M, in the
# order of BONES. Source: ElePose (Wandt et al., CVPR 2022) `train.py` bone prior, in the full
# precision published in LInKs `train_left_right_lifter.py`
# (see ../shared/reference/prior-work-elepose.md §1.6). The arm entries are symmetric, so the
# ElePose arm order (right arm first) does not change the values.
BONE_RATIO_PRIOR = np.array(
    [0.5180581, 1.73711136, 1.72285805, 0.5180552, 1.73710543, 1.72285651, 0.92087518,
     0.98792375, 0.44812302, 0.44502545, 0.57462, 1.08121276, 0.9651687, 0.57461556,
     1.08122523, 0.9651657],
    dtype=np.float32,
)  # fmt: skip

# Mean pelvis-to-head-top distance in mm (the mu_h of the supplementary's Psi and the 3D scale
# of the lifter's reference depth). Measured on the train split of the CMU mocap dev set on the
# H36M-17 skeleton (../shared/data/cmu_mocap17_dev.npz: mean 700.5 mm, median 705.2 mm over
# 7,180 frames); a config may override it per dataset.
MEAN_ROOT_HEAD_MM = 700.0

# MPI-INF-3DHP 17-joint test order (annot_data.mat `annot3` / `univ_annot3`):
# 0 head_top 1 neck 2-4 right arm 5-7 left arm 8-10 right leg 11-13 left leg 14 pelvis
# 15 spine 16 head. Source: mpii_get_joints.m, see ../shared/reference/dataset-formats.md §3.1.
MPI_INF_3DHP_TEST_NAMES: tuple[str, ...] = (
    "head_top", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip",
    "left_knee", "left_ankle", "pelvis", "spine", "head",
)  # fmt: skip
# h36m[..., i, :] = mpi17[..., MPI_INF_3DHP_TEST_TO_H36M[i], :]
MPI_INF_3DHP_TEST_TO_H36M: tuple[int, ...] = (
    14,
    8,
    9,
    10,
    11,
    12,
    13,
    15,
    1,
    16,
    0,
    5,
    6,
    7,
    2,
    3,
    4,
)
# h36m[..., i, :] = mpi28[..., MPI_INF_3DHP_TRAIN_TO_H36M[i], :] for the 28-joint training set.
MPI_INF_3DHP_TRAIN_TO_H36M: tuple[int, ...] = (
    4, 23, 24, 25, 18, 19, 20, 3, 5, 6, 7, 9, 10, 11, 14, 15, 16,
)  # fmt: skip


def _inverse_permutation(perm: tuple[int, ...]) -> tuple[int, ...]:
    inv = [0] * len(perm)
    for i, p in enumerate(perm):
        inv[p] = i
    return tuple(inv)


# mpi17[..., i, :] = h36m[..., H36M_TO_MPI_INF_3DHP_TEST[i], :]
H36M_TO_MPI_INF_3DHP_TEST: tuple[int, ...] = _inverse_permutation(MPI_INF_3DHP_TEST_TO_H36M)

# The 14 joints of the common 3DHP "14-joint" protocol (17 minus pelvis, spine and head),
# as H36M indices.
MPI_INF_3DHP_14_JOINTS_H36M: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 8, 10, 11, 12, 13, 14, 15, 16)


def mpi_inf_3dhp_test_to_h36m(points):
    """(..., 17, D) in the 3DHP test order -> (..., 17, D) in the H36M order."""
    return _take_joints(points, MPI_INF_3DHP_TEST_TO_H36M, 17, "MPI-INF-3DHP test")


def h36m_to_mpi_inf_3dhp_test(points):
    """(..., 17, D) in the H36M order -> (..., 17, D) in the 3DHP test order."""
    return _take_joints(points, H36M_TO_MPI_INF_3DHP_TEST, 17, "H36M")


def mpi_inf_3dhp_train_to_h36m(points):
    """(..., 28, D) in the 3DHP 28-joint training order -> (..., 17, D) in the H36M order."""
    return _take_joints(points, MPI_INF_3DHP_TRAIN_TO_H36M, 28, "MPI-INF-3DHP train")


def _take_joints(points, index, expected: int, what: str):
    if points.ndim < 2 or points.shape[-2] != expected:
        raise ValueError(
            f"points: expected (..., {expected}, D) joints in the {what} order, "
            f"got shape {tuple(points.shape)}"
        )
    return points[..., np.asarray(index, dtype=np.int32), :]
