"""3D pose augmentation (data/augment.py, bodies.py, joint_angles.py), the band bone prior,
detector-grade 2D noise."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from epoch_jax.data import augment, bodies, joint_angles, mocap, pipeline, synthetic
from epoch_jax.geometry import keypoints, skeleton
from epoch_jax.objectives import losses
from epoch_jax.training import liftnet_task
from tests import script_modules
from tests.committed_data import MOCAP_NPZ


@pytest.fixture(scope="module")
def dev_poses() -> np.ndarray:
    """Every 3rd frame of the committed CMU excerpt, all of them (1% of the excerpt is outside
    the joint limits: the augmentation meets those poses too)."""
    return mocap.load_npz(MOCAP_NPZ, None).poses[::3]


def _keeps_what_was_inside(before: np.ndarray, after: np.ndarray) -> None:
    """Every angle inside its limit in `before` is inside it in `after` (the augmentation's
    contract; an angle that was outside may stay outside)."""
    tol = joint_angles.LIMIT_TOL_DEG
    was = joint_angles.inside_limits(joint_angles.joint_angles(before), tol)
    now = joint_angles.inside_limits(joint_angles.joint_angles(after), tol)
    for name in was:
        assert (now[name] | ~was[name]).all(), name


def _bend(p: np.ndarray, top: int, mid: int, end: int) -> np.ndarray:
    """(N,) degrees: a knee's or elbow's bend straight from the joints (independent of
    `joint_angles`)."""
    a, b = p[:, mid] - p[:, top], p[:, end] - p[:, mid]
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _arm_forward(p: np.ndarray, sho: int, elb: int) -> np.ndarray:
    """(N,) degrees: the upper arm's angle forwards from hanging in the thorax's sagittal
    plane, straight from the joints (spine -> thorax up, the shoulder line left)."""
    left = p[:, 11] - p[:, 14]
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    up = p[:, 8] - p[:, 7]
    up -= np.sum(up * left, -1, keepdims=True) * left
    up /= np.linalg.norm(up, axis=-1, keepdims=True)
    arm = p[:, elb] - p[:, sho]
    return np.degrees(np.arctan2(np.sum(arm * np.cross(left, up), -1), -np.sum(arm * up, -1)))


def _directions(p):
    d = p[:, skeleton.BONE_CHILDREN] - p[:, skeleton.BONE_PARENTS]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_retarget_keeps_every_direction_and_sets_the_lengths(dev_poses):
    rng = np.random.default_rng(0)
    lengths = rng.uniform(50.0, 500.0, (len(dev_poses), 16))
    out = bodies.retarget(dev_poses, lengths)
    np.testing.assert_allclose(synthetic.bone_lengths(out), lengths, rtol=1e-5)
    np.testing.assert_allclose(_directions(out), _directions(dev_poses), atol=1e-5)
    np.testing.assert_array_equal(out[:, 0], dev_poses[:, 0])


def test_sampled_bodies_are_symmetric_and_span_short_and_tall_adults(dev_poses):
    cfg = augment.default_proportions_config()
    cfg.spread = 1.5
    lengths = bodies.sample_lengths(np.random.default_rng(1), np.repeat(dev_poses, 5, 0), cfg)
    for group in ("hip_width", "thigh", "shin", "shoulder_width", "upper_arm", "forearm"):
        left_right = lengths[:, list(bodies.BONE_GROUPS[group])]
        np.testing.assert_allclose(left_right[:, 0], left_right[:, 1], rtol=1e-6)
    stature = bodies.sample_statures(np.random.default_rng(2), 20_000)
    assert stature.min() >= bodies.STATURE_MIN_MM and stature.max() <= bodies.STATURE_MAX_MM
    assert np.mean(stature < 1550.0) > 0.02 and np.mean(stature > 1850.0) > 0.02
    # Off: each pose keeps its own (left-right averaged) lengths.
    off = augment.default_proportions_config()
    off.reference_prob, off.stature = 0.0, False
    same = bodies.sample_lengths(np.random.default_rng(3), dev_poses, off)
    mean_lr = bodies.symmetric_lengths(synthetic.bone_lengths(dev_poses))
    np.testing.assert_allclose(same, mean_lr, rtol=1e-9)


@pytest.mark.parametrize("spread", [0.75, 1.5])
def test_sampled_bodies_have_the_configured_spread(dev_poses, spread):
    """Each segment group's log length factor has the spread the config asks for: `spread` x
    PROPORTION_SPREAD (with the limbs' shared factor added in quadrature), within 6% (it
    measures within 2%: a spread 10% off fails); the statures have the adult mixture's mean
    and sd."""
    cfg = augment.default_proportions_config()
    cfg.spread, cfg.reference_prob, cfg.stature = spread, 0.0, False
    poses = np.repeat(dev_poses, 8, 0)
    lengths = bodies.sample_lengths(np.random.default_rng(4), poses, cfg)
    log_factor = np.log(lengths / bodies.symmetric_lengths(synthetic.bone_lengths(poses)))
    # A standard normal clipped to +-2.5 sd has an sd of 0.9876.
    clipped_sd = 0.9876
    sd = bodies.PROPORTION_SPREAD
    for group, bones in bodies.BONE_GROUPS.items():
        want = spread * sd[group]
        if group in ("thigh", "shin", "upper_arm", "forearm"):
            want = spread * np.hypot(sd[group], sd["limbs"])
        got = log_factor[:, bones[0]].std()
        assert abs(got / (clipped_sd * want) - 1.0) < 0.06, (group, got, want)
    stature = bodies.sample_statures(np.random.default_rng(5), 40_000)
    (m1, s1), (m2, s2) = bodies.STATURE_MM
    mix_sd = np.sqrt((s1**2 + s2**2) / 2 + ((m1 - m2) / 2) ** 2)
    assert abs(stature.mean() - (m1 + m2) / 2) < 5.0
    assert abs(stature.std() / mix_sd - 1.0) < 0.05, (stature.std(), mix_sd)


def test_angle_perturbation_keeps_bone_lengths_and_stays_inside_its_limits(dev_poses):
    rng = np.random.default_rng(0)
    out = augment.perturb_angles(rng, dev_poses, prob=0.8, max_deg=90.0, symmetric_prob=0.3)
    np.testing.assert_allclose(
        synthetic.bone_lengths(out), synthetic.bone_lengths(dev_poses), rtol=1e-5, atol=1e-3
    )
    _keeps_what_was_inside(dev_poses, out)
    # The same from the joints themselves: no knee or elbow bends past its table limit (all
    # the excerpt's knees and elbows start inside).
    lim = joint_angles.JOINT_LIMITS_DEG
    for top, mid, end, name in ((1, 2, 3, "knee"), (4, 5, 6, "knee"), (11, 12, 13, "elbow")):
        assert _bend(dev_poses, top, mid, end).max() <= lim[name][1]
        assert _bend(out, top, mid, end).max() <= lim[name][1] + 0.01, name
    # It moves poses, by large amounts: most poses change, and some knee by > 45 deg.
    moved = np.abs(out - dev_poses).max(axis=(1, 2)) > 10.0
    assert moved.mean() > 0.8
    assert np.abs(_bend(out, 4, 5, 6) - _bend(dev_poses, 4, 5, 6)).max() > 45.0
    np.testing.assert_array_equal(out[:, [0, 1, 4, 7]], dev_poses[:, [0, 1, 4, 7]])


def test_angle_perturbation_leaves_a_degenerate_pose_finite():
    """A pose without a hip line has NaN pelvis angles: its hips and trunk are not moved
    through them (NaN joints), its knees and elbows still are."""
    p = mocap.load_npz(MOCAP_NPZ, None).poses[:4].copy()
    p[0, [1, 4]] = p[0, 0]
    out = augment.perturb_angles(np.random.default_rng(0), p, prob=1.0, max_deg=60.0)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[0, [0, 1, 4, 7, 8]], p[0, [0, 1, 4, 7, 8]], atol=1e-3)
    assert np.abs(out[0] - p[0]).max() > 10.0


def test_a_change_past_a_limit_is_folded_back_inside():
    np.testing.assert_allclose(
        augment._reflect(np.array([130.0, -10.0, 50.0]), 0, 120), [110, 10, 50]
    )


def test_postures_make_sitting_and_arms_in_front_common(dev_poses):
    def share(p):
        a = joint_angles.joint_angles(p)
        sit = (a["hip_flexion_l"] > 60) & (a["hip_flexion_r"] > 60) & (_bend(p, 4, 5, 6) > 60)
        front = (_arm_forward(p, 11, 12) > 60) & (_arm_forward(p, 14, 15) > 60)
        return sit.mean(), front.mean()

    out = augment.set_postures(np.random.default_rng(0), dev_poses, prob=0.5)
    (sit0, front0), (sit1, front1) = share(dev_poses), share(out)
    assert sit1 > 2 * sit0 and sit1 > 0.12, (sit0, sit1)
    assert front1 > 1.5 * front0 and front1 > 0.1, (front0, front1)
    np.testing.assert_allclose(
        synthetic.bone_lengths(out), synthetic.bone_lengths(dev_poses), rtol=1e-5, atol=1e-3
    )
    _keeps_what_was_inside(dev_poses, out)


def test_mirror_swaps_left_and_right(dev_poses):
    out = augment.mirror(dev_poses)
    left, right = list(skeleton.JOINTS_LEFT), list(skeleton.JOINTS_RIGHT)
    reflected = dev_poses.copy()
    reflected[..., 0] = 2 * dev_poses[:, :1, 0] - dev_poses[..., 0]
    np.testing.assert_allclose(out[:, left], reflected[:, right], atol=1e-3)
    np.testing.assert_allclose(out[:, right], reflected[:, left], atol=1e-3)
    np.testing.assert_allclose(augment.mirror(out), dev_poses, atol=1e-3)
    a, b = joint_angles.joint_angles(dev_poses), joint_angles.joint_angles(out)
    np.testing.assert_allclose(b["knee_l"], a["knee_r"], atol=1e-3)
    np.testing.assert_allclose(b["trunk_twist"], -a["trunk_twist"], atol=1e-2)


def test_joint_placement_moves_only_the_named_joints_within_their_ranges(dev_poses):
    out = augment.perturb_placement(np.random.default_rng(0), dev_poses, scale=1.0)
    moved = [0, 1, 4, 8, 9, 10]
    still = [j for j in range(17) if j not in moved]
    np.testing.assert_array_equal(out[:, still], dev_poses[:, still])
    shift = np.linalg.norm(out - dev_poses, axis=-1)
    lengths = synthetic.bone_lengths(dev_poses)
    r = augment.PLACEMENT_RANGES
    bound_hip = np.hypot(
        max(map(abs, r["hip_width"])) * lengths[:, [0, 3]].mean(1),
        max(map(abs, r["hip_height"])) * lengths[:, [1, 4]].mean(1),
    )
    assert (shift[:, 1] <= bound_hip + 1e-3).all() and (shift[:, 4] <= bound_hip + 1e-3).all()
    assert (shift[:, 0] <= 0.15 * lengths[:, 6] + 1e-3).all()
    assert (shift[:, moved] > 0).mean() > 0.9


def test_the_pipeline_augments_the_training_role_only():
    cfg = ml_collections.ConfigDict(pipeline.default_data_config().to_dict())
    cfg.name, cfg.path, cfg.rig = "mocap", str(MOCAP_NPZ), "any"
    cfg.augment.copies = 3
    cfg.augment.posture_prob = 0.3
    cfg.augment.mirror_prob = 0.5
    cfg.augment.synthetic_fraction = 0.1
    cfg.proportions.spread = 1.0
    plain = ml_collections.ConfigDict(cfg.to_dict())
    plain.augment = augment.default_augment_config()
    plain.proportions = augment.default_proportions_config()
    train = pipeline.make_lifting_data(cfg, "train")
    train0 = pipeline.make_lifting_data(plain, "train")
    n_train = mocap.load_npz(MOCAP_NPZ, "train").num_frames
    n_syn = round(0.1 * n_train)
    assert len(train["x2d"]) == 3 * (n_train + n_syn) - 0  # the any rig keeps every pair
    assert len(train0["x2d"]) == n_train
    # Bodies differ between the copies of one pose.
    ratios = synthetic.bone_lengths(train["y3d"][:3])
    assert np.ptp(ratios, axis=0).max() > 5.0
    val, val0 = pipeline.make_lifting_data(cfg, "val"), pipeline.make_lifting_data(plain, "val")
    np.testing.assert_array_equal(val["y3d"], val0["y3d"])


def test_plain_fraction_keeps_that_share_of_the_copies_as_they_were(dev_poses):
    """`plain_fraction`: about that share of the copies is the pose as it was, and every other
    copy is the one drawn without it (the plain draw comes last)."""
    a, b = augment.default_augment_config(), augment.default_proportions_config()
    a.copies, a.posture_prob, a.mirror_prob, b.spread = 4, 0.3, 0.5, 1.0
    base, source = augment.augment(np.random.default_rng(0), dev_poses, a, b)
    a.plain_fraction = 0.25
    out, source2 = augment.augment(np.random.default_rng(0), dev_poses, a, b)
    np.testing.assert_array_equal(source2, source)
    plain = np.all(out == dev_poses[source], axis=(1, 2))
    assert 0.18 < plain.mean() < 0.32, plain.mean()
    np.testing.assert_array_equal(out[~plain], base[~plain])
    assert not np.any(np.all(base == dev_poses[source], axis=(1, 2)))  # augmented: all moved
    a.plain_fraction = 1.5
    with pytest.raises(ValueError, match=r"augment\.plain_fraction"):
        augment.check_configs(a, b)


def test_bad_augmentation_settings_name_their_field():
    a, b = augment.default_augment_config(), augment.default_proportions_config()
    a.mirror_prob = 1.5
    with pytest.raises(ValueError, match=r"augment\.mirror_prob"):
        augment.check_configs(a, b)
    a.mirror_prob, b.spread = 0.0, -1.0
    with pytest.raises(ValueError, match=r"proportions\.spread"):
        augment.check_configs(a, b)


# ----------------------------------------------------------------------------- bone prior
def _symmetric(y):
    """Poses (N, 17, 3) with every right limb the mirror image of the left (equal bones)."""
    y = np.array(y)
    for left, right in zip(skeleton.JOINTS_LEFT, skeleton.JOINTS_RIGHT, strict=True):
        y[:, right] = y[:, left] * np.array([-1.0, 1.0, 1.0])
    y[:, [0, 7, 8, 9, 10], 0] = 0.0
    return jnp.asarray(y, jnp.float32)


def test_band_bone_prior_is_zero_inside_and_quadratic_outside():
    y = _symmetric(np.random.default_rng(0).normal(0, 300, (5, 17, 3)))
    r = np.asarray(losses.bone_ratios(y))
    band = jnp.stack([jnp.asarray(r.min(0)), jnp.asarray(r.max(0))])
    assert float(losses.bone_ratio_loss(y, band)) == 0.0
    # Shift the band by 0.1 above every ratio: each bone pays (low - r)^2.
    lifted = band.at[0].set(jnp.asarray(r.max(0) + 0.1)).at[1].set(jnp.asarray(r.max(0) + 1.0))
    expected = np.mean(np.sum((r.max(0) + 0.1 - r) ** 2, axis=-1))
    np.testing.assert_allclose(float(losses.bone_ratio_loss(y, lifted)), expected, rtol=1e-5)
    with pytest.raises(ValueError, match="prior"):
        losses.bone_ratio_loss(y, jnp.zeros((3, 16)))


def test_band_bone_prior_asks_left_and_right_to_be_equal():
    y = np.array(_symmetric(np.random.default_rng(2).normal(0, 300, (4, 17, 3))))
    wide = jnp.stack([jnp.zeros(16), jnp.full(16, 10.0)])
    assert float(losses.bone_ratio_loss(jnp.asarray(y), wide)) == pytest.approx(0.0, abs=1e-10)
    y[:, 3] = y[:, 2] + 1.5 * (y[:, 3] - y[:, 2])  # the right shin 1.5x the left
    r = np.asarray(losses.bone_ratios(jnp.asarray(y)))
    expected = np.mean(np.sum((r[:, [3, 4, 5, 10, 11, 12]] - r[:, [0, 1, 2, 13, 14, 15]]) ** 2, -1))
    np.testing.assert_allclose(
        float(losses.bone_ratio_loss(jnp.asarray(y), wide)), expected, rtol=1e-5
    )


def test_band_of_a_population_covers_its_central_ratios():
    y = jnp.asarray(np.random.default_rng(1).normal(0, 300, (400, 17, 3)), jnp.float32)
    band = np.asarray(losses.bone_ratio_band(y, 0.9))
    r = np.asarray(losses.bone_ratios(y))
    inside = ((r >= band[0]) & (r <= band[1])).mean(axis=0)
    np.testing.assert_allclose(inside, 0.9, atol=0.02)


# ----------------------------------------------------------------------------- 2D noise
def test_detector_profile_is_noisier_at_wrists_and_ankles_than_hips_and_shoulders():
    p = keypoints.detector_noise_profile()
    assert p.shape == (17,) and abs(p.mean() - 1.0) < 1e-6
    for extremity in (3, 6, 13, 16):  # feet (ankles), wrists
        for trunk in (1, 4, 11, 14):  # hips, shoulders
            assert p[extremity] > p[trunk]


def test_augment_2d_follows_the_per_joint_profile_and_swaps_limbs():
    rng = np.random.default_rng(0)
    x2d = jnp.asarray(rng.normal(0, 100, (4000, 17, 2)) + 500.0, jnp.float32)
    profile = tuple(float(v) for v in keypoints.detector_noise_profile())
    key = jax.random.key(0)
    noisy = np.asarray(liftnet_task.augment_2d(key, x2d, (0.1, 0.0, 0.0, 0.0), profile))
    per_joint = np.std(noisy - np.asarray(x2d), axis=(0, 2))
    ratio = per_joint / per_joint.mean()
    np.testing.assert_allclose(ratio, np.asarray(profile) / np.mean(profile), rtol=0.1)
    swapped = np.asarray(liftnet_task.augment_2d(key, x2d, (0.0, 0.0, 0.0, 1.0)))
    x = np.asarray(x2d)
    arms = np.all(swapped[:, [12, 13, 15, 16]] == x[:, [15, 16, 12, 13]], axis=(1, 2))
    legs = np.all(swapped[:, [5, 6, 2, 3]] == x[:, [2, 3, 5, 6]], axis=(1, 2))
    assert np.all(arms ^ legs) and 0.4 < arms.mean() < 0.6
    np.testing.assert_array_equal(
        swapped[:, [0, 1, 4, 7, 8, 9, 10, 11, 14]], x[:, [0, 1, 4, 7, 8, 9, 10, 11, 14]]
    )


def test_missing_coco_keypoints_are_filled_like_a_detectors():
    from epoch_jax.data import cameras

    poses = mocap.load_npz(MOCAP_NPZ, "val").poses[:64]
    cam, _ = cameras.any_cameras(
        np.random.default_rng(0), poses, cameras.default_any_camera_config()
    )
    plain = np.asarray(keypoints.coco_like_h36m_2d(poses, cam))
    none = np.asarray(keypoints.coco_like_h36m_2d_missing(poses, cam, np.zeros((64, 17), bool)))
    np.testing.assert_allclose(none, plain, atol=1e-3)
    missing = np.zeros((64, 17), bool)
    missing[:, 9] = True  # the left wrist
    filled = np.asarray(keypoints.coco_like_h36m_2d_missing(poses, cam, missing))
    assert np.isfinite(filled).all()
    assert np.abs(filled[:, 13] - plain[:, 13]).max() > 1.0  # the left wrist is rebuilt
    np.testing.assert_allclose(
        filled[:, [1, 2, 3, 14, 15, 16]], plain[:, [1, 2, 3, 14, 15, 16]], atol=1e-3
    )


def _liftnet_config(preset):
    return script_modules.config("liftnet", preset)


def test_augmentation_is_off_in_the_paper_presets_and_the_release_and_on_in_anyone():
    for preset in (None, "paper", "mocap", "tiny", "release"):
        cfg = _liftnet_config(preset)
        assert not augment.is_active(cfg.data.augment, cfg.data.proportions), preset
        assert cfg.data.noise_2d.joint_profile == "uniform" and cfg.data.noise_2d.swap_prob == 0
        assert cfg.data.coco_missing_prob == 0 and cfg.loss.bone_prior in ("h36m", "data")
    # "anyone" (the bundled model): a release run fine-tuned on augmented poses.
    anyone = _liftnet_config("anyone")
    assert augment.is_active(anyone.data.augment, anyone.data.proportions)
    assert anyone.data.augment.mirror_prob > 0 and anyone.data.proportions.spread > 0
    assert anyone.train.init_from == "workdirs/release" and anyone.optim.lr == 1e-4
    assert anyone.data.augment.plain_fraction == 0.25  # the bundle's stage 2 (MODEL_CARD.md)
    assert anyone.loss.bone_prior == "data" and anyone.data.noise_2d.joint_profile == "uniform"
    # The rest of "anyone" is the release preset.
    release = _liftnet_config("release")
    assert anyone.data.path == release.data.path and anyone.data.rig == release.data.rig
    assert anyone.data.noise_2d.to_dict() == release.data.noise_2d.to_dict()
    assert (anyone.model.to_dict(), anyone.flow.quick_steps) == (
        release.model.to_dict(),
        release.flow.quick_steps,
    )
    # The issue-24 options beyond it are still reachable (the band prior's settings).
    band = _liftnet_config("anyone")
    band.loss.bone_prior, band.data.noise_2d.joint_profile = "range", "detector"
    settings = liftnet_task.settings_from_config(band)
    assert settings.joint_noise is not None and settings.bone_symmetry == 1.0


def test_swaps_do_not_change_the_noise_of_runs_without_them():
    x2d = jnp.asarray(np.random.default_rng(0).normal(0, 100, (64, 17, 2)) + 500.0, jnp.float32)
    key = jax.random.key(3)
    a = liftnet_task.augment_2d(key, x2d, (0.1, 0.05, 0.3, 0.0))
    b = liftnet_task.augment_2d(key, x2d, (0.1, 0.05, 0.3, 1e-9))
    np.testing.assert_array_equal(a, b)


def test_the_range_bone_prior_is_the_band_of_the_training_poses():
    cfg = _liftnet_config("tiny")
    cfg.loss.bone_prior = "range"
    y3d = np.random.default_rng(0).normal(0, 300, (500, 17, 3)).astype(np.float32)
    band = np.asarray(liftnet_task.LiftNetTask.bone_prior(cfg, {"y3d": y3d}))
    assert band.shape == (2, 16) and (band[0] < band[1]).all()
    r = np.asarray(losses.bone_ratios(jnp.asarray(y3d)))
    inside = ((r >= band[0]) & (r <= band[1])).mean(axis=0)
    np.testing.assert_allclose(inside, liftnet_task.BONE_RANGE_COVERAGE, atol=0.03)
