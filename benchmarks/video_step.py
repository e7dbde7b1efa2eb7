"""One step of the video refinement (issue 32): the loss and its gradient on a long clip.

    PYTHONPATH=. .venv/bin/python benchmarks/video_step.py [--frames=10000] [--rounds=5] \\
        [--baseline=/path/to/another/checkout]

`refine_video` runs `video_refine.STEPS` Adam steps of `_loss`'s gradient over every frame
and joint, so at 10,000 frames this step is most of `lift_video`'s refinement. The clip is
random (the step's cost does not depend on the values): one person, the bone groups of the
default symmetric skeleton, every parameter of the camera free. `--baseline` runs the same
measurement with another checkout's package in a fresh process, alternating with this one
`--rounds` times (the machine is shared: compare the medians side by side); `--xla_flags`
sets this side's XLA_FLAGS (with `--baseline` set to this checkout: a flag's effect). The
step is jitted with the solve's compiler options (`video_refine._solver`: XLA:CPU's YNN
fusions off), or XLA's defaults with `--ynn` (this side only). Prints
one JSON line per run and a summary line with the medians in ms per step.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

_CHILD = """
import json, sys, time
import numpy as np, jax
from epoch_jax.inference import video_refine as vr
T, n, ynn = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
rng = np.random.default_rng(0)
f32 = np.float32
groups = vr._bone_groups(True)
G = int(groups.max()) + 1
theta = {
    "root_uv": rng.normal(size=(T, 1, 2)).astype(f32),
    "root_logz": np.full((T, 1), np.log(5000.0), f32),
    "dirs": rng.normal(size=(T, 1, 16, 3)).astype(f32),
    "loglen": np.full((1, G), 5.5, f32),
    "cam": {"logf": f32(np.log(1500.0)), "pitch": f32(0.1), "roll": f32(0.0), "height_m": f32(1.5)},
}
data = {
    "x2d": (rng.normal(size=(T, 1, 17, 2)) * 100 + 500).astype(f32),
    "w2d": np.ones((T, 1, 17), f32), "c": np.array([960.0, 540.0], f32), "uv_unit": f32(22.0),
    "sigma_px": np.full(1, 5.0, f32), "valid_w": np.ones((T, 1), f32),
    "frame_w": np.ones((T, 1), f32), "link": np.ones((T, 1), f32), "height": np.ones(1, f32),
    "has_height": np.zeros(1, bool),
    "scale_free": np.bool_(False), "floor_on": np.bool_(True),
    "dirs_lift": rng.normal(size=(T, 1, 16, 3)).astype(f32), "f0": f32(1500.0),
    "loglen0": np.full((1, G), 5.5, f32),
}
given = {"f": f32(1500.0), "pitch": f32(0.0), "roll": f32(0.0), "height": f32(1600.0)}
fixed = {k: np.bool_(False) for k in given}
contact = np.full((T, 1, 2), 0.5, f32)
w = {k: f32(v) for k, v in vr.WEIGHTS.items()}
anc = vr._ancestry()
loss = lambda th: vr._loss(th, data, given, fixed, contact, groups, anc, f32(20.0), w)[0]
# The solve's own compiler options (video_refine._solver), where this checkout has them.
try:
    from epoch_jax.runtime import xla_options
    opts = {} if ynn else xla_options.without_ynn_fusions()
except ImportError:
    opts = {}
grad = jax.jit(jax.grad(loss), compiler_options=opts)
jax.block_until_ready(grad(theta))
times = []
for _ in range(n):
    t0 = time.perf_counter()
    jax.block_until_ready(grad(theta))
    times.append(time.perf_counter() - t0)
print(json.dumps({"ms_per_step": 1000 * float(np.median(times))}))
"""


def _run(
    checkout: Path, frames: int, reps: int, xla_flags: str | None = None, ynn: bool = False
) -> float:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(frames), str(reps), str(int(ynn))],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["ms_per_step"]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--reps", type=int, default=20, help="timed steps per run")
    parser.add_argument("--baseline", default=None, help="another checkout, alternated")
    parser.add_argument("--xla_flags", default=None, help="XLA_FLAGS of this side only")
    parser.add_argument(
        "--ynn", action="store_true", help="this side keeps XLA:CPU's YNN fusions (the default)"
    )
    args = parser.parse_args(argv)
    sides = [("this", Path(__file__).resolve().parents[1])]
    if args.baseline:
        sides.insert(0, ("baseline", Path(args.baseline).resolve()))
    results = {name: [] for name, _ in sides}
    for r in range(args.rounds):
        for name, path in sides:
            this = name == "this"
            ms = _run(
                path, args.frames, args.reps, args.xla_flags if this else None, args.ynn and this
            )
            results[name].append(ms)
            print(json.dumps({"round": r, "side": name, "frames": args.frames, "ms": round(ms, 2)}))
    t = time.strftime("%H:%M:%S")
    summary = {
        "frames": args.frames,
        "median_ms": {k: round(sorted(v)[len(v) // 2], 2) for k, v in results.items()},
        "load_average_end": round(os.getloadavg()[0], 2),
        "time": t,
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
