"""Deterministic epoch batching of host datasets, with per-process slices of a global batch.

A dataset is a pytree of numpy arrays (and `Camera`s of numpy arrays) with a common leading
dimension N. Global step `s` belongs to epoch `s // steps_per_epoch`; the epoch's order is a
permutation drawn from `np.random.default_rng([seed, epoch])`, so any step's batch is a pure
function of (seed, step): training resumed at step `s` (`iterate_from(s)`) sees exactly the
batches an uninterrupted run would have seen. For multi-host training each of the
`process_count` processes takes its own contiguous slice of every global batch, so together
they cover the global batch once.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import jax
import numpy as np


def leading_dim(data: Any) -> int:
    """The common leading dimension of every leaf; ValueError naming the leaves otherwise."""
    leaves = jax.tree_util.tree_leaves_with_path(data)
    if not leaves:
        raise ValueError("data: expected a pytree with at least one array leaf")
    sizes = {}
    for path, leaf in leaves:
        shape = np.shape(leaf)
        if not shape:
            raise ValueError(
                f"data{jax.tree_util.keystr(path)}: expected an array with a leading "
                f"dimension, got a scalar"
            )
        sizes[jax.tree_util.keystr(path)] = shape[0]
    if len(set(sizes.values())) != 1:
        raise ValueError(f"data: leaves have different leading dimensions {sizes}")
    return next(iter(sizes.values()))


class EpochIterator:
    """Batches of `data` epoch after epoch.

    Args:
      data: pytree of host arrays with a common leading dimension N.
      batch_size: the *global* batch size (all processes together); divisible by
        `process_count`.
      seed: shuffling seed.
      shuffle: draw a new permutation each epoch (else the natural order).
      drop_last: drop the incomplete last batch of each epoch (required with several
        processes, so that every process gets the same batch shape).
      process_index, process_count: this process's slice of each global batch.

    Iterating (`for batch in it`) runs forever from step 0, epoch after epoch (stop it with
    `itertools.islice` or a step count); `iterate_from(step)` starts anywhere; `epoch(e)`
    gives the `steps_per_epoch` batches of one epoch.
    """

    def __init__(
        self,
        data: Any,
        batch_size: int,
        *,
        seed: int,
        shuffle: bool = True,
        drop_last: bool = True,
        process_index: int = 0,
        process_count: int = 1,
    ):
        self.num_examples = leading_dim(data)
        if batch_size <= 0:
            raise ValueError(f"batch_size: expected a positive int, got {batch_size}")
        if process_count <= 0 or not 0 <= process_index < process_count:
            raise ValueError(
                f"process_index, process_count: expected 0 <= index < count, got "
                f"{process_index}, {process_count}"
            )
        if batch_size % process_count:
            raise ValueError(
                f"batch_size: expected a multiple of process_count={process_count}, got "
                f"{batch_size}"
            )
        if process_count > 1 and not drop_last:
            raise ValueError("drop_last: must be True with several processes (equal batches)")
        if self.num_examples == 0:
            raise ValueError("data: the dataset is empty (0 examples)")
        if drop_last and self.num_examples < batch_size:
            raise ValueError(
                f"batch_size: {batch_size} exceeds the dataset's {self.num_examples} examples "
                "with drop_last=True (no complete batch)"
            )
        self.data = data
        self.batch_size = int(batch_size)
        self.local_batch_size = self.batch_size // process_count
        self.seed = int(seed)
        self.shuffle = shuffle
        self.drop_last = drop_last
        self.process_index = int(process_index)
        self.process_count = int(process_count)
        self._cache: tuple[int, np.ndarray] | None = None

    @property
    def steps_per_epoch(self) -> int:
        if self.drop_last:
            return self.num_examples // self.batch_size
        return -(-self.num_examples // self.batch_size)

    def __len__(self) -> int:
        return self.steps_per_epoch

    def permutation(self, epoch: int) -> np.ndarray:
        """(N,) example order of an epoch."""
        epoch = int(epoch)
        # The last epoch's permutation is kept: consecutive steps share it, and drawing a
        # permutation of a large dataset per step would cost milliseconds.
        if self._cache is not None and self._cache[0] == epoch:
            return self._cache[1]
        if self.shuffle:
            perm = np.random.default_rng([self.seed, epoch]).permutation(self.num_examples)
        else:
            perm = np.arange(self.num_examples)
        self._cache = (epoch, perm)
        return perm

    def global_indices(self, step: int) -> np.ndarray:
        """Example indices of the global batch of `step` (all processes)."""
        if step < 0:
            raise ValueError(f"step: expected >= 0, got {step}")
        epoch, i = divmod(int(step), self.steps_per_epoch)
        return self.permutation(epoch)[i * self.batch_size : (i + 1) * self.batch_size]

    def indices(self, step: int) -> np.ndarray:
        """This process's contiguous slice of the global batch of `step`."""
        idx = self.global_indices(step)
        if self.process_count == 1:
            return idx
        start = self.process_index * self.local_batch_size
        return idx[start : start + self.local_batch_size]

    def batch(self, step: int) -> Any:
        """The host pytree of this process's examples at `step`."""
        idx = self.indices(step)
        return jax.tree.map(lambda a: a[idx], self.data)

    def iterate_from(self, step: int = 0, num_steps: int | None = None) -> Iterator[Any]:
        """Batches of steps `step`, `step + 1`, ... (forever, or `num_steps` of them)."""
        s = int(step)
        stop = None if num_steps is None else s + int(num_steps)
        while stop is None or s < stop:
            yield self.batch(s)
            s += 1

    def epoch(self, epoch: int) -> Iterator[Any]:
        """The `steps_per_epoch` batches of epoch `epoch`."""
        return self.iterate_from(int(epoch) * self.steps_per_epoch, self.steps_per_epoch)

    def __iter__(self) -> Iterator[Any]:
        return self.iterate_from(0)
