"""The per-joint confidence input (`config.model.confidence_input`, issue 33 item 4): the
simulated detector confidences, the network's input, the readers' lift, the ONNX export's
refusal. The training step with it: tests/test_liftnet_task.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax.geometry import camera, keypoints, normalization, skeleton
from epoch_jax.inference import lifter, onnx_export
from epoch_jax.models import liftnet
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.training import liftnet_task
from tests.test_liftnet import _camera, _poses

J = skeleton.NUM_JOINTS


@pytest.fixture(scope="module")
def nets():
    """A network without the input and one with it, from the same key, and one batch."""
    plain = liftnet.LiftNet(dim_l=16, num_blocks=1)
    with_conf = liftnet.LiftNet(dim_l=16, num_blocks=1, confidence_input=True)
    key = jax.random.key(0)
    cam = _camera()
    x2d = camera.project(jnp.asarray(_poses()), cam)
    conf = jax.random.uniform(jax.random.key(1), x2d.shape[:-1])
    return plain, liftnet.init(plain, key), with_conf, liftnet.init(with_conf, key), x2d, cam, conf


def test_simulated_confidence_is_high_for_clean_joints_and_low_for_outliers_and_swaps():
    rng = np.random.default_rng(0)
    true = jnp.asarray(rng.normal(0, 100, (2000, J, 2)) + 500.0, jnp.float32)
    size = np.asarray(normalization.pose_scale(true))[:, None, None]
    key = jax.random.key(0)
    exact = keypoints.simulated_confidence(key, true, true)
    np.testing.assert_array_equal(exact, np.ones((2000, J), np.float32))  # no error: 1
    small = true + 0.02 * size * rng.standard_normal(true.shape)
    large = true + 0.08 * size * rng.standard_normal(true.shape)
    outlier = true + 0.3 * size * rng.standard_normal(true.shape)
    c_small, c_large, c_out = (
        np.asarray(keypoints.simulated_confidence(key, s, true)) for s in (small, large, outlier)
    )
    assert c_small.shape == (2000, J) and c_small.min() >= 0.0 and c_small.max() <= 1.0
    assert c_small.mean() > 0.9 > c_large.mean() > 0.3 > c_out.mean()
    assert np.median(c_out) < 0.01 < np.median(c_large)
    # Imperfect: the same displacement does not always get the same confidence.
    d = np.linalg.norm(np.asarray(large - true), axis=-1) / size[..., 0]
    band = (d > 0.09) & (d < 0.11)
    assert np.std(c_large[band]) > 0.1
    # A left-right swap of the arms or the legs (`augment_2d`, no other noise): the swapped
    # joints score low, the others 1.
    swapped = liftnet_task.augment_2d(key, true, (0.0, 0.0, 0.0, 1.0))
    moved = np.any(np.asarray(swapped) != np.asarray(true), axis=-1)
    c_swap = np.asarray(keypoints.simulated_confidence(key, swapped, true))
    assert moved.mean() == pytest.approx(4 / J) and c_swap[moved].mean() < 0.05
    np.testing.assert_array_equal(c_swap[~moved], 1.0)


def test_without_the_input_conf_is_ignored_and_the_network_unchanged(nets):
    plain, p_plain, _, _, x2d, cam, conf = nets
    assert plain == liftnet.LiftNet(dim_l=16, num_blocks=1, confidence_input=False)
    assert liftnet.num_features("invariant") == 2 * J + 1
    assert p_plain["params"]["embed"]["kernel"].shape == (2 * J + 1, 16)
    base = plain.apply(p_plain, x2d, cam)
    np.testing.assert_array_equal(plain.apply(p_plain, x2d, cam, conf=conf), base)
    np.testing.assert_array_equal(liftnet.lift(plain, p_plain, x2d, cam, conf=conf),
                                  liftnet.lift(plain, p_plain, x2d, cam))  # fmt: skip


def test_the_confidence_input_shapes_and_variants(nets):
    plain, p_plain, net, params, x2d, cam, conf = nets
    width = liftnet.num_features("invariant", J, confidence_input=True)
    assert width == 3 * J + 1 == params["params"]["embed"]["kernel"].shape[0]
    ones = net.apply(params, x2d, cam, conf=jnp.ones(x2d.shape[:-1]))
    np.testing.assert_array_equal(net.apply(params, x2d, cam), ones)  # None: 1 everywhere
    depth = net.apply(params, x2d, cam, conf=conf)
    assert depth.shape == x2d.shape[:-1] and not np.allclose(depth, ones)
    # One (J,) confidence broadcasts over the batch.
    np.testing.assert_array_equal(
        net.apply(params, x2d, cam, conf=conf[0]),
        net.apply(params, x2d, cam, conf=jnp.broadcast_to(conf[0], conf.shape)),
    )
    with pytest.raises(ValueError, match="conf: expected shape"):
        net.apply(params, x2d, cam, conf=conf[:, :5])
    # The back-projection of the input 2D still: the confidence only changes depths.
    y = liftnet.lift(net, params, x2d, cam, conf=conf)
    np.testing.assert_allclose(camera.project(y, cam), x2d, atol=1e-2)
    # The confidences' rows of the embedding zeroed: the network without the input.
    kernel = params["params"]["embed"]["kernel"]
    zeroed = jax.tree.map(lambda a: a, p_plain)
    zeroed["params"]["embed"]["kernel"] = jnp.concatenate(
        [p_plain["params"]["embed"]["kernel"], jnp.zeros((J, kernel.shape[1]))], 0
    )
    np.testing.assert_allclose(
        net.apply(zeroed, x2d, cam, conf=conf), plain.apply(p_plain, x2d, cam), rtol=1e-6
    )


def test_the_cycle_gives_the_confidences_to_the_first_lift_only(nets):
    _, _, net, params, x2d, cam, conf = nets
    fn = liftnet.depth_fn(net, params, seen_conf=conf)
    seen = x2d + 3.0
    np.testing.assert_array_equal(
        fn(x2d, cam, None, seen), net.apply(params, x2d, cam, None, seen, conf)
    )
    root = jnp.full(x2d.shape[:1], 5000.0)
    np.testing.assert_array_equal(fn(x2d, cam, root, None), net.apply(params, x2d, cam, root))


def test_the_readers_lift_takes_conf(nets):
    _, p_plain, net, params, x2d, cam, conf = nets
    loaded = lifter.liftnet_params(params["params"], {"dim_l": 16, "num_blocks": 1,
                                                      "confidence_input": True})  # fmt: skip
    want = liftnet.lift(net, params, x2d, cam, conf=conf)
    # jitted against eager float32: world mm about 5 m from the origin.
    np.testing.assert_allclose(lifter.lift(x2d, cam, loaded, conf=conf), want, atol=5e-3)
    batched = lifter.lift_batches(loaded, np.asarray(x2d), cam, 2, conf=np.asarray(conf))
    np.testing.assert_allclose(batched, want, atol=5e-3)
    ones = np.ones(conf.shape)
    np.testing.assert_array_equal(lifter.lift(x2d, cam, loaded),
                                  lifter.lift(x2d, cam, loaded, conf=ones))  # fmt: skip
    with pytest.raises(ValueError, match="conf: expected shape"):
        lifter.lift(x2d, cam, loaded, conf=conf[:, :3])
    with pytest.raises(ValueError, match="finite"):
        lifter.lift(x2d, cam, loaded, conf=np.full(conf.shape, np.nan))
    # A network without the input ignores any conf (the bundled one has none).
    loaded_plain = lifter.liftnet_params(p_plain["params"], {"dim_l": 16, "num_blocks": 1})
    np.testing.assert_array_equal(lifter.lift(x2d, cam, loaded_plain, conf=conf[:, :3]),
                                  lifter.lift(x2d, cam, loaded_plain))  # fmt: skip


def test_the_onnx_export_refuses_the_confidence_input():
    onnx_export.supported(liftnet.LiftNet())
    with pytest.raises(ConfigError, match="confidence_input"):
        onnx_export.supported(liftnet.LiftNet(confidence_input=True))
