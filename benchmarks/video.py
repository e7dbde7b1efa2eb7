"""Video benchmark (issue 32, item 5): held-out motion filmed by random phone-like cameras,
per-frame lift vs `epoch_jax.refine_video`.

    .venv/bin/python benchmarks/video.py [--data=../shared/data/cmu_mocap17_dev.npz] \\
        [--clips=18] [--frames=100] [--seed=0] [--out=DIR]

Without `--data`: the dev mocap beside the checkout, else (a fresh clone) the committed
excerpt tests/data/cmu_mocap17_excerpt.npz, whose 12 walks are val clips only.
`--liftnet=WORKDIR`: the LiftNet to lift with. The bundled weights trained on every sequence
of the dev mocap, these clips included; held-out figures need the bundle's held-out twin (its
two stages with `--config.data.split.train=train` on `bodies.py --make-holdout`'s file:
epoch_jax/pretrained/MODEL_CARD.md).

Clips: the val split (subject 7, walking) and the unseen motion of `bodies.py
--make-holdout` (`bodies.UNSEEN_MOTION`: sitting, bending, washing), windows of up to
`--frames` frames at the file's 20 fps, alternating val / unseen. Each through its own random
camera: field of view 50-80 deg across the image's long side, 1.0-1.8 m above the ground
(`floor_z`), pitch -15..+10 deg (> 0 looks down), roll N(0, 2 deg),
2.5-7 m from the clip's mean root, any azimuth, portrait (1080 x 1920) and landscape
(1920 x 1080) alternating. 2D by the detector route: the COCO-17 keypoints of the 3D poses
(`keypoints.coco17_from_h36m`) projected, plus isotropic noise of 0.6% of the person's height
in the image, 2% of the keypoints given low confidence (filled), then
`in_the_wild.convert_coco17` as `lift_video` does.

Methods: `per_frame` (LiftNet under the assumed camera, `lift_video` without `--refine`),
`refined` (`refine_video`, camera unknown), `refined_height` (the true stature given); with
`--true_camera` also `per_frame_true_camera` (LiftNet given the true camera) and
`refined_true_camera` (`refine_video` with the true field of view, pitch, roll and height).
Metrics per clip, then the mean over clips (medians for the camera errors):
- pa_mpjpe (mm, per frame);
- world_vs (mm): root-relative, one rotation about the vertical and one scale per clip (the
  least-squares fit to the truth); world_v: the rotation only (no scale);
- lean_deg: the angle between the predicted and true spine (pelvis -> thorax) after the
  clip's rotation about the vertical;
- accel (mm/frame^2): |second difference of the root-relative joints - the truth's|, after
  world_v's rotation about the vertical (the method's world and the truth's differ by the
  camera's azimuth, which would turn the accelerations too);
- slide (mm/frame): the horizontal step of a foot on the frames where the true foot is in
  contact (its step under 5 mm and its height within 30 mm of its lowest), in the method's
  world; bone_std (mm): the std over frames of each bone's length, mean over bones;
- focal_err_pct, pitch_err_deg, roll_err_deg, height_err_mm: the camera values (the
  per-frame lift's are the assumption: the image diagonal, level, 1.6 m);
- s_per_1000: refinement seconds per 1,000 frames of each clip (the restarts' lifts included;
  the first clip of each padded length compiles), and `timing_1000`: a 1,000-frame clip of
  one person (a walk played back and forth) refined twice, the second call timed.
A moving-camera clip (the camera pans 25 deg over the clip) is run last: the refinement
should refuse it (a warning, the per-frame result). Means and medians are given over all
clips and over the val (walking) and unseen (climbing, sitting, bending) clips apart.

Prints one JSON line per clip and method, then the means and a markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bodies

from epoch_jax.data import cameras, mocap
from epoch_jax.geometry import camera, keypoints, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import in_the_wild, lifter, video_refine
from epoch_jax.objectives import metrics

FPS = 20.0
_ROOT = Path(__file__).resolve().parents[1]
DEV_NPZ = _ROOT.parent / "shared" / "data" / "cmu_mocap17_dev.npz"
EXCERPT_NPZ = _ROOT / "tests" / "data" / "cmu_mocap17_excerpt.npz"  # CMU 07, committed
SIZES = ((1920, 1080), (1080, 1920))
NOISE = 0.006  # of the person's height in px
LOW_CONF_SHARE = 0.02


def clips(path: str, n: int, frames: int) -> list[tuple[str, np.ndarray]]:
    """[(name, (T, 17, 3) world mm)]: val and unseen windows alternating (module docstring)."""
    mo = mocap.load_npz(path, None)
    val, unseen = [], []
    for name, a, m, split in zip(mo.seq_name, mo.seq_start, mo.seq_len, mo.split, strict=True):
        seq = mo.poses[a : a + m]
        if split == "val":
            val.append((str(name), seq[:frames]))
        elif name in bodies.UNSEEN_MOTION:
            for k in range(0, m - frames + 1, frames):
                unseen.append((f"{name}@{k}", seq[k : k + frames]))
    out = []
    for i in range(max(len(val), len(unseen))):
        out += [lst[i] for lst in (val, unseen) if i < len(lst)]
    return out[:n]


def floor_z(poses: np.ndarray) -> float:
    """The z (mm) of the ground under a clip's (T, 17, 3) world poses, the lowest floor the
    person stands on (the one a phone's filmer stands on; the person may climb above it): the
    lower ankle's 5th percentile less the ankle joint's height over a floor
    (`video_refine.ANKLE_MM`, measured on this dev set's still ankles)."""
    lower = poses[:, list(video_refine.FEET), 2].min(-1)
    return float(np.percentile(lower, 5.0)) - video_refine.ANKLE_MM


def random_camera(rng, poses: np.ndarray, k: int, pan_deg: float = 0.0):
    """A phone-like camera (module docstring): (Camera (T,) or (), image size, truth dict)."""
    W, H = SIZES[k % 2]
    fov = rng.uniform(50.0, 80.0)
    f = max(W, H) / 2.0 / math.tan(math.radians(fov) / 2.0)
    height, pitch = rng.uniform(1000.0, 1800.0), rng.uniform(-15.0, 10.0)
    roll, dist, az = rng.normal(0.0, 2.0), rng.uniform(2500.0, 7000.0), rng.uniform(0, 2 * np.pi)
    root = poses[:, 0].mean(0)
    # The height is above the ground: the mocap's z = 0 need not be it (CMU 01_08, a
    # playground, has its z = 0 on a platform 1 m above the ground).
    height_z = height + floor_z(poses)
    T = len(poses)
    pans = np.radians(np.linspace(-pan_deg / 2, pan_deg / 2, T)) if pan_deg else np.zeros(1)
    centre = np.array([root[0] - dist * math.sin(az), root[1] - dist * math.cos(az), height_z])
    fwd = np.stack([np.sin(az + pans), np.cos(az + pans), np.zeros_like(pans)], -1)
    fwd[:, 2] = -math.tan(math.radians(pitch))
    R, t = cameras.look_at(
        np.repeat(centre[None], len(pans), 0),
        centre + fwd * 1000.0,
        roll=np.full(len(pans), math.radians(roll)),
    )
    if not pan_deg:
        R, t = R[0], t[0]
    cam = Camera(
        np.full(2, f, np.float32),
        np.asarray([W / 2, H / 2], np.float32),
        R.astype(np.float32),
        t.astype(np.float32),
    )
    truth = {"focal": f, "pitch": pitch, "roll": roll, "height": height, "fov": fov}
    return cam, (W, H), truth


def detector_2d(rng, poses: np.ndarray, cam: Camera):
    """COCO-17 by the detector route -> `H36MKeypoints` (module docstring)."""
    coco = np.asarray(camera.project(keypoints.coco17_from_h36m(poses), cam), np.float32)
    hpx = np.median(np.ptp(coco[..., 1], axis=-1))
    coco = coco + NOISE * hpx * rng.standard_normal(coco.shape).astype(np.float32)
    conf = np.where(rng.random(coco.shape[:2]) < LOW_CONF_SHARE, 0.1, 0.9).astype(np.float32)
    return in_the_wild.convert_coco17(coco, conf, keypoints.DEFAULT_MIN_CONF)


def _yaw_scale(pred: np.ndarray, gt: np.ndarray, scale: bool):
    """Root-relative (T, 17, 3): the rotation about z (and scale) fitting pred to gt."""
    p, g = pred - pred[:, :1], gt - gt[:, :1]
    a = np.sum(p[..., 0] * g[..., 0] + p[..., 1] * g[..., 1])
    b = np.sum(p[..., 0] * g[..., 1] - p[..., 1] * g[..., 0])
    th = math.atan2(b, a)
    c, s = math.cos(th), math.sin(th)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    q = p @ Rz.T
    k = float(np.sum(q * g) / np.sum(q * q)) if scale else 1.0
    return q * k, g


def _gt_contact(gt: np.ndarray) -> np.ndarray:
    feet = gt[:, list(video_refine.FEET)]
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    low = feet[1:, :, 2] < feet[..., 2].min(0) + 30.0
    return (step < 5.0) & low


def score(pred: np.ndarray, gt: np.ndarray) -> dict:
    """The pose metrics of one clip (module docstring)."""
    out = {"pa_mpjpe": float(np.mean(np.asarray(metrics.pa_mpjpe(pred, gt))))}
    for name, sc in (("world_vs", True), ("world_v", False)):
        q, g = _yaw_scale(pred, gt, sc)
        out[name] = float(np.linalg.norm(q - g, axis=-1).mean())
    q, g = _yaw_scale(pred, gt, False)
    sp = q[:, skeleton.THORAX] - q[:, skeleton.ROOT]
    sg = g[:, skeleton.THORAX] - g[:, skeleton.ROOT]
    cos = np.sum(sp * sg, -1) / np.linalg.norm(sp, axis=-1) / np.linalg.norm(sg, axis=-1)
    out["lean_deg"] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
    d2 = lambda a: a[2:] - 2 * a[1:-1] + a[:-2]
    # In the frame of world_v (q, g: root-relative, turned about the vertical to the truth): the
    # method's world and the truth's differ by the camera's azimuth, which turns every vector.
    out["accel"] = float(np.linalg.norm(d2(q) - d2(g), axis=-1).mean())
    contact = _gt_contact(gt)
    feet = pred[:, list(video_refine.FEET)]
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    out["slide"] = float(step[contact].mean()) if contact.any() else float("nan")
    bones = np.linalg.norm(
        pred[:, skeleton.BONE_CHILDREN] - pred[:, skeleton.BONE_PARENTS], axis=-1
    )
    out["bone_std"] = float(bones.std(0).mean())
    return out


def camera_errors(values: dict, truth: dict) -> dict:
    return {
        "focal_err_pct": 100.0 * abs(values["focal"] / truth["focal"] - 1.0),
        "pitch_err_deg": abs(values["pitch"] - truth["pitch"]),
        "roll_err_deg": abs(values["roll"] - truth["roll"]),
        "height_err_mm": abs(values["height"] - truth["height"]),
    }


def run_clip(params, name, poses, k, seed, pan_deg=0.0, true_camera=False) -> list[dict]:
    rng = np.random.default_rng([seed, k])
    cam, size, truth = random_camera(rng, poses, k, pan_deg)
    h36m = detector_2d(rng, poses, cam)
    W, H = size
    assumed = in_the_wild.make_camera(size, None, 0.0, 0.0)
    pf = lifter.lift_batches(params, h36m.x2d, assumed, 128)
    rows = [
        {
            "clip": name,
            "method": "per_frame",
            "frames": len(poses),
            **score(pf, poses),
            **camera_errors(
                {"focal": float(np.hypot(W, H)), "pitch": 0.0, "roll": 0.0, "height": 1600.0}, truth
            ),
        }
    ]
    stature = float(
        bodies.stature_mm(
            np.median(
                np.linalg.norm(
                    poses[:, skeleton.BONE_CHILDREN] - poses[:, skeleton.BONE_PARENTS], axis=-1
                ),
                0,
            )[None]
        )[0]
    )
    methods = [("refined", {}), ("refined_height", {"person_height_mm": stature})]
    if true_camera:
        # The true camera handed over: the per-frame lift, and the refinement with it given
        # (`refine_video`'s fov_deg is across the image's width).
        rows.append(
            {
                "clip": name,
                "method": "per_frame_true_camera",
                "frames": len(poses),
                **score(lifter.lift_batches(params, h36m.x2d, cam, 128), poses),
            }
        )
        given = {
            "fov_deg": camera.fov_from_focal(W, truth["focal"]),
            "pitch_deg": truth["pitch"],
            "roll_deg": truth["roll"],
            "camera_height_mm": truth["height"],
        }
        methods.append(("refined_true_camera", given))
    for method, extra in methods:
        t0 = time.perf_counter()
        res = video_refine.refine_video(
            h36m.x2d[:, None],
            h36m.conf[:, None],
            size,
            filled=h36m.filled[:, None],
            fps=FPS,
            params=params,
            **extra,
        )
        seconds = time.perf_counter() - t0
        values = {
            "focal": res.focal_px,
            "pitch": res.pitch_deg,
            "roll": res.roll_deg,
            "height": res.height_mm,
        }
        rows.append(
            {
                "clip": name,
                "method": method,
                "frames": len(poses),
                **score(res.pose_world[:, 0], poses),
                **camera_errors(values, truth),
                "s_per_1000": 1000.0 * seconds / len(poses),
                "refined": bool(res.refined[0]),
                "camera_from": res.camera_from,
                "warnings": res.warnings,
            }
        )
    return rows


MEAN_KEYS = ("pa_mpjpe", "world_vs", "world_v", "lean_deg", "accel", "slide", "bone_std")
MEDIAN_KEYS = ("focal_err_pct", "pitch_err_deg", "roll_err_deg", "height_err_mm", "s_per_1000")


def summarise(rows: list[dict]) -> dict:
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        for group in ("val", "unseen"):
            rs = [r for r in rows if r["method"] == method and _group(r["clip"]) == group]
            if rs:
                s = {k: float(np.nanmean([r[k] for r in rs])) for k in MEAN_KEYS}
                s |= {k: float(np.nanmedian([r.get(k, np.nan) for r in rs])) for k in MEDIAN_KEYS}
                out[f"{method} ({group}, {len(rs)} clips)"] = s
        rs = [r for r in rows if r["method"] == method]
        summary = {k: float(np.nanmean([r[k] for r in rs])) for k in MEAN_KEYS}
        summary |= {k: float(np.nanmedian([r.get(k, np.nan) for r in rs])) for k in MEDIAN_KEYS}
        out[f"{method} (all, {len(rs)} clips)"] = summary
    return out


def _group(clip: str) -> str:
    return "unseen" if "@" in clip else "val"


def time_long_clip(params, poses: np.ndarray, frames: int = 1000, seed: int = 0) -> dict:
    """Seconds to refine `frames` frames of one person (a walk played back and forth), after a
    first call that compiles."""
    idx = np.concatenate([np.arange(len(poses)), np.arange(len(poses) - 2, 0, -1)])
    idx = np.resize(idx, frames)
    rng = np.random.default_rng([seed, 1000])
    cam, size, _ = random_camera(rng, poses[idx], 0)
    h36m = detector_2d(rng, poses[idx], cam)
    args = (h36m.x2d[:, None], h36m.conf[:, None], size)
    kw = {"filled": h36m.filled[:, None], "fps": FPS, "params": params}
    t0 = time.perf_counter()
    video_refine.refine_video(*args, **kw)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    video_refine.refine_video(*args, **kw)
    return {"frames": frames, "first_call_s": first, "seconds": time.perf_counter() - t0}


def markdown(summary: dict) -> str:
    keys = (*MEAN_KEYS, *MEDIAN_KEYS)
    lines = ["| method | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for method, s in summary.items():
        lines.append(f"| {method} | " + " | ".join(f"{s[k]:.1f}" for k in keys) + " |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help=f"default: {DEV_NPZ}, else {EXCERPT_NPZ}")
    ap.add_argument("--clips", type=int, default=18)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="")
    ap.add_argument(
        "--liftnet",
        default=None,
        help="a LiftNet run's workdir (the bundle's held-out twin); default: the bundle",
    )
    ap.add_argument(
        "--true_camera",
        action="store_true",
        help="also per_frame_true_camera and refined_true_camera (the true camera given)",
    )
    args = ap.parse_args(argv)
    if args.data is None:
        # A fresh clone has no ../shared: the committed excerpt's walks (no unseen motion).
        args.data = str(DEV_NPZ if DEV_NPZ.exists() else EXCERPT_NPZ)
        print(f"data: {args.data}", file=sys.stderr)
    if args.liftnet is None:
        print(
            "liftnet: the bundled weights, which trained on these clips (every sequence of the "
            "dev mocap): give --liftnet=<the held-out twin's workdir> for held-out figures",
            file=sys.stderr,
        )
    params = lifter.load_liftnet(args.liftnet)[0]
    rows = []
    for k, (name, poses) in enumerate(clips(args.data, args.clips, args.frames)):
        for row in run_clip(
            params, name, poses.astype(np.float32), k, args.seed, true_camera=args.true_camera
        ):
            print(json.dumps(row), flush=True)
            rows.append(row)
    summary = summarise(rows)
    val = clips(args.data, 1, args.frames)[0]
    moving = run_clip(params, "moving_" + val[0], val[1].astype(np.float32), 99, args.seed, 25.0)
    for row in moving:
        print(json.dumps(row), flush=True)
    summary["moving_camera"] = {
        "refused": not moving[1]["refined"],
        "warnings": moving[1]["warnings"],
    }
    summary["timing_1000"] = time_long_clip(params, val[1].astype(np.float32))
    print(json.dumps({"summary": summary}))
    print(markdown({k: v for k, v in summary.items() if k not in ("moving_camera", "timing_1000")}))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "video.json").write_text(json.dumps({"rows": rows, "summary": summary}))
    return summary


if __name__ == "__main__":
    main()
