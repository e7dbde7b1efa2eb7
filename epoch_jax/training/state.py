"""The train state shared by the models: a flax `TrainState` with BatchNorm stats and extras."""

from __future__ import annotations

from typing import Any

from flax.training import train_state


class TrainState(train_state.TrainState):
    """`step`, `params`, `opt_state` (+ static `apply_fn`, `tx`) and two optional pytrees.

    Everything that is a leaf here is checkpointed and restored bit for bit, so a resumed run
    continues exactly where it stopped.

    Attributes:
      batch_stats: the Linen `batch_stats` collection, or None for models without BatchNorm.
      extra: any other array state the step updates or reads and that is not trained by the
        optimizer (e.g. a frozen flow prior's variables, ActNorm-initialised flags, EMA
        params). Keep its structure, shapes and dtypes fixed across steps (the loop compiles
        the step once) and do not alias arrays of `params` in it (the state is donated).
    """

    batch_stats: Any = None
    extra: Any = None

    def variables(self, params: Any = None) -> dict[str, Any]:
        """The Linen variables dict for `apply_fn`: params (default `self.params`) and
        `batch_stats` when the model has them."""
        out = {"params": self.params if params is None else params}
        if self.batch_stats is not None:
            out["batch_stats"] = self.batch_stats
        return out
