"""The people of a video's keypoints, frame by frame, for `lift_video`.

- `sequence_people`: `in_the_wild.read_keypoints`'s result aligned to the video's frames (an
  OpenPose folder one file per frame; a COCO file by the frame index of each `image_id`).
- One person per frame: `choose` (`in_the_wild.select_person`); every person tracked:
  `track_people` (`tracking.track` on the keypoints and, through `floor_positions`, each
  person's place on the floor as LiftNet lifts it), `pick` a track's per-frame arrays.

Arrays per frame: kp (T, 17, 2) COCO-17 px, conf (T, 17), person (T,) (-1: nobody), score (T,).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epoch_jax.data import keypoint_files
from epoch_jax.data.errors import DatasetFormatError
from epoch_jax.geometry import keypoints, skeleton
from epoch_jax.inference import in_the_wild
from epoch_jax.motion import tracking
from epoch_jax.runtime import cli


def sequence_people(kind: str, data, path: Path, num_frames: int | None):
    """(people per frame, frame ids) from `in_the_wild.read_keypoints`'s result: T lists of
    `Person` and T ids (file stems / image ids; None for a COCO frame without entries)."""
    if kind == "openpose":
        if num_frames is not None and len(data) != num_frames:
            raise cli.UserError(
                f"frame count mismatch: {path} has {len(data)} OpenPose frames, the video "
                f"{num_frames}"
            )
        return list(data), [p.stem for p in keypoint_files.openpose_frame_files(path)]
    index = {}
    for image_id in data:
        i = in_the_wild.frame_index(image_id)
        if i is None or i < 0:
            raise DatasetFormatError(
                path, "image_id", f"{image_id!r} is not a frame index (0, 1, ... or frame_12)"
            )
        if i in index:
            raise DatasetFormatError(
                path, "image_id", f"{index[i]!r} and {image_id!r} are both frame {i}"
            )
        index[i] = image_id
    last = max(index, default=-1)
    if num_frames is not None and last >= num_frames:
        raise cli.UserError(
            f"frame count mismatch: {path} has detections for frame {last} ({index[last]!r}), "
            f"the video has {num_frames} frames (0 to {num_frames - 1})"
        )
    total = last + 1 if num_frames is None else num_frames
    ids = [index.get(i) for i in range(total)]
    return [data[k] if k is not None else [] for k in ids], ids


def choose(people_per_frame, how, min_conf: float):
    """One person per frame: kp (T, 17, 2), conf (T, 17), person (T,) (-1: nobody), score."""
    T = len(people_per_frame)
    kp = np.zeros((T, keypoints.NUM_COCO17, 2), np.float32)
    conf = np.zeros((T, keypoints.NUM_COCO17), np.float32)
    person = np.full(T, -1, np.int64)
    score = np.full(T, np.nan, np.float32)
    sizes, scores = _sizes_and_scores(people_per_frame, min_conf)
    for t, people in enumerate(people_per_frame):
        i = in_the_wild.choose_index(len(people), how, sizes[t], scores[t])
        if i is not None:
            kp[t], conf[t], person[t], score[t] = people[i].kp, people[i].conf, i, people[i].score
    return kp, conf, person, score


def _sizes_and_scores(people_per_frame, min_conf: float):
    """Per frame, its people's `in_the_wild.person_sizes` and scores (lists of (n_t,)), from
    one call over every detection of the video."""
    counts = [len(people) for people in people_per_frame]
    flat = [p for people in people_per_frame for p in people]
    if not flat:
        return [np.zeros(0)] * len(counts), [np.zeros(0)] * len(counts)
    kp = np.stack([p.kp for p in flat])
    conf = np.stack([p.conf for p in flat])
    cuts = np.cumsum(counts)[:-1]
    sizes = np.split(in_the_wild.person_sizes(kp, conf, min_conf), cuts)
    scores = np.split(np.asarray([p.score for p in flat], np.float64), cuts)
    return sizes, scores


def floor_positions(params, x2d: np.ndarray, cam) -> np.ndarray:
    """(N, 17, 2) H36M px -> (N, 2) mm: each pose's pelvis on the floor of the camera's world,
    as LiftNet lifts it (NaN where the pose cannot be placed)."""
    out = np.full((len(x2d), 2), np.nan, np.float32)
    ok = np.isfinite(x2d).all(axis=(-1, -2))
    if ok.any():
        world, _ = in_the_wild.lift_batched(params, x2d[ok], cam)
        out[ok] = world[:, skeleton.ROOT, :2]
    return out


def track_people(people_per_frame, min_conf: float, floor_of=None) -> np.ndarray:
    """(K, T) person index of each track per frame (-1: not there), `tracking.track` over
    the liftable people (`in_the_wild.person_size` > 0). `floor_of`: (N, 17, 2) H36M px ->
    (N, 2) mm floor positions (`floor_positions`), handed to the tracker with each person."""
    frames, index = [], []
    sizes, _ = _sizes_and_scores(people_per_frame, min_conf)
    for people, size in zip(people_per_frame, sizes):
        ok = [i for i in range(len(people)) if size[i] > 0]
        frames.append([(people[i].kp, in_the_wild.visible(people[i], min_conf)) for i in ok])
        index.append(np.asarray([*ok, -1], np.int64))
    if floor_of is not None and any(frames):
        flat = [(p.kp, p.conf) for people, row in zip(people_per_frame, index)
                for p in (people[i] for i in row[:-1])]  # fmt: skip
        kp, conf = (np.stack(a) for a in zip(*flat))
        floor = iter(floor_of(in_the_wild.convert_coco17(kp, conf, min_conf).x2d))
        frames = [[(*det, next(floor)) for det in dets] for dets in frames]
    tracks = tracking.track(frames)
    if not len(tracks):
        return tracks
    # Detection indices within the liftable people -> indices into each frame's people.
    return np.stack([index[t][row] for t, row in enumerate(tracks.T)], axis=1)


def pick(people_per_frame, person: np.ndarray):
    """`choose`'s arrays for given person indices per frame (T,) (-1: nobody)."""
    T = len(people_per_frame)
    kp = np.zeros((T, keypoints.NUM_COCO17, 2), np.float32)
    conf = np.zeros((T, keypoints.NUM_COCO17), np.float32)
    score = np.full(T, np.nan, np.float32)
    for t, i in enumerate(person):
        if i >= 0:
            p = people_per_frame[t][i]
            kp[t], conf[t], score[t] = p.kp, p.conf, p.score
    return kp, conf, np.asarray(person, np.int64), score
