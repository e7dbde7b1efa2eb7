"""Adam (what `video_refine` uses) vs optax.lbfgs on one clip (issue 32: "L-BFGS or Adam, your
measured choice"): the final loss, PA-MPJPE and acceleration error per iteration count, with
the camera given (one restart), each timed after its compilation.

    PYTHONPATH=. .venv/bin/python benchmarks/video_optimizers.py

The clip: tests/test_video_refine.py's (CMU 07_11 from the committed excerpt, 53 frames at 20
fps, through a 70 deg camera 4.3 m away, 6 deg pitch, 1.5 deg roll, 1.3 m high, 0.6%-of-height
2D noise). L-BFGS runs the same two stages (2D-lift contacts, then 3D ones) with optax's
zoom line search, through `video_refine._solve`'s place.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_video_refine as clip_def  # the test's clip, camera and metrics

from epoch_jax.geometry import camera
from epoch_jax.inference import video_refine
from epoch_jax.objectives import metrics


def solve_lbfgs(theta0, data, given, fixed, contact0, weights, groups, steps, fps):
    """`video_refine._solve` with optax.lbfgs in place of Adam."""
    ancestry = video_refine._ancestry()
    opt = optax.lbfgs()

    def loss(theta, contact):
        return video_refine._loss(
            theta, data, given, fixed, contact, groups, ancestry, fps, weights
        )

    def stage(theta, contact, n):
        fn = lambda th: loss(th, contact)[0]
        value_and_grad = optax.value_and_grad_from_state(fn)

        def step(carry, _):
            th, st = carry
            value, grad = value_and_grad(th, state=st)
            upd, st = opt.update(grad, st, th, value=value, grad=grad, value_fn=fn)
            return (optax.apply_updates(th, upd), st), None

        (theta, _), _ = jax.lax.scan(step, (theta, opt.init(theta)), None, length=n)
        return theta

    theta = stage(theta0, contact0, steps // 2)
    contact = video_refine._contacts_3d(loss(theta, contact0)[1][1], fps, data["floor_on"])
    theta = stage(theta, contact, steps - steps // 2)
    return video_refine._solution(theta, contact, loss, data, given, fixed, groups, ancestry)


def main() -> list[dict]:
    poses = clip_def._walk()
    cam = clip_def._camera(poses)
    x2d = np.asarray(camera.project(poses, cam), np.float32)
    hpx = float(np.median(np.ptp(x2d[..., 1], axis=-1)))
    rng = np.random.default_rng(0)
    x2d = x2d + 0.006 * hpx * rng.standard_normal(x2d.shape).astype(np.float32)
    conf = np.full(x2d.shape[:2], 0.9, np.float32)
    given = clip_def.GIVEN
    adam, rows = video_refine._solve, []
    # Distinct step counts: each is a new static argument, so each compiles its own solver.
    for name, fn, steps in (
        ("adam", adam, 300),
        ("adam", adam, 600),
        ("lbfgs", solve_lbfgs, 50),
        ("lbfgs", solve_lbfgs, 100),
        ("lbfgs", solve_lbfgs, 200),
    ):
        video_refine._solve = fn
        try:
            args = (x2d[:, None], conf[:, None], clip_def.SIZE)
            video_refine.refine_video(*args, fps=20.0, steps=steps, **given)  # compile
            t0 = time.perf_counter()
            res = video_refine.refine_video(*args, fps=20.0, steps=steps, **given)
            seconds = time.perf_counter() - t0
        finally:
            video_refine._solve = adam
        pw = res.pose_world[:, 0]
        weights = video_refine.WEIGHTS
        row = {
            "optimizer": name,
            "steps": steps,
            "seconds": round(seconds, 3),
            "loss": round(sum(weights[k] * v for k, v in res.terms.items()), 4),
            "pa_mpjpe": round(float(np.mean(metrics.pa_mpjpe(pw, poses))), 2),
            "accel": round(
                float(np.linalg.norm(clip_def._accel(pw) - clip_def._accel(poses), axis=-1).mean()),
                2,
            ),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
