"""Glow normalizing flow over whole normalised 2D poses, and the NF loss built on it.

EPOCH judges the plausibility of a 2D pose with a normalizing flow over all 2J = 34 values of
the normalised pose, built on Glow's invertible 1x1 convolutions (Kingma & Dhariwal, 2018) so
that no PCA is needed (paper, "Normalizing flows loss"; supplementary, "Details about the
Normalizing Flows' invertible function"). On a 1x1 "image" with 34 channels every Glow layer
becomes a map of a (..., D) vector and every spatial log-det factor H*W is 1.

One step of the flow, data x -> latent z (`forward`), applies
  1. ActNorm: ``z = (x + bias) * exp(logs)``, log-det ``sum(logs)``; data-dependent init
     (`data_init`) gives zero mean and unit variance per channel on an init batch (Glow
     ``actnorm``; we store ``logs`` directly, without Glow's logscale factor of 3).
  2. The invertible linear map (the 1x1 convolution), LU-parametrised with a fixed permutation:
     ``z = W x``, ``W = P L U``, L unit lower triangular, U upper triangular with diagonal
     ``exp(log_diag)``, log-det ``sum(log_diag)`` (= sum log|diag U|, det P = +-1). The init is
     a random orthogonal matrix (log-det 0). Glow keeps ``sign(diag U)`` as a second constant;
     we flip the signs of the orthogonal init's columns instead (Q D is still orthogonal), so
     diag U > 0 and only P is fixed.
  3. Affine coupling: ``xa, xb = x[:D//2], x[D//2:]``; ``h = MLP(xa)`` (Dense-ReLU-Dense-ReLU-
     Dense, the last layer zero-initialised so the coupling starts as a constant scale, as in
     Glow); ``shift, raw = h[:db], h[db:]``; ``scale = sigmoid(raw + 2)`` (Glow's bounded scale
     in (0, 1): a coupling can only contract, which keeps training stable; ActNorm supplies the
     expansion); ``zb = (xb + shift) * scale``, log-det ``sum(log scale)``. The coupling always
     conditions on the first half: the LU map in front of it mixes all channels, so the halves
     need not alternate (Glow's choice; the PyTorch reference ../shared/benchmarks/
     torch_liftnet_step.py does the same).
The base distribution is a standard normal, ``log p(x) = log N(z; 0, I) + logdet``.

Parameters are an explicit pytree (nested dicts and a list of steps, no Flax):
``{"steps": [{"actnorm": {"bias", "logs"}, "linear": {"perm", "lower", "upper", "log_diag"},
"coupling": {"w1", "b1", "w2", "b2", "w3", "b3"}}, ...]}``. ``linear/perm`` is an int32 index
array and is not trainable: `split_trainable` / `merge_trainable` separate it for optimisers.

Precision: the flow always computes in (at least) float32, whatever the caller's dtype: inputs
and parameters in bf16/f16 are promoted, float64 is kept (the gradient checks run in f64), and
the matmuls use ``Precision.HIGHEST`` so that GPUs do not silently run them in TF32. A bf16
log-likelihood cannot resolve differences below ~0.5 nat at |log p| ~ 100
(../shared/reference/jax-ecosystem.md §5).

Inputs must be non-degenerate for maximum-likelihood training: a normalised pose has its root
at exactly (0, 0) and a fixed mean root-to-joint distance, so the 34 values lie on a
31-dimensional set on which a density is unbounded. The training task therefore adds a small
Gaussian noise to the flow inputs (`training/flow_task.py`); evaluating the trained density on
clean poses is fine.

The NF loss (supplementary, "Optimization of Loss Function Weights") is ``-log p(x)`` shifted
by its expected lowest value and divided by its expected span, so that it lies in ~[0, 1] on
data: `nf_nll_range` estimates (low, span) on training poses, `scaled_nll` applies them and
`nf_loss` does both from a stored prior for (..., 17, 2) poses in any unit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from epoch_jax.geometry import normalization, skeleton
from epoch_jax.runtime import fileio, padded_batches
from epoch_jax.runtime.errors import MissingFileError

Params = dict[str, Any]

DEFAULT_DIM = 2 * skeleton.NUM_JOINTS  # 34: (u, v) of the 17 joints, interleaved
DEFAULT_NUM_STEPS = 8  # ElePose's 8 flow blocks; the PyTorch reference's FLOW_STEPS
DEFAULT_HIDDEN = 512  # Glow's coupling width (openai/glow `width`); the reference's FLOW_HIDDEN

# Glow affine coupling: scale = sigmoid(h + 2), i.e. ~0.88 at init (openai/glow model.py).
SCALE_OFFSET = 2.0
# Glow actnorm_scale: logs = log(1 / (std + 1e-6)).
ACTNORM_EPS = 1e-6

# Robust "expected lowest value" and "expected upper value" of -log p on training poses (see
# `nf_nll_range`): the 1st and 99th percentiles.
LOW_QUANTILE = 0.01
HIGH_QUANTILE = 0.99

# The prior file that `FlowTask.finalize` writes into a flow workdir.
PRIOR_FILENAME = "flow_prior.npz"
_PRIOR_FORMAT = "epoch_jax.flow_prior.v1"

# fp32 means fp32: without this, XLA runs fp32 matmuls in TF32 on A100/H100 by default.
_PRECISION = jax.lax.Precision.HIGHEST

_LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------- dtype helpers
def _compute_dtype(x: jax.Array) -> jnp.dtype:
    """float32, or float64 when the input already is float64 (never below float32)."""
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jnp.promote_types(x.dtype, jnp.float32)
    return jnp.dtype(jnp.float32)


def _cast_tree(tree: Any, dtype) -> Any:
    """Cast the floating leaves of `tree` to `dtype`; integer leaves (perm) stay as they are."""

    def cast(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jax.tree.map(cast, tree)


def _prepare(p: Any, x: jax.Array, dim: int, name: str) -> tuple[Any, jax.Array]:
    x = jnp.asarray(x)
    if x.ndim < 1 or x.shape[-1] != dim:
        raise ValueError(f"{name}: expected shape (..., {dim}), got {tuple(x.shape)}")
    dtype = _compute_dtype(x)
    return _cast_tree(p, dtype), x.astype(dtype)


def _matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.matmul(a, b, precision=_PRECISION)


def flow_dim(params: Params) -> int:
    """The dimension D of the flow's inputs."""
    return int(params["steps"][0]["actnorm"]["bias"].shape[-1])


def flow_config(params: Params) -> dict[str, int]:
    """``{"dim", "num_steps", "hidden"}`` read from the parameter shapes (the `init` arguments)."""
    steps = params["steps"]
    return {
        "dim": flow_dim(params),
        "num_steps": len(steps),
        "hidden": int(steps[0]["coupling"]["b1"].shape[-1]),
    }


# ----------------------------------------------------------------------------- init
def init(
    key: jax.Array,
    dim: int = DEFAULT_DIM,
    num_steps: int = DEFAULT_NUM_STEPS,
    hidden: int = DEFAULT_HIDDEN,
) -> Params:
    """Fresh flow parameters. ActNorm starts as the identity until `data_init` is run.

    Runs on the host (numpy, seeded from `key`), so it is not traceable under `jax.jit`.

    Args:
      key: PRNG key.
      dim: D, the input dimension (34 for 17 joints).
      num_steps: K, the number of [ActNorm -> LU linear -> coupling] steps.
      hidden: width of the coupling MLPs.
    """
    if dim < 2:
        raise ValueError(f"dim: expected >= 2 (the coupling splits it in halves), got {dim}")
    if num_steps < 1:
        raise ValueError(f"num_steps: expected >= 1, got {num_steps}")
    if hidden < 1:
        raise ValueError(f"hidden: expected >= 1, got {hidden}")
    # Drawn on the host with numpy, seeded from `key`: the QR and LU of the orthogonal init
    # are microseconds there, while as XLA programs they cost seconds of compilation.
    rng = np.random.default_rng(_key_words(key))
    steps = []
    for _ in range(num_steps):
        steps.append(
            {
                "actnorm": {
                    "bias": jnp.zeros((dim,), jnp.float32),
                    "logs": jnp.zeros((dim,), jnp.float32),
                },
                "linear": _init_linear(rng, dim),
                "coupling": _init_coupling(rng, dim, hidden),
            }
        )
    return {"steps": steps}


def _key_words(key: jax.Array) -> list[int]:
    """The integers of a (typed or raw uint32) PRNG key, to seed numpy with."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.asarray(key).ravel().tolist()


def _init_linear(rng: np.random.Generator, dim: int) -> Params:
    """LU pieces of a random orthogonal matrix whose U has a positive diagonal (float64 math)."""
    q, r = np.linalg.qr(rng.standard_normal((dim, dim)))
    q = q * np.sign(np.diag(r))[None, :]  # Haar-distributed orthogonal matrix
    import scipy.linalg  # on use: its import is ~0.24 s of every command's start

    p, lower, upper = scipy.linalg.lu(q)  # q = p @ lower @ upper
    # q @ diag(sign) = p @ lower @ (upper @ diag(sign)) is orthogonal too, with a positive diag U.
    upper = upper * np.sign(np.diag(upper))[None, :]
    perm = np.argmax(p, axis=1)  # p[i, perm[i]] = 1, so (p v)[i] = v[perm[i]]
    return {
        "perm": jnp.asarray(perm, jnp.int32),
        "lower": jnp.asarray(np.tril(lower, -1), jnp.float32),
        "upper": jnp.asarray(np.triu(upper, 1), jnp.float32),
        "log_diag": jnp.asarray(np.log(np.abs(np.diag(upper))), jnp.float32),
    }


def _init_coupling(rng: np.random.Generator, dim: int, hidden: int) -> Params:
    da = dim // 2
    db = dim - da
    # LeCun-normal hidden layers (variance 1 / fan_in); zero last layer as in Glow's conv2d_zeros.
    return {
        "w1": jnp.asarray(rng.standard_normal((da, hidden)) / math.sqrt(da), jnp.float32),
        "b1": jnp.zeros((hidden,), jnp.float32),
        "w2": jnp.asarray(rng.standard_normal((hidden, hidden)) / math.sqrt(hidden), jnp.float32),
        "b2": jnp.zeros((hidden,), jnp.float32),
        "w3": jnp.zeros((hidden, 2 * db), jnp.float32),
        "b3": jnp.zeros((2 * db,), jnp.float32),
    }


def split_trainable(params: Params) -> tuple[Params, list[jax.Array]]:
    """(trainable float parameters, fixed int32 permutations), for optimisers and `jax.grad`."""
    trainable = {"steps": []}
    fixed = []
    for step in params["steps"]:
        linear = dict(step["linear"])
        fixed.append(linear.pop("perm"))
        trainable["steps"].append({**step, "linear": linear})
    return trainable, fixed


def merge_trainable(trainable: Params, fixed: list[jax.Array]) -> Params:
    """Inverse of `split_trainable`."""
    if len(fixed) != len(trainable["steps"]):
        raise ValueError(
            f"fixed: expected {len(trainable['steps'])} permutations, got {len(fixed)}"
        )
    steps = [
        {**step, "linear": {**step["linear"], "perm": perm}}
        for step, perm in zip(trainable["steps"], fixed, strict=True)
    ]
    return {"steps": steps}


# ----------------------------------------------------------------------------- ActNorm
def actnorm_forward(p: Params, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``z = (x + bias) * exp(logs)``. (..., D) -> ((..., D), logdet (...))."""
    p, x = _prepare(p, x, p["bias"].shape[-1], "x")
    z = (x + p["bias"]) * jnp.exp(p["logs"])
    return z, jnp.broadcast_to(jnp.sum(p["logs"]), x.shape[:-1])


def actnorm_inverse(p: Params, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Inverse of `actnorm_forward`: ((..., D), -logdet (...))."""
    p, z = _prepare(p, z, p["bias"].shape[-1], "z")
    x = z * jnp.exp(-p["logs"]) - p["bias"]
    return x, jnp.broadcast_to(-jnp.sum(p["logs"]), z.shape[:-1])


def actnorm_data_init(x: jax.Array) -> Params:
    """ActNorm parameters that give zero mean and unit variance per channel on x (N, D)."""
    x = jnp.asarray(x)
    x = x.reshape(-1, x.shape[-1]).astype(_compute_dtype(x))
    mean = jnp.mean(x, axis=0)
    std = jnp.std(x, axis=0)
    return {"bias": -mean, "logs": -jnp.log(std + ACTNORM_EPS)}


# ----------------------------------------------------------------------------- LU linear
def invlinear_matrix(p: Params) -> jax.Array:
    """The (D, D) matrix ``W = P L U`` of the invertible linear layer (``z = W x``)."""
    lower, upper = _lu_factors(p)
    pl = lower[p["perm"], :]  # rows of L permuted: (P L)[i] = L[perm[i]]
    return _matmul(pl, upper)


def _lu_factors(p: Params) -> tuple[jax.Array, jax.Array]:
    dim = p["log_diag"].shape[-1]
    eye = jnp.eye(dim, dtype=p["lower"].dtype)
    lower = jnp.tril(p["lower"], -1) + eye
    upper = jnp.triu(p["upper"], 1) + jnp.diag(jnp.exp(p["log_diag"]))
    return lower, upper


def invlinear_forward(p: Params, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``z = P L U x`` for row vectors x (..., D) -> ((..., D), logdet = sum(log_diag) (...))."""
    p, x = _prepare(p, x, p["log_diag"].shape[-1], "x")
    lower, upper = _lu_factors(p)
    y = _matmul(_matmul(x, upper.T), lower.T)
    z = y[..., p["perm"]]
    return z, jnp.broadcast_to(jnp.sum(p["log_diag"]), x.shape[:-1])


def invlinear_inverse(p: Params, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``x = U^-1 L^-1 P^T z`` by two triangular solves: ((..., D), -logdet (...))."""
    p, z = _prepare(p, z, p["log_diag"].shape[-1], "z")
    dim = z.shape[-1]
    lower, upper = _lu_factors(p)
    inv_perm = jnp.argsort(p["perm"])
    y = z[..., inv_perm].reshape(-1, dim).T  # (D, N): solve_triangular works on columns
    y = jax.scipy.linalg.solve_triangular(lower, y, lower=True, unit_diagonal=True)
    x = jax.scipy.linalg.solve_triangular(upper, y, lower=False)
    x = x.T.reshape(z.shape)
    return x, jnp.broadcast_to(-jnp.sum(p["log_diag"]), z.shape[:-1])


# ----------------------------------------------------------------------------- coupling
def _coupling_net(p: Params, xa: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(shift, log scale) of the affine coupling from the conditioning half."""
    h = jax.nn.relu(_matmul(xa, p["w1"]) + p["b1"])
    h = jax.nn.relu(_matmul(h, p["w2"]) + p["b2"])
    h = _matmul(h, p["w3"]) + p["b3"]
    db = h.shape[-1] // 2
    shift, raw = h[..., :db], h[..., db:]
    return shift, jax.nn.log_sigmoid(raw + SCALE_OFFSET)


def _coupling_dim(p: Params) -> int:
    return p["w1"].shape[0] + p["b3"].shape[-1] // 2


def coupling_forward(p: Params, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Affine coupling ``zb = (xb + shift(xa)) * sigmoid(raw(xa) + 2)``: ((..., D), logdet)."""
    p, x = _prepare(p, x, _coupling_dim(p), "x")
    da = p["w1"].shape[0]
    xa, xb = x[..., :da], x[..., da:]
    shift, log_scale = _coupling_net(p, xa)
    zb = (xb + shift) * jnp.exp(log_scale)
    return jnp.concatenate([xa, zb], axis=-1), jnp.sum(log_scale, axis=-1)


def coupling_inverse(p: Params, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Inverse of `coupling_forward`, ``xb = zb / scale - shift``: ((..., D), -logdet (...))."""
    p, z = _prepare(p, z, _coupling_dim(p), "z")
    da = p["w1"].shape[0]
    za, zb = z[..., :da], z[..., da:]
    shift, log_scale = _coupling_net(p, za)
    xb = zb * jnp.exp(-log_scale) - shift
    return jnp.concatenate([za, xb], axis=-1), -jnp.sum(log_scale, axis=-1)


# ----------------------------------------------------------------------------- the flow
def step_forward(p: Params, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One step, ActNorm -> LU linear -> coupling: ((..., D), logdet (...))."""
    z, ld_a = actnorm_forward(p["actnorm"], x)
    z, ld_l = invlinear_forward(p["linear"], z)
    z, ld_c = coupling_forward(p["coupling"], z)
    return z, ld_a + ld_l + ld_c


def step_inverse(p: Params, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Inverse of `step_forward`: ((..., D), -logdet (...))."""
    x, ld_c = coupling_inverse(p["coupling"], z)
    x, ld_l = invlinear_inverse(p["linear"], x)
    x, ld_a = actnorm_inverse(p["actnorm"], x)
    return x, ld_a + ld_l + ld_c


def forward(params: Params, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Data -> latent. x (..., D) -> (z (..., D), logdet (...) = log|det dz/dx|), float32+."""
    params, x = _prepare(params, x, flow_dim(params), "x")
    logdet = jnp.zeros(x.shape[:-1], x.dtype)
    for step in params["steps"]:
        x, ld = step_forward(step, x)
        logdet = logdet + ld
    return x, logdet


def inverse(params: Params, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Latent -> data. z (..., D) -> (x (..., D), log|det dx/dz| (...) = -logdet of `forward`)."""
    params, z = _prepare(params, z, flow_dim(params), "z")
    logdet = jnp.zeros(z.shape[:-1], z.dtype)
    for step in reversed(params["steps"]):
        z, ld = step_inverse(step, z)
        logdet = logdet + ld
    return z, logdet


def base_log_prob(z: jax.Array) -> jax.Array:
    """log N(z; 0, I): (..., D) -> (...)."""
    z = jnp.asarray(z)
    z = z.astype(_compute_dtype(z))
    return -0.5 * jnp.sum(z * z, axis=-1) - 0.5 * z.shape[-1] * _LOG_2PI


def log_prob(params: Params, x: jax.Array) -> jax.Array:
    """log p(x) in nats: (..., D) -> (...), float32 (float64 for float64 inputs)."""
    z, logdet = forward(params, x)
    return base_log_prob(z) + logdet


def sample(params: Params, key: jax.Array, n: int, temperature: float = 1.0) -> jax.Array:
    """n samples (n, D): ``inverse(temperature * N(0, I))``; temperature 1 samples the model."""
    if not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n: expected a number of samples >= 0, got {n!r}")
    dim = flow_dim(params)
    z = temperature * jax.random.normal(key, (int(n), dim), jnp.float32)
    return inverse(params, z)[0]


def data_init(params: Params, x: jax.Array) -> Params:
    """Data-dependent ActNorm initialisation, layer by layer (Glow).

    Each step's ActNorm is set so that its output has zero mean and unit variance per channel
    on the activations that reach it from x; the next step then sees the updated ones.

    Args:
      params: from `init`.
      x: (N, D) flow inputs (N >= 2, not constant in any channel, e.g. with the training noise).
    Returns:
      A copy of `params` with new ActNorm parameters.
    """
    params, x = _prepare(params, x, flow_dim(params), "x")
    if x.reshape(-1, x.shape[-1]).shape[0] < 2:
        raise ValueError(f"x: ActNorm data init needs N >= 2 poses, got shape {tuple(x.shape)}")
    return _data_init_jit(params, x)


@jax.jit
def _data_init_jit(params: Params, x: jax.Array) -> Params:
    h = x.reshape(-1, x.shape[-1])
    steps = []
    for step in params["steps"]:
        step = {**step, "actnorm": actnorm_data_init(h)}
        h, _ = step_forward(step, h)
        steps.append(step)
    return {"steps": steps}


# ----------------------------------------------------------------------------- 2D poses
def pose_inputs(x2d: jax.Array) -> jax.Array:
    """The flow's input for (..., J, 2) poses in any unit: (..., 2J) float32+.

    `normalization.flatten_2d(normalization.normalize_2d(x2d))`: root-centred, divided by
    the pose's mean root-to-joint distance, (u, v) interleaved. Every consumer of the flow
    goes through this function so that all normalise the same way.
    """
    x2d = jnp.asarray(x2d)
    if x2d.ndim < 2 or x2d.shape[-1] != 2:
        raise ValueError(f"x2d: expected shape (..., J, 2), got {tuple(x2d.shape)}")
    x2d = x2d.astype(_compute_dtype(x2d))
    return normalization.flatten_2d(normalization.normalize_2d(x2d))


def pose_log_prob(params: Params, x2d: jax.Array) -> jax.Array:
    """log p of (..., J, 2) poses in any unit (pixels, metres): (...) nats, float32+."""
    return log_prob(params, pose_inputs(x2d))


# ----------------------------------------------------------------------------- the NF loss
_log_prob_jit = jax.jit(log_prob)


def batched_log_prob(params: Params, x, batch_size: int = 4096) -> np.ndarray:
    """log p of a large (N, D) host array in jitted chunks: (N,) numpy.

    The last chunk is padded to `batch_size` (`padded_batches`), so one compilation serves
    every chunk.
    """
    x = np.asarray(x)
    n = x.shape[0]
    if n == 0:
        return np.zeros((0,), np.float32)
    batch_size = max(1, min(int(batch_size), n))
    return padded_batches.map_batches(lambda chunk: _log_prob_jit(params, chunk), x, batch_size)


def nf_nll_range(
    params: Params,
    x: jax.Array,
    low_quantile: float = LOW_QUANTILE,
    high_quantile: float = HIGH_QUANTILE,
    batch_size: int = 4096,
) -> tuple[float, float]:
    """The expected lowest value and span of -log p on training flow inputs.

    The supplementary shifts the NF loss "by its expected lowest value" and divides it "by its
    expected vertical span" so that it fits [0, 1]. The extremes of -log p over a training set
    are set by single frames (the minimum by near-duplicate frames the flow has memorised, the
    maximum by rare poses and capture glitches) and move with the sample size, so robust
    quantiles estimate them: low = the `low_quantile` quantile (1%) and span = the
    `high_quantile` (99%) quantile minus low. 98% of the training poses then score in [0, 1].

    Args:
      params: a trained flow.
      x: (N, D) flow inputs (`pose_inputs` of the training poses, without noise).
      batch_size: poses per `log_prob` call (memory bound only).
    Returns:
      (low, span) as Python floats, span > 0.
    """
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[-1] != flow_dim(params) or x.shape[0] == 0:
        raise ValueError(f"x: expected shape (N, {flow_dim(params)}), got {tuple(x.shape)}")
    if not 0.0 <= low_quantile < high_quantile <= 1.0:
        raise ValueError(
            f"low_quantile, high_quantile: expected 0 <= low < high <= 1, "
            f"got {low_quantile}, {high_quantile}"
        )
    nll = -batched_log_prob(params, x, batch_size)
    if not np.all(np.isfinite(nll)):
        raise ValueError(f"x: -log p is not finite for {int(np.sum(~np.isfinite(nll)))} poses")
    low, high = np.quantile(nll.astype(np.float64), [low_quantile, high_quantile])
    span = float(high - low)
    if span <= 0.0:
        raise ValueError(f"x: -log p has no spread between the quantiles (span {span})")
    return float(low), span


def scaled_nll(params: Params, x: jax.Array, low, span) -> jax.Array:
    """The paper's scaled NF loss ``(-log p(x) - low) / span``: (..., D) -> (...).

    Not clipped: ~[0, 1] on training-like poses (98% of the training poses by construction of
    `nf_nll_range`), below 0 for poses more typical than the 1st percentile and above 1 for
    implausible ones, so the gradient keeps pushing those back towards the data.
    """
    return (-log_prob(params, x) - low) / span


def nf_loss(x2d: jax.Array, prior: Mapping[str, Any]) -> jax.Array:
    """The NF loss of (..., J, 2) poses in any unit under a frozen prior: (...) per pose.

    `prior` is a dict ``{"params", "low", "span", "config"}`` (`make_prior`, `load_prior`).
    The flow parameters are wrapped in `stop_gradient`: gradients reach the poses only.
    """
    params = jax.lax.stop_gradient(prior["params"])
    return scaled_nll(params, pose_inputs(x2d), prior["low"], prior["span"])


# ----------------------------------------------------------------------------- stored priors
# The coordinates a prior's 2D poses are given in (`make_prior`).
PRIOR_FRAMES = ("image", "viewing")


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class PriorFrame:
    """The coordinates of a prior's 2D poses (`PRIOR_FRAMES`): a static pytree node, so a
    prior dict still passes through `jax.jit` (a string leaf would not)."""

    name: str = "image"

    def __post_init__(self):
        if self.name not in PRIOR_FRAMES:
            raise ValueError(f"frame: expected one of {PRIOR_FRAMES}, got {self.name!r}")


def prior_frame(prior: Mapping[str, Any]) -> str:
    """The frame name of a prior dict ("image" for priors made before frames existed)."""
    frame = prior.get("frame")
    return "image" if frame is None else getattr(frame, "name", frame)


def make_prior(params: Params, low: float, span: float, frame: str = "image") -> dict[str, Any]:
    """The flow prior object the LiftNet and RegNet losses consume.

    `frame` (`PRIOR_FRAMES`) says in which coordinates the prior's 2D poses were given:
    "image" (pixels or any image-plane unit) or "viewing" (`camera.viewing_coordinates`: the
    pose seen from the upright camera looking at its root, free of roll and of where it stands
    in the image; `losses.prior_points` converts a pose for it).
    """
    return {
        "params": params,
        "low": float(low),
        "span": float(span),
        "config": flow_config(params),
        "frame": PriorFrame(frame),
    }


def _flat_params(params: Params) -> dict[str, Any]:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        parts = [str(getattr(k, "key", getattr(k, "idx", k))) for k in path]
        flat["params/" + "/".join(parts)] = leaf
    return flat


def save_prior(path: str | os.PathLike, prior: Mapping[str, Any]) -> None:
    """Write a prior to an ``.npz`` file: one array per parameter plus a JSON ``meta`` entry.

    npz rather than orbax: a single self-describing file, loaded with numpy alone and
    synchronously (no checkpoint manager); ``meta`` holds low, span and the flow config, from
    which `load_prior` rebuilds and checks the parameter structure.
    """
    path = Path(path)
    meta = {
        "format": _PRIOR_FORMAT,
        "low": float(prior["low"]),
        "span": float(prior["span"]),
        "config": {k: int(v) for k, v in flow_config(prior["params"]).items()},
        "frame": prior_frame(prior),
    }
    arrays = {k: np.asarray(v) for k, v in _flat_params(prior["params"]).items()}
    arrays["meta"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write then rename, so a reader never sees a half-written prior.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_prior(path: str | os.PathLike) -> dict[str, Any]:
    """Read a prior written by `save_prior`: ``{"params", "low", "span", "config", "frame"}``."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: no flow prior file")
    # Every array read and CRC-checked: a damaged file is a DatasetFormatError (a ValueError).
    data = fileio.read_npz(path)
    if "meta" not in data:
        raise fileio.DatasetFormatError(path, "<file>", "not a flow prior (no 'meta' entry)")
    try:
        meta = json.loads(str(data["meta"]))
        if meta.get("format") != _PRIOR_FORMAT:
            raise fileio.DatasetFormatError(
                path, "meta.format", f"expected {_PRIOR_FORMAT!r}, got {meta.get('format')!r}"
            )
        config = {k: int(meta["config"][k]) for k in ("dim", "num_steps", "hidden")}
        low, span = float(meta["low"]), float(meta["span"])
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError, ValueError) as err:
        if isinstance(err, fileio.DatasetFormatError):
            raise
        raise fileio.DatasetFormatError(
            path, "meta", f"expected the JSON that save_prior writes ({fileio.describe(err)})"
        ) from err
    if min(config.values()) < 1:
        raise fileio.DatasetFormatError(path, "meta.config", f"not a flow config: {config}")
    template = init(jax.random.key(0), **config)  # the structure, shapes and dtypes
    leaves = {}
    for name, spec in _flat_params(template).items():
        if name not in data:
            raise fileio.DatasetFormatError(
                path, "<file>", f"missing array {name!r} for the flow config {config}"
            )
        arr = data[name]
        if arr.shape != spec.shape or arr.dtype != spec.dtype:
            raise fileio.DatasetFormatError(
                path,
                "<file>",
                f"{name}: expected {spec.dtype}{list(spec.shape)}, "
                f"got {arr.dtype}{list(arr.shape)}",
            )
        leaves[name] = jnp.asarray(arr)
    names = list(_flat_params(template))
    treedef = jax.tree.structure(template)
    params = jax.tree.unflatten(treedef, [leaves[n] for n in names])
    # Priors written before `frame` existed were fitted on image-plane 2D.
    frame = meta.get("frame", "image")
    if frame not in PRIOR_FRAMES:
        raise fileio.DatasetFormatError(
            path, "meta.frame", f"expected one of {PRIOR_FRAMES}, got {frame!r}"
        )
    return {
        "params": params,
        "low": low,
        "span": span,
        "config": config,
        "frame": PriorFrame(frame),
    }


def load_prior_from_workdir(workdir: str | os.PathLike) -> dict[str, Any]:
    """The prior of a flow training run (``<workdir>/flow_prior.npz``, `PRIOR_FILENAME`)."""
    path = Path(workdir) / PRIOR_FILENAME
    if not path.is_file():
        raise MissingFileError(
            f"{path}: no flow prior in this workdir; train one on the same data with "
            f"`python train.py --model=flow --workdir={workdir} --config.data.*=...` (the "
            "Human3.6M presets' prior: `python train.py --model=flow "
            "--config=configs/flow.py:h36m --config.data.path=DIR`)"
        )
    return load_prior(path)
