"""LiftNet as one ONNX graph: `lift(x2d, cam)` for runtimes without JAX (onnxruntime in C#,
C++, Unity or the browser).

`liftnet_onnx(params=None)` builds the whole lift, the camera preprocessing included (rays,
the viewing frame, gravity: `camera.viewing_coordinates`, `liftnet.invariant_features`), the
MLP, the depth parametrisation (`liftnet.depths_from_outputs`) and the back-projection into
the world; `export_onnx(path, params=None)` writes it and checks it with `onnx.checker`.

The graph (opset `OPSET`, float32, a dynamic batch N):

    inputs   x2d (N, 17, 2) px, f (N, 2) px, c (N, 2) px, R (N, 3, 3), t (N, 3) mm
    output   pose3d (N, 17, 3) world mm

the fields of `epoch_jax.Camera` (`Xc = R X + t`; s is not an input of the invariant
LiftNet). Each pose is computed on its own: a NaN in one pose's input gives NaN joints for
that pose only, as `lift` under jit. Values are not checked (f > 0, finite input: the
caller's side, as under jit).

Why the graph is written here op by op instead of converted from the jitted lift: jax2onnx
(0.17.1, the maintained JAX converter that runs with jax 0.10.2; 0.13.0 fails on it) pins
orbax-checkpoint < 0.11.37, which pip cannot install beside this package's >= 0.12.13, and
its graph (493 nodes, most of them shape arithmetic for the symbolic batch) takes 1.8x this
one's time for one pose (BENCHMARKS.md, "LiftNet as ONNX"). This graph has 130 nodes. It
follows the JAX formulas line by line (the names below are theirs; one rewrite, the
viewing-frame lateral coordinates from pixel offsets, is exact in real arithmetic and loses
less to float32 rounding), and tests/test_onnx_export.py holds it to `lift` on tiny LiftNets
of every supported config: a change to those formulas must change this file too.

The `onnx` package is the optional extra (`pip install 'epoch-jax[onnx]'`), imported on use.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from epoch_jax.geometry import camera, normalization, skeleton
from epoch_jax.inference import lifter
from epoch_jax.models import liftnet
from epoch_jax.objectives import losses
from epoch_jax.runtime.errors import ConfigError

# Opset 15: every op of the graph has this form from opset 13 (Unsqueeze's and Squeeze's axes
# as inputs) to 17 (ReduceMean's and ReduceSumSquare's axes still attributes), and a low
# opset keeps older runtimes and engine importers able to load the file.
OPSET = 15
INPUT_NAMES = ("x2d", "f", "c", "R", "t")
OUTPUT_NAME = "pose3d"
BATCH_DIM = "N"
_INSTALL = "pip install 'epoch-jax[onnx]'"

# The epsilons of the JAX formulas this graph mirrors (one name per source).
_NORMALIZE_EPS = 1e-12  # camera._normalize, and the sine of camera.viewing_frame
_NORM2D_EPS = normalization._EPS  # normalize_2d's
_SIGMA_EPS = liftnet._EPS  # liftnet's log sigma and 1 / sigma
_BONE_EPS = losses._EPS  # inside losses._safe_norm (liftnet.mean_bone_length)


def _onnx():
    try:
        import onnx
    except ImportError as err:
        raise ImportError(f"the ONNX export needs the onnx package: {_INSTALL}") from err
    return onnx


def supported(model: liftnet.LiftNet) -> None:
    """Raise `ConfigError` unless the graph implements `model`'s config: the invariant camera
    input, the perspective camera, "bone" or "free" scale (any depth bound or correction)."""
    wrong = {
        "camera_input": (model.camera_input, "invariant"),
        "camera_model": (model.camera_model, "full"),
    }
    for field, (got, want) in wrong.items():
        if got != want:
            raise ConfigError(
                f"model.{field}: the ONNX export implements {field}={want!r} (the bundled "
                f"LiftNet's), got {got!r}"
            )
    if model.confidence_input:
        raise ConfigError(
            "model.confidence_input: the ONNX export has no confidence input; export a "
            "LiftNet trained without it (the bundled one)"
        )
    if model.scale not in liftnet.SCALES:
        raise ConfigError(f"model.scale: expected one of {liftnet.SCALES}, got {model.scale!r}")


class _Graph:
    """Nodes and constants of one ONNX graph; `op` returns its (single) output's name."""

    def __init__(self, onnx):
        self.onnx, self.nodes, self.inits = onnx, [], []

    def const(self, value, dtype=np.float32) -> str:
        name = f"const{len(self.inits)}"
        self.inits.append(self.onnx.numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, **attrs) -> str:
        out = f"{op_type.lower()}{len(self.nodes)}"
        self.nodes.append(self.onnx.helper.make_node(op_type, list(inputs), [out], **attrs))
        return out

    def weight(self, name: str, value) -> str:
        self.inits.append(
            self.onnx.numpy_helper.from_array(np.ascontiguousarray(value, np.float32), name)
        )
        return name

    # Shorthands of the ops the formulas use.
    def gather(self, x: str, index, axis: int) -> str:
        return self.op("Gather", x, self.const(index, np.int64), axis=axis)

    def slice(self, x: str, start: int, end: int, axis: int) -> str:
        i64 = lambda v: self.const([v], np.int64)
        return self.op("Slice", x, i64(start), i64(end), i64(axis))

    def unsqueeze(self, x: str, axis: int) -> str:
        return self.op("Unsqueeze", x, self.const([axis], np.int64))

    def normalize(self, v: str) -> str:
        """camera._normalize: v / sqrt(|v|^2 + 1e-12) over the last axis."""
        sq = self.op("ReduceSumSquare", v, axes=[-1], keepdims=1)
        return self.op("Div", v, self.op("Sqrt", self.op("Add", sq, self.const(_NORMALIZE_EPS))))

    def cross(self, a: str, b: str) -> str:
        """jnp.cross over the last axis of two (..., 3)."""
        yzx, zxy = [1, 2, 0], [2, 0, 1]
        first = self.op("Mul", self.gather(a, yzx, -1), self.gather(b, zxy, -1))
        second = self.op("Mul", self.gather(a, zxy, -1), self.gather(b, yzx, -1))
        return self.op("Sub", first, second)

    def dense(self, x: str, variables: dict, name: str) -> str:
        """flax.linen.Dense: x @ kernel + bias (Gemm of a 2-D x)."""
        kernel, bias = (np.asarray(variables[name][k]) for k in ("kernel", "bias"))
        return self.op(
            "Gemm", x, self.weight(f"{name}/kernel", kernel), self.weight(f"{name}/bias", bias)
        )


def _viewing_coordinates(g: _Graph, x2d: str, f: str, ray3: str, up: str) -> tuple[str, str, str]:
    """camera.viewing_coordinates: x2d (N, J, 2) px, f (N, 2), the rays (N, J, 3) = (r, 1), up
    (N, 3) -> q (N, J, 2), k (N, J, 1) and the frame transposed (N, 3, 3) (columns right, down,
    forward)."""
    root = skeleton.ROOT
    forward = g.normalize(g.gather(ray3, root, 1))  # (N, 3)
    # fallback = x_axis - (x_axis . forward) forward
    along_x = g.gather(forward, [0], -1)  # (N, 1)
    fallback = g.op("Sub", g.const([1.0, 0.0, 0.0]), g.op("Mul", along_x, forward))
    horizontal = g.cross(forward, up)
    sq = g.op("ReduceSumSquare", horizontal, axes=[-1], keepdims=1)
    sin = g.op("Sqrt", g.op("Add", sq, g.const(_NORMALIZE_EPS)))
    fallback_sin = camera._VIEW_FALLBACK_SIN
    gap = g.op("Sub", g.const(1.0), g.op("Div", sin, g.const(fallback_sin)))
    clipped = g.op("Max", gap, g.const(0.0))
    weight = g.op("Mul", g.const(fallback_sin), g.op("Mul", clipped, clipped))
    right = g.normalize(g.op("Add", horizontal, g.op("Mul", weight, fallback)))
    down = g.cross(forward, right)
    columns = [g.unsqueeze(v, 2) for v in (right, down, forward)]
    view_t = g.op("Concat", *columns, axis=2)  # (N, 3, 3): view_t[n, :, i] is row i
    depth = g.op("MatMul", ray3, g.slice(view_t, 2, 3, 2))  # (N, J, 1): forward . (r_j, 1)
    k = g.op("Max", depth, g.const(camera._MIN_VIEW_DEPTH))
    # The lateral coordinates from the offsets to the root's ray, (r_j - r_0, 0) =
    # (x_j - x_0) / f: the same value as right, down . (r_j, 1) (the frame looks along r_0),
    # without their cancellation in float32 (|r| ~ 1 against offsets ~ 0.01 through a long
    # lens), which the MLP amplifies into the depths.
    offsets = g.op("Div", g.op("Sub", x2d, g.slice(x2d, skeleton.ROOT, skeleton.ROOT + 1, 1)),
                   g.unsqueeze(f, 1))  # fmt: skip
    lateral = g.op("MatMul", offsets, g.slice(g.slice(view_t, 0, 2, 1), 0, 2, 2))  # (N, J, 2)
    q = g.op("Div", lateral, k)
    return q, k, view_t


def _graph(g: _Graph, model: liftnet.LiftNet, variables: dict) -> str:
    """The nodes of the lift; returns the output's name (module docstring)."""
    root, num_joints = skeleton.ROOT, model.num_joints
    x2d, f, c, R, t = INPUT_NAMES
    # camera.rays and the rays (r, 1) of camera_frame_pose / back_project.
    r = g.op("Div", g.op("Sub", x2d, g.unsqueeze(c, 1)), g.unsqueeze(f, 1))  # (N, J, 2)
    ray3 = g.op("Pad", r, g.const([0, 0, 0, 0, 0, 1], np.int64), g.const(1.0))  # (N, J, 3)
    up = g.gather(R, camera.WORLD_UP_AXIS, 2)  # camera.up_in_camera: (N, 3)
    q, k, view_t = _viewing_coordinates(g, x2d, f, ray3, up)

    # liftnet.invariant_features: the normalised viewing-frame 2D (normalization.pose_scale
    # and normalize_2d), the root's slot carrying gravity in the view, log sigma.
    centred = g.op("Sub", q, g.slice(q, root, root + 1, 1))  # (N, J, 2)
    norms = g.op("Sqrt", g.op("ReduceSumSquare", centred, axes=[-1], keepdims=1))
    sigma = g.op("ReduceMean", norms, axes=[1], keepdims=1)  # (N, 1, 1)
    shape2d = g.op("Div", centred, g.op("Add", sigma, g.const(_NORM2D_EPS)))
    up_view = g.slice(g.op("MatMul", g.unsqueeze(up, 1), view_t), 1, 3, 2)  # (N, 1, 2)
    rows = [g.slice(shape2d, 0, root, 1), up_view, g.slice(shape2d, root + 1, num_joints, 1)]
    shape2d = g.op("Concat", *(rows if root > 0 else rows[1:]), axis=1)
    flat = g.op("Reshape", shape2d, g.const([0, 2 * num_joints], np.int64))
    log_sigma = g.op("Log", g.op("Add", g.op("Squeeze", sigma, g.const([2], np.int64)),
                                 g.const(_SIGMA_EPS)))  # fmt: skip
    features = g.op("Concat", flat, log_sigma, axis=1)  # (N, 2J + 1)
    factor = g.op("Div", g.slice(k, root, root + 1, 1), k)  # (N, J, 1) k_0 / k_j

    # LiftNet.outputs: Dense(dim_l) -> residual blocks -> head, LeakyReLU between.
    act = lambda h: g.op("LeakyRelu", h, alpha=float(model.negative_slope))
    h = act(g.dense(features, variables, "embed"))
    for i in range(model.num_blocks):
        inner = act(g.dense(h, variables, f"block{i}_fc1"))
        h = g.op("Add", h, act(g.dense(inner, variables, f"block{i}_fc2")))
    outputs = g.unsqueeze(g.dense(h, variables, "head"), 2)  # (N, J, 1)

    # liftnet.depths_from_outputs (first lift: no root depth given).
    o = outputs
    bound = float(model.max_depth_offset)
    if bound > 0.0:
        o = g.op("Mul", g.const(bound), g.op("Tanh", g.op("Div", o, g.const(bound))))
    not_root = np.ones((num_joints, 1), np.float32)
    not_root[root] = 0.0
    o = g.op("Mul", o, g.const(not_root))
    x = g.op("Add", g.const(1.0), g.op("Mul", sigma, o))
    floor = liftnet._LIFT_DEPTH_RATIO_FLOOR  # liftnet._soft_floor(x, floor)
    below = g.op("Exp", g.op("Sub", g.op("Div", g.op("Min", x, g.const(floor)), g.const(floor)),
                             g.const(1.0)))  # fmt: skip
    below = g.op("Mul", g.const(floor), below)
    rel = g.op("Where", g.op("Greater", x, g.const(floor)), x, below)
    rel = g.op("Mul", rel, factor)  # viewing-frame depth ratios -> camera-frame ones
    a_root = g.slice(outputs, root, root + 1, 1)  # (N, 1, 1)
    if model.scale == "free":
        log_bound = liftnet.FREE_LOG_DEPTH_BOUND
        log_depth = g.op("Tanh", g.op("Div", a_root, g.const(log_bound)))
        log_depth = g.op("Mul", g.const(log_bound), log_depth)
        d_root = g.op("Mul", g.const(liftnet.FREE_DEPTH_UNIT_MM), g.op("Exp", log_depth))
    else:
        inv_sigma = g.op("Div", g.const(1.0), g.op("Add", sigma, g.const(_SIGMA_EPS)))
        unit_pose = g.op("Mul", ray3, g.op("Mul", rel, inv_sigma))  # camera_frame_pose
        bones = g.op(
            "Sub",
            g.gather(unit_pose, skeleton.BONE_CHILDREN.astype(np.int64), 1),
            g.gather(unit_pose, skeleton.BONE_PARENTS.astype(np.int64), 1),
        )  # (N, 16, 3)
        sq = g.op("ReduceSumSquare", bones, axes=[-1], keepdims=1)
        lengths = g.op("Sqrt", g.op("Add", sq, g.const(_BONE_EPS)))
        mean_bone = g.op("ReduceMean", lengths, axes=[1], keepdims=1)  # (N, 1, 1)
        d_root = g.op(
            "Div", g.op("Mul", g.const(float(model.bone_length_mm)), inv_sigma), mean_bone
        )
        if model.scale_correction > 0.0:
            correction = g.op("Mul", g.const(float(model.scale_correction)),
                              g.op("Tanh", a_root))  # fmt: skip
            d_root = g.op("Mul", d_root, g.op("Exp", correction))
    depth = g.op("Mul", d_root, rel)  # (N, J, 1) mm

    # camera.back_project: Xc = (r z, z), X = R^T (Xc - t).
    xc = g.op("Mul", ray3, depth)
    return g.op("MatMul", g.op("Sub", xc, g.unsqueeze(t, 1)), R)


def liftnet_onnx(params: lifter.LiftNetParams | None = None):
    """The `onnx.ModelProto` of `lift(x2d, cam, params)` (module docstring: names, shapes;
    opset `OPSET`).

    Args:
      params: a `LiftNetParams` (`lifter.load_liftnet`); None: the bundled LiftNet.
    Raises:
      ConfigError: a LiftNet config the graph does not implement (`supported`).
      ImportError: the `onnx` package is not installed (the `onnx` extra).
    """
    onnx = _onnx()
    if params is None:
        params = lifter.load_liftnet()[0]
    model = params.module
    if not isinstance(model, liftnet.LiftNet):
        raise TypeError(f"params: expected the LiftNetParams of `load_liftnet`, got {model!r}")
    supported(model)
    g = _Graph(onnx)
    out = _graph(g, model, params.variables["params"])
    g.nodes.append(onnx.helper.make_node("Identity", [out], [OUTPUT_NAME]))
    j = model.num_joints
    shapes = {"x2d": (j, 2), "f": (2,), "c": (2,), "R": (3, 3), "t": (3,)}
    value = lambda name, shape: onnx.helper.make_tensor_value_info(
        name, onnx.TensorProto.FLOAT, [BATCH_DIM, *shape]
    )  # fmt: skip
    graph = onnx.helper.make_graph(
        g.nodes,
        "epoch_jax_liftnet",
        [value(name, shapes[name]) for name in INPUT_NAMES],
        [value(OUTPUT_NAME, (j, 3))],
        g.inits,
    )
    proto = onnx.helper.make_model(
        graph,
        opset_imports=[onnx.helper.make_opsetid("", OPSET)],
        producer_name="epoch_jax",
        doc_string=(
            "epoch_jax.lift: x2d (N, J, 2) px, f, c (N, 2) px, R (N, 3, 3), t (N, 3) mm "
            "(Xc = R X + t) -> pose3d (N, J, 3) world mm, float32"
        ),
    )
    # IR version 8 (onnxruntime >= 1.10 reads it) instead of the newest the onnx package
    # writes, which older runtimes refuse.
    proto.ir_version = 8
    onnx.checker.check_model(proto, full_check=True)
    return proto


def check_out(path: str | os.PathLike) -> Path:
    """`path` as a `Path` if a file can be written there (its folder exists, it is not a
    folder), else `ConfigError`."""
    path = Path(path)
    if not path.parent.is_dir():
        raise ConfigError(f"out: the folder {str(path.parent)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"out: {str(path)!r} is a folder; give the .onnx file's path")
    return path


def export_onnx(
    path: str | os.PathLike, params: lifter.LiftNetParams | None = None
) -> dict[str, Any]:
    """Write `liftnet_onnx(params)` to `path` (its folder must exist); returns a summary
    {"out", "bytes", "opset", "inputs", "outputs"} (names -> shapes, N the batch)."""
    path = check_out(path)
    proto = liftnet_onnx(params)
    path.write_bytes(proto.SerializeToString())
    dims = lambda v: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
    return {
        "out": str(path),
        "bytes": path.stat().st_size,
        "opset": OPSET,
        "inputs": {v.name: dims(v) for v in proto.graph.input},
        "outputs": {v.name: dims(v) for v in proto.graph.output},
    }
