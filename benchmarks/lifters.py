"""What the model-on-mocap benchmarks share (`benchmarks/cameras.py`, `benchmarks/bodies.py`):
their model flags, the runs and the bundle they score, the placed val poses, a noisy row's
floor, one row's mean metrics through the readers' batched lift (`lifter.lift_batches`),
and the JSON + PNG they write.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from epoch_jax import evaluation
from epoch_jax.data import mocap, render
from epoch_jax.geometry import camera
from epoch_jax.inference import lifter

METRICS = ("pa_mpjpe", "n_mpjpe", "mpjpe")


def load_poses(path: str, split: str, max_poses: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(N, 17, 3) placed world poses of the split (the mocap pipeline's placement) and the
    (N,) frame indices into the split they are (`max_poses` evenly spaced; 0: all)."""
    return load_labelled_poses(path, split, max_poses)[:2]


def load_labelled_poses(path: str, split: str | None, max_poses: int = 0):
    """`load_poses` (split None: every sequence of the file) and the (N,) motion label of
    each pose (the npz's per-sequence `label`, "" where it has none)."""
    mo = mocap.load_npz(path, split)
    placed = render.place_sequences(mo.poses, mo.seq_index, centre_xy=(0.0, 0.0), mode="range")
    n = placed.shape[0]
    pick = np.arange(n)
    if max_poses and max_poses < n:
        pick = np.linspace(0, n - 1, max_poses).round().astype(np.int64)
    per_seq = mo.label if mo.label.size else np.full(mo.num_sequences, "")
    return placed[pick], pick, per_seq[mo.seq_index][pick].astype(str)


def noisy_ray_floor(row: dict) -> float:
    """Mean PA-MPJPE (mm) of the true depths back-projected along the row's (noisy) rays: the
    error of a lifter that keeps the exact reprojection of noisy 2D."""
    y3d = jnp.asarray(row["y3d"])
    oracle = camera.back_project(jnp.asarray(row["x2d"]), camera.depth(y3d, row["cam"]), row["cam"])
    return round(float(np.mean(evaluation.pose_metrics(oracle, y3d)["pa_mpjpe"])), 2)


def score_row(params, row: dict, batch: int) -> dict[str, float]:
    """Mean metrics (mm) of one model on one row ({"x2d": (N, 17, 2), "cam": (N,) Camera,
    "y3d": (N, 17, 3)}, optionally "conf": (N, 17) per-joint confidences)."""
    n = int(row["x2d"].shape[0])
    if n == 0:
        return {k: float("nan") for k in METRICS}
    conf = row.get("conf")
    pred = lifter.lift_batches(params, row["x2d"], row["cam"], min(batch, n), conf=conf)
    per = evaluation.pose_metrics(pred, row["y3d"])
    return {k: float(np.mean(np.asarray(per[k], np.float64))) for k in METRICS}


def load_models(workdirs, bundled: bool) -> list[tuple[str, lifter.LiftNetParams, dict]]:
    """[(label, params, description)] of the runs (label: the folder's name) and the bundle."""
    out, labels = [], set()
    for w in workdirs:
        params, meta = lifter.load_liftnet(w)
        label = Path(w).resolve().name
        if label in labels:
            label = str(w)
        labels.add(label)
        out.append(
            (
                label,
                params,
                {
                    "workdir": str(w),
                    "step": meta["step"],
                    "camera_input": meta["model_config"]["camera_input"],
                },
            )
        )
    if bundled:
        params, meta = lifter.load_liftnet()
        info = {
            "workdir": meta["workdir"],
            "step": meta["step"],
            "camera_input": meta["model_config"]["camera_input"],
        }
        out.append(("bundled", params, info))
    return out


def model_arguments(ap: argparse.ArgumentParser, outputs: str) -> None:
    """The flags every model-on-mocap benchmark shares (this one and bodies.py)."""
    ap.add_argument("--workdir", action="append", default=[], help="LiftNet run (repeatable)")
    ap.add_argument("--bundled", action="store_true", help="also the packaged model")
    ap.add_argument("--data", default="../shared/data/cmu_mocap17_dev.npz", help="mocap npz")
    ap.add_argument("--split", default="val")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-poses", type=int, default=0, help="evenly spaced subset (0: all)")
    ap.add_argument("--batch", type=int, default=512, help="poses per jitted lift")
    ap.add_argument("--out", default="", help=f"folder for {outputs}")


def check_model_arguments(ap: argparse.ArgumentParser, args) -> None:
    if not args.workdir and not args.bundled:
        ap.error("expected at least one model: --workdir=RUN and/or --bundled")
    if args.batch < 1 or args.max_poses < 0:
        ap.error("--batch: expected >= 1; --max-poses: expected >= 0")


def write_results(out: str, stem: str, results: dict, plot_fn) -> None:
    """`out/<stem>.json` and `out/<stem>.png` (`plot_fn(path, results)`)."""
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{stem}.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    plot_fn(os.path.join(out, f"{stem}.png"), results)
