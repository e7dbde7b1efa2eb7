"""How long `lift_video` takes end to end on long clips, and how big its skeleton video is.

    python benchmarks/lift_video_speed.py [--frames=300,3000,10000] [--no_video] [--per_frame]
        [--baseline=/path/to/another/checkout] [--rounds=N] [--profile=DIR] [--npz=PATH]
        [--compile_cache=cold|warm|off]

A COCO keypoint results file of `--frames` frames (the dev mocap, ../shared/data, or `--npz`,
its frames repeated to the length, walking 7 m in front of `camera.from_image_size`'s camera
for a 1920 x 1080 frame: a perfect detector's keypoints), then

    python -m epoch_jax.apps.lift_video kp.json --image_size=1920,1080 --out=DIR --bvh --glb

in a fresh process (import, the bundled LiftNet's compile, reading, lifting, the files and
the skeleton video), timed from outside: wall seconds and the CPU seconds of the process and
its children (ffmpeg), which a shared machine's load changes less. `--no_video` adds the run
without the skeleton video, `--per_frame` the runs with `--no_refine` (the refinement is on
by default). `--baseline=CHECKOUT` runs the same commands with that
checkout's package first (PYTHONPATH), so that before and after are measured side by side
on the same machine; `--rounds=N` repeats the whole list N times, reversed in every other
round (before, after, after, before, ...: a drift in the machine's speed favours neither).
`--compile_cache`: each run starts with an empty compilation cache (`cold`, the default: a
first run), after an untimed run of the same command (`warm`: any later run on a clip of
that length; with `--rounds`, that untimed run only in the first round), or without one
(`off`); a baseline without the cache ignores it.
`--profile=DIR` runs each command under cProfile and writes DIR/<label>_<frames>.txt (the
30 costliest functions by cumulative time). Prints one JSON line per run: label, frames,
video (on/off), seconds, the mp4's bytes, bytes per frame, the mp4's frame size and the
load average (1 min) at the run's end.
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from epoch_jax.geometry import camera, keypoints

REPO = Path(__file__).resolve().parents[1]
DEV_NPZ = REPO.parent / "shared" / "data" / "cmu_mocap17_dev.npz"
SIZE = (1920, 1080)
DISTANCE_MM = 7000.0


def keypoint_file(path: Path, n: int, npz: Path) -> Path:
    """A COCO results JSON of n frames (module docstring)."""
    with np.load(npz) as data:
        poses = data["poses"].astype(np.float64)
    poses = np.concatenate([poses] * (n // len(poses) + 1))[:n]
    # Each frame's pelvis placed DISTANCE_MM in front of the camera (the camera looks along +y),
    # heights kept: the walk's own wanderings would leave the frame over 10,000 frames.
    poses = poses - poses[:, :1] * np.array([1.0, 1.0, 0.0]) + np.array([0.0, DISTANCE_MM, 0.0])
    cam = camera.from_image_size(*SIZE)
    kp = np.asarray(camera.project(keypoints.coco17_from_h36m(poses), cam), np.float64)
    entries = []
    for t in range(n):
        flat = np.concatenate([kp[t], np.full((17, 1), 0.9)], axis=1).ravel()
        entries.append(
            {"image_id": t, "category_id": 1, "keypoints": np.round(flat, 2).tolist(), "score": 0.9}
        )
    path.write_text(json.dumps(entries))
    return path


def run_one(
    label,
    package_root,
    kp: Path,
    n: int,
    video: bool,
    out: Path,
    profile,
    refine=True,
    cache="cold",
):
    argv = [str(kp), f"--image_size={SIZE[0]},{SIZE[1]}", f"--out={out}", "--bvh", "--glb"]
    if not video:
        argv.append("--no_video")
    if not refine:
        argv.append("--no_refine")
    prof = None
    cmd = [sys.executable]
    if profile is not None:
        prof = profile / f"{label}_{n}{'' if video else '_novideo'}.prof"
        cmd += ["-m", "cProfile", "-o", str(prof)]
    cmd += ["-m", "epoch_jax.apps.lift_video", *argv]
    env = {**os.environ, "PYTHONPATH": str(package_root), "TQDM_DISABLE": "1"}
    # The commands' compilation cache (epoch_jax.runtime.compile_cache): a fresh folder per
    # run ("cold": a first run), the same after an untimed run of the same command ("warm":
    # every later run of a clip of that length), or none ("off").
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["EPOCH_JAX_COMPILE_CACHE"] = (
        "off" if cache == "off" else str(out.parent / f"xla_{out.name}")
    )
    if cache == "cold":  # empty, also in a later round
        shutil.rmtree(env["EPOCH_JAX_COMPILE_CACHE"], ignore_errors=True)
    if cache == "warm" and not Path(env["EPOCH_JAX_COMPILE_CACHE"]).exists():  # once per folder
        subprocess.run([sys.executable, "-m", "epoch_jax.apps.lift_video", *argv],
                       cwd=package_root, env=env, capture_output=True, check=True)  # fmt: skip
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, cwd=package_root, env=env, capture_output=True, text=True)
    seconds, c1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"{label}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    mp4 = out / "skeleton.mp4"
    row = {"label": label, "frames": n, "video": video, "refine": refine, "cache": cache,
           "seconds": round(seconds, 2), "cpu_s": round(cpu, 2)}  # fmt: skip
    if mp4.is_file():
        cap = cv2.VideoCapture(str(mp4))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        cap.release()
        size = mp4.stat().st_size
        row.update(mp4_bytes=size, bytes_per_frame=round(size / n), mp4_size=f"{w}x{h}")
    if prof is not None:
        with open(prof.with_suffix(".txt"), "w") as f:
            pstats.Stats(str(prof), stream=f).sort_stats("cumulative").print_stats(30)
    return row


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="300,3000,10000")
    parser.add_argument("--no_video", action="store_true", help="also run with --no_video")
    parser.add_argument(
        "--per_frame", action="store_true", help="also run with --no_refine (and --no_video)"
    )
    parser.add_argument("--baseline", default=None, help="another checkout, run first")
    parser.add_argument(
        "--rounds", type=int, default=1, help="run the commands this many times, alternating"
    )
    parser.add_argument("--profile", default=None, help="a folder for cProfile reports")
    parser.add_argument("--npz", default=str(DEV_NPZ), help="H36M-17 mocap npz (poses)")
    parser.add_argument(
        "--compile_cache", default="cold", choices=("cold", "warm", "off"),
        help="the commands' compilation cache: empty, filled by an untimed run, or none",
    )  # fmt: skip
    args = parser.parse_args(argv)
    profile = Path(args.profile) if args.profile else None
    if profile is not None:
        profile.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(v) for v in args.frames.split(",")):
            kp = keypoint_file(Path(tmp) / f"kp_{n}.json", n, Path(args.npz))
            runs = [("after", REPO, True, True)]
            if args.no_video:
                runs.append(("after", REPO, False, True))
            if args.per_frame:
                runs += [("after", REPO, True, False)]
                runs += [("after", REPO, False, False)] if args.no_video else []
            if args.baseline:  # the same runs with the other checkout, first
                base = Path(args.baseline).resolve()
                runs = [("before", base, video, refine) for _, _, video, refine in runs] + runs
            for r in range(args.rounds):
                # ABBA: each side first in every other round (a machine whose speed drifts
                # favours neither)
                for label, root, video, refine in runs if r % 2 == 0 else runs[::-1]:
                    out = Path(tmp) / f"out_{label}_{n}_{video}_{refine}"
                    cache = args.compile_cache
                    row = run_one(label, root, kp, n, video, out, profile, refine, cache)
                    row["load"] = round(os.getloadavg()[0], 2)
                    print(json.dumps(row), flush=True)
                    rows.append(row)
    return rows


if __name__ == "__main__":
    main()
