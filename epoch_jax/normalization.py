"""2D pose normalisation, one definition used by the flow, the losses and the data pipeline.

ElePose (`utils/helpers.py::normalize_head`, see ../shared/reference/prior-work-elepose.md §1.2)
root-centres the 2D pose and divides by the mean root-head distance of the training set. With
cameras that vary in focal length and distance, a dataset constant in pixels no longer fixes
the scale, so the default divides each pose by *its own* mean root-to-joint distance (scale
and translation invariant, robust to bending where the root-head distance alone shrinks).
Pass `scale=` to use a dataset constant as ElePose does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from epoch_jax import skeleton

_EPS = 1e-6


def root_head_distance(x2d: jax.Array) -> jax.Array:
    """(..., J, 2) -> (...) distance between the root (pelvis) and the head top."""
    return jnp.linalg.norm(x2d[..., skeleton.HEAD, :] - x2d[..., skeleton.ROOT, :], axis=-1)


def pose_scale(x2d: jax.Array) -> jax.Array:
    """(..., J, 2) -> (...) mean distance of the joints to the root joint."""
    centred = x2d - x2d[..., skeleton.ROOT : skeleton.ROOT + 1, :]
    # The root's own offset is exactly 0, where the gradient of a plain norm is NaN.
    sq = jnp.sum(centred * centred, axis=-1)
    nonzero = sq > 0
    norms = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)
    return jnp.mean(norms, axis=-1)


def normalize_2d(x2d: jax.Array, scale: jax.Array | float | None = None) -> jax.Array:
    """Root-centre and rescale a 2D pose.

    Args:
      x2d: (..., J, 2) in any consistent unit (pixels, normalised image coordinates).
      scale: None (default): divide by each pose's `pose_scale`, so the mean root-to-joint
        distance becomes 1. A scalar or (...) array: divide by it (e.g. a dataset's mean
        `root_head_distance`, ElePose's normalisation).
    Returns:
      (..., J, 2) with the root at the origin.
    """
    x2d = jnp.asarray(x2d)
    if x2d.ndim < 2 or x2d.shape[-1] != 2:
        raise ValueError(f"x2d: expected shape (..., J, 2), got {tuple(x2d.shape)}")
    centred = x2d - x2d[..., skeleton.ROOT : skeleton.ROOT + 1, :]
    if scale is None:
        scale = pose_scale(x2d)
    scale = jnp.asarray(scale)
    try:
        jnp.broadcast_shapes(scale.shape, x2d.shape[:-2])
    except ValueError:
        raise ValueError(
            f"scale: expected a scalar or shape broadcastable to {tuple(x2d.shape[:-2])}, "
            f"got {tuple(scale.shape)}"
        ) from None
    return centred / (scale[..., None, None] + _EPS)


def flatten_2d(x2d: jax.Array) -> jax.Array:
    """(..., J, 2) -> (..., 2J) with (u, v) interleaved per joint (the flow's layout)."""
    return x2d.reshape(*x2d.shape[:-2], x2d.shape[-2] * 2)
