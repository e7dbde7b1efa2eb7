"""From a detector's 2D keypoints to 3D: what `demo --keypoints` and `lift_video` share.

- Reading (`read_keypoints`): a COCO keypoint results JSON (a JSON list,
  `data.keypoint_files.read_coco_results`) or OpenPose output (a per-frame JSON object with a
  "people" list, or a folder of them, `read_openpose_json`), told apart by their content.
- One person per image / frame (`select_person`): the largest (the bounding box of its
  confident keypoints), the highest-scoring, or the N-th in the file's order.
- The camera when unknown (`camera.from_image_size`): focal length from the image diagonal
  unless a horizontal field of view is given, principal point at the image centre, a level
  camera 1.6 m above the floor unless a pitch / roll is given. The lifted pose comes out in
  that camera's world (gravity-aligned: z up, floor z = 0, as far as the camera was level)
  and in the camera frame (x right, y down, z forward), which does not depend on the
  assumption.
- Lifting (`lift_batched`): COCO-17 -> H36M-17 (`keypoints.h36m_from_coco17`: missing joints
  filled and marked) and LiftNet, both in fixed-size padded batches so that every call of a
  process compiles them once.
- The LiftNet (`load_lifter`): a training run's newest checkpoint, or the model bundled with
  the package; its absence is one `cli.UserError`.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from epoch_jax import pretrained
from epoch_jax.data import keypoint_files
from epoch_jax.data.keypoint_files import Person
from epoch_jax.geometry import camera, keypoints
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter
from epoch_jax.runtime import padded_batches
from epoch_jax.runtime.cli import UserError
from epoch_jax.runtime.errors import ConfigError, MissingFileError
from epoch_jax.runtime.run_files import CheckpointError

# Poses per compiled batch: the conversion and the lift are padded to it (one compile each).
BATCH = lifter.HOST_BATCH
PERSON_CHOICES = ("largest", "score")
LIFTNET_HINT = "python train.py --model=liftnet --workdir={workdir}"


# ----------------------------------------------------------------------------- reading
def read_keypoints(path: str | os.PathLike) -> tuple[str, dict | list]:
    """A keypoint file or folder -> ("coco", {image_id: [Person]}) or ("openpose", [[Person]]).

    A folder is OpenPose's per-frame output; a file is a COCO results list when its JSON is a
    list and one OpenPose frame otherwise (the readers then name what is wrong with it).
    """
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{path}: no such keypoints file or folder")
    if path.is_dir():
        if not any(path.glob("*.json")):
            raise MissingFileError(f"{path}: no OpenPose *.json frame files in this folder")
        return "openpose", keypoint_files.read_openpose_json(path)
    with open(path, "rb") as f:
        head = f.read(4096).lstrip()
    if head[:3] == b"\xef\xbb\xbf":  # a UTF-8 byte-order mark
        head = head[3:].lstrip()
    if head.startswith(b"{"):
        return "openpose", keypoint_files.read_openpose_json(path)
    return "coco", keypoint_files.read_coco_results(path)


def frame_index(image_id: int | str) -> int | None:
    """The frame index an image id names: the int itself, or the last number in a name
    (`frame_000012.jpg` -> 12); None when there is none."""
    if isinstance(image_id, int):
        return image_id
    numbers = re.findall(r"\d+", Path(str(image_id)).stem)
    return int(numbers[-1]) if numbers else None


# ----------------------------------------------------------------------------- selection
def parse_person(text: str) -> str | int:
    """--person: "largest", "score" or a non-negative index."""
    text = str(text).strip().lower()
    if text in PERSON_CHOICES:
        return text
    if text.isdigit():
        return int(text)
    raise ConfigError(f"--person: expected largest, score or an index 0, 1, ..., got {text!r}")


def visible(person: Person, min_conf: float) -> np.ndarray:
    """(17,) bool: the keypoints `keypoints.h36m_from_coco17` would use (not missing)."""
    return ~keypoints.missing_keypoints(person.kp, person.conf, min_conf, xp=np)


def person_size(person: Person, min_conf: float) -> float:
    """Area (px^2) of the bounding box of the person's visible keypoints; 0 when it has fewer
    than `keypoints.MIN_VISIBLE` (such a person cannot be lifted)."""
    return float(person_sizes(person.kp[None], person.conf[None], min_conf)[0])


def person_sizes(kp, conf, min_conf: float) -> np.ndarray:
    """`person_size` of many people at once: (N, 17, 2) px, (N, 17) -> (N,) px^2 float64 (a
    video's every detection in one call, not a call per person: 0.3 s of 10,000 frames)."""
    kp = np.asarray(kp)
    vis = ~keypoints.missing_keypoints(kp, conf, min_conf, xp=np)
    lo = np.where(vis[..., None], kp, np.inf).min(axis=-2)
    hi = np.where(vis[..., None], kp, -np.inf).max(axis=-2)
    extent = hi - lo
    area = (extent[..., 0] * extent[..., 1]).astype(np.float64) + 1e-6  # collinear beats nobody
    return np.where(vis.sum(axis=-1) >= keypoints.MIN_VISIBLE, area, 0.0)


def select_person(people: Sequence[Person], how: str | int, min_conf: float) -> int | None:
    """The index of the person to lift, or None (nobody, or no liftable person).

    `how`: "largest" (`person_size`), "score" (the highest score among the liftable people)
    or an index into `people` (None when there are fewer).
    """
    if isinstance(how, int) or not people:
        return choose_index(len(people), how)
    kp = np.stack([p.kp for p in people])
    conf = np.stack([p.conf for p in people])
    return choose_index(
        len(people), how, person_sizes(kp, conf, min_conf), [p.score for p in people]
    )


def choose_index(n: int, how: str | int, sizes=(), scores=()) -> int | None:
    """`select_person` of n people with their `person_sizes` and scores already known."""
    if isinstance(how, int):
        return how if how < n else None
    liftable = [i for i in range(n) if sizes[i] > 0]
    if not liftable:
        return None
    if how == "score":
        return max(liftable, key=lambda i: scores[i])
    return max(liftable, key=lambda i: sizes[i])


# ----------------------------------------------------------------------------- the lifter
def load_lifter(workdir: str | None, flag: str = "--liftnet"):
    """(params, meta) of a LiftNet run, or of the bundled model when `workdir` is None/"".

    Raises `UserError` naming the flag and the command that makes a run when none can be had.
    """
    if workdir:
        try:
            return lifter.load_liftnet(workdir)
        except (FileNotFoundError, ValueError, CheckpointError) as err:
            hint = LIFTNET_HINT.format(workdir=workdir)
            raise UserError(f"{flag}={workdir}: {err}. Train one with `{hint}`") from None
    try:
        out = lifter.load_liftnet(None)
    except pretrained.PretrainedModelError:
        raise  # a missing or damaged bundled file: its own message names the file
    except (FileNotFoundError, ValueError, CheckpointError):
        hint = LIFTNET_HINT.format(workdir="workdirs/liftnet")
        raise UserError(
            f"no LiftNet: this install has no bundled pretrained model (epoch_jax/pretrained/); "
            f"give {flag}=WORKDIR, a LiftNet training run (`{hint}`)"
        ) from None
    params, meta = out
    return params, {"workdir": None, **meta}


def convert_coco17(kp, conf, min_conf: float) -> keypoints.H36MKeypoints:
    """(N, 17, 2), (N, 17) COCO-17 -> numpy `H36MKeypoints` (N, ...), in padded batches of
    `BATCH` (`padded_batches.map_batches`: one compiled shape)."""
    kp, conf = np.asarray(kp, np.float32), np.asarray(conf, np.float32)
    if len(kp) == 0:
        return keypoints.H36MKeypoints(
            np.zeros((0, 17, 2), np.float32), np.zeros((0, 17), np.float32), np.zeros((0, 17), bool)
        )
    convert = lambda batch: keypoints.h36m_from_coco17(*batch, min_conf=min_conf)
    return padded_batches.map_batches(convert, (kp, conf), BATCH)


def lift_batched(
    params, x2d, cam: Camera, progress: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """LiftNet on (N, 17, 2) px through one unbatched camera -> (world, camera-frame) (N, 17, 3)
    mm, in padded batches of `BATCH` (one compile). `progress(k)` after each batch of k."""
    x2d = np.asarray(x2d, np.float32)
    if not np.isfinite(x2d).all():
        raise ValueError("x2d: non-finite coordinates (drop the poses that cannot be placed)")
    world = lifter.lift_batches(params, x2d, cam, BATCH, on_batch=progress)
    cam_frame = np.asarray(camera.to_camera_frame(world, cam), np.float32)
    return world, cam_frame


# ----------------------------------------------------------------------------- records
def camera_record(
    cam: Camera, image_size, fov_deg: float | None, pitch_deg: float, roll_deg: float
) -> dict:
    """The camera as JSON: {"f", "c", "R", "t"} (`Xc = R X + t`, `u = f Xc / Zc + c`), the
    image size and the assumption it was built on."""
    width = float(image_size[0])
    fov = math.degrees(2.0 * math.atan(width / 2.0 / float(np.asarray(cam.f)[0])))
    return {
        "f": np.asarray(cam.f).tolist(),
        "c": np.asarray(cam.c).tolist(),
        "R": np.asarray(cam.R).tolist(),
        "t": np.asarray(cam.t).tolist(),
        "image_size": [int(v) for v in image_size],
        "fov_deg": fov,
        "focal_from": "image diagonal" if fov_deg is None else "--fov",
        "pitch_deg": float(pitch_deg),
        "roll_deg": float(roll_deg),
        "height_mm": float(np.asarray(cam.center)[2]),
    }


def make_camera(image_size, fov_deg: float | None, pitch_deg: float, roll_deg: float) -> Camera:
    """`camera.from_image_size` with the flags' names in its errors."""
    try:
        return camera.from_image_size(
            image_size[0], image_size[1], fov_deg=fov_deg, pitch_deg=pitch_deg, roll_deg=roll_deg
        )
    except ValueError as err:
        raise UserError(str(err).replace("fov_deg:", "--fov:")) from None


def json_safe(value):
    """Nested lists of floats with NaN / inf replaced by None (JSON has no NaN)."""
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ----------------------------------------------------------------------------- sanity
# A keypoint this many image sizes beyond an edge is "far outside": a camera sees somewhat
# beyond its frame (a detector extrapolates cut-off limbs), but a whole person half an
# image away means keypoints of another frame size (a wrong --image_size) or another video.
FAR_OUTSIDE = 0.5


def far_outside(x2d, visible, image_size, margin: float = FAR_OUTSIDE) -> np.ndarray:
    """(T, J, 2) px, (T, J) bool, (W, H) -> (T,) bool: every visible keypoint of the frame
    lies more than `margin` image sizes outside the image (False without a visible one)."""
    x2d = np.asarray(x2d, np.float64)
    size = np.asarray(image_size, np.float64)
    out = ((x2d < -margin * size) | (x2d > (1.0 + margin) * size)).any(axis=-1)
    visible = np.asarray(visible, bool) & np.isfinite(x2d).all(axis=-1)
    return visible.any(axis=-1) & (out | ~visible).all(axis=-1)


def check_out_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """The output folder `path` if it exists as a folder or can be made (nothing is made
    here); a path that is a file, or under one, is the user's `ConfigError`."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                what = "is a file" if p == path else f"is inside {p}, a file"
                raise ConfigError(f"{flag}={path}: {what}, not a folder (give a folder)")
            if p != path and not os.access(p, os.W_OK | os.X_OK):
                raise ConfigError(f"{flag}={path}: cannot create it in {p} (not writable)")
            break
    return path
