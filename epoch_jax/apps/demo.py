"""EPOCH on one image: the 3D pose and the camera, drawn and saved.

    python -m epoch_jax.apps.demo IMAGE [--box=x,y,w,h] [--workdir=DIR]
        [--regnet_workdir=workdirs/regnet] [--liftnet_workdir=workdirs/liftnet]
    python -m epoch_jax.apps.demo IMAGE --keypoints=KP.json [--person=largest|score|N]
        [--fov=DEG] [--pitch=DEG] [--roll=DEG] [--min_conf=0.3] [--liftnet=WORKDIR]
        [--workdir=DIR]

Runs `epoch_jax.estimate` (RegNet's 2D pose and camera, lifted by LiftNet) on IMAGE
and writes, for an image `photo.jpg`:
- `DIR/photo_epoch.png`: left, the image with the box and the 2D reprojection of the final 3D
  pose (`camera.project(pose_world, cam)`); middle and right, the 3D pose seen from the
  camera's side (`viz.front_azimuth`) and from 90 degrees further round.
- `DIR/photo_epoch.json` (`JSON_KEYS`): the image path and (W, H), the box, the joint names,
  the pose in world and camera coordinates (mm), the 2D pose (px), the per-joint confidence,
  the full-image camera {"f", "c", "R", "t"} (`Xc = R X + t`, `u = f Xc / Zc + c`) and the two
  runs used {"workdir", "step"}.

The box (left, top, width, height) in image pixels should be a tight square around the person
centred on the pelvis, as RegNet was trained on (`imaging.square_box`); without `--box`
the whole image is the box. `main(argv)` returns the JSON record (plus the written paths
under "outputs"). Errors the user can fix (a missing, damaged or truncated image, a missing
run, a bad box) print one line on stderr and exit with status 2 (`epoch_jax.runtime.cli`, whose
boundary also keeps third-party INFO logging quiet; `EPOCH_JAX_DEBUG=1` shows tracebacks).
DIR defaults to the current directory.

With `--keypoints` (a detector's 2D keypoints instead of RegNet, `epoch_jax.inference.in_the_wild`):
KP.json is a COCO keypoint results file (`[{"image_id", "keypoints": [x, y, v] * 17,
"score"}, ...]`; the image's entries are those whose image_id is the image's file stem, its
name or its number, or all of them when the file has one image) or an OpenPose JSON (one
frame; a folder: its `<stem>_keypoints.json`). The person is the largest by default
(`in_the_wild.select_person`). The camera is `camera.from_image_size` of the image's size:
focal length from the image diagonal unless `--fov` (horizontal, degrees), a level camera
unless `--pitch` / `--roll`. The keypoints become H36M-17 (`keypoints.h36m_from_coco17`:
keypoints below `--min_conf` are filled in and marked), LiftNet lifts them (`--liftnet`, a
run; default the bundled model), and the outputs are `DIR/photo_epoch.png` (as above, the
filled joints drawn as hollow orange circles) and `DIR/photo_epoch.json` (`KEYPOINT_JSON_KEYS`:
also the keypoints file, the chosen person and its score, the `filled` mask and the camera's
assumption; the world frame is the camera's gravity-aligned one, z up, floor z = 0).

In both modes `--bvh` / `--glb` also write `DIR/photo_epoch.bvh` / `.glb`: the pose as a
one-frame animation for animation tools (`epoch_jax.motion.motion_files`; BVH Y up in metres unless
`--up=z` / `--bvh_units=cm`, glTF metres +Y up; the frame rate `ONE_FRAME_FPS`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from epoch_jax.data import images as image_data
from epoch_jax.data.errors import DatasetFormatError
from epoch_jax.drawing import viz
from epoch_jax.geometry import camera, keypoints, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import end_to_end, in_the_wild, lifter
from epoch_jax.motion import motion_files
from epoch_jax.runtime import arguments, cli, compile_cache, errors
from epoch_jax.runtime.errors import MissingFileError
from epoch_jax.runtime.run_files import CheckpointError

DEFAULT_REGNET_WORKDIR = end_to_end.DEFAULT_REGNET_WORKDIR
DEFAULT_LIFTNET_WORKDIR = end_to_end.DEFAULT_LIFTNET_WORKDIR
PNG_SUFFIX = "_epoch.png"
BVH_SUFFIX = "_epoch.bvh"
GLB_SUFFIX = "_epoch.glb"
# A one-frame animation still needs a frame time: the common video rate.
ONE_FRAME_FPS = 30.0
JSON_SUFFIX = "_epoch.json"
EXIT_USAGE = cli.EXIT_USER
PROG = "python -m epoch_jax.apps.demo"
JSON_KEYS = (
    "image",
    "image_size",
    "box",
    "joint_names",
    "pose_world_mm",
    "pose_camera_mm",
    "x2d_px",
    "confidence",
    "camera",
    "models",
)
KEYPOINT_JSON_KEYS = (
    "image",
    "image_size",
    "keypoints",
    "person",
    "score",
    "box",
    "joint_names",
    "pose_world_mm",
    "pose_camera_mm",
    "x2d_px",
    "confidence",
    "filled",
    "camera",
    "models",
)
FILLED_COLOR = "tab:orange"
# Flags of the keypoints mode (None: not given; RegNet estimates its own camera).
_KEYPOINT_FLAGS = ("person", "fov", "pitch", "roll", "min_conf")
_TRAIN_HINTS = {
    "regnet": "python train.py --model=regnet --workdir={workdir}",
    "liftnet": "python train.py --model=liftnet --workdir={workdir} (on RegNet's estimates: "
    "--config.data.input=regnet --config.data.regnet_workdir=<the RegNet run>)",
}


def _user_error(message: str):
    """The demo's errors of input (a missing image, a flag that does not apply): one line."""
    raise errors.UserError(message)


def parse_box(text: str) -> tuple[float, float, float, float]:
    """'x,y,w,h' -> (left, top, width, height): four finite numbers, width and height > 0."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(
            f"expected four numbers x,y,w,h (left, top, width, height in px), got {text!r}"
        )
    if values[2] <= 0 or values[3] <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive width and height, got {text!r}")
    return values  # type: ignore[return-value]


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    parser = arguments.Parser(
        prog=prog,
        description="EPOCH on one image: writes DIR/<image>_epoch.png (2D reprojection, 3D "
        "front and side views) and DIR/<image>_epoch.json (pose, 2D, confidence, camera).",
    )
    parser.add_argument("image", help="an image file (any format OpenCV reads)")
    parser.add_argument(
        "--box",
        type=parse_box,
        default=None,
        help="x,y,w,h: the person's box (left, top, width, height) in image px. A tight "
        "square box centred on the pelvis works best (RegNet trains on those); default: the "
        "whole image",
    )
    parser.add_argument(
        "--workdir", default=".", help="the output directory (default: the current one)"
    )
    kp = parser.add_argument_group("keypoints mode (a detector's 2D keypoints, no RegNet)")
    kp.add_argument(
        "--keypoints",
        default=None,
        help="a COCO keypoint results JSON or an OpenPose JSON with the image's people",
    )
    kp.add_argument(
        "--person",
        type=in_the_wild.parse_person,
        default=None,
        help="largest (default), score (the highest-scoring) or N (the N-th in the file)",
    )
    kp.add_argument(
        "--fov",
        type=float,
        default=None,
        help="horizontal field of view in degrees "
        "(default: the focal length is the image diagonal, about 45 deg)",
    )
    kp.add_argument("--pitch", type=float, default=None, help="camera tilt below the horizon, deg")
    kp.add_argument("--roll", type=float, default=None, help="camera roll, deg")
    kp.add_argument(
        "--min_conf",
        type=float,
        default=None,
        help=f"keypoints below this confidence are filled in (default "
        f"{keypoints.DEFAULT_MIN_CONF})",
    )
    motion = parser.add_argument_group("motion files (a one-frame animation)")
    motion.add_argument("--bvh", action="store_true", help="also write DIR/<image>_epoch.bvh")
    motion.add_argument("--glb", action="store_true", help="also write DIR/<image>_epoch.glb")
    motion.add_argument("--up", choices=motion_files.UP_AXES, default="y", help="BVH up axis")
    motion.add_argument(
        "--bvh_units", choices=sorted(motion_files.UNITS_PER_MM), default="m", help="BVH unit"
    )
    parser.add_argument(
        "--regnet_workdir",
        default=DEFAULT_REGNET_WORKDIR,
        help=f"a RegNet run (`{_TRAIN_HINTS['regnet'].format(workdir='...')}`); "
        f"default {DEFAULT_REGNET_WORKDIR}",
    )
    parser.add_argument(
        "--liftnet_workdir",
        "--liftnet",
        default=None,
        help=f"a LiftNet run (`{_TRAIN_HINTS['liftnet'].format(workdir='...')}`); "
        f"default {DEFAULT_LIFTNET_WORKDIR}, or with --keypoints the bundled model",
    )
    return parser


def _load(parser: argparse.ArgumentParser, model: str, workdir: str):
    """(params, meta) of one run, or a one-line error naming the command that makes it."""
    loader = end_to_end.load_regnet if model == "regnet" else lifter.load_liftnet
    try:
        return loader(workdir)
    except (FileNotFoundError, ValueError, CheckpointError) as err:
        hint = _TRAIN_HINTS[model].format(workdir=workdir)
        _user_error(f"--{model}_workdir: {err}. Train one with `{hint}`")


def main(argv: list[str] | None = None, prog: str = PROG) -> dict:
    """Run the demo (module docstring) inside the error boundary; `argv` without the program
    name (None: sys.argv)."""
    return cli.run_cli(_run, sys.argv[1:] if argv is None else list(argv), prog, prog=prog)


def _run(argv: list[str], prog: str) -> dict:
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    compile_cache.enable()  # before anything compiles (epoch_jax.runtime.compile_cache)
    if not Path(args.image).is_file():  # before OpenCV, which warns on stderr natively
        _user_error(f"{args.image}: no such image file")
    try:
        image = image_data.read_rgb(args.image)
    except (FileNotFoundError, DatasetFormatError) as err:  # missing, damaged, cut short
        _user_error(str(err))
    if args.keypoints is not None:
        return _main_keypoints(parser, args, image)
    for name in _KEYPOINT_FLAGS:
        if getattr(args, name) is not None:
            _user_error(f"--{name} needs --keypoints (RegNet estimates the person and camera)")
    height, width = image.shape[:2]
    box = np.asarray(args.box if args.box is not None else (0, 0, width, height), np.float32)
    right, bottom = box[0] + box[2], box[1] + box[3]
    if right <= 0 or bottom <= 0 or box[0] >= width or box[1] >= height:
        _user_error(f"--box: {box.tolist()} does not overlap the image ({width} x {height} px)")
    reg, reg_meta = _load(parser, "regnet", args.regnet_workdir)
    if args.liftnet_workdir is None and not Path(DEFAULT_LIFTNET_WORKDIR).is_dir():
        # No LiftNet run given or at the default place: the bundled model.
        lift, lift_meta = in_the_wild.load_lifter(None, "--liftnet_workdir")
        args.liftnet_workdir = "bundled (epoch_jax/pretrained)"
    else:
        args.liftnet_workdir = args.liftnet_workdir or DEFAULT_LIFTNET_WORKDIR
        lift, lift_meta = _load(parser, "liftnet", args.liftnet_workdir)

    size = np.array([width, height], np.float32)
    out = end_to_end.estimate_jit(
        image[None], box[None], size[None], end_to_end.EpochParams(reg, lift)
    )
    out = _to_numpy(out)
    cam = out["cam"]
    record = {
        "image": str(args.image),
        "image_size": [width, height],
        "box": box.tolist(),
        "joint_names": list(skeleton.JOINT_NAMES),
        "pose_world_mm": out["pose_world"][0].tolist(),
        "pose_camera_mm": out["pose_camera"][0].tolist(),
        "x2d_px": out["x2d"][0].tolist(),
        "confidence": out["confidence"][0].tolist(),
        "camera": {k: cam[k][0].tolist() for k in ("f", "c", "R", "t")},
        "models": {
            "regnet": {"workdir": str(args.regnet_workdir), "step": reg_meta["step"]},
            "liftnet": {"workdir": str(args.liftnet_workdir), "step": lift_meta["step"]},
        },
    }
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    stem = Path(args.image).stem
    png, json_path = workdir / (stem + PNG_SUFFIX), workdir / (stem + JSON_SUFFIX)
    plot_estimate(png, image, box, out["pose_world"][0], _camera(out, 0), out["confidence"][0])
    json_path.write_text(json.dumps(record, indent=2) + "\n")
    outputs = {"png": str(png), "json": str(json_path)}
    outputs.update(_write_motion(args, workdir, stem, out["pose_world"][0]))
    print(f"wrote {', '.join(outputs.values())}")
    return {**record, "outputs": outputs}


def _write_motion(args, workdir: Path, stem: str, pose_world) -> dict:
    """`--bvh` / `--glb`: the (17, 3) world pose as a one-frame animation; the paths."""
    outputs, anim = {}, None
    pose = np.asarray(pose_world, np.float64)[None]
    if args.bvh:
        path = workdir / (stem + BVH_SUFFIX)
        anim = motion_files.to_bvh(path, pose, fps=ONE_FRAME_FPS, up=args.up, units=args.bvh_units)
        outputs["bvh"] = str(path)
    if args.glb:
        path = workdir / (stem + GLB_SUFFIX)
        motion_files.to_glb(path, pose, fps=ONE_FRAME_FPS, anim=anim)
        outputs["glb"] = str(path)
    return outputs


def _people_for_image(kind: str, data, image: Path, kp_path: Path):
    """The people of `image` in a `in_the_wild.read_keypoints` result."""
    if kind == "openpose":
        return data[0], None  # one file: one frame
    ids = {image.stem, image.name}
    if image.stem.isdigit():
        ids.add(int(image.stem))
    hits = [k for k in data if k in ids]
    if hits:
        return data[hits[0]], hits[0]
    if len(data) == 1:
        only = next(iter(data))
        return data[only], only
    listed = ", ".join(repr(k) for k in list(data)[:5]) + (", ..." if len(data) > 5 else "")
    raise cli.UserError(
        f"{kp_path}: no detection has the image_id of {image.name} (its stem {image.stem!r} or "
        f"its number); the file's image_ids: {listed or 'none'}"
    )


def _keypoint_file(image: Path, kp_path: Path) -> Path:
    """An OpenPose folder's file for `image` (`<stem>_keypoints.json` or `<stem>.json`)."""
    if not kp_path.is_dir():
        return kp_path
    for name in (f"{image.stem}_keypoints.json", f"{image.stem}.json"):
        if (kp_path / name).is_file():
            return kp_path / name
    raise MissingFileError(
        f"{kp_path}: no {image.stem}_keypoints.json (OpenPose's file for {image.name}) in it"
    )


def _main_keypoints(parser: argparse.ArgumentParser, args, image: np.ndarray) -> dict:
    """The keypoints mode (module docstring)."""
    if args.box is not None:
        _user_error("--box is for the RegNet mode; with --keypoints choose with --person")
    height, width = image.shape[:2]
    image_path, kp_arg = Path(args.image), Path(args.keypoints)
    min_conf = keypoints.DEFAULT_MIN_CONF if args.min_conf is None else args.min_conf
    how = "largest" if args.person is None else args.person
    pitch, roll = args.pitch or 0.0, args.roll or 0.0
    try:
        kp_path = _keypoint_file(image_path, kp_arg)
        kind, data = in_the_wild.read_keypoints(kp_path)
        people, image_id = _people_for_image(kind, data, image_path, kp_path)
        index = in_the_wild.select_person(people, how, min_conf)
        if index is None:
            what = f"no person {how}" if isinstance(how, int) else "no person"
            raise cli.UserError(
                f"{kp_path}: {what} with at least {keypoints.MIN_VISIBLE} keypoints above "
                f"--min_conf={min_conf} for {image_path.name} ({len(people)} detected)"
            )
        person = people[index]
        h36m = in_the_wild.convert_coco17(person.kp[None], person.conf[None], min_conf)
        if not np.isfinite(h36m.x2d).all():
            raise cli.UserError(
                f"{kp_path}: person {index} has fewer than {keypoints.MIN_VISIBLE} keypoints "
                f"above --min_conf={min_conf}"
            )
        cam = in_the_wild.make_camera((width, height), args.fov, pitch, roll)
        params, meta = in_the_wild.load_lifter(args.liftnet_workdir, "--liftnet")
    except (cli.UserError, FileNotFoundError, DatasetFormatError) as err:
        _user_error(str(err))
    world, cam_frame = in_the_wild.lift_batched(params, h36m.x2d, cam)
    vis = in_the_wild.visible(person, min_conf)
    lo, hi = person.kp[vis].min(axis=0), person.kp[vis].max(axis=0)
    box = np.concatenate([lo, hi - lo]).astype(np.float32)
    record = {
        "image": str(args.image),
        "image_size": [width, height],
        "keypoints": {"file": str(kp_path), "format": kind, "image_id": image_id},
        "person": index,
        "score": float(person.score),
        "box": box.tolist(),
        "joint_names": list(skeleton.JOINT_NAMES),
        "pose_world_mm": world[0].tolist(),
        "pose_camera_mm": cam_frame[0].tolist(),
        "x2d_px": h36m.x2d[0].tolist(),
        "confidence": h36m.conf[0].tolist(),
        "filled": h36m.filled[0].tolist(),
        "camera": in_the_wild.camera_record(cam, (width, height), args.fov, pitch, roll),
        "models": {"liftnet": {"workdir": meta.get("workdir"), "step": meta.get("step")}},
    }
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    png, json_path = (
        workdir / (image_path.stem + PNG_SUFFIX),
        workdir / (image_path.stem + JSON_SUFFIX),
    )
    plot_estimate(png, image, box, world[0], cam, h36m.conf[0], filled=h36m.filled[0])
    json_path.write_text(json.dumps(record, indent=2) + "\n")
    outputs = {"png": str(png), "json": str(json_path)}
    outputs.update(_write_motion(args, workdir, image_path.stem, world[0]))
    print(f"wrote {', '.join(outputs.values())}")
    return {**record, "outputs": outputs}


def _to_numpy(out: end_to_end.EpochEstimate) -> dict:
    """An `EpochEstimate` as numpy arrays: its fields, with "cam" a dict of the camera's."""
    fields = {k: np.asarray(v) for k, v in out._asdict().items() if k != "cam"}
    fields["cam"] = {k: np.asarray(getattr(out.cam, k)) for k in ("f", "c", "R", "t", "s")}
    return fields


def _camera(out: dict, i: int) -> Camera:
    """Camera `i` of `_to_numpy`'s camera fields, as an (unbatched, numpy) `Camera`."""
    c = out["cam"]
    return Camera(c["f"][i], c["c"][i], c["R"][i], c["t"][i], c["s"][i])


def plot_estimate(path, image, box, pose_world, cam: Camera, confidence=None, filled=None) -> Path:
    """The demo's figure (module docstring) as a PNG.

    Args:
      path: the PNG to write.
      image: (H, W, 3) uint8 RGB.
      box: (4,) (left, top, width, height) px.
      pose_world: (17, 3) world mm (z up).
      cam: the full-image `Camera` (unbatched) the pose projects through.
      confidence: optional (17,) values for the title.
      filled: optional (17,) bool, joints filled in rather than detected: drawn as hollow
        `FILLED_COLOR` circles in every view.
    """
    pose_world = np.asarray(pose_world, np.float64)
    height, width = image.shape[:2]
    x2d = np.asarray(camera.project(pose_world, cam))
    fig = Figure(figsize=(13.5, 4.6), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 3, 1)
    # extent: pixel (i, j) covers [i, i + 1) x [j, j + 1), the library's pixel convention.
    ax.imshow(image, extent=(0, width, height, 0))
    ax.add_patch(
        Rectangle(tuple(box[:2]), box[2], box[3], fill=False, edgecolor="yellow", linewidth=1.5)
    )
    viz.plot_skeleton_2d(ax, x2d)
    filled = np.zeros(len(x2d), bool) if filled is None else np.asarray(filled, bool)
    hollow = dict(s=40, facecolors="none", edgecolors=FILLED_COLOR, linewidths=1.5)
    if filled.any():
        ax.scatter(*x2d[filled].T, **hollow, label="filled in (not detected)")
        ax.legend(loc="lower right", fontsize=7)
    # The image's frame (plot_skeleton_2d fits the pose, and the box may leave the image).
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(min(0.0, box[0]), max(width, box[0] + box[2]))
    ax.set_ylim(max(height, box[1] + box[3]), min(0.0, box[1]))
    title = "2D reprojection of the 3D pose"
    if confidence is not None:
        title += f" (mean confidence {float(np.mean(confidence)):.2f})"
    ax.set_title(title, fontsize=9)
    azim = viz.front_azimuth(pose_world, np.asarray(cam.center))
    for col, (view, az) in enumerate((("front (camera side)", azim), ("side", azim + 90.0))):
        ax3 = fig.add_subplot(1, 3, 2 + col, projection="3d")
        viz.plot_skeleton_3d(ax3, pose_world, azim=az)
        if filled.any():
            ax3.scatter(*pose_world[filled].T, **hollow)
        ax3.set_title(f"3D {view}", fontsize=9)
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.05, top=0.92, wspace=0.1)
    path = Path(path)
    fig.savefig(path, dpi=fig.dpi)
    return path


if __name__ == "__main__":
    main()
