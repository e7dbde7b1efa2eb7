"""training.sharding on the 8 fake CPU devices of conftest.py: config.parallel, the data mesh,
the sharded LiftNet, RegNet and BatchNorm-MLP steps equal to the single-device step, and
checkpoints of a sharded run restoring on one device.

`BatchNormTask` (an MLP with BatchNorm, per-example noise from the run key) is the small task
for the tests that train through `loop.fit` (here and in test_multiprocess.py), where the real
models would cost a minute of compilation per run.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from epoch_jax.data.batching import EpochIterator
from epoch_jax.runtime import run_files
from epoch_jax.training import loop, metrics_log, registry, sharding
from epoch_jax.training.state import TrainState

REPO = Path(__file__).resolve().parents[1]
NUM_DEVICES = 8  # conftest.py's --xla_force_host_platform_device_count
# Gradients of the sharded step vs one device: the same sums in another order (per-device
# partial sums, then an all-reduce), so fp32 rounding, ~1e-7 relative.
GRAD_RTOL = 1e-6


class _MLP(nn.Module):
    @nn.compact
    def __call__(self, x, train: bool):
        x = nn.Dense(16)(x)
        x = nn.BatchNorm(use_running_average=not train, momentum=0.9)(x)
        x = nn.tanh(x)
        return nn.Dense(2)(x)


class BatchNormTask:
    """Regress y = (sin x0 + x1 x2, x3 - x4^2) from 5 inputs; BatchNorm over the batch; the
    target gets noise drawn per example from fold_in(key, step), so a step only matches
    another if it sees the same examples in the same batch positions."""

    name = "mlp_bn"

    def __init__(self, tx: optax.GradientTransformation | None = None):
        self.tx = tx
        self.finalized: list[int] = []

    def load_data(self, config):
        rng = np.random.default_rng(config.seed)
        x = rng.normal(size=(96, 5)).astype(np.float32)
        y = np.stack([np.sin(x[:, 0]) + x[:, 1] * x[:, 2], x[:, 3] - x[:, 4] ** 2], axis=1)
        return {"x": x, "y": y.astype(np.float32)}, {"x": x[:32], "y": y[:32].astype(np.float32)}

    def init_state(self, config, key, train, *, resuming=False):
        model = _MLP()
        variables = model.init(key, train["x"][:2], train=False)
        tx = self.tx or optax.sgd(config.lr, momentum=0.9)
        state = TrainState.create(
            apply_fn=model.apply,
            params=variables["params"],
            tx=tx,
            batch_stats=variables["batch_stats"],
        )
        return state, self.train_step

    def train_step(self, state, batch, key):
        noise = 0.05 * jax.random.normal(jax.random.fold_in(key, state.step), batch["y"].shape)

        def loss_fn(params):
            pred, updates = state.apply_fn(
                state.variables(params), batch["x"], train=True, mutable=["batch_stats"]
            )
            return jnp.mean((pred - batch["y"] - noise) ** 2), updates["batch_stats"]

        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        state = state.apply_gradients(grads=grads).replace(batch_stats=stats)
        return state, {"loss": loss, "grad_norm": optax.tree.norm(grads)}

    def evaluate(self, state, data, config):
        pred = state.apply_fn(state.variables(), data["x"], train=False)
        return {"mse": float(jnp.mean((pred - data["y"]) ** 2))}

    def finalize(self, state, workdir, config, train, val):
        self.finalized.append(int(state.step))


def task_config(**train) -> ml_collections.ConfigDict:
    cfg = ml_collections.ConfigDict()
    cfg.seed = 1
    cfg.dtype = "float32"
    cfg.lr = 0.05
    cadence = dict(
        steps=4, batch_size=32, log_every=1, eval_every=0, ckpt_every=2, keep_checkpoints=3
    )
    cfg.train = ml_collections.ConfigDict(cadence | train)
    cfg.parallel = sharding.default_parallel_config()
    return cfg


def grad_capture() -> optax.GradientTransformation:
    """An 'optimizer' that leaves the params alone and stores the raw gradients as its state
    (so a task's own step reveals its gradients, bit for bit)."""

    def init(params):
        return jax.tree.map(jnp.zeros_like, params)

    def update(grads, state, params=None):
        del state, params
        return jax.tree.map(jnp.zeros_like, grads), grads

    return optax.GradientTransformation(init, update)


def assert_tree_rel_close(sharded, single, rtol=GRAD_RTOL) -> None:
    """||a - b|| <= rtol ||b|| over the whole pytree (the relative error of the gradient as
    one vector). Not leaf by leaf: a leaf whose gradient is tiny next to the rest (the bias of
    a layer feeding BatchNorm, exactly 0 in exact arithmetic; a BatchNorm scale computed by
    cancellation) carries the rounding noise of the large terms it came from, which is far
    more than 1e-6 of itself on one device already."""
    a = [np.asarray(x, np.float64) for x in jax.tree.leaves(sharded)]
    b = [np.asarray(x, np.float64) for x in jax.tree.leaves(single)]
    assert len(a) == len(b) and jax.tree.structure(sharded) == jax.tree.structure(single)
    err = np.sqrt(sum(np.sum((x - y) ** 2) for x, y in zip(a, b)))
    ref = np.sqrt(sum(np.sum(y**2) for y in b))
    assert ref > 0
    worst = max(
        zip(
            (np.linalg.norm(x - y) for x, y in zip(a, b)),
            jax.tree_util.tree_leaves_with_path(single),
        ),
        key=lambda t: t[0],
    )
    assert err <= rtol * ref, (
        f"relative error {err / ref:.3g} > {rtol}; largest in {jax.tree_util.keystr(worst[1][0])} "
        f"({worst[0]:.3g})"
    )


def assert_metrics_close(sharded: dict, single: dict) -> None:
    assert set(sharded) == set(single)
    for k in single:
        np.testing.assert_allclose(float(sharded[k]), float(single[k]), rtol=GRAD_RTOL, err_msg=k)


def compare_steps(task, config, num_devices=NUM_DEVICES):
    """One train step of `task` (its gradients captured) jitted on one device and sharded
    over `num_devices`: returns ((state, metrics) single, (state, metrics) sharded, batch)."""
    train, _ = task.load_data(config)
    state, train_step = task.init_state(config, jax.random.key(config.seed), train)
    tx = grad_capture()
    state = state.replace(tx=tx, opt_state=tx.init(state.params))
    batch = EpochIterator(train, config.train.batch_size, seed=config.seed).batch(0)
    key = jax.random.key(7)

    single = jax.jit(train_step)(state, batch, key)

    parallel = sharding.default_parallel_config()
    parallel.num_devices = num_devices
    dp = sharding.DataParallel(sharding.make_mesh(parallel))
    sharded_batch = dp.shard_batch(batch)
    for leaf in jax.tree.leaves(sharded_batch):
        shards = leaf.addressable_shards
        assert len(shards) == num_devices
        assert {s.data.shape[0] for s in shards} == {leaf.shape[0] // num_devices}
    step = dp.jit_train_step(train_step, dp.put_state(state), donate=False)
    sharded = step(dp.put_state(state), sharded_batch, dp.replicate(key))
    return single, sharded, batch


# --------------------------------------------------------------------------- config, mesh


def test_parallel_settings_defaults_partial_and_errors():
    defaults = sharding.default_parallel_config()
    assert sharding.parallel_settings(ml_collections.ConfigDict()) == defaults
    assert sharding.parallel_settings(None).to_dict() == {
        "num_devices": 0,
        "mesh_axes": ("data",),
        "mesh_shape": (-1,),
        "initialize": "auto",
        "coordinator_address": "",
        "num_processes": 0,
        "process_id": -1,
    }
    partial = ml_collections.ConfigDict({"parallel": {"num_devices": 2}})
    got = sharding.parallel_settings(partial)
    assert got.num_devices == 2 and got.initialize == "auto"
    with pytest.raises(ValueError, match=r"unknown fields \['num_gpus'\]"):
        sharding.parallel_settings(ml_collections.ConfigDict({"parallel": {"num_gpus": 2}}))
    bad = [
        ({"num_devices": -1}, r"num_devices: expected an int >= 0"),
        ({"mesh_axes": ("data", "data"), "mesh_shape": (4, 2)}, r"mesh_axes: expected"),
        ({"mesh_shape": (4, 2)}, r"mesh_shape: expected 1 ints"),
        ({"mesh_axes": ("a", "b"), "mesh_shape": (-1, -1)}, r"at most one -1"),
        ({"initialize": "yes"}, r"initialize: expected one of \('auto', 'never', 'always'\)"),
    ]
    for fields, message in bad:
        with pytest.raises(ValueError, match=message):
            sharding.parallel_settings(ml_collections.ConfigDict({"parallel": fields}))


def test_mesh_defaults_to_all_local_devices_and_obeys_the_config():
    mesh = sharding.make_mesh()
    assert mesh.axis_names == ("data",) and mesh.size == NUM_DEVICES == jax.local_device_count()
    assert all(t == jax.sharding.AxisType.Auto for t in mesh.axis_types)
    assert [d.id for d in mesh.devices.flat] == sorted(d.id for d in jax.local_devices())

    two = sharding.make_mesh(ml_collections.ConfigDict({"num_devices": 2}))
    assert two.size == 2
    grid = sharding.make_mesh(
        ml_collections.ConfigDict({"mesh_axes": ("data", "fsdp"), "mesh_shape": (-1, 2)})
    )
    assert dict(grid.shape) == {"data": 4, "fsdp": 2}
    dp = sharding.DataParallel(grid)  # the batch is split over both axes
    assert dp.num_shards == 8 and dp.batch_sharding.spec == jax.sharding.PartitionSpec(
        ("data", "fsdp")
    )
    with pytest.raises(ValueError, match=r"num_devices=9: process 0 has only 8 local devices"):
        sharding.make_mesh(ml_collections.ConfigDict({"num_devices": 9}))
    with pytest.raises(ValueError, match=r"mesh_shape=\(3,\) holds 3 devices, but 8 are in use"):
        sharding.make_mesh(ml_collections.ConfigDict({"mesh_shape": (3,)}))


def test_batch_must_split_over_the_devices(tmp_path):
    dp = sharding.DataParallel(sharding.make_mesh())
    assert dp.process_slice(32) == (0, 1)
    with pytest.raises(ValueError, match=r"batch_size=12 is not divisible by the 8 devices"):
        dp.check_batch_size(12)
    with pytest.raises(ValueError, match=r"config.train.batch_size=12 .*num_devices"):
        loop.fit(BatchNormTask(), task_config(batch_size=12), tmp_path)
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_local_view_gathers_sharded_and_keeps_replicated_leaves():
    dp = sharding.DataParallel(sharding.make_mesh())
    x = np.arange(32.0, dtype=np.float32).reshape(16, 2)
    tree = {
        "sharded": dp.shard_batch({"x": x})["x"],
        "replicated": dp.replicate(jnp.float32(3.0)),
        "key": dp.replicate(jax.random.key(5)),
    }
    assert tree["key"].sharding == dp.replicated
    view = dp.local_view(tree)
    first = jax.local_devices()[0]
    for leaf in jax.tree.leaves(view):
        assert leaf.devices() == {first}
    np.testing.assert_array_equal(np.asarray(view["sharded"]), x)
    assert float(view["replicated"]) == 3.0
    np.testing.assert_array_equal(
        jax.random.key_data(view["key"]), jax.random.key_data(jax.random.key(5))
    )


# --------------------------------------------------------------------------- equivalence


def test_sharded_batchnorm_step_equals_the_single_device_step():
    task = BatchNormTask()
    (s1, m1), (s8, m8), batch = compare_steps(task, task_config(batch_size=64))
    assert s8.params["Dense_0"]["kernel"].sharding.is_fully_replicated
    assert_tree_rel_close(s8.opt_state, s1.opt_state)
    # BatchNorm statistics are the global batch's, not one device's 8 examples.
    assert_tree_rel_close(s8.batch_stats, s1.batch_stats)
    assert_metrics_close(m8, m1)
    # The control: one device's share of the batch has other BatchNorm statistics (a
    # per-device BatchNorm would fail the comparison above).
    h = np.asarray(batch["x"][:8]) @ np.asarray(s1.params["Dense_0"]["kernel"])
    shard_mean = 0.1 * (h.mean(0) + np.asarray(s1.params["Dense_0"]["bias"]))
    assert np.abs(shard_mean - np.asarray(s1.batch_stats["BatchNorm_0"]["mean"])).max() > 1e-3


def _tiny_config(model: str) -> ml_collections.ConfigDict:
    """`configs/<model>.py:tiny` (configs/ is a folder of files, not a package)."""
    spec = importlib.util.spec_from_file_location(
        f"{model}_config", REPO / "configs" / f"{model}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config = module.get_config("tiny")
    # L_NF is a per-example term averaged over the batch like the others, with nothing
    # sharding-specific; its stand-in prior (a flow fitted first) would double the test's time.
    config.loss.w_nf = 0.0
    return config


# The tiny RegNet has no encoder weights (its loud random-init warning is tested elsewhere).
@pytest.mark.filterwarnings("ignore::epoch_jax.models.resnet.RandomInitWarning")
@pytest.mark.parametrize("model", ["liftnet", "regnet"])
def test_sharded_model_step_equals_the_single_device_step(model):
    """LiftNet (the cycle, one random rotation per pose) and RegNet (ResNet BatchNorm, RLE):
    gradients, BatchNorm statistics and every metric of one step on 8 devices vs one."""
    task = registry.get_task(model)
    (s1, m1), (s8, m8), _ = compare_steps(task, _tiny_config(model))
    assert_tree_rel_close(s8.opt_state, s1.opt_state)
    assert (s1.batch_stats is None) == (model == "liftnet")
    if s1.batch_stats is not None:
        assert_tree_rel_close(s8.batch_stats, s1.batch_stats)
    assert_metrics_close(m8, m1)


# --------------------------------------------------------------------------- checkpoints


def test_sharded_run_checkpoints_restore_on_one_device(tmp_path):
    task = BatchNormTask()
    config = task_config()
    state = loop.fit(task, config, tmp_path)
    assert task.finalized == [4]
    assert state.params["Dense_0"]["kernel"].sharding.mesh.size == NUM_DEVICES
    records = metrics_log.read_metrics(tmp_path / "metrics.jsonl")
    assert [(r["step"], r["split"]) for r in records][-2:] == [(4, "train"), (4, "val")]

    # Restore onto a state on one device (what `load_liftnet`-style inference does).
    train, _ = task.load_data(config)
    fresh, _ = task.init_state(config, jax.random.key(0), train)
    device = jax.local_devices()[0]
    fresh = jax.device_put(fresh, device)
    with run_files.Checkpointer(tmp_path / "checkpoints") as ckpt:
        restored = ckpt.restore(fresh)
    assert restored.step == 4
    for a, b in zip(jax.tree.leaves(restored.state), jax.tree.leaves(state), strict=True):
        assert a.devices() == {device}
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    # And the loop resumes it on a one-device mesh.
    config.parallel.num_devices = 1
    config.train.steps = 6
    resumed = loop.fit(BatchNormTask(), config, tmp_path)
    assert int(resumed.step) == 6
    assert resumed.params["Dense_0"]["kernel"].sharding.mesh.size == 1
    records = metrics_log.read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in records if r["split"] == "train"] == [1, 2, 3, 4, 5, 6]
