"""LiftNet learns: from a fixed seed on a small fixed dataset (synthetic poses, random
cameras), a short in-memory run brings the validation PA-MPJPE well under its value at
initialisation.

Measured (seed 0, CPU, fp32): 125.1 mm at initialisation, 64.7 mm after 200 steps of the
supervised objective (the cycle plus L3D); the threshold leaves room for other BLAS builds,
not for a network that does not learn.
"""

import jax
import pytest

from epoch_jax.training import liftnet_task, loop
from tests import script_modules


def _config(supervision: str):
    config = script_modules.config("liftnet", "tiny")
    config.supervision = supervision
    config.data.num_train, config.data.num_val = 1024, 128
    config.model.dim_l = 64
    config.optim.lr, config.optim.warmup_steps = 3e-3, 10
    config.train.steps, config.train.batch_size = 200, 64
    return config


@pytest.mark.parametrize("supervision", ["full"])
def test_liftnet_learns(supervision):
    config = _config(supervision)
    task = liftnet_task.LiftNetTask()
    train, val = task.load_data(config)
    init_key = jax.random.split(jax.random.key(config.seed))[0]  # as loop.fit_in_memory's
    start, _ = task.init_state(config, init_key, train)
    before = task.evaluate(start, val, config)["pa_mpjpe_mm"]
    state, _ = loop.fit_in_memory(task, config, train, progress=False)
    after = task.evaluate(state, val, config)["pa_mpjpe_mm"]
    assert before > 110.0, before  # an untrained lift: no better than a mean pose
    assert after < 80.0 and after < 0.65 * before, (before, after)
