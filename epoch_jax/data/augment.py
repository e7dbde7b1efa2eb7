"""3D training-pose augmentation: more motion and every body (`config.data.augment`,
`config.data.proportions`).

The lifting data are 3D poses rendered to 2D (`data.pipeline`); everything here changes the 3D
poses *before* they are rendered, so the 2D, the COCO-detector route, the stand-in flow prior's
views and the bone-ratio prior all see the augmented people. Pure numpy on host arrays,
(N, 17, 3) world mm, z up (the Human3.6M-17 skeleton of `skeleton.py`). New bodies (the adult
population and `retarget`) are `data.bodies`; the angles and their anatomical limits are
`data.joint_angles`.

- `perturb_angles(rng, poses, ...)`: rotate limb segments about their parent joint within
  anatomical limits (`joint_angles.JOINT_LIMITS_DEG`), as PoseAug's bone-angle augmentation
  does; bone lengths are kept, and a perturbation that would take any angle out of its limits
  is not applied.
- `set_postures(rng, poses, prob)`: sitting, squatting, bending over, reaching, the arms in
  front, a hand at the head (`LEG_POSTURES`, `ARM_POSTURES`): postures the mocap rarely shows.
- `mirror(poses)`: the left-right mirror image (a reflection, left and right joints swapped).
- `perturb_placement(rng, poses, scale)`: move the pelvis, hips, thorax, neck and head joints
  by small offsets (`PLACEMENT_RANGES`): detectors and mocap conversions place them
  differently (`keypoints.py`'s COCO route widens and raises the hips, builds the head from
  the face).
- `augment(rng, poses, augment_cfg, proportions_cfg)`: the pipeline's entry point
  (`default_augment_config`, `default_proportions_config`, `check_configs`, `is_active`):
  new bodies (`bodies.sample_lengths`, `bodies.retarget`), postures, angles, mirror images,
  placement.
"""

from __future__ import annotations

import ml_collections
import numpy as np

from epoch_jax.data.bodies import reground, retarget, sample_lengths
from epoch_jax.data.joint_angles import (
    JOINT_LIMITS_DEG,
    LIMIT_TOL_DEG,
    angle_between,
    body_frames,
    dot,
    elevation_limit,
    hip_angles,
    hip_direction,
    inside_limits,
    joint_angles,
    limb_angles,
    limb_direction,
    orthogonal_to,
    trunk_twist,
    unit,
    upright_angles,
)
from epoch_jax.data.synthetic import bone_lengths
from epoch_jax.geometry import skeleton
from epoch_jax.geometry.rotations import axis_angle_to_matrix, rotation_between
from epoch_jax.runtime.errors import ConfigError

(_PELVIS, _RHIP, _RKNEE, _RFOOT, _LHIP, _LKNEE, _LFOOT, _SPINE, _THORAX, _NECK, _HEAD,
 _LSHO, _LELB, _LWRI, _RSHO, _RELB, _RWRI) = range(17)  # fmt: skip

# Joint-placement offsets (`perturb_placement`), uniform in [lo, hi], each in units of a bone
# of the pose. They span the conventions this project meets: the COCO route widens the hips
# by 10% and raises them by 6% of the pelvis-thorax distance (`keypoints.HIP_WIDEN`,
# `HIP_RAISE`), and places the neck/nose and head top from the face, tens of mm from the
# mocap joints.
PLACEMENT_RANGES: dict[str, tuple[float, float]] = {
    "hip_width": (-0.15, 0.15),  # both hips along the hip line, x the hip bone
    "hip_height": (-0.05, 0.10),  # both hips up the trunk, x the thigh
    "pelvis_height": (-0.15, 0.15),  # the pelvis up the trunk, x pelvis -> spine
    "thorax_height": (-0.10, 0.10),  # the thorax along the spine, x spine -> thorax
    "neck_forward": (-0.25, 0.25),  # neck/nose forward, x thorax -> neck
    "neck_height": (-0.20, 0.20),  # neck/nose up, x thorax -> neck
    "head_height": (-0.15, 0.15),  # head top along neck -> head, x neck -> head
    "head_forward": (-0.15, 0.15),  # head top forward, x neck -> head
}

# `perturb_angles`: the subtree each joint's rotation moves (the pivot's descendants).
_SUBTREES = {
    "trunk": (_SPINE, (_THORAX, _NECK, _HEAD, _LSHO, _LELB, _LWRI, _RSHO, _RELB, _RWRI)),
    "head": (_THORAX, (_NECK, _HEAD)),
    "hip_l": (_LHIP, (_LKNEE, _LFOOT)),
    "hip_r": (_RHIP, (_RKNEE, _RFOOT)),
    "shoulder_l": (_LSHO, (_LELB, _LWRI)),
    "shoulder_r": (_RSHO, (_RELB, _RWRI)),
}
# Share of `max_deg` each joint may move by: the trunk and the head move less than limbs.
_ANGLE_SHARE = {"trunk": 0.5, "head": 0.5, "hip": 1.0, "shoulder": 1.0, "knee": 1.0, "elbow": 1.0}


def default_augment_config() -> ml_collections.ConfigDict:
    """`config.data.augment`: 3D augmentation of the training role's poses (all off)."""
    cfg = ml_collections.ConfigDict()
    # Augmented copies of each training pose (each copy draws its own augmentation, then its
    # own camera); 1 with everything below off is the data as it is.
    cfg.copies = 1
    cfg.angle_prob = 0.0  # probability that a joint's angles are perturbed (`perturb_angles`)
    cfg.angle_max_deg = 60.0  # the largest change of a limb angle (trunk and head: half)
    cfg.symmetric_prob = 0.3  # a pose's left and right limbs get the same change
    cfg.posture_prob = 0.0  # probability of a leg posture, and of an arm posture (`set_postures`)
    cfg.mirror_prob = 0.0  # probability of the left-right mirror image
    cfg.placement = 0.0  # joint-placement offsets: 0 off, 1 the PLACEMENT_RANGES
    # Share of the copies left as the pose was (own body, no posture, angle, mirror or
    # placement change; still its own camera): plain poses mixed into the augmented ones, so
    # that a fine-tuning on them does not forget the data it started from (issue 33).
    cfg.plain_fraction = 0.0
    # Procedural poses (`synthetic.sample_poses`) added to a mocap training set, as a fraction
    # of its poses (before the copies).
    cfg.synthetic_fraction = 0.0
    return cfg


def default_proportions_config() -> ml_collections.ConfigDict:
    """`config.data.proportions`: body-proportion re-targeting of the training role's poses."""
    cfg = ml_collections.ConfigDict()
    cfg.spread = 0.0  # 0: off; else the multiplier of bodies.PROPORTION_SPREAD
    # Probability that a pose's proportions are drawn around Human3.6M's mean ratios
    # (`skeleton.BONE_RATIO_PRIOR` at the pose's own mean bone length) instead of its own.
    cfg.reference_prob = 0.5
    cfg.stature = True  # also draw the stature (bodies.STATURE_MM); False keeps each pose's size
    return cfg


# ----------------------------------------------------------------------------- geometry
def _rotate_subtree(p: np.ndarray, pivot: int, joints, R: np.ndarray) -> np.ndarray:
    out = p.copy()
    idx = list(joints)
    rel = p[:, idx] - p[:, pivot : pivot + 1]
    out[:, idx] = p[:, pivot : pivot + 1] + np.einsum("nij,nkj->nki", R, rel)
    return out


def _reflect(value: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """`value` folded back into [lo, hi] at its ends (a change past a limit bounces off it)."""
    span = hi - lo
    t = np.mod(value - lo, 2.0 * span)
    return lo + np.where(t > span, 2.0 * span - t, t)


# ----------------------------------------------------------------------------- angles
def _swing(d, x, y, z, delta, joint: str) -> np.ndarray:
    """The direction `d` (N, 3) moved by `delta` (N, >=2) degrees in its two angles in the
    frame x, y (outward for a limb), z, each folded back into its limits: a hip's
    (`hip_angles`), a shoulder's elevation and plane (`limb_angles`; the elevation folded
    into `elevation_limit` of the new plane, the plane free), the trunk's or the head's
    (`upright_angles`)."""
    if joint == "shoulder":
        elevation, plane = limb_angles(d, x, y, z)
        plane = plane + delta[:, 1]
        elevation = _reflect(elevation + delta[:, 0], 0.0, elevation_limit(joint, plane))
        return limb_direction(elevation, plane, x, y, z)
    a, b = (hip_angles if joint == "hip" else upright_angles)(d, x, y, z)
    second = "abduction" if joint == "hip" else "lateral"
    a = _reflect(a + delta[:, 0], *JOINT_LIMITS_DEG[f"{joint}_flexion"])
    b = _reflect(b + delta[:, 1], *JOINT_LIMITS_DEG[f"{joint}_{second}"])
    if joint == "hip":
        return hip_direction(a, b, x, y, z)
    a, b = np.radians(a)[:, None], np.radians(b)[:, None]
    return np.cos(b) * (np.sin(a) * x + np.cos(a) * z) + np.sin(b) * y


def _propose(p: np.ndarray, joint: str, tag: str, delta: np.ndarray) -> np.ndarray:
    """(N, 17, 3) poses with one joint's angles changed by `delta` (N, 3) degrees, each folded
    back into its `JOINT_LIMITS_DEG` at the ends; the joint's subtree turns with it."""
    f = body_frames(p)
    if joint in ("hip", "shoulder"):
        side = 1.0 if tag == "l" else -1.0
        pivot, subtree = _SUBTREES[f"{joint}_{tag}"]
        x, y, z = (f["x"], f["y"], f["z"]) if joint == "hip" else (f["xs"], f["ys"], f["zs"])
        d = unit(p[:, subtree[0]] - p[:, pivot])
        new = _swing(d, x, side * y, z, delta, joint)
        return _rotate_subtree(p, pivot, subtree, rotation_between(d, new))
    if joint in ("knee", "elbow"):
        left = tag == "l"
        if joint == "knee":
            top, mid, end = (_LHIP, _LKNEE, _LFOOT) if left else (_RHIP, _RKNEE, _RFOOT)
        else:
            top, mid, end = (_LSHO, _LELB, _LWRI) if left else (_RSHO, _RELB, _RWRI)
        u = unit(p[:, mid] - p[:, top])
        distal = p[:, end] - p[:, mid]
        length = np.linalg.norm(distal, axis=-1, keepdims=True)
        w = distal - dot(distal, u)[:, None] * u
        # A straight limb bends the way it folds: a knee backwards, an elbow forwards.
        default = orthogonal_to(-f["x"] if joint == "knee" else f["xs"], u)
        straight = np.linalg.norm(w, axis=-1) < 1e-6 * np.maximum(length[:, 0], 1e-9)
        w = np.where(straight[:, None], default, unit(w))
        bend = np.radians(
            _reflect(angle_between(u, distal) + delta[:, 0], *JOINT_LIMITS_DEG[joint])
        )
        out = p.copy()
        out[:, end] = p[:, mid] + length * (np.cos(bend)[:, None] * u + np.sin(bend)[:, None] * w)
        return out
    if joint == "trunk":
        pivot, subtree = _SUBTREES["trunk"]
        d = unit(p[:, _THORAX] - p[:, _SPINE])
        new = _swing(d, f["x"], f["y"], f["z"], delta, "trunk")
        out = _rotate_subtree(p, pivot, subtree, rotation_between(d, new))
        # The twist: the upper body about the trunk axis, through the thorax.
        axis = unit(out[:, _THORAX] - out[:, _SPINE])
        twist = trunk_twist(out, axis)
        target = _reflect(twist + delta[:, 2], *JOINT_LIMITS_DEG["trunk_twist"])
        R = axis_angle_to_matrix(axis * np.radians(target - twist)[:, None])
        return _rotate_subtree(out, _THORAX, subtree[1:], R)
    if joint == "head":
        pivot, subtree = _SUBTREES["head"]
        d = unit(p[:, _HEAD] - p[:, _THORAX])
        new = _swing(d, f["xs"], f["ys"], f["zs"], delta, "head")
        return _rotate_subtree(p, pivot, subtree, rotation_between(d, new))
    raise ValueError(f"unknown joint {joint!r}")


def _keeps_limits(proposal: np.ndarray, inside_before: dict, pick: np.ndarray) -> np.ndarray:
    """(M,) bool: proposals (M, 17, 3) for the poses `pick` that keep every angle that was
    inside its limits (`inside_before`, per angle (N,) bool) inside them (and are finite: a
    pose with a degenerate frame, whose angles are NaN, is not moved through it)."""
    ok = np.isfinite(proposal).all(axis=(1, 2))
    for name, now in inside_limits(joint_angles(proposal), LIMIT_TOL_DEG).items():
        ok &= now | ~inside_before[name][pick]
    return ok


def perturb_angles(
    rng: np.random.Generator,
    poses: np.ndarray,
    prob: float,
    max_deg: float,
    symmetric_prob: float = 0.0,
) -> np.ndarray:
    """Rotate limb segments about their parent joints within `JOINT_LIMITS_DEG`.

    For each pose, joint by joint from the trunk outwards (trunk, head, hips, knees,
    shoulders, elbows), with probability `prob` the joint's angles (`joint_angles`) change by
    uniform amounts in +-max_deg (the trunk and the head +-max_deg / 2), folded back into the
    limits at their ends; the joint's subtree turns rigidly with it, so every bone keeps its
    length and every other joint its angle. With probability `symmetric_prob` a pose's left
    and right joints change by the same amounts (sitting, crouching, both arms forward). A
    change that would take any angle that was inside its limits outside them (the angles
    interact through the frames they are measured in) is not applied.

    Args:
      poses: (N, 17, 3) mm. Returns: (N, 17, 3) float32, the pelvis, hips and spine in place.
    """
    p = np.array(poses, np.float64)
    n = p.shape[0]
    if n == 0 or prob <= 0.0:
        return p.astype(np.float32)
    inside_before = inside_limits(joint_angles(p), LIMIT_TOL_DEG)
    symmetric = rng.random(n) < symmetric_prob
    for joint in ("trunk", "head", "hip", "knee", "shoulder", "elbow"):
        m = float(max_deg) * _ANGLE_SHARE[joint]
        shared = rng.uniform(-m, m, (n, 3))
        for tag in ("",) if joint in ("trunk", "head") else ("l", "r"):
            delta = np.where(symmetric[:, None], shared, rng.uniform(-m, m, (n, 3)))
            pick = np.flatnonzero(rng.random(n) < prob)
            if not pick.size:
                continue
            proposal = _propose(p[pick], joint, tag, delta[pick])
            ok = _keeps_limits(proposal, inside_before, pick)
            p[pick[ok]] = proposal[ok]
    return p.astype(np.float32)


# Everyday postures the mocap rarely shows (`set_postures`): target angles in degrees,
# uniform in each range, for both sides (each side then jittered by +-POSTURE_JITTER_DEG).
# Chosen by this project inside `JOINT_LIMITS_DEG`: sitting on a chair (thighs about level,
# shins about vertical), squatting, bending over with straight legs (the legs then turned back
# upright about the pelvis), reaching forward or up, the arms in front (holding, eating,
# typing) and a hand at the head (phoning). The upper arm by its elevation and plane
# (`joint_angles.limb_angles`: plane 90 straight forwards, 0 to the side).
LEG_POSTURES: dict[str, dict[str, tuple[float, float]]] = {
    "sit": {"hip_flexion": (75.0, 105.0), "hip_abduction": (-5.0, 20.0), "knee": (75.0, 110.0),
            "trunk_flexion": (-10.0, 25.0)},
    "squat": {"hip_flexion": (95.0, 120.0), "hip_abduction": (0.0, 30.0), "knee": (100.0, 135.0),
              "trunk_flexion": (10.0, 45.0)},
    "bend": {"hip_flexion": (50.0, 110.0), "hip_abduction": (-5.0, 10.0), "knee": (0.0, 30.0)},
}  # fmt: skip
ARM_POSTURES: dict[str, dict[str, tuple[float, float]]] = {
    "reach": {"shoulder_elevation": (50.0, 160.0), "shoulder_plane": (60.0, 110.0),
              "elbow": (0.0, 60.0)},
    "arms_front": {"shoulder_elevation": (20.0, 90.0), "shoulder_plane": (60.0, 110.0),
                   "elbow": (40.0, 120.0)},
    "phone": {"shoulder_elevation": (15.0, 80.0), "shoulder_plane": (10.0, 80.0),
              "elbow": (120.0, 150.0)},
}  # fmt: skip
POSTURE_JITTER_DEG = 10.0
_POSTURE_JOINTS = {"hip": ("hip_flexion", "hip_abduction"), "knee": ("knee",),
                   "shoulder": ("shoulder_elevation", "shoulder_plane"), "elbow": ("elbow",),
                   "trunk": ("trunk_flexion",)}  # fmt: skip


def _set_angles(p, joint, tag, targets: dict[str, np.ndarray]) -> np.ndarray:
    """Poses with `joint`'s angles moved to `targets` (name -> (N,) degrees; missing names
    keep their value)."""
    now = joint_angles(p)
    suffix = f"_{tag}" if tag else ""
    delta = np.zeros((p.shape[0], 3))
    for k, name in enumerate(_POSTURE_JOINTS[joint]):
        if name in targets:
            change = targets[name] - now[name + suffix]
            # A plane turns the short way round (-350 is +10).
            delta[:, k] = np.mod(change + 180.0, 360.0) - 180.0 if "plane" in name else change
    return _propose(p, joint, tag, delta)


def _upright_legs(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """`new` turned about its pelvis so that its mean hip -> foot direction is `old`'s."""
    legs = lambda q: unit(q[:, [_LFOOT, _RFOOT]].mean(1) - q[:, [_LHIP, _RHIP]].mean(1))
    R = rotation_between(legs(new), legs(old))
    return _rotate_subtree(new, _PELVIS, range(1, skeleton.NUM_JOINTS), R)


def set_postures(rng: np.random.Generator, poses: np.ndarray, prob: float) -> np.ndarray:
    """With probability `prob` each, a pose takes a leg posture and an arm posture of
    `LEG_POSTURES` / `ARM_POSTURES` (one of each, uniformly): its joints turn to the posture's
    angles (`_propose`: subtrees rigid, bone lengths kept), then the arms or legs the posture
    does not set keep their own angles. A change that leaves an angle outside its limits is
    not applied (as `perturb_angles`). (N, 17, 3) -> (N, 17, 3) float32."""
    p = np.array(poses, np.float64)
    n = p.shape[0]
    if n == 0 or prob <= 0.0:
        return p.astype(np.float32)
    inside_before = inside_limits(joint_angles(p), LIMIT_TOL_DEG)
    for table in (LEG_POSTURES, ARM_POSTURES):
        names = list(table)
        which = rng.integers(0, len(names), n)
        chosen = rng.random(n) < prob
        for i, name in enumerate(names):
            pick = np.flatnonzero(chosen & (which == i))
            if not pick.size:
                continue
            q = p[pick]
            start = q.copy()
            ranges = table[name]
            draws = {k: rng.uniform(lo, hi, pick.size) for k, (lo, hi) in ranges.items()}
            for joint, angle_names in _POSTURE_JOINTS.items():
                if not any(a in ranges for a in angle_names):
                    continue
                for tag in ("",) if joint == "trunk" else ("l", "r"):
                    jitter = 0.0 if joint == "trunk" else POSTURE_JITTER_DEG
                    targets = {
                        a: draws[a] + rng.uniform(-jitter, jitter, pick.size)
                        for a in angle_names
                        if a in draws
                    }
                    q = _set_angles(q, joint, tag, targets)
            if name == "bend":
                q = _upright_legs(q, start)
            ok = _keeps_limits(q, inside_before, pick)
            p[pick[ok]] = q[ok]
    return p.astype(np.float32)


# ----------------------------------------------------------------------------- mirror, placement
def mirror(poses: np.ndarray) -> np.ndarray:
    """The mirror image of (N, 17, 3) poses in the vertical plane x = pelvis x: x -> -x about
    the pelvis, left and right joints swapped (`skeleton.FLIP_PERMUTATION`), so a right-handed
    skeleton stays one and the pelvis stays where it is."""
    p = np.array(poses, np.float32)
    p[..., 0] = 2.0 * p[:, :1, 0] - p[..., 0]
    return p[:, list(skeleton.FLIP_PERMUTATION)]


def perturb_placement(rng: np.random.Generator, poses: np.ndarray, scale: float) -> np.ndarray:
    """(N, 17, 3) poses with the pelvis, hips, thorax, neck/nose and head top moved by
    uniform offsets of `PLACEMENT_RANGES` x `scale` (each in units of a bone of the pose, in
    the pose's own pelvis and thorax frames); only those joints move."""
    p = np.array(poses, np.float64)
    n = p.shape[0]
    # A degenerate frame (NaN, `joint_angles`) moves nothing along its axes.
    f = {k: np.nan_to_num(v) for k, v in body_frames(p).items()}
    L = bone_lengths(p)

    def draw(name: str, unit: np.ndarray) -> np.ndarray:
        lo, hi = PLACEMENT_RANGES[name]
        return (scale * rng.uniform(lo, hi, n) * unit)[:, None]

    hip_bone, thigh = L[:, [0, 3]].mean(axis=1), L[:, [1, 4]].mean(axis=1)
    width, height = draw("hip_width", hip_bone), draw("hip_height", thigh)
    out = p.copy()
    out[:, _LHIP] += width * f["y"] + height * f["z"]
    out[:, _RHIP] += -width * f["y"] + height * f["z"]
    out[:, _PELVIS] += draw("pelvis_height", L[:, 6]) * f["z"]
    out[:, _THORAX] += draw("thorax_height", L[:, 7]) * f["zs"]
    out[:, _NECK] += (
        draw("neck_forward", L[:, 8]) * f["xs"] + draw("neck_height", L[:, 8]) * f["zs"]
    )
    head_axis = unit(p[:, _HEAD] - p[:, _NECK])
    out[:, _HEAD] += (
        draw("head_height", L[:, 9]) * head_axis + draw("head_forward", L[:, 9]) * f["xs"]
    )
    return out.astype(np.float32)


# ----------------------------------------------------------------------------- entry point
def is_active(augment_cfg, proportions_cfg) -> bool:
    """Whether `augment` changes anything for these configs."""
    a = augment_cfg
    return bool(
        int(a["copies"]) != 1
        or float(a["angle_prob"]) > 0
        or float(a["posture_prob"]) > 0
        or float(a["mirror_prob"]) > 0
        or float(a["placement"]) > 0
        or float(proportions_cfg["spread"]) > 0
    )


def check_configs(augment_cfg, proportions_cfg) -> None:
    """ValueError naming the field for an out-of-range augmentation setting."""
    a, b = augment_cfg, proportions_cfg
    if int(a["copies"]) < 1:
        raise ConfigError(f"config.data.augment.copies: expected >= 1, got {a['copies']}")
    shares = {n: a[n] for n in ("angle_prob", "symmetric_prob", "posture_prob", "mirror_prob")}
    shares["plain_fraction"] = a.get("plain_fraction", 0.0)  # configs written before it: 0
    for name, value in shares.items():
        if not 0.0 <= float(value) <= 1.0:
            raise ConfigError(f"config.data.augment.{name}: expected in [0, 1], got {value}")
    if not 0.0 <= float(a["angle_max_deg"]) < 180.0:
        raise ConfigError(
            f"config.data.augment.angle_max_deg: expected in [0, 180), got {a['angle_max_deg']}"
        )
    for name, value in (("augment.placement", a["placement"]), ("proportions.spread", b["spread"])):
        if float(value) < 0.0:
            raise ConfigError(f"config.data.{name}: expected >= 0, got {value}")
    if float(a["synthetic_fraction"]) < 0.0:
        raise ConfigError(
            f"config.data.augment.synthetic_fraction: expected >= 0, got {a['synthetic_fraction']}"
        )
    if not 0.0 <= float(b["reference_prob"]) <= 1.0:
        raise ConfigError(
            f"config.data.proportions.reference_prob: expected in [0, 1], got {b['reference_prob']}"
        )


def augment(
    rng: np.random.Generator, poses: np.ndarray, augment_cfg, proportions_cfg
) -> tuple[np.ndarray, np.ndarray]:
    """`augment_cfg.copies` augmented copies of each of (N, 17, 3) poses.

    Each copy, independently: new proportions (`sample_lengths`, `retarget`), a posture
    (`set_postures`), then joint angles (`perturb_angles`), each re-grounded on the floor
    the pose stood on; the mirror image with probability `mirror_prob`; joint-placement
    offsets (`perturb_placement`); then each copy with probability `plain_fraction` back to
    its pose as it was (drawn last: the other copies are as without it).
    Returns (poses (N * copies, 17, 3) float32, source (N * copies,) the index of each
    copy's pose).
    """
    check_configs(augment_cfg, proportions_cfg)
    a, b = augment_cfg, proportions_cfg
    copies = int(a["copies"])
    source = np.repeat(np.arange(poses.shape[0]), copies)
    out = np.asarray(poses, np.float32)[source]
    if float(b["spread"]) > 0.0:
        out = reground(retarget(out, sample_lengths(rng, out, b)), out)
    if float(a["posture_prob"]) > 0.0:
        out = reground(set_postures(rng, out, float(a["posture_prob"])), out)
    if float(a["angle_prob"]) > 0.0:
        moved = perturb_angles(
            rng, out, float(a["angle_prob"]), float(a["angle_max_deg"]), float(a["symmetric_prob"])
        )
        out = reground(moved, out)
    if float(a["mirror_prob"]) > 0.0:
        pick = rng.random(out.shape[0]) < float(a["mirror_prob"])
        out[pick] = mirror(out[pick])
    if float(a["placement"]) > 0.0:
        out = perturb_placement(rng, out, float(a["placement"]))
    plain = float(a.get("plain_fraction", 0.0))  # configs written before the field: 0
    if plain > 0.0:
        keep = rng.random(out.shape[0]) < plain
        out[keep] = np.asarray(poses, np.float32)[source[keep]]
    return out.astype(np.float32), source
