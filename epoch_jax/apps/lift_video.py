"""A video's 2D keypoints (from any detector) to 3D motion: LiftNet's lifts refined over the
clip (one body per person, one static camera, feet on the floor; `--no_refine`: per frame).

    python -m epoch_jax.apps.lift_video KP_DIR_OR_JSON --out=DIR [--video=in.mp4]
        [--image_size=W,H] [--fps=F] [--smooth=K] [--person=largest|score|N]
        [--fov=DEG] [--pitch=DEG] [--roll=DEG] [--min_conf=0.3] [--liftnet=WORKDIR]
        [--bvh] [--glb] [--up=y|z] [--bvh_units=m|cm] [--person=all] [--no_video]
        [--no_refine] [--camera_height=MM] [--person_height=MM[,MM...]]

Input (`in_the_wild.read_keypoints`): a folder of OpenPose per-frame JSON files (one frame per
file, in natural name order: OpenPose's `<video>_000000000000_keypoints.json` ...), or a COCO
keypoint results JSON whose `image_id`s are 0-based frame indices (ints, or names whose last
number is the index: `frame_000012.jpg`); a frame without entries has nobody in it. The
sequence has the video's frame count (an OpenPose folder must have exactly one file per
frame, a COCO file no index beyond the last frame); without `--video`, one frame per file /
up to the largest index, and `--image_size` gives the frames' size.

Per frame one person (`in_the_wild.select_person`: the largest by default, the
highest-scoring with `--person=score`, or the N-th in the file's order), converted to H36M-17
(`keypoints.h36m_from_coco17`: keypoints below `--min_conf` filled in and marked `filled`).
Frames with nobody liftable are marked missing (`valid` False: NaN poses in the npz, null in
the JSON). `--smooth=K` (odd, default 1: none) replaces each valid frame's 2D by the centred
moving average of the valid frames' 2D within K // 2 frames of it (missing frames neither
contribute nor are filled; near a gap or an end the window holds fewer frames), before
lifting, so the lifted poses still project exactly onto the 2D they were lifted from. The
camera is `camera.from_image_size` of the frame size (focal length from the image diagonal
unless `--fov`; a level camera 1.6 m high unless `--pitch` / `--roll`), the same for every
frame. LiftNet (`--liftnet`, a run; default the bundled model) lifts the valid frames in
padded batches (one compile).

Outputs in DIR:
- `poses.npz`: `pose_camera` (T, 17, 3) mm in the camera frame (x right, y down, z forward),
  `pose_world` (T, 17, 3) mm in the camera's gravity-aligned world (z up, floor z = 0, as far
  as the camera was level), `x2d` (T, 17, 2) px (the lifted 2D), `conf` (T, 17), `filled`
  (T, 17) bool, `valid` (T,) bool, `person` (T,) the chosen person's index (-1: nobody),
  `score` (T,), `frame` (T,) the frame index, `camera_f`, `camera_c`, `camera_R`, `camera_t`
  (`Xc = R X + t`, `u = f Xc / Zc + c`), `image_size` (W, H), `fps`, `smooth`.
- `poses.json`: the same as lists (per-frame null where not valid), with the joint names, the
  camera's assumption and the LiftNet used.
- `skeleton.mp4` (H.264; `epoch_jax.drawing.skeleton_video`), unless `--no_video`: each frame of the
  video (or, without `--video`, a blank canvas), scaled to at most
  `skeleton_video.MAX_HEIGHT` px high, with the 2D keypoints drawn on it, beside the 3D pose
  seen from the camera's side and from the side (orthographic, pelvis-centred); filled-in
  joints are hollow. Drawn in a second process (`runtime.worker`) while this one writes the
  other files (`run`); its errors end the command as this process's would.

- `trajectory.png` (`viz.trajectory_png`): the root's path on the floor seen from above (the
  camera a triangle) and each frame's mean 2D reprojection error against the detected
  keypoints it saw (0 for a per-frame lift unless `--smooth`), the frames whose keypoints
  jumped (refined: `keypoint_jumps`) marked.

- with `--bvh` / `--glb`: `<track>.bvh` / `<track>.glb`, the track's motion for animation
  tools (`epoch_jax.motion.motion_files`: constant bones, a T-pose rest, the root's path and every
  joint's rotation; BVH Y up in metres by default, `--up=z`, `--bvh_units=cm`; glTF metres,
  +Y up; frames without a person interpolated or held, `animation` docstring), at `fps`.
  The track is `person` for one person per frame.

Refined (the default; `--no_refine` gives the per-frame lifts: `epoch_jax.refine_video`,
docs/video_refine.md): every track at once, one body per person (constant, left = right
bones) in one static camera (pitch, roll and height found from the people, the focal length
assumed; where the feet fix no floor tilt, the pitch from a phone's usual height above them)
(`--fov`, `--pitch`, `--roll`, `--camera_height` fix those values,
`--person_height=H[,H2,...]` mm the scale), smooth motion, feet on a flat floor. `pose_world`
/ `pose_camera` are then the refined poses (the world's floor at z = 0 under the people, the
camera at (0, 0, height)), the camera fields the estimate's, and the files gain
`bone_lengths` (16,) mm, `contact` (T, 2) bool (RFoot, LFoot on the floor), `refined`,
`keypoint_noise_px` (the measured jitter that scales the 2D term), `keypoint_jumps` (T,)
bool (frames whose keypoints jumped from the one before, a cut or a switch of people: not
smoothed across) and `camera_*` (npz) / `camera_estimate`, `bone_lengths_mm`,
`foot_contact`, `keypoint_noise_px`, `keypoint_jumps` (those frames' indices), `warnings` (JSON);
what the clip did not determine keeps the assumption, with a one-line warning on stderr.

Several people (`--person=all`): the people of every frame (those with enough keypoints
above `--min_conf`) are tracked (`epoch_jax.motion.tracking`: Hungarian assignment on keypoint
distance and constant-velocity Kalman predictions of each person's image position and of
its position on the floor, from a first lift of every person; a track kept through up to
`tracking.MAX_GAP_FRAMES` frames without its person), and each track `person_K` (K = 0, 1,
... in the order they appear) is lifted and written as above with its name in front:
`person_K_poses.npz`, `person_K_poses.json`, `person_K_skeleton.mp4`, `person_K.bvh`,
`person_K.glb`; `tracks.json` lists each track's person index per frame. A track's frames
without its person are missing (`valid` False).

Keypoints outside the image are lifted as given (the camera sees beyond its frame), but a
frame whose keypoints all lie more than half the image outside it
(`in_the_wild.far_outside`) is one of another frame size: when every frame of every track is,
the command refuses (exit 2, a wrong `--image_size`); when some are, one warning line per
track. A non-finite number in a keypoints file is an error naming the file; an `--out` that
is a file (or inside one) is the user's error.

This module is the command (flags, the run, the files it writes): the people per frame (chosen,
tracked) are `inference.video_people`, the 2D smoothing `motion.animation.smooth_valid`, the video's
frames `data.video_files`.

Errors the user can fix (a missing or damaged keypoints file, a wrong keypoint count, an
unreadable video, a frame count that does not match the video, no LiftNet) print one line on
stderr and exit with status 2 (`runtime.cli`). `main(argv)` returns a summary with the
written paths under "outputs".
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import numpy as np
import orjson
from tqdm import tqdm

from epoch_jax.data import render
from epoch_jax.data.video_files import VideoInfo
from epoch_jax.drawing import skeleton_video
from epoch_jax.geometry import keypoints, skeleton
from epoch_jax.inference import in_the_wild, video_people, video_refine
from epoch_jax.motion import animation, motion_files, tracking
from epoch_jax.runtime import arguments, cli, compile_cache, worker

PROG = "python -m epoch_jax.apps.lift_video"
DEFAULT_FPS = 30.0
# What the video process imports while this one reads and refines (`runtime.worker`).
VIDEO_MODULES = ("epoch_jax.drawing.skeleton_video", "epoch_jax.data.video_files", "tqdm")
# How much lower the priority of the thread writing the files is while the video process
# draws and ffmpeg encodes (nice value; `runtime.worker.at_lower_priority`): ffmpeg's one
# encoding thread is the run's critical path once the refinement is done.
FILES_NICE = 10
# The fields of a track's result that `skeleton_video.render` reads.
VIDEO_KEYS = ("image_size", "valid", "x2d", "pose_world", "filled")
# poses.json's poses (mm) and keypoints (px) to 0.001: float32's own step at 5 m is 0.0005 mm,
# and the float32 values' float64 digits ("575.47412109375") doubled the text and its encoding
# time (27 against 14 MB, 1.3 against 0.8 s for 10,000 frames). poses.npz keeps the float32.
JSON_DECIMALS = 3


def _image_size(text: str) -> tuple[int, int]:
    parts = str(text).lower().replace("x", ",").split(",")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        w = h = 0
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected W,H (two positive integers), got {text!r}")
    return w, h


def _smooth_window(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1 or k % 2 == 0:
        raise argparse.ArgumentTypeError(f"expected an odd number of frames >= 1, got {text!r}")
    return k


def _person(text: str) -> str | int:
    if str(text).strip().lower() == "all":
        return "all"
    try:
        return in_the_wild.parse_person(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{err} (or all)") from None


def _heights(text: str) -> list[float]:
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        values = []
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected statures in mm, e.g. 1750,1620, got {text!r}")
    return values


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    parser = arguments.Parser(
        prog=prog,
        description="Lift a video's 2D keypoints (OpenPose folder or COCO results JSON) to "
        "3D: DIR/poses.npz, DIR/poses.json and DIR/skeleton.mp4.",
    )
    parser.add_argument("keypoints", help="an OpenPose JSON folder or a COCO results JSON")
    parser.add_argument("--out", required=True, help="the output directory")
    parser.add_argument("--video", default=None, help="the video the keypoints come from")
    parser.add_argument(
        "--image_size",
        type=_image_size,
        default=None,
        help="W,H of the frames in px (needed without --video: the camera comes from it)",
    )
    parser.add_argument("--fps", type=float, default=None, help="default: the video's, or 30")
    parser.add_argument(
        "--smooth",
        type=_smooth_window,
        default=1,
        help="K: centred moving average of the 2D over K frames (odd; 1 = none)",
    )
    parser.add_argument(
        "--person",
        type=_person,
        default="largest",
        help="largest (default), score (the highest-scoring), N (the N-th in each frame) or "
        "all (every person, tracked across frames)",
    )
    parser.add_argument("--fov", type=float, default=None, help="horizontal field of view, deg")
    parser.add_argument("--pitch", type=float, default=None, help="camera tilt below the horizon")
    parser.add_argument("--roll", type=float, default=None, help="camera roll, deg")
    parser.add_argument(
        "--refine",
        dest="refine",
        action="store_true",
        default=True,
        help="(the default) refine the clip (epoch_jax.refine_video): one body per person, "
        "one static camera, smooth motion, feet on the floor",
    )
    parser.add_argument(
        "--no_refine",
        dest="refine",
        action="store_false",
        help="the per-frame lifts under the assumed camera (the fastest; no floor, no body)",
    )
    parser.add_argument(
        "--camera_height",
        type=float,
        default=None,
        help="camera height, mm (held in the refinement)",
    )
    parser.add_argument(
        "--person_height",
        type=_heights,
        default=None,
        help="stature(s) in mm fixing the refinement's scale (comma-separated, one per track)",
    )
    parser.add_argument(
        "--min_conf",
        type=float,
        default=keypoints.DEFAULT_MIN_CONF,
        help="keypoints below this confidence are filled in",
    )
    parser.add_argument(
        "--liftnet", default=None, help="a LiftNet run (default: the bundled model)"
    )
    parser.add_argument("--bvh", action="store_true", help="also write DIR/<track>.bvh")
    parser.add_argument("--glb", action="store_true", help="also write DIR/<track>.glb")
    parser.add_argument(
        "--no_video", action="store_true", help="do not write DIR/skeleton.mp4 (the slow part)"
    )
    parser.add_argument(
        "--up", choices=motion_files.UP_AXES, default="y", help="the BVH's up axis (default y)"
    )
    parser.add_argument(
        "--bvh_units",
        choices=sorted(motion_files.UNITS_PER_MM),
        default="m",
        help="the BVH's unit (default m)",
    )
    return parser


# ----------------------------------------------------------------------------- main
def run(args) -> dict:
    """The command (module docstring). The skeleton videos are drawn in a second process
    (`runtime.worker`, started first so that its imports overlap the reading and the
    refinement) while this one writes the other files: drawing and encoding fill both cores,
    and this process's files would otherwise leave one idle."""
    out = in_the_wild.check_out_dir(args.out)
    with contextlib.ExitStack() as stack:
        videos = None
        if not args.no_video:
            videos = stack.enter_context(worker.Worker(VIDEO_MODULES, name="skeleton video"))
        return _run(args, out, videos)


def _run(args, out: Path, videos: worker.Worker | None) -> dict:
    kp_path = Path(args.keypoints)
    kind, data = in_the_wild.read_keypoints(kp_path)
    video = VideoInfo(Path(args.video)) if args.video else None
    if video is not None:
        if args.image_size is not None and tuple(args.image_size) != video.size:
            raise cli.UserError(
                f"--image_size={args.image_size[0]},{args.image_size[1]}: the video's frames "
                f"are {video.size[0]} x {video.size[1]} px"
            )
        size = video.size
    elif args.image_size is None:
        raise cli.UserError(
            "--image_size=W,H is needed without --video (the camera's focal length and "
            "centre come from the frame size)"
        )
    else:
        size = tuple(args.image_size)
    fps = args.fps or (video.fps if video is not None and video.fps else DEFAULT_FPS)
    if not np.isfinite(fps) or fps <= 0:
        raise cli.UserError(f"--fps: expected a positive number, got {args.fps}")

    people, ids = video_people.sequence_people(kind, data, kp_path, video.count if video else None)
    T = len(people)
    # --pitch / --roll default to None so that the refinement can tell a given value (held
    # fixed) from none (estimated); the per-frame camera takes 0 for none.
    given_pitch, given_roll = args.pitch, args.roll
    args.pitch, args.roll = args.pitch or 0.0, args.roll or 0.0
    cam = in_the_wild.make_camera(size, args.fov, args.pitch, args.roll)
    params, meta = in_the_wild.load_lifter(args.liftnet)
    if args.person == "all":
        rows = video_people.track_people(
            people, args.min_conf, lambda x2d: video_people.floor_positions(params, x2d, cam)
        )
        tracks = [(f"person_{k}", video_people.pick(people, row)) for k, row in enumerate(rows)]
    else:
        tracks = [("person", video_people.choose(people, args.person, args.min_conf))]
    lifts = []
    for name, (kp, conf, person, score) in tracks:
        h36m = in_the_wild.convert_coco17(kp, conf, args.min_conf)
        valid = (person >= 0) & np.isfinite(h36m.x2d).all(axis=(-1, -2))
        if valid.any():
            lifts.append((name, h36m, valid, person, score))
    if not lifts:
        raise cli.UserError(
            f"{kp_path}: no frame of {T} has a person with at least {keypoints.MIN_VISIBLE} "
            f"keypoints above --min_conf={args.min_conf}"
        )
    _check_inside(lifts, size, kp_path)
    refined = None
    if args.refine:
        refined = _refine(args, lifts, size, fps, params, given_pitch, given_roll)
        cam = refined[1].camera
    out.mkdir(parents=True, exist_ok=True)
    context = {
        "kp_path": kp_path, "kind": kind, "ids": ids, "size": size, "fps": fps, "cam": cam,
        "params": params, "meta": meta, "video": video, "out": out, "refined": refined,
        "videos": videos,
    }  # fmt: skip
    if videos is None:
        summaries = _lift_tracks(args, context, lifts)
    else:  # below the video's processes: ffmpeg, the critical path, keeps its core
        summaries = worker.at_lower_priority(_lift_tracks, args, context, lifts, nice=FILES_NICE)
    for summary in summaries.values():  # each video in turn, then the track's line
        if videos is not None:
            videos.result()
        outputs = summary["outputs"]
        print(f"wrote {', '.join(outputs.values())} ({summary['num_valid']} of {T} frames)")
    if args.person != "all":
        return summaries["person"]
    tracks_path = out / "tracks.json"
    record = {
        "num_frames": T,
        "max_gap_frames": tracking.MAX_GAP_FRAMES,
        "tracks": {name: [int(i) if i >= 0 else None for i in row[2]] for name, row in tracks},
    }
    tracks_path.write_bytes(orjson.dumps(record) + b"\n")
    print(f"wrote {tracks_path} ({len(summaries)} tracks)")
    return {"num_frames": T, "tracks": summaries, "outputs": {"tracks": str(tracks_path)}}


def _lift_tracks(args, context: dict, lifts) -> dict:
    """`_lift_track` of each track: {name: summary}."""
    summaries = {}
    for name, h36m, valid, person, score in lifts:
        prefix = "" if args.person != "all" else f"{name}_"
        summaries[name] = _lift_track(args, context, name, prefix, h36m, valid, person, score)
    return summaries


def _check_inside(lifts, size, kp_path: Path) -> None:
    """Refuse keypoints that all lie far outside the frame (`in_the_wild.far_outside`: a wrong
    --image_size, or another video's keypoints); one warning line per track where only some
    frames do. The camera comes from the frame size, so such a lift is silently wrong."""
    counts = []
    for name, h36m, valid, _, _ in lifts:
        far = in_the_wild.far_outside(h36m.x2d, ~h36m.filled, size) & valid
        counts.append((name, int(far.sum()), int(valid.sum()), h36m.x2d[valid]))
    if all(n_far == n for _, n_far, n, _ in counts):
        pts = np.concatenate([x.reshape(-1, 2) for *_, x in counts])
        lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
        raise cli.UserError(
            f"{kp_path}: every person's keypoints lie far outside the {size[0]} x {size[1]} px "
            f"frame (x {lo[0]:.0f} to {hi[0]:.0f}, y {lo[1]:.0f} to {hi[1]:.0f} px): is "
            "--image_size (or --video) the size of the frames they were detected in?"
        )
    for name, n_far, n, _ in counts:
        if n_far:
            sys.stderr.write(
                f"warning: {name}: in {n_far} of {n} frames every keypoint lies far outside "
                f"the {size[0]} x {size[1]} px frame; those frames are lifted as given\n"
            )


def reprojection_error(world, x2d, seen, cam) -> np.ndarray:
    """(T, 17, 3) mm, (T, 17, 2) px detected, (T, 17) bool -> (T,) px: each frame's mean
    distance between the pose's projection and the detected joints it saw (NaN where the
    pose or every joint is missing)."""
    err = np.full(len(world), np.nan)
    ok = np.isfinite(world).all(axis=(-1, -2)) & np.asarray(seen, bool).any(axis=-1)
    if ok.any():
        # numpy, not camera.project: its eager ops would compile (0.6 s of a run).
        uv, _ = render.project_numpy(world[ok], cam)
        d = np.linalg.norm(uv - x2d[ok], axis=-1)
        err[ok] = np.nanmean(np.where(seen[ok], d, np.nan), axis=-1)
    return err


def _summary_figure(path: Path, world, valid, h36m, cam, fps: float, jumps=None) -> None:
    """`viz.trajectory_png` of a track: the root from above, the error against the detector's
    keypoints (not the `--smooth`ed 2D that was lifted), the refinement's jumps marked."""
    from epoch_jax.drawing import viz  # matplotlib on use: a figure only where one is written

    seen = valid[:, None] & ~np.asarray(h36m.filled)
    err = reprojection_error(world, np.asarray(h36m.x2d), seen, cam)
    center = np.asarray(cam.center, np.float64)[:2]
    viz.trajectory_png(path, world[:, skeleton.ROOT, :2], valid, err, fps, center, jumps)


def _refine(args, lifts, size, fps, params, pitch, roll):
    """`video_refine.refine_video` over every track at once (one camera): (names, result)."""
    names = [lift[0] for lift in lifts]
    x2d = np.stack([np.where(lift[2][:, None, None], lift[1].x2d, 0.0) for lift in lifts], 1)
    conf = np.stack([lift[1].conf for lift in lifts], 1)
    filled = np.stack([lift[1].filled for lift in lifts], 1)
    valid = np.stack([lift[2] for lift in lifts], 1)
    heights = None
    if args.person_height is not None:
        if len(args.person_height) not in (1, len(names)):
            raise cli.UserError(
                f"--person_height: {len(args.person_height)} values for {len(names)} tracks"
            )
        heights = np.broadcast_to(np.asarray(args.person_height), (len(names),))
    result = video_refine.refine_video(
        x2d, conf, size, filled=filled, valid=valid, fps=fps, params=params, fov_deg=args.fov,
        pitch_deg=pitch, roll_deg=roll, camera_height_mm=args.camera_height,
        person_height_mm=heights,
    )  # fmt: skip
    for line in result.warnings:
        print(f"warning: {line}", file=sys.stderr)
    return names, result


def _lift_track(args, ctx: dict, name: str, prefix: str, h36m, valid, person, score) -> dict:
    """Lift one track's valid frames and write its files (module docstring)."""
    T, fps, cam, size, out = len(valid), ctx["fps"], ctx["cam"], ctx["size"], ctx["out"]
    x2d = animation.smooth_valid(h36m.x2d, valid, args.smooth)
    x2d[~valid] = np.nan
    refined = ctx.get("refined")
    if refined is not None:  # the refinement's poses (it lifted the track itself)
        rv, k = refined[1], refined[0].index(name)
        world, cam_frame = rv.pose_world[:, k].copy(), rv.pose_camera[:, k].copy()
        world[~valid], cam_frame[~valid] = np.nan, np.nan
    else:
        world = np.full((T, skeleton.NUM_JOINTS, 3), np.nan, np.float32)
        cam_frame = world.copy()
        with tqdm(total=int(valid.sum()), desc=f"lifting {name}", unit="frame", disable=None) as b:
            world[valid], cam_frame[valid] = in_the_wild.lift_batched(
                ctx["params"], x2d[valid], cam, b.update
            )
    filled = np.where(valid[:, None], h36m.filled, True)
    conf_out = np.where(valid[:, None], h36m.conf, 0.0).astype(np.float32)
    result = {
        "pose_camera": cam_frame,
        "pose_world": world,
        "x2d": x2d,
        "conf": conf_out,
        "filled": filled,
        "valid": valid,
        "person": person,
        "score": score,
        "frame": np.arange(T),
        "camera_f": np.asarray(cam.f),
        "camera_c": np.asarray(cam.c),
        "camera_R": np.asarray(cam.R),
        "camera_t": np.asarray(cam.t),
        "image_size": np.asarray(size, np.int64),
        "fps": np.float32(fps),
        "smooth": np.int64(args.smooth),
    }
    if refined is not None:
        result["bone_lengths"] = rv.bone_lengths[k]
        result["contact"] = rv.contact[:, k] & valid[:, None]
        result["refined"] = np.bool_(rv.refined[k])
        result["keypoint_noise_px"] = np.float32(rv.keypoint_noise_px[k])
        result["keypoint_jumps"] = rv.jumps[:, k] & valid
        for key, value in rv.camera_record().items():
            if isinstance(value, float):
                result[f"camera_{key}"] = np.float64(value)
    npz_path = out / f"{prefix}poses.npz"
    json_path, mp4_path = out / f"{prefix}poses.json", out / f"{prefix}skeleton.mp4"
    if not args.no_video:  # drawn in the video process while this one writes the rest
        axes = skeleton_video.view_axes(cam)
        video_result = {key: result[key] for key in VIDEO_KEYS}
        ctx["videos"].submit(
            skeleton_video.render_file, mp4_path, video_result, axes, ctx["video"], fps
        )
    np.savez(npz_path, **result)

    def per_frame(a):
        # Numpy rows, written by orjson as nested lists: no Python float per number.
        rows = np.round(np.asarray(a, np.float64), JSON_DECIMALS)
        return [rows[t] if valid[t] else None for t in range(T)]

    meta = ctx["meta"]
    record = {
        "keypoints": {"path": str(ctx["kp_path"]), "format": ctx["kind"]},
        "video": str(args.video) if args.video else None,
        "track": name,
        "num_frames": T,
        "fps": float(fps),
        "smooth": int(args.smooth),
        "joint_names": list(skeleton.JOINT_NAMES),
        "frame_ids": ctx["ids"],
        "valid": valid,
        "person": [int(p) if p >= 0 else None for p in person],
        "score": [float(s) if valid[t] else None for t, s in enumerate(score)],
        "pose_camera_mm": per_frame(cam_frame),
        "pose_world_mm": per_frame(world),
        "x2d_px": per_frame(x2d),
        "conf": conf_out,
        "filled": filled,
        "camera": in_the_wild.camera_record(
            cam,
            size,
            args.fov,
            *((rv.pitch_deg, rv.roll_deg) if refined else (args.pitch, args.roll)),
        ),
        **(_refined_record(rv, k, valid) if refined is not None else {}),
        "models": {"liftnet": {"workdir": meta.get("workdir"), "step": meta.get("step")}},
    }
    # orjson: ~10x faster than json on a long clip's record; numpy arrays as nested lists.
    json_path.write_bytes(orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")
    fig_path = out / f"{prefix}trajectory.png"
    _summary_figure(fig_path, world, valid, h36m, cam, fps, result.get("keypoint_jumps"))
    outputs = {"npz": str(npz_path), "json": str(json_path), "figure": str(fig_path)}
    if not args.no_video:
        outputs["mp4"] = str(mp4_path)
    if args.bvh or args.glb:
        anim = None
        if args.bvh:
            bvh_path = out / f"{name}.bvh"
            anim = motion_files.to_bvh(
                bvh_path, world, valid, fps=fps, up=args.up, units=args.bvh_units
            )
            outputs["bvh"] = str(bvh_path)
        if args.glb:
            glb_path = out / f"{name}.glb"
            motion_files.to_glb(glb_path, world, valid, fps=fps, anim=anim)
            outputs["glb"] = str(glb_path)
    return {"num_frames": T, "num_valid": int(valid.sum()), "outputs": outputs}


def _refined_record(rv, k: int, valid) -> dict:
    """The refinement's extra JSON fields of track k."""
    return {
        "refined": bool(rv.refined[k]),
        "camera_estimate": in_the_wild.json_safe(rv.camera_record()),
        "bone_lengths_mm": in_the_wild.json_safe(rv.bone_lengths[k].tolist()),
        "keypoint_noise_px": in_the_wild.json_safe(float(rv.keypoint_noise_px[k])),
        # The frames whose keypoints jumped (a cut, a switch of people): not smoothed across.
        "keypoint_jumps": np.flatnonzero(rv.jumps[:, k] & valid).tolist(),
        "foot_contact": rv.contact[:, k] & valid[:, None],
        "warnings": list(rv.warnings),
    }


def main(argv: list[str] | None = None, prog: str = PROG) -> dict:
    """Run (module docstring); `argv` without the program name (None: sys.argv). Errors the
    user can fix exit with status 2 and one line on stderr."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = cli.run_cli(build_parser(prog).parse_args, argv, prog=prog)
    compile_cache.enable()  # before anything compiles (epoch_jax.runtime.compile_cache)
    return cli.run_cli(run, args, prog=prog)


if __name__ == "__main__":
    main()
    cli.exit_now()  # every file is written and closed: skip the interpreter's ~1 s teardown
