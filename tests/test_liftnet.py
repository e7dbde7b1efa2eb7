"""LiftNet (epoch_jax/models/liftnet.py): inputs, the depth parametrisation, dtypes."""

from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax import camera, losses, skeleton
from epoch_jax.camera import Camera
from epoch_jax.models import liftnet

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu_mocap17_dev.npz"
B = 3
STANDARD_BONE_MM = liftnet.DEFAULT_BONE_LENGTH_MM


def _camera(n=B):
    """Level cameras 5 m from the subject (world z up), f ~ 1150 px (numpy)."""
    R = np.array([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]], np.float32)  # looking along -y
    t = -R @ np.array([0.0, 5000.0, 1000.0], np.float32)
    f = np.array([[1145.0, 1144.0]] * n, np.float32) * np.linspace(0.8, 1.2, n)[:, None]
    c = np.array([[512.0, 515.0]] * n, np.float32)
    return Camera(f, c, np.broadcast_to(R, (n, 3, 3)), np.broadcast_to(t, (n, 3)))


def _poses(n=B, seed=0):
    rng = np.random.default_rng(seed)
    base = np.array(
        [[0, 0, 1000], [-100, 0, 1000], [-100, 30, 550], [-100, 0, 100], [100, 0, 1000],
         [100, 30, 550], [100, 0, 100], [0, 0, 1250], [0, 0, 1500], [0, -20, 1600],
         [0, 0, 1700], [150, 0, 1450], [160, -60, 1150], [170, -200, 1000], [-150, 0, 1450],
         [-160, 0, 1150], [-170, 0, 900]],
        np.float32,
    )  # fmt: skip
    return base + rng.normal(0, 40, (n, 17, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def small():
    model = liftnet.LiftNet(dim_l=32)
    return model, liftnet.init(model, jax.random.key(0))


@pytest.fixture(scope="module")
def lifted(small):
    """One jitted evaluation of everything the tests look at (few compilations)."""
    model, params = small
    y, cam = _poses(), _camera()
    weak = liftnet.LiftNet(dim_l=32, camera_model="weak")

    @jax.jit
    def run(params, y, cam):
        x2d = camera.project(y, cam)
        x2d_weak = camera.weak_project(y, cam)
        y_full = liftnet.lift(model, params, x2d, cam)
        y_weak = liftnet.lift(weak, params, x2d_weak, cam)
        w = model.apply(params, x2d, cam)
        root = camera.depth(y, cam)[:, skeleton.ROOT]
        w_given = model.apply(params, x2d, cam, root)
        w_given2 = model.apply(params, x2d, cam, 2.0 * root)
        feats, sigma = liftnet.input_features(x2d, cam)
        return dict(
            x2d=x2d, x2d_weak=x2d_weak, reproj=camera.project(y_full, cam),
            reproj_weak=camera.weak_project(y_weak, cam), y_full=y_full, y_weak=y_weak, w=w,
            root=root, w_given=w_given, w_given2=w_given2, feats=feats, sigma=sigma,
        )  # fmt: skip

    return run(params, y, cam)


def test_param_count_and_shapes(small):
    _, params = small
    shapes = jax.tree.map(jnp.shape, params["params"])
    assert shapes["embed"]["kernel"] == (2 * 17 + 18, 32)
    assert shapes["block2_fc2"]["kernel"] == (32, 32) and "block3_fc1" not in shapes
    assert shapes["head"]["kernel"] == (32, 17)
    # The paper's width: 52*1024 + 6*1024^2 + 1024*17 (+ biases) ~ 6.4 M parameters.
    full = jax.eval_shape(lambda: liftnet.init(liftnet.LiftNet(), jax.random.key(0)))
    n = sum(int(np.prod(a.shape)) for a in jax.tree.leaves(full))
    assert n == 52 * 1024 + 1024 + 6 * (1024 * 1024 + 1024) + 1024 * 17 + 17


def test_input_features(lifted):
    feats, sigma, x2d = lifted["feats"], lifted["sigma"], lifted["x2d"]
    chex.assert_shape(feats, (B, 2 * 17 + 18))
    chex.assert_tree_all_finite(feats)
    assert float(jnp.max(jnp.abs(feats))) < 10.0  # every input O(1)
    cam = _camera()
    rays = (np.asarray(x2d) - cam.c[:, None]) / cam.f[:, None]
    # Slot 0: the root ray; slots 1..J-1: rays relative to it, divided by their mean distance.
    np.testing.assert_allclose(feats[:, :2], rays[:, 0], rtol=1e-5, atol=1e-7)
    rel = (rays - rays[:, :1]) / np.asarray(sigma)[:, None, None]
    np.testing.assert_allclose(feats[:, 2:34].reshape(B, 16, 2), rel[:, 1:], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.mean(np.linalg.norm(rel, axis=-1), -1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(feats[:, 34:43], cam.R.reshape(B, 9), rtol=1e-6)
    np.testing.assert_allclose(feats[:, 43:46], cam.t / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(feats[:, 46:48], np.log(cam.f / 1000.0), rtol=1e-5)
    np.testing.assert_allclose(feats[:, 48:50], cam.c / cam.f, rtol=1e-6)
    np.testing.assert_allclose(feats[:, 50:52], 0.0)  # log(s) with s = 1


def test_lift_reprojects_its_input(lifted):
    """The 3D pose is the back-projection of the input 2D: projecting it gives the input back,
    for the full and the weak-perspective camera."""
    chex.assert_shape([lifted["y_full"], lifted["y_weak"]], (B, 17, 3))
    chex.assert_trees_all_close(lifted["reproj"], lifted["x2d"], atol=1e-2)
    chex.assert_trees_all_close(lifted["reproj_weak"], lifted["x2d_weak"], atol=1e-2)


def test_first_lift_has_the_standard_size(lifted):
    for y in (lifted["y_full"], lifted["y_weak"]):
        np.testing.assert_allclose(liftnet.mean_bone_length(y), STANDARD_BONE_MM, rtol=1e-4)


def test_given_root_depth_sets_only_the_size(lifted):
    w, w1, w2, root = lifted["w"], lifted["w_given"], lifted["w_given2"], lifted["root"]
    np.testing.assert_allclose(w1[:, 0], root, rtol=1e-6)
    np.testing.assert_allclose(w2, 2.0 * w1, rtol=1e-5)  # the shape does not depend on it
    np.testing.assert_allclose(w1 / w1[:, :1], w / w[:, :1], rtol=1e-5)


def _true_outputs(x2d, depth, cam):
    """The head outputs that reproduce given depths exactly: o_j = (w_j / w_0 - 1) / sigma."""
    _, sigma = liftnet.input_features(x2d, cam)
    return (depth / depth[..., :1] - 1.0) / sigma[..., None], sigma


def test_depth_parametrisation_is_exact_for_a_true_pose():
    y, cam = _poses(), _camera()
    x2d, depth = camera.project(y, cam), camera.depth(y, cam)
    o, sigma = _true_outputs(x2d, depth, cam)
    w = liftnet.depths_from_outputs(o, x2d, cam, sigma, depth[:, 0])
    np.testing.assert_allclose(w, depth, rtol=1e-5)
    # Without a root depth: the true pose scaled about the camera centre to the standard size.
    w = liftnet.depths_from_outputs(o, x2d, cam, sigma)
    bones = np.mean(np.asarray(losses.bone_lengths(jnp.asarray(y))), -1)
    np.testing.assert_allclose(w, depth * (STANDARD_BONE_MM / bones)[:, None], rtol=1e-4)


@pytest.mark.skipif(not DATA.is_file(), reason=f"{DATA} not found")
def test_standard_size_recovers_the_depth_of_mocap_poses():
    """With a perfect shape, the size convention misplaces a pose by its person's deviation from
    the standard bone length: on the CMU dev set under 2% for the median frame (the retargeted
    character the constant comes from) and under 10% for all (two original CMU skeletons)."""
    with np.load(DATA) as d:
        y = d["poses"][::50]
    cam = _camera(len(y))
    y = y - y[:, :1] + np.array([0.0, 0.0, 1000.0], np.float32)  # in front of the camera
    x2d, depth = camera.project(y, cam), camera.depth(y, cam)
    o, sigma = _true_outputs(x2d, depth, cam)
    w = liftnet.depths_from_outputs(o, x2d, cam, sigma)
    err = np.abs(np.asarray(w[:, 0] / depth[:, 0]) - 1.0)
    assert np.median(err) < 0.02 and np.max(err) < 0.1, (np.median(err), np.max(err))


def test_bfloat16_compute_keeps_float32_params_and_depths(small):
    model, params = small
    bf16 = liftnet.LiftNet(dim_l=32, dtype=jnp.bfloat16)
    y, cam = _poses(), _camera()

    @jax.jit
    def run(params):
        x2d = camera.project(y, cam)
        return model.apply(params, x2d, cam), bf16.apply(params, x2d, cam)

    w32, w16 = run(params)
    assert w16.dtype == jnp.float32
    assert all(
        a.dtype == jnp.float32 for a in jax.tree.leaves(liftnet.init(bf16, jax.random.key(0)))
    )
    # Relative depths (the shape) agree to bf16 precision of the trunk.
    rel32, rel16 = w32 / w32[:, :1] - 1.0, w16 / w16[:, :1] - 1.0
    np.testing.assert_allclose(rel16, rel32, atol=0.05 * float(jnp.max(jnp.abs(rel32))))


def test_gradients_are_finite(small):
    """Gradients through both lifts, including the second one whose input depends on the
    parameters (the root's zero distance in the 2D scale must not give NaN)."""
    model, params = small
    y, cam = _poses(), _camera()

    @jax.jit
    def grads(params):
        def loss(params):
            x2d = camera.project(y, cam)
            y1 = liftnet.lift(model, params, x2d, cam)
            x_r = camera.project(camera.rotate_about_vertical(y1, jnp.ones(B)), cam)
            y2 = liftnet.lift(model, params, x_r, cam, camera.depth(y1, cam)[:, 0])
            return jnp.mean(jnp.abs(y2 - y1))

        return jax.grad(loss)(params)

    g = grads(params)
    chex.assert_tree_all_finite(g)
    assert float(jnp.max(jnp.abs(g["params"]["embed"]["kernel"]))) > 0.0
    # The hazard itself, eagerly (XLA's simplifier can hide it under jit): the input
    # normalisation's gradient at the root, whose distance to itself is 0.
    x2d = jnp.asarray(y[:, :, :2])
    g_x = jax.grad(lambda x: jnp.sum(jnp.cos(liftnet.input_features(x, cam)[0])))(x2d)
    chex.assert_tree_all_finite(g_x)


def test_shape_errors(small):
    model, params = small
    cam = _camera()
    with pytest.raises(ValueError, match="x2d"):
        model.apply(params, jnp.zeros((B, 16, 2)), cam)
    with pytest.raises(ValueError, match="camera_model"):
        liftnet.LiftNet(dim_l=8, camera_model="ortho").init(
            jax.random.key(0), jnp.zeros((1, 17, 2)), cam[:1]
        )
