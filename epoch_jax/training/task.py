"""The interface between the generic training loop and one model (flow, LiftNet, RegNet).

`training.loop.fit(task, config, workdir)` owns batching, jit, logging, checkpoints, resume,
the NaN guard and progress; a `Task` owns what is specific to a model. Datasets are pytrees
of host (numpy) arrays with a common leading dimension N (e.g. `{"x2d": (N, J, 2),
"y3d": (N, J, 3), "cam": Camera}`); the loop slices batches from them with
`jax.tree.map(lambda a: a[idx], data)`.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import ml_collections

Data = Any  # a pytree of numpy arrays with a shared leading dimension
Metrics = dict[str, jax.Array]


class Task(Protocol):
    """What the training loop needs from a model."""

    name: str  # "flow", "liftnet", "regnet"

    def load_data(self, config: ml_collections.ConfigDict) -> tuple[Data, Data | None]:
        """(train, val) datasets; val may be None."""

    def init_state(self, config: ml_collections.ConfigDict, key: jax.Array, train: Data) -> Any:
        """A fresh train state (a flax `TrainState` or subclass; any pytree with `.step`).

        May run data-dependent initialisation (ActNorm) on a slice of `train`.
        """

    def train_step(self, state: Any, batch: Data, key: jax.Array) -> tuple[Any, Metrics]:
        """Pure step: (state, batch, key) -> (state, metrics). `metrics` holds `loss` and every
        loss term as scalars. The loop jits it once and passes the run key; the step derives
        its randomness with `jax.random.fold_in(key, state.step)`."""

    def evaluate(self, state: Any, data: Data, config: ml_collections.ConfigDict) -> dict:
        """Validation metrics as Python floats (mm for pose errors)."""

    def finalize(
        self,
        state: Any,
        workdir: str,
        config: ml_collections.ConfigDict,
        train: Data,
        val: Data | None,
    ) -> None:
        """Write the model's artefacts after training (PNGs, extra files)."""
