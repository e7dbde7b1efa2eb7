"""The LiftNet losses on hand-built cases (epoch_jax/objectives/losses.py)."""

from types import SimpleNamespace

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from epoch_jax.geometry import camera, normalization, skeleton
from epoch_jax.objectives import cycle, flows, losses

# A person standing upright, facing +y in the z-up world (their right is +x), mm; the limbs
# hang straight down.
STANDING = np.array(
    [
        [0, 0, 1000],  # 0 pelvis
        [100, 0, 1000], [100, 0, 550], [100, 0, 100],  # right leg
        [-100, 0, 1000], [-100, 0, 550], [-100, 0, 100],  # left leg
        [0, 0, 1250], [0, 0, 1500], [0, 0, 1600], [0, 0, 1700],  # spine, thorax, neck, head
        [-150, 0, 1450], [-150, 0, 1150], [-150, 0, 900],  # left arm
        [150, 0, 1450], [150, 0, 1150], [150, 0, 900],  # right arm
    ],
    np.float32,
)  # fmt: skip

# The losses, jitted: eager evaluation compiles every primitive on its own, which is slow on
# 2 shared cores; a jitted function compiles once per input shape.
L = SimpleNamespace(**{n: jax.jit(getattr(losses, n)) for n in (
    "l2d", "l3d", "deformation_loss", "supervised_loss", "bone_ratios", "bone_ratio_loss",
    "body_normal", "limb_fold", "limbs_loss", "knee_hyperextension",
)})  # fmt: skip


def _pose(**moves):
    """STANDING with some joints moved: `_pose(j2=(x, y, z))`."""
    p = STANDING.copy()
    for name, xyz in moves.items():
        p[int(name[1:])] = xyz
    return jnp.asarray(p)


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(STANDING + rng.normal(0, 60, (n, 17, 3)).astype(np.float32))


# ----------------------------------------------------------------------------- 2D / 3D / def
def test_l2d_hand_case():
    x_hat = jnp.zeros((2, 17, 2))
    x_tilde = x_hat.at[0, 5].set(jnp.array([3.0, -4.0]))
    # |3| + |-4| = 7 over 2 poses x 17 joints x 2 coordinates, in units of scale 2.
    scale = jnp.array([2.0, 5.0])
    np.testing.assert_allclose(L.l2d(x_hat, x_tilde, scale), 7 / 2 / 68, rtol=1e-6)


def test_l2d_default_scale_is_the_pose_size():
    x_hat = _pose()[None, :, :2]
    x_tilde = x_hat + jnp.array([1.0, 0.0])
    # Scaling both poses by 10 (e.g. a 10x larger image) leaves the loss unchanged.
    a, b = L.l2d(x_hat, x_tilde), L.l2d(10 * x_hat, 10 * x_tilde)
    np.testing.assert_allclose(a, b, rtol=1e-5)
    scale = np.mean(np.linalg.norm(STANDING[:, :2] - STANDING[:1, :2], axis=-1))
    np.testing.assert_allclose(a, 0.5 / scale, rtol=1e-5)


def test_l3d_hand_case():
    y_a = _random_poses(3)
    y_b = y_a + jnp.array([300.0, 400.0, 0.0])  # 500 mm per joint
    np.testing.assert_allclose(L.l3d(y_a, y_b), 0.5, rtol=1e-6)
    np.testing.assert_allclose(L.l3d(y_a, y_a), 0.0, atol=1e-6)


def test_deformation_loss():
    y_hat = _random_poses(3)
    # The same deformation of every pose (here a shift) costs nothing.
    np.testing.assert_allclose(
        L.deformation_loss(y_hat, y_hat + jnp.array([10.0, -5.0, 7.0])), 0.0, atol=1e-6
    )
    # Pose 0 moved 5 m, the others not: pairs (0, 2), (1, 0), (2, 1) -> errors 5, 5, 0 m.
    y_tilde = y_hat.at[0].add(jnp.array([3000.0, 4000.0, 0.0]))
    np.testing.assert_allclose(L.deformation_loss(y_hat, y_tilde), 10.0 / 3, rtol=1e-6)
    with pytest.raises(ValueError, match="B >= 2"):
        L.deformation_loss(y_hat[:1], y_tilde[:1])


def test_pose_weights_leave_poses_out_of_the_cycle_terms():
    """Per-pose weights (the cycle's `visible`): a pose of weight 0 does not count at all, and
    all-ones weights give the plain mean."""
    x_hat = jnp.zeros((2, 17, 2))
    x_tilde = x_hat.at[0, 5].set(jnp.array([3.0, -4.0])).at[1].add(1e6)  # pose 1: garbage
    scale = jnp.array([2.0, 5.0])
    w = jnp.array([1.0, 0.0])
    np.testing.assert_allclose(L.l2d(x_hat, x_tilde, scale, weights=w), 7 / 2 / 34, rtol=1e-6)
    np.testing.assert_allclose(
        L.l2d(x_hat, x_tilde, scale, weights=jnp.ones(2)), L.l2d(x_hat, x_tilde, scale), rtol=1e-6
    )
    y_a = _random_poses(3)
    y_b = y_a.at[2].add(1e6)
    np.testing.assert_allclose(L.l3d(y_a, y_b, weights=jnp.array([1.0, 1.0, 0.0])), 0.0, atol=1e-6)
    # L_def: a pair counts only when both of its poses count: pose 0 moved 5 m, left out.
    y_tilde = y_a.at[0].add(jnp.array([3000.0, 4000.0, 0.0]))
    np.testing.assert_allclose(
        L.deformation_loss(y_a, y_tilde, weights=jnp.array([0.0, 1.0, 1.0])), 0.0, atol=1e-6
    )
    assert float(L.l3d(y_a, y_b, weights=jnp.zeros(3))) == 0.0  # no pose counts: 0, not NaN


def test_supervised_loss_is_root_relative():
    y_gt = _random_poses(2)
    np.testing.assert_allclose(L.supervised_loss(y_gt + 1000.0, y_gt), 0.0, atol=1e-6)
    y_hat = y_gt.at[:, 5].add(jnp.array([0.0, 170.0, 0.0]))
    np.testing.assert_allclose(L.supervised_loss(y_hat, y_gt), 0.17 / 17, rtol=1e-5)


# ----------------------------------------------------------------------------- bones
def _pose_with_bone_lengths(lengths, seed=0):
    """A pose whose bone k (`skeleton.BONES[k]`) has length lengths[k], random directions."""
    rng = np.random.default_rng(seed)
    pose = np.zeros((17, 3))
    for k, (child, parent) in enumerate(skeleton.BONES):  # parents come before children
        d = rng.normal(size=3)
        pose[child] = pose[parent] + lengths[k] * d / np.linalg.norm(d)
    return jnp.asarray(pose, jnp.float32)


def test_bone_ratio_loss_zero_on_the_prior_and_scale_free():
    pose = _pose_with_bone_lengths(250.0 * skeleton.BONE_RATIO_PRIOR)
    np.testing.assert_allclose(L.bone_ratios(pose), skeleton.BONE_RATIO_PRIOR, rtol=1e-5)
    np.testing.assert_allclose(L.bone_ratio_loss(pose[None]), 0.0, atol=1e-9)
    bad = _pose_with_bone_lengths(np.linspace(100, 400, 16), seed=1)
    chex.assert_trees_all_close(
        L.bone_ratio_loss(bad), L.bone_ratio_loss(3.0 * bad + 50.0), rtol=1e-5
    )


def test_bone_ratio_loss_hand_value():
    lengths = 250.0 * skeleton.BONE_RATIO_PRIOR.astype(np.float64)
    lengths[2] *= 2.0  # right shin twice as long
    pose = _pose_with_bone_lengths(lengths)
    r = lengths / lengths.mean()
    expected = np.sum((r - skeleton.BONE_RATIO_PRIOR) ** 2)
    np.testing.assert_allclose(L.bone_ratio_loss(pose), expected, rtol=1e-4)
    # Against the batch's own mean ratios, two identical poses have no error.
    np.testing.assert_allclose(L.bone_ratio_loss(jnp.stack([pose, pose]), None), 0, atol=1e-9)
    with pytest.raises(ValueError, match="prior"):
        L.bone_ratio_loss(pose, np.ones(15))


# ----------------------------------------------------------------------------- limbs
def test_body_normal_points_forward():
    np.testing.assert_allclose(L.body_normal(_pose()), [0, 1, 0], atol=1e-6)
    turned = camera.rotate_about_vertical(_pose(), jnp.pi / 2)  # now facing -x
    np.testing.assert_allclose(L.body_normal(turned), [-1, 0, 0], atol=1e-6)


def test_limbs_loss_straight_and_naturally_bent_limbs_are_valid():
    assert float(L.limbs_loss(_pose())) == 0.0
    # Knee forward and the foot back under the hip; forearm raised forward.
    natural = _pose(j2=(100, 200, 580), j12=(-150, 0, 1150), j13=(-150, 250, 1150))
    folds = L.limb_fold(natural)
    assert folds[0] < -0.5 and folds[2] < -0.5  # clearly on the valid side
    assert float(L.limbs_loss(natural)) == 0.0


def test_limbs_loss_knee_bent_backwards():
    backwards = _pose(j2=(100, -200, 580))  # the knee behind, the shin going forward
    thigh = 200 / np.hypot(200, 420)  # forward component of the unit thigh (negative here)
    shin = 200 / np.hypot(200, 480)  # ... and of the unit shin (positive)
    np.testing.assert_allclose(L.limbs_loss(backwards), (thigh + shin) / 4, rtol=1e-5)


def test_limbs_loss_elbow_bent_backwards():
    backwards = _pose(j13=(-150, -250, 1150))  # left forearm pointing backwards
    np.testing.assert_allclose(L.limbs_loss(backwards), 1.0 / 4, rtol=1e-5)


def test_limbs_loss_is_invariant_to_pose_placement():
    pose = _pose(j2=(100, -200, 580), j13=(-150, -250, 1150)) + jnp.array(
        np.random.default_rng(0).normal(0, 20, (17, 3)), jnp.float32
    )
    moved = 1.7 * camera.rotate_about_vertical(pose, 2.0) + jnp.array([500.0, -300.0, 20.0])
    np.testing.assert_allclose(L.limbs_loss(moved), L.limbs_loss(pose), rtol=1e-4)


def test_knee_hyperextension_hand_cases():
    # Right knee; the shin 30 deg off the vertical thigh: behind it (natural), in front of it
    # (bent backwards), straight. sin 30 = 0.5 about the hip line.
    s, c = 0.5 * 450, np.sqrt(3) / 2 * 450
    natural = _pose(j3=(100, -s, 550 - c))
    backwards = _pose(j3=(100, s, 550 - c))
    np.testing.assert_allclose(L.knee_hyperextension(natural), [-0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(L.knee_hyperextension(backwards), [0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(L.knee_hyperextension(_pose()), [0.0, 0.0], atol=1e-6)
    # Seated: the left thigh forward and level, the shin straight down (a right angle).
    seated = _pose(j5=(-100, 450, 1000), j6=(-100, 450, 550))
    np.testing.assert_allclose(L.knee_hyperextension(seated), [0.0, -1.0], atol=1e-6)


def test_knee_hyperextension_holds_when_the_spine_bends_where_limb_fold_does_not():
    # Bent over 90 deg in a crouch: the spine, head and arms turned forward about the hips;
    # the thighs 45 deg forward and down, the shins straight down (knees bent 45 deg, the
    # natural way).
    d = 450 / np.sqrt(2)
    pose = np.array(
        _pose(j2=(100, d, 1000 - d), j3=(100, d, 550 - d), j5=(-100, d, 1000 - d),
              j6=(-100, d, 550 - d))
    )  # fmt: skip
    upper = [7, 8, 9, 10, 11, 12, 13, 14, 15, 16]
    rel = pose[upper] - pose[0]
    pose[upper] = pose[0] + np.stack([rel[:, 0], rel[:, 2], -rel[:, 1]], -1)  # up -> forward
    pose = jnp.asarray(pose)
    np.testing.assert_allclose(L.knee_hyperextension(pose), [-np.sqrt(0.5)] * 2, atol=1e-6)
    # limb_fold measures them against the hips-spine normal, which now points down: both
    # knees "fold the wrong way" by 1 - cos 45 deg.
    np.testing.assert_allclose(L.limb_fold(pose)[:2], [1 - np.sqrt(0.5)] * 2, atol=1e-6)


def test_knee_hyperextension_is_invariant_to_pose_placement():
    pose = _random_poses(4, seed=5)
    moved = 1.3 * camera.rotate_about_vertical(pose, 0.7) + jnp.array([400.0, 90.0, -30.0])
    tilt = jnp.asarray(camera.rot_x(0.4), jnp.float32)
    tilted = jnp.einsum("ij,...j->...i", tilt, moved)
    np.testing.assert_allclose(
        L.knee_hyperextension(tilted), L.knee_hyperextension(pose), atol=1e-5
    )


def test_losses_gradients():
    with jax.enable_x64(True):
        pose = jnp.asarray(STANDING + np.random.default_rng(3).normal(0, 80, (17, 3)), jnp.float64)
        other = pose + 25.0 * jnp.cos(jnp.arange(51.0)).reshape(17, 3)
        pair = jnp.stack([pose, other])

        # All terms as one vector-valued function (one compilation); l2d with an explicit
        # scale, as the default one (the input's size) gets no gradient by design.
        def terms(y):
            return jnp.stack([
                losses.limbs_loss(y),
                jnp.sum(losses.knee_hyperextension(y)),
                losses.bone_ratio_loss(y),
                losses.l3d(y[0], y[1]),
                losses.deformation_loss(y, pair[::-1]),
                losses.l2d(y[..., :2], pair[::-1, :, :2], jnp.float64(300.0)),
            ])  # fmt: skip

        check_grads(jax.jit(terms), (pair,), order=1, modes=["rev"], eps=1e-3)


# ----------------------------------------------------------------------------- NF
@pytest.fixture(scope="module")
def flow_prior():
    params = flows.init(jax.random.key(0), dim=34, num_steps=2, hidden=16)
    return flows.make_prior(params, low=-10.0, span=4.0)


def test_nf_loss_is_the_scaled_nll_of_the_normalised_pose(flow_prior):
    x2d = _random_poses(3)[..., :2]

    @jax.jit
    def run(x2d):
        return (
            losses.nf_loss(x2d, flow_prior),
            flows.nf_loss(x2d, flow_prior), flows.pose_log_prob(flow_prior["params"], x2d),
            losses.nf_loss(0.01 * x2d + 3.0, flow_prior),
        )  # fmt: skip

    ours, theirs, log_p, rescaled = run(x2d)
    np.testing.assert_allclose(ours, jnp.mean((-log_p + 10.0) / 4.0), rtol=1e-5)
    np.testing.assert_allclose(ours, jnp.mean(theirs), rtol=1e-5)
    np.testing.assert_allclose(rescaled, ours, rtol=1e-4)  # any unit: the pose is normalised


def test_nf_loss_gradients_reach_the_pose_not_the_flow(flow_prior):
    x2d = _random_poses(2)[..., :2]
    trainable, fixed = flows.split_trainable(flow_prior["params"])
    nf = lambda x, p: losses.nf_loss(x, {**flow_prior, "params": flows.merge_trainable(p, fixed)})
    g_pose, g_flow = jax.jit(jax.grad(nf, argnums=(0, 1)))(x2d, trainable)
    assert bool(jnp.all(jnp.isfinite(g_pose)))  # incl. the root, whose distance to itself is 0
    assert float(jnp.max(jnp.abs(g_pose))) > 0.0
    assert all(float(jnp.max(jnp.abs(g))) == 0.0 for g in jax.tree.leaves(g_flow))


# ----------------------------------------------------------------------------- total
@jax.jit
def _cycle_outputs():
    y = _random_poses(4)
    cam = camera.Camera(
        jnp.array([1100.0, 1100.0]),
        jnp.array([500.0, 500.0]),
        jnp.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
        jnp.array([0.0, 1000.0, 5000.0]),
    )
    x_hat = camera.project(y, cam)
    noisy = lambda x, k: x + k * jnp.sin(jnp.arange(x.size, dtype=x.dtype)).reshape(x.shape)
    angle = jnp.full((4,), 1.0)
    y_r = camera.rotate_about_vertical(y, angle)
    return cycle.CycleOutputs(
        x_hat, y, y_r, camera.project(y_r, cam), noisy(y_r, 30.0), noisy(y, 20.0),
        noisy(x_hat, 2.0), angle,
    )  # fmt: skip


def test_liftnet_loss_is_the_weighted_sum(flow_prior):
    out = _cycle_outputs()
    weights = dict(losses.DEFAULT_WEIGHTS)
    total, terms = jax.jit(lambda out: losses.liftnet_loss(out, flow_prior, weights))(out)
    assert set(terms) == {*losses.TERMS, losses.BARRIER_TERM}
    assert float(terms[losses.BARRIER_TERM]) == 0.0  # no `behind` computed
    assert all(float(v) > 0 for k, v in terms.items() if k not in ("nf", losses.BARRIER_TERM))
    expected = (
        10 * terms["l2d"] + terms["l3d"] + terms["nf"] + 10 * terms["bone"]
        + 0.1 * terms["limbs"] + terms["def"]
    )  # fmt: skip
    np.testing.assert_allclose(total, expected, rtol=1e-6)
    # The behind-camera barrier is weighted as L2D but logged apart: l2d is the cycle's alone.
    behind = jnp.linspace(0.0, 3.0, out.angle.shape[0])
    total_b, terms_b = losses.liftnet_loss(out._replace(behind=behind), flow_prior, weights)
    np.testing.assert_allclose(terms_b[losses.BARRIER_TERM], 1.5, rtol=1e-6)
    np.testing.assert_allclose(terms_b["l2d"], terms["l2d"], rtol=1e-6)
    np.testing.assert_allclose(total_b, total + 10 * 1.5, rtol=1e-5)
    np.testing.assert_allclose(terms["l3d"], L.l3d(out.y_hat_r, out.y_tilde_r), rtol=1e-6)
    np.testing.assert_allclose(terms["def"], L.deformation_loss(out.y_hat, out.y_tilde), rtol=1e-6)
    # An ablation row: a zero weight removes the term.
    ablated = {**weights, "w_bone": 0.0, "w_nf": 0.0}
    total_no_bone, _ = jax.jit(lambda out: losses.liftnet_loss(out, None, ablated))(out)
    total_no_bone = total_no_bone + terms["nf"]
    np.testing.assert_allclose(total - total_no_bone, 10 * terms["bone"], rtol=1e-5)
    with pytest.raises(ValueError, match="missing"):
        losses.liftnet_loss(out, flow_prior, {"w_2d": 1.0})
    with pytest.raises(ValueError, match="flow_prior"):
        losses.liftnet_loss(out, None, weights)


def test_liftnet_loss_supervised(flow_prior):
    out = _cycle_outputs()
    y_gt = out.y_hat + 10.0 * jnp.cos(jnp.arange(out.y_hat.size, dtype=jnp.float32)).reshape(
        out.y_hat.shape
    )
    weights = {**losses.DEFAULT_WEIGHTS, "w_3d": 2.0}
    total, terms = jax.jit(lambda o, y: losses.liftnet_loss(o, flow_prior, weights, y_gt=y))(
        out, y_gt
    )
    np.testing.assert_allclose(total, 2.0 * L.supervised_loss(out.y_hat, y_gt), rtol=1e-6)
    assert "sup" in terms and "l2d" in terms


def test_l2d_in_pixels_is_the_papers_mean_absolute_error():
    """`unit="px"`: the mean over joints and (u, v) of |x_hat - x_tilde| in pixels, whatever
    the pose's size; the default divides by the pose's 2D size."""
    x_hat = jnp.asarray(STANDING[None, :, :2] * 0.3 + 500.0)
    x_tilde = x_hat.at[0, 5, 1].add(3.0)
    np.testing.assert_allclose(losses.l2d(x_hat, x_tilde, unit="px"), 3.0 / 34, rtol=1e-6)
    size = float(normalization.pose_scale(x_hat)[0])
    np.testing.assert_allclose(losses.l2d(x_hat, x_tilde), 3.0 / 34 / size, rtol=1e-4)
    with pytest.raises(ValueError, match="unit"):
        losses.l2d(x_hat, x_tilde, unit="mm")


def test_limbs_paper_form_penalises_a_naturally_bent_knee():
    """Eq. 3 as written (one inequality for every limb, segment vectors in metres) penalises a
    knee bent the natural way (shin pointing back) by the shin's backward offset; the default
    form, with the knees' mirrored inequality, does not. A naturally bent elbow (forearm
    forward) costs nothing in either."""
    y = np.array(STANDING, np.float32)
    y[3, 1] -= 100.0  # right ankle 10 cm behind the knee: a natural bend
    y[13, 1] += 100.0  # left wrist 10 cm in front of the elbow: a natural bend
    y = jnp.asarray(y[None])
    # Right knee: P = N . (knee - hip) = 0, D = N . (ankle - knee) = -0.1 m, P - D = 0.1.
    np.testing.assert_allclose(losses.limb_fold_paper(y)[0, 0], 0.1, atol=1e-6)
    np.testing.assert_allclose(losses.limbs_loss(y, "paper"), 0.1 / 4, atol=1e-6)
    np.testing.assert_allclose(losses.limbs_loss(y), 0.0, atol=1e-7)
    with pytest.raises(ValueError, match="form"):
        losses.limbs_loss(y, "cosine")
