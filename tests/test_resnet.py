"""ResNet encoder and the PyTorch -> Flax converter.

The reference forward pass is written here in numpy (float64) directly on the torch-layout
(OIHW) state_dict, so it checks the conversion (key mapping, transposes) and the Flax model
(padding, strides, BatchNorm, pooling) together. torch is not needed.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util
from numpy.lib.stride_tricks import sliding_window_view

from epoch_jax.models import convert_torch, resnet, resnet_weights

TINY_STAGES = (1, 1, 1, 1)
TINY_WIDTH = 8
EPS = 1e-5  # torch.nn.BatchNorm2d default
TORCH_MOMENTUM = 0.1  # torch.nn.BatchNorm2d default
# Known sizes of torchvision's resnet50: 25,557,032 parameters with the 2048->1000 fc
# (torchvision docs), 320 state_dict entries (161 parameters + 159 BN buffers).
RESNET50_PARAMS_WITH_FC = 25_557_032
RESNET50_STATE_DICT_LEN = 320


# --------------------------------------------------------------------------- torch layout


def torchvision_shapes(stage_sizes, width, num_classes=1000):
    """torchvision ResNet (Bottleneck) state_dict key -> shape, in torchvision's order."""
    shapes = {}

    def bn(name, c):
        for leaf in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{name}.{leaf}"] = (c,)
        shapes[f"{name}.num_batches_tracked"] = ()

    shapes["conv1.weight"] = (width, 3, 7, 7)
    bn("bn1", width)
    inplanes = width
    for s, n in enumerate(stage_sizes):
        planes = width * 2**s
        for i in range(n):
            p = f"layer{s + 1}.{i}"
            shapes[f"{p}.conv1.weight"] = (planes, inplanes, 1, 1)
            bn(f"{p}.bn1", planes)
            shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
            bn(f"{p}.bn2", planes)
            shapes[f"{p}.conv3.weight"] = (planes * 4, planes, 1, 1)
            bn(f"{p}.bn3", planes * 4)
            if i == 0:
                shapes[f"{p}.downsample.0.weight"] = (planes * 4, inplanes, 1, 1)
                bn(f"{p}.downsample.1", planes * 4)
            inplanes = planes * 4
    shapes["fc.weight"] = (num_classes, inplanes)
    shapes["fc.bias"] = (num_classes,)
    return shapes


def synthetic_state_dict(stage_sizes, width, seed=0):
    """Random torchvision-layout state_dict; scales keep activations O(1) through the net."""
    rng = np.random.default_rng(seed)
    sd = {}
    for key, shape in torchvision_shapes(stage_sizes, width).items():
        leaf = key.rsplit(".", 1)[1]
        if leaf == "num_batches_tracked":
            sd[key] = np.array(7, np.int64)
        elif len(shape) == 4:
            fan_in = np.prod(shape[1:])
            sd[key] = (rng.standard_normal(shape) * np.sqrt(2.0 / fan_in)).astype(np.float32)
        elif leaf == "weight" and not key.startswith("fc"):
            sd[key] = rng.uniform(0.5, 1.5, shape).astype(np.float32)
        elif leaf == "running_var":
            sd[key] = rng.uniform(0.5, 2.0, shape).astype(np.float32)
        else:
            sd[key] = (0.2 * rng.standard_normal(shape)).astype(np.float32)
    return sd


# --------------------------------------------------------------------------- numpy reference


def np_conv(x, w, stride, pad):
    """x (B, H, W, C), torch weight w (O, C, kh, kw), symmetric zero padding."""
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    windows = sliding_window_view(xp, w.shape[2:], axis=(1, 2))[:, ::stride, ::stride]
    return np.einsum("bhwcij,ocij->bhwo", windows, w.astype(np.float64))


def np_max_pool(x):
    """torch MaxPool2d(3, 2, padding=1): pad with -inf."""
    xp = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-np.inf)
    windows = sliding_window_view(xp, (3, 3), axis=(1, 2))[:, ::2, ::2]
    return windows.max(axis=(-2, -1))


def np_forward(sd, x, stage_sizes, train=False):
    """Reference torchvision forward in float64. Returns (features, updated running stats).

    Train mode normalises with the biased batch variance (as torch does) and updates the
    running statistics with momentum 0.1; the running variance uses the biased batch
    variance, the documented flax convention (torch would use the unbiased one).
    """
    new_stats = {}

    def bn(name, y):
        w, b = sd[f"{name}.weight"], sd[f"{name}.bias"]
        if train:
            mean, var = y.mean(axis=(0, 1, 2)), y.var(axis=(0, 1, 2))
            for leaf, batch in (("running_mean", mean), ("running_var", var)):
                old = sd[f"{name}.{leaf}"]
                new_stats[f"{name}.{leaf}"] = (1 - TORCH_MOMENTUM) * old + TORCH_MOMENTUM * batch
        else:
            mean, var = sd[f"{name}.running_mean"], sd[f"{name}.running_var"]
        return (y - mean) / np.sqrt(var + EPS) * w + b

    relu = lambda y: np.maximum(y, 0.0)
    x = x.astype(np.float64)
    x = relu(bn("bn1", np_conv(x, sd["conv1.weight"], 2, 3)))
    x = np_max_pool(x)
    for s, n in enumerate(stage_sizes):
        for i in range(n):
            p = f"layer{s + 1}.{i}"
            stride = 2 if s > 0 and i == 0 else 1
            y = relu(bn(f"{p}.bn1", np_conv(x, sd[f"{p}.conv1.weight"], 1, 0)))
            y = relu(bn(f"{p}.bn2", np_conv(y, sd[f"{p}.conv2.weight"], stride, 1)))
            y = bn(f"{p}.bn3", np_conv(y, sd[f"{p}.conv3.weight"], 1, 0))
            if f"{p}.downsample.0.weight" in sd:
                x = bn(f"{p}.downsample.1", np_conv(x, sd[f"{p}.downsample.0.weight"], stride, 0))
            x = relu(y + x)
    return x.mean(axis=(1, 2)), new_stats


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def tiny():
    """Tiny state_dict, its conversion, and an input whose sizes are even at every strided
    layer in H (32 -> 16 -> 8 -> 4 -> 2 -> 1), where 'SAME' and torch padding differ, and odd
    in W (38 -> 19 -> 10 -> 5 -> 3 -> 2)."""
    sd = synthetic_state_dict(TINY_STAGES, TINY_WIDTH)
    variables = convert_torch.torch_state_dict_to_flax(
        sd, stage_sizes=TINY_STAGES, width=TINY_WIDTH
    )
    x = np.random.default_rng(1).standard_normal((2, 32, 38, 3)).astype(np.float32)
    model = resnet.ResNet(stage_sizes=TINY_STAGES, width=TINY_WIDTH)
    return sd, variables, x, model


@pytest.fixture(scope="module")
def tiny_eval(tiny):
    """The fp32 eval-mode features of the tiny model (one compilation, shared)."""
    _, variables, x, model = tiny
    return jax.jit(lambda v, x: model.apply(v, x, train=False))(variables, x)


@pytest.fixture(scope="module")
def resnet50_shapes():
    return resnet.variable_shapes(resnet.ResNet50())


# --------------------------------------------------------------------------- forward


def test_eval_forward_matches_numpy_reference(tiny, tiny_eval):
    sd, _, x, model = tiny
    out = tiny_eval
    ref, _ = np_forward(sd, x, TINY_STAGES)
    assert out.shape == (2, model.num_features) == (2, TINY_WIDTH * 8 * 4)
    assert out.dtype == jnp.float32
    assert np.abs(ref).max() > 0.1  # the comparison is not between near-zero features
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)


def test_train_forward_and_running_stats_match_numpy_reference(tiny):
    sd, variables, x, model = tiny
    out, updates = jax.jit(lambda v, x: model.apply(v, x, train=True, mutable=["batch_stats"]))(
        variables, x
    )
    ref, new_stats = np_forward(sd, x, TINY_STAGES, train=True)
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)
    expected = convert_torch.torch_state_dict_to_flax(
        {**sd, **new_stats}, stage_sizes=TINY_STAGES, width=TINY_WIDTH
    )["batch_stats"]
    got = traverse_util.flatten_dict(updates["batch_stats"])
    want = traverse_util.flatten_dict(expected)
    assert got.keys() == want.keys()
    for path in want:
        np.testing.assert_allclose(got[path], want[path], rtol=1e-4, atol=1e-5, err_msg=path)


def test_max_pool_pads_with_minus_inf():
    # All-negative input: zero padding would put 0 on the border outputs.
    x = -1.0 - np.random.default_rng(2).random((1, 6, 5, 2)).astype(np.float32)
    out = resnet.max_pool_3x3_s2(jnp.asarray(x))
    assert out.shape == (1, 3, 3, 2)
    np.testing.assert_array_equal(out, np_max_pool(x).astype(np.float32))


def test_bfloat16_compute_keeps_float32_params(tiny, tiny_eval):
    _, variables, x, _ = tiny
    model = resnet.ResNet(stage_sizes=TINY_STAGES, width=TINY_WIDTH, dtype=jnp.bfloat16)
    shapes = resnet.variable_shapes(model)
    assert {a.dtype for a in jax.tree.leaves(shapes)} == {jnp.dtype(jnp.float32)}
    out = jax.jit(lambda v, x: model.apply(v, x))(variables, x)
    ref = tiny_eval
    assert out.dtype == jnp.float32
    # bf16 keeps 8 mantissa bits: ~0.4% per op, a few % after 14 layers.
    np.testing.assert_allclose(out, ref, rtol=0.1, atol=0.05 * np.abs(ref).max())


def test_rejects_non_nhwc_input():
    model = resnet.ResNet(stage_sizes=TINY_STAGES, width=TINY_WIDTH)
    with pytest.raises(ValueError, match=r"images: expected shape \(B, H, W, 3\)"):
        jax.eval_shape(lambda x: model.init(jax.random.key(0), x), jnp.zeros((1, 3, 32, 32)))


# --------------------------------------------------------------------------- key coverage


def test_resnet50_torchvision_keys_convert_to_exact_flax_tree(resnet50_shapes):
    shapes = torchvision_shapes(resnet.RESNET50_STAGE_SIZES, 64)
    assert len(shapes) == RESNET50_STATE_DICT_LEN
    n_torch_params = sum(
        int(np.prod(s))
        for k, s in shapes.items()
        if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))
    )
    assert n_torch_params == RESNET50_PARAMS_WITH_FC

    # Every backbone key maps to a distinct Flax path whose shape is the transposed torch one.
    flat_want = traverse_util.flatten_dict(resnet50_shapes)
    mapped = {}
    for key, shape in shapes.items():
        if resnet_weights.is_ignored_key(key):
            assert key.startswith("fc.") or key.endswith("num_batches_tracked"), key
            continue
        path = resnet_weights.torch_key_to_flax_path(key)
        assert path is not None, key
        assert path not in mapped, (key, mapped.get(path))
        assert resnet_weights.flax_path_to_torch_key(path) == key
        want_shape = (shape[2], shape[3], shape[1], shape[0]) if len(shape) == 4 else shape
        assert tuple(flat_want[path].shape) == want_shape, key
        mapped[path] = key
    assert set(mapped) == set(flat_want)

    fc = shapes["fc.weight"][0] * shapes["fc.weight"][1] + shapes["fc.bias"][0]
    n_flax = sum(int(np.prod(a.shape)) for a in jax.tree.leaves(resnet50_shapes["params"]))
    assert n_flax == RESNET50_PARAMS_WITH_FC - fc


def test_swav_resnet50_state_dict_converts_end_to_end(resnet50_shapes):
    # The SwAV release's key list: `module.` + torchvision backbone (no fc) + its heads at
    # their real sizes (hidden_mlp 2048, feat_dim 128, nmb_prototypes 3000). Zero-copy
    # broadcast arrays keep this at no memory cost.
    shapes = {
        f"module.{k}": s
        for k, s in torchvision_shapes(resnet.RESNET50_STAGE_SIZES, 64).items()
        if not k.startswith("fc.")
    }
    shapes.update(
        {
            "module.projection_head.0.weight": (2048, 2048),
            "module.projection_head.0.bias": (2048,),
            "module.projection_head.1.weight": (2048,),
            "module.projection_head.1.bias": (2048,),
            "module.projection_head.1.running_mean": (2048,),
            "module.projection_head.1.running_var": (2048,),
            "module.projection_head.1.num_batches_tracked": (),
            "module.projection_head.3.weight": (128, 2048),
            "module.projection_head.3.bias": (128,),
            "module.prototypes.weight": (3000, 128),
        }
    )
    sd = {k: np.broadcast_to(np.float32(0.5), s) for k, s in shapes.items()}
    converted = convert_torch.torch_state_dict_to_flax(sd)
    got = jax.tree.map(lambda a: (a.shape, a.dtype), converted)
    want = jax.tree.map(lambda a: (a.shape, a.dtype), resnet50_shapes)
    assert got == want


def test_swav_prefix_and_heads_are_ignored(tiny):
    sd, plain, _, _ = tiny
    swav = {f"module.{k}": v for k, v in sd.items() if not k.startswith("fc.")}
    rng = np.random.default_rng(3)
    # SwAV heads (src/resnet50.py, main_swav.py defaults), scaled down to the tiny width.
    head = {
        "module.projection_head.0.weight": (16, 256),
        "module.projection_head.0.bias": (16,),
        "module.projection_head.1.weight": (16,),
        "module.projection_head.1.running_mean": (16,),
        "module.projection_head.1.num_batches_tracked": (),
        "module.projection_head.3.weight": (8, 16),
        "module.prototypes.weight": (30, 8),
    }
    swav.update({k: rng.standard_normal(s).astype(np.float32) for k, s in head.items()})
    converted = convert_torch.torch_state_dict_to_flax(
        swav, stage_sizes=TINY_STAGES, width=TINY_WIDTH
    )
    jax.tree.map(np.testing.assert_array_equal, converted, plain)


def test_nested_state_dict_is_unwrapped(tiny):
    sd = tiny[0]
    assert convert_torch.extract_state_dict({"epoch": 3, "state_dict": sd}) is sd
    assert convert_torch.extract_state_dict(sd) is sd
    with pytest.raises(ValueError, match="expected a state_dict"):
        convert_torch.extract_state_dict([1, 2])


# --------------------------------------------------------------------------- errors


def _convert_tiny(sd):
    return convert_torch.torch_state_dict_to_flax(sd, stage_sizes=TINY_STAGES, width=TINY_WIDTH)


def test_shape_mismatch_names_key_and_both_shapes(tiny):
    sd = dict(tiny[0])
    sd["layer2.0.conv2.weight"] = np.zeros((16, 8, 3, 3), np.float32)  # expects (16, 16, 3, 3)
    with pytest.raises(ValueError) as err:
        _convert_tiny(sd)
    msg = str(err.value)
    assert "layer2.0.conv2.weight" in msg
    assert "(16, 8, 3, 3)" in msg and "(16, 16, 3, 3)" in msg


def test_missing_key_is_named(tiny):
    sd = {k: v for k, v in tiny[0].items() if k != "layer3.0.downsample.1.running_var"}
    with pytest.raises(
        ValueError, match=r"1 missing key.*\n.*layer3\.0\.downsample\.1\.running_var"
    ):
        _convert_tiny(sd)


def test_unexpected_keys_are_named(tiny):
    with pytest.raises(ValueError, match=r"not ResNet backbone keys.*\n.*conv1\.bias"):
        _convert_tiny({**tiny[0], "conv1.bias": np.zeros(8, np.float32)})
    # A well-formed key of a block the architecture does not have (a ResNet-50 file loaded
    # into a (1, 1, 1, 1) model, say).
    extra = {
        k.replace("layer4.0", "layer4.1"): v
        for k, v in tiny[0].items()
        if k.startswith("layer4.0.") and "downsample" not in k
    }
    with pytest.raises(ValueError, match=r"does not have.*\n.*layer4\.1\.bn1\.bias"):
        _convert_tiny({**tiny[0], **extra})


def test_non_finite_weights_are_rejected(tiny):
    sd = dict(tiny[0])
    sd["bn1.weight"] = np.full(8, np.nan, np.float32)
    with pytest.raises(ValueError, match=r"non-finite.*\n.*bn1\.weight"):
        _convert_tiny(sd)


# --------------------------------------------------------------------------- files / init


def test_save_load_and_init_resnet(tiny, tmp_path):
    _, variables, _, model = tiny
    path = tmp_path / "tiny.msgpack"
    resnet_weights.save_flax_params(path, variables)
    loaded = resnet_weights.load_flax_params(path)
    jax.tree.map(np.testing.assert_array_equal, loaded, variables)

    config = {"stage_sizes": TINY_STAGES, "width": TINY_WIDTH, "dtype": "float32"}
    model2, variables2 = resnet.init_resnet(config, jax.random.key(0), weights_path=path)
    assert model2 == model
    jax.tree.map(np.testing.assert_array_equal, variables2, variables)

    # The same file for a ResNet-50 config: 12 blocks x (3 convs + 3 BNs x 4 leaves) missing.
    with pytest.raises(ValueError, match=r"180 missing key\(s\):\n  layer1\.1\.bn1\.bias"):
        resnet.init_resnet({"weights_path": str(path)}, jax.random.key(0))
    with pytest.raises(FileNotFoundError, match=r"nope\.msgpack"):
        resnet.init_resnet(config, jax.random.key(0), weights_path=tmp_path / "nope.msgpack")
    (tmp_path / "junk.msgpack").write_bytes(b"\x00not msgpack")
    with pytest.raises(ValueError, match=r"junk\.msgpack"):
        resnet_weights.load_flax_params(tmp_path / "junk.msgpack")


def test_random_init_warns_loudly():
    # One stage keeps the init's compilation short (its cost is the per-kernel RNG).
    config = {"stage_sizes": (1,), "width": 16, "weights_path": ""}
    with pytest.warns(resnet.RandomInitWarning, match="RANDOMLY INITIALISED"):
        model, variables = resnet.init_resnet(config, jax.random.key(0))
    jax.tree.map(
        lambda a, s: (a.shape, a.dtype) == (s.shape, s.dtype) or pytest.fail(str(s)),
        variables,
        resnet.variable_shapes(model),
    )
    # torchvision's BN init (weight 1, bias 0, mean 0, var 1) and kaiming fan-out convs.
    np.testing.assert_array_equal(variables["params"]["bn1"]["scale"], 1.0)
    np.testing.assert_array_equal(variables["batch_stats"]["bn1"]["var"], 1.0)
    kernel = variables["params"]["layer1_0"]["conv2"]["kernel"]  # (3, 3, 16, 16)
    assert abs(np.std(kernel) / np.sqrt(2.0 / (3 * 3 * 16)) - 1) < 0.05


def test_cli_converts_npz_state_dict(tiny, tmp_path):
    sd, variables, _, _ = tiny
    src, dst = tmp_path / "sd.npz", tmp_path / "out.msgpack"
    np.savez(src, **{f"module.{k}": v for k, v in sd.items()})
    assert convert_torch.main([str(src), str(dst), "--stage-sizes", "1,1,1,1", "--width", "8"]) == 0
    jax.tree.map(np.testing.assert_array_equal, resnet_weights.load_flax_params(dst), variables)


def test_load_torch_checkpoint_without_torch_says_how_to_install(tmp_path):
    try:
        import torch  # noqa: F401

        pytest.skip("torch is installed")
    except ImportError:
        pass
    path = tmp_path / "x.pth"
    path.write_bytes(b"")
    with pytest.raises(ImportError, match=r"epoch-jax\[convert\]"):
        convert_torch.load_torch_checkpoint(path)
