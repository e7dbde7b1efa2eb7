"""epoch_jax: EPOCH (3D human pose and full-perspective camera) in JAX/Flax.

Public API (stable names): `Camera`; `lift(x2d, cam, params)` and `load_liftnet(workdir)` for
LiftNet inference; `estimate(images, boxes, image_sizes, params)` (jitted: `estimate_jit`),
`load_epoch(regnet_workdir, liftnet_workdir)` and `load_regnet(workdir)` for EPOCH end to end
(image -> RegNet -> LiftNet, `epoch_jax.inference.end_to_end`); `refine_video(x2d, conf,
image_size)` (a video's keypoints to one body per person in one static camera's world,
`epoch_jax.inference.video_refine`); the modules `camera`, `skeleton`, `normalization` and
`keypoints` (detector keypoints <-> H36M-17) of `geometry/`, and `metrics`, `losses`, `flows`
and `cycle` of `objectives/` (pure jnp math).

The folders are the layers (CONTRIBUTING.md, "Where does my change go"), top to bottom:
`commands/`, `apps/`, `training/`, `evaluation/`, `inference/`, then `models/`, `data/`,
`motion/`, `drawing/`, `pretrained/` (never each other), `objectives/`, `geometry/`,
`runtime/`. `deprecated/` holds the module paths from before the folders.
"""

import importlib
import os

# Each public name and where it lives, imported on first use (PEP 562): `import epoch_jax` (and
# so every `python -m epoch_jax....`) costs nothing until a name is read, and a process that
# needs none of them (`lift_video`'s video process: `runtime.worker`) never imports JAX.
_LAZY = {
    "Camera": ("epoch_jax.geometry.camera", "Camera"),
    "EpochEstimate": ("epoch_jax.inference.end_to_end", "EpochEstimate"),
    "EpochParams": ("epoch_jax.inference.end_to_end", "EpochParams"),
    "RefinedVideo": ("epoch_jax.inference.video_refine", "RefinedVideo"),
    "camera": ("epoch_jax.geometry.camera", None),
    "cycle": ("epoch_jax.objectives.cycle", None),
    "estimate": ("epoch_jax.inference.end_to_end", "estimate"),
    "estimate_jit": ("epoch_jax.inference.end_to_end", "estimate_jit"),
    "flows": ("epoch_jax.objectives.flows", None),
    "keypoints": ("epoch_jax.geometry.keypoints", None),
    "lift": ("epoch_jax.inference.lifter", "lift"),
    "load_epoch": ("epoch_jax.inference.end_to_end", "load_epoch"),
    "load_liftnet": ("epoch_jax.inference.lifter", "load_liftnet"),
    "load_regnet": ("epoch_jax.inference.end_to_end", "load_regnet"),
    "losses": ("epoch_jax.objectives.losses", None),
    "metrics": ("epoch_jax.objectives.metrics", None),
    "normalization": ("epoch_jax.geometry.normalization", None),
    "refine_video": ("epoch_jax.inference.video_refine", "refine_video"),
    "skeleton": ("epoch_jax.geometry.skeleton", None),
}

__all__ = sorted(_LAZY)
__version__ = "0.1.0"


def __getattr__(name: str):
    """A public name (`_LAZY`), imported on first use and kept."""
    if name not in _LAZY:
        raise AttributeError(f"module 'epoch_jax' has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = importlib.import_module(module)
    value = value if attr is None else getattr(value, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


# The module paths from before the folders (`epoch_jax.camera`, `python -m epoch_jax.demo`, ...)
# resolve in epoch_jax/deprecated/, searched after the package's own folder: they warn and
# forward to the new paths (that folder's docstring).
__path__.append(os.path.join(os.path.dirname(__file__), "deprecated"))
