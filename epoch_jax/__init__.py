"""epoch_jax: EPOCH (3D human pose and full-perspective camera) in JAX/Flax.

Public API (stable names): `Camera`; `lift(x2d, cam, params)` and `load_liftnet(workdir)` for
LiftNet inference; the modules `camera`, `skeleton`, `normalization`, `metrics`, `losses`,
`flows` and `cycle` (pure jnp math).
"""

from epoch_jax import camera, cycle, flows, losses, metrics, normalization, skeleton
from epoch_jax.camera import Camera
from epoch_jax.inference import lift, load_liftnet

__all__ = [
    "Camera",
    "camera",
    "cycle",
    "flows",
    "lift",
    "load_liftnet",
    "losses",
    "metrics",
    "normalization",
    "skeleton",
]
__version__ = "0.1.0"
