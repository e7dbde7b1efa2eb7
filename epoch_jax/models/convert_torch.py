"""Convert a PyTorch ResNet-50 state_dict (torchvision or SwAV) to Flax variables for `resnet.py`.

The core (`torch_state_dict_to_flax`) works on numpy arrays, so only reading a `.pth` file
needs torch (the optional `convert` extra: `pip install 'epoch-jax[convert]'`). Convert once,
offline, then point the encoder config's `weights_path` at the output:

    python -m epoch_jax.models.convert_torch swav_800ep_pretrain.pth.tar swav_resnet50.msgpack

Key rules (torchvision names -> the Flax tree of `resnet.ResNet`):
- `module.` prefixes (DistributedDataParallel, as in SwAV's checkpoints) are stripped.
- `fc.*` (the classifier) and SwAV's `projection_head.*` / `prototypes.*` are ignored: the
  encoder ends at the pooled feature.
- `conv1.weight`, `layer{s}.{i}.conv{j}.weight`, `layer{s}.{i}.downsample.0.weight` (OIHW) ->
  `params/{conv1 | layer{s}_{i}/conv{j} | layer{s}_{i}/downsample_conv}/kernel` (HWIO).
- BatchNorm `bn1`, `layer{s}.{i}.bn{j}`, `layer{s}.{i}.downsample.1`: `weight` -> params
  `scale`, `bias` -> params `bias`, `running_mean` / `running_var` -> batch_stats `mean` /
  `var`; `num_batches_tracked` is dropped.
Every other key is an error, and so is a key the architecture needs but the checkpoint lacks,
or a shape that does not match (the message names the torch key and both shapes).
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from absl import logging
from flax import serialization, traverse_util

from epoch_jax.models import resnet

# Prefix DistributedDataParallel puts on every key (SwAV's released checkpoints have it).
DDP_PREFIX = "module."
# Heads that are not part of the encoder: torchvision's classifier and SwAV's projection MLP
# and prototypes (facebookresearch/swav src/resnet50.py).
IGNORED_PREFIXES = ("fc.", "projection_head.", "prototypes.")
# BatchNorm running-step counter: not used by the Flax BatchNorm.
_BN_COUNTER = "num_batches_tracked"
_BN_LEAVES = {
    "weight": ("params", "scale"),
    "bias": ("params", "bias"),
    "running_mean": ("batch_stats", "mean"),
    "running_var": ("batch_stats", "var"),
}
_TORCH_BN_LEAF = {flax_leaf: torch_leaf for torch_leaf, (_, flax_leaf) in _BN_LEAVES.items()}
_STEM = re.compile(r"(conv1|bn1)\.(\w+)")
_BLOCK = re.compile(r"layer(\d+)\.(\d+)\.(conv[123]|bn[123]|downsample\.[01])\.(\w+)")
_FLAX_BLOCK = re.compile(r"layer(\d+)_(\d+)")
_TORCH_TO_FLAX_MODULE = {"downsample.0": "downsample_conv", "downsample.1": "downsample_bn"}
_FLAX_TO_TORCH_MODULE = {v: k for k, v in _TORCH_TO_FLAX_MODULE.items()}
# Listing every bad key would bury the message for a wholly wrong file; show this many.
_MAX_LISTED = 12

FlaxPath = tuple[str, ...]  # (collection, module..., leaf), e.g. ("params", "conv1", "kernel")


def strip_prefixes(key: str) -> str:
    """Remove any leading `module.` prefixes (nested DDP wrappers add one each)."""
    while key.startswith(DDP_PREFIX):
        key = key[len(DDP_PREFIX) :]
    return key


def is_ignored_key(key: str) -> bool:
    """True for keys the encoder drops: BN counters, the fc head, SwAV's heads."""
    key = strip_prefixes(key)
    return key.startswith(IGNORED_PREFIXES) or key.endswith("." + _BN_COUNTER)


def torch_key_to_flax_path(key: str) -> FlaxPath | None:
    """torchvision key (no `module.`) -> Flax path, or None if it is not a ResNet backbone key.

    e.g. 'layer1.0.downsample.1.running_var' -> ('batch_stats', 'layer1_0', 'downsample_bn', 'var').
    """
    if m := _STEM.fullmatch(key):
        modules, name, leaf = (), m.group(1), m.group(2)
    elif m := _BLOCK.fullmatch(key):
        modules, name, leaf = (f"layer{m.group(1)}_{m.group(2)}",), m.group(3), m.group(4)
    else:
        return None
    is_conv = name.startswith("conv") or name == "downsample.0"
    flax_name = _TORCH_TO_FLAX_MODULE.get(name, name)
    if is_conv:
        return ("params", *modules, flax_name, "kernel") if leaf == "weight" else None
    if leaf not in _BN_LEAVES:
        return None
    collection, flax_leaf = _BN_LEAVES[leaf]
    return (collection, *modules, flax_name, flax_leaf)


def flax_path_to_torch_key(path: FlaxPath) -> str:
    """Inverse of `torch_key_to_flax_path` (for error messages)."""
    _, *modules, leaf = path
    torch_modules = []
    for name in modules:
        if m := _FLAX_BLOCK.fullmatch(name):
            torch_modules.append(f"layer{m.group(1)}.{m.group(2)}")
        else:
            torch_modules.append(_FLAX_TO_TORCH_MODULE.get(name, name))
    torch_leaf = "weight" if leaf == "kernel" else _TORCH_BN_LEAF.get(leaf, leaf)
    return ".".join([*torch_modules, torch_leaf])


def _to_flax_layout(path: FlaxPath, value: np.ndarray) -> np.ndarray:
    if path[-1] == "kernel":
        return np.transpose(value, (2, 3, 1, 0))  # OIHW -> HWIO
    return value


def _to_torch_shape(path: FlaxPath, shape: Sequence[int]) -> tuple[int, ...]:
    shape = tuple(shape)
    if path[-1] == "kernel" and len(shape) == 4:
        h, w, i, o = shape
        return (o, i, h, w)
    return shape


def check_variables(variables: Mapping, expected: Mapping, source: str = "variables") -> None:
    """Raise ValueError unless `variables` has exactly `expected`'s paths and shapes.

    Both are {"params", "batch_stats"} trees; `expected` may hold `jax.ShapeDtypeStruct`s
    (`resnet.variable_shapes`). Messages name the torch key and both torch-layout shapes.
    """
    got = traverse_util.flatten_dict(dict(variables))
    want = traverse_util.flatten_dict(dict(expected))
    problems = []
    missing = sorted(set(want) - set(got), key=flax_path_to_torch_key)
    unexpected = sorted(set(got) - set(want), key=flax_path_to_torch_key)
    if missing:
        names = [f"{flax_path_to_torch_key(p)} ({'/'.join(p)})" for p in missing]
        problems.append(_listing(f"{len(missing)} missing key(s)", names))
    if unexpected:
        names = [f"{flax_path_to_torch_key(p)} ({'/'.join(p)})" for p in unexpected]
        problems.append(_listing(f"{len(unexpected)} key(s) the architecture does not have", names))
    mismatched = []
    for path in sorted(set(got) & set(want), key=flax_path_to_torch_key):
        got_shape, want_shape = tuple(np.shape(got[path])), tuple(want[path].shape)
        if got_shape != want_shape:
            mismatched.append(
                f"{flax_path_to_torch_key(path)}: checkpoint has shape "
                f"{_to_torch_shape(path, got_shape)}, the model expects "
                f"{_to_torch_shape(path, want_shape)} (Flax {'/'.join(path)} "
                f"{got_shape} vs {want_shape})"
            )
    if mismatched:
        problems.append(_listing(f"{len(mismatched)} shape mismatch(es)", mismatched))
    if problems:
        raise ValueError(
            f"{source}: does not match the ResNet architecture:\n" + "\n".join(problems)
        )


def _listing(title: str, items: Sequence[str]) -> str:
    shown = [f"  {item}" for item in items[:_MAX_LISTED]]
    if len(items) > _MAX_LISTED:
        shown.append(f"  ... and {len(items) - _MAX_LISTED} more")
    return f"{title}:\n" + "\n".join(shown)


def torch_state_dict_to_flax(
    state_dict: Mapping[str, Any],
    *,
    stage_sizes: Sequence[int] = resnet.RESNET50_STAGE_SIZES,
    width: int = resnet.RESNET50_WIDTH,
) -> dict:
    """A torchvision/SwAV ResNet state_dict of numpy arrays -> {"params", "batch_stats"}.

    Args:
      state_dict: torch key -> array (numpy, or anything `np.asarray` takes). `module.`
        prefixes, `fc.*`, `projection_head.*`, `prototypes.*` and `num_batches_tracked` are
        dropped.
      stage_sizes, width: the architecture to check against (default ResNet-50).

    Returns:
      Nested dicts of float32 numpy arrays for `resnet.ResNet(stage_sizes, width)`.

    Raises:
      ValueError: an unknown key, a missing key, a shape mismatch or a non-finite value;
        the message names the torch key (and both shapes).
    """
    flat: dict[FlaxPath, np.ndarray] = {}
    unknown, ignored, bad_values = [], [], []
    for raw_key, value in state_dict.items():
        key = strip_prefixes(raw_key)
        if is_ignored_key(key):
            ignored.append(raw_key)
            continue
        path = torch_key_to_flax_path(key)
        if path is None:
            unknown.append(raw_key)
            continue
        if path in flat:
            raise ValueError(f"state_dict: {raw_key!r} appears twice (with and without 'module.')")
        array = np.asarray(value, dtype=np.float32)
        if path[-1] == "kernel" and array.ndim != 4:
            raise ValueError(
                f"state_dict[{raw_key!r}]: expected a 4-D OIHW conv weight, got shape {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            bad_values.append(raw_key)
        flat[path] = _to_flax_layout(path, array)
    if unknown:
        raise ValueError(
            _listing(
                f"state_dict: {len(unknown)} key(s) that are not ResNet backbone keys "
                f"(ignored heads: {', '.join(IGNORED_PREFIXES)})",
                unknown,
            )
        )
    if bad_values:
        raise ValueError(_listing("state_dict: non-finite values in", bad_values))
    logging.info("convert_torch: ignored %d head/counter keys", len(ignored))

    variables = traverse_util.unflatten_dict(flat)
    model = resnet.ResNet(stage_sizes=tuple(stage_sizes), width=int(width))
    check_variables(variables, resnet.variable_shapes(model), source="state_dict")
    return variables


def extract_state_dict(checkpoint: Any) -> Mapping[str, Any]:
    """The state_dict inside a loaded checkpoint: itself, or its (nested) "state_dict" entry.

    SwAV's released files are flat state_dicts; its training checkpoints (main_swav.py) hold
    {"epoch", "state_dict", "optimizer", ...}.
    """
    while isinstance(checkpoint, Mapping) and isinstance(checkpoint.get("state_dict"), Mapping):
        checkpoint = checkpoint["state_dict"]
    if not isinstance(checkpoint, Mapping) or not all(isinstance(k, str) for k in checkpoint):
        raise ValueError(
            "checkpoint: expected a state_dict (str -> tensor) or a dict with a 'state_dict' "
            f"entry, got {type(checkpoint).__name__}"
        )
    return checkpoint


def load_torch_checkpoint(path: str | os.PathLike, weights_only: bool = True) -> dict:
    """Read a `.pth` / `.pth.tar` file into a {key: numpy array} state_dict (needs torch).

    `weights_only=True` refuses pickled Python objects; pass False only for a trusted file
    that stores more than tensors and containers.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no file at {path}")
    try:
        import torch  # optional dependency, only for reading PyTorch files
    except ImportError as e:
        raise ImportError(
            "load_torch_checkpoint needs PyTorch: pip install 'epoch-jax[convert]' "
            "(or export the state_dict to .npz with numpy and convert that)"
        ) from e
    checkpoint = torch.load(path, map_location="cpu", weights_only=weights_only)
    state_dict = extract_state_dict(checkpoint)
    out = {}
    for key, value in state_dict.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(
                f"{path}: state_dict[{key!r}] is a {type(value).__name__}, not a tensor"
            )
        value = value.detach().cpu()
        # numpy has no bfloat16/float16 handling worth keeping: store floats as float32.
        out[key] = (value.float() if value.is_floating_point() else value).numpy()
    return out


def save_flax_params(path: str | os.PathLike, variables: Mapping) -> None:
    """Write {"params", "batch_stats"} as msgpack (`flax.serialization`), numpy leaves."""
    tree = {name: _to_numpy_tree(variables[name]) for name in ("params", "batch_stats")}
    Path(path).write_bytes(serialization.msgpack_serialize(tree))


def _to_numpy_tree(tree: Mapping) -> dict:
    return {
        k: _to_numpy_tree(v) if isinstance(v, Mapping) else np.asarray(v) for k, v in tree.items()
    }


def load_flax_params(path: str | os.PathLike) -> dict:
    """Read a file written by `save_flax_params` -> {"params", "batch_stats"} of numpy arrays."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights_path: no file at {path}")
    try:
        tree = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # msgpack raises several unrelated types for a foreign file
        raise ValueError(f"{path}: not a Flax msgpack file written by save_flax_params") from e
    if not isinstance(tree, dict) or set(tree) != {"params", "batch_stats"}:
        keys = sorted(tree) if isinstance(tree, dict) else type(tree).__name__
        raise ValueError(f"{path}: expected top-level keys ['batch_stats', 'params'], got {keys}")
    return tree


def _read_state_dict(path: Path, weights_only: bool) -> Mapping[str, Any]:
    if path.suffix == ".npz":  # a state_dict exported with numpy: no torch needed
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    return load_torch_checkpoint(path, weights_only=weights_only)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m epoch_jax.models.convert_torch",
        description="Convert a torchvision/SwAV ResNet checkpoint (.pth/.pth.tar, or a .npz "
        "of the state_dict) to Flax variables (msgpack) for epoch_jax's ResNet encoder.",
    )
    parser.add_argument("input", type=Path, help="PyTorch checkpoint or .npz state_dict")
    parser.add_argument("output", type=Path, help="output file (msgpack)")
    parser.add_argument(
        "--stage-sizes",
        default=",".join(map(str, resnet.RESNET50_STAGE_SIZES)),
        help="blocks per stage, comma-separated (default ResNet-50: %(default)s)",
    )
    parser.add_argument("--width", type=int, default=resnet.RESNET50_WIDTH)
    parser.add_argument(
        "--unsafe-pickle",
        action="store_true",
        help="torch.load with weights_only=False (only for a trusted file)",
    )
    args = parser.parse_args(argv)
    stage_sizes = tuple(int(s) for s in args.stage_sizes.split(","))
    state_dict = _read_state_dict(args.input, weights_only=not args.unsafe_pickle)
    variables = torch_state_dict_to_flax(state_dict, stage_sizes=stage_sizes, width=args.width)
    save_flax_params(args.output, variables)
    n_params = resnet.count_params(variables)
    print(f"wrote {args.output}: {n_params} parameters from {len(state_dict)} checkpoint keys")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
