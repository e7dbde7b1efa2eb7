"""Same seed, same config -> the same bits, run to run, on CPU.

In this process: the data pipeline, the epoch batching and a whole `loop.fit` of the flow
(state, metrics.jsonl, the frozen prior) twice. Across processes (and Python hash seeds) the
kill/resume tests in tests/test_fault_injection.py compare runs of separate `train.py`
processes bit for bit, and benchmarks/kill_resume.py does so for every trial.
"""

import importlib.util
import json
from pathlib import Path

import jax
import ml_collections
import numpy as np
import pytest

from epoch_jax.data import batching, pipeline
from epoch_jax.training import flow_task, loop

REPO = Path(__file__).resolve().parents[1]
TIMING_KEYS = ("wall_time", "steps_per_s", "samples_per_s")
pytestmark = pytest.mark.filterwarnings("ignore:the load_module:DeprecationWarning")


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _same_bits(a, b) -> bool:
    la, lb = _leaves(a), _leaves(b)
    return len(la) == len(lb) and all(
        x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        for x, y in zip(la, lb)
    )


@pytest.mark.parametrize(
    "data",
    [
        {"name": "synthetic", "num_train": 300, "rig": "random", "cameras_per_pose": 2},
        {"name": "synthetic", "num_train": 300, "rig": "h36m"},
        {"name": "synthetic", "num_train": 300, "camera_noise": {"focal_rel_std": 0.05}},
    ],
    ids=["random rig", "h36m rig", "noisy cameras"],
)
def test_lifting_data_is_a_pure_function_of_the_config(data):
    first = pipeline.make_lifting_data(data, "train")
    second = pipeline.make_lifting_data(dict(data), "train")
    assert _same_bits(first, second)
    other = pipeline.make_lifting_data({**data, "seed": 1}, "train")
    assert not _same_bits(first["x2d"], other["x2d"])  # the seed does reach the data


def test_epoch_batches_depend_only_on_seed_and_step():
    data = {"x": np.arange(50, dtype=np.float32)[:, None], "i": np.arange(50)}
    a = batching.EpochIterator(data, 8, seed=5)
    b = batching.EpochIterator(data, 8, seed=5)
    run = [a.batch(s) for s in range(20)]  # crosses three epochs (6 steps each)
    resumed = list(b.iterate_from(13, 7))
    assert all(_same_bits(x, y) for x, y in zip(run[13:], resumed, strict=True))
    assert not _same_bits(
        run[:6], [batching.EpochIterator(data, 8, seed=6).batch(s) for s in range(6)]
    )


def _flow_config(seed: int = 0) -> ml_collections.ConfigDict:
    spec = importlib.util.spec_from_file_location("flow_config_det", REPO / "configs" / "flow.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config = module.get_config("tiny")
    config.seed = seed
    config.data.num_train, config.data.num_val = 96, 32
    config.train.update(steps=8, log_every=2, eval_every=4, ckpt_every=4)
    return config


def _records(workdir: Path) -> list[dict]:
    lines = (workdir / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(x).items() if k not in TIMING_KEYS} for x in lines]


def _prior(workdir: Path) -> dict:
    with np.load(workdir / "flow_prior.npz") as npz:
        return {k: npz[k] for k in npz.files}


def test_training_twice_gives_the_same_bits(tmp_path):
    runs = []
    task = flow_task.FlowTask()
    for name in ("a", "b"):
        state = loop.fit(task, _flow_config(), tmp_path / name)
        runs.append((state, _records(tmp_path / name), _prior(tmp_path / name)))
    (state_a, records_a, prior_a), (state_b, records_b, prior_b) = runs
    assert int(state_a.step) == 8
    assert _same_bits(state_a, state_b)
    assert records_a == records_b and len(records_a) == 6  # 4 train + 2 val, exact floats
    assert prior_a.keys() == prior_b.keys() and _same_bits(prior_a, prior_b)
    summary = [json.loads((tmp_path / n / "flow_prior.json").read_text()) for n in "ab"]
    assert summary[0] == summary[1]
    # The comparison can fail: another seed gives another initial flow.
    config = _flow_config(seed=1)
    train, _ = task.load_data(config)
    init_key, _ = jax.random.split(jax.random.key(config.seed))
    other, _ = task.init_state(config, init_key, train)
    assert not _same_bits(other.params, state_a.params)
