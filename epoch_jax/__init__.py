"""epoch_jax: EPOCH (3D human pose and full-perspective camera) in JAX/Flax.

Public API (stable names): `Camera`, the modules `camera`, `skeleton`, `metrics`, `losses`,
`flows`, `cycle`, and `lift` / `load_liftnet` for LiftNet inference.
"""

from epoch_jax import camera, skeleton
from epoch_jax.camera import Camera

__all__ = ["Camera", "camera", "skeleton"]
__version__ = "0.1.0"
