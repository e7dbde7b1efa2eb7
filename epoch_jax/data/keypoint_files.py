"""Readers of 2D keypoint files written by detectors: COCO results JSON and OpenPose JSON.

- COCO results (`read_coco_results`): the keypoint-detection results format of
  cocodataset.org/#format-results, written by mmpose, detectron2 and most COCO evaluators:
  a JSON list of `{"image_id", "category_id", "keypoints": [x1, y1, v1, ..., x17, y17, v17],
  "score"}`, one entry per detected person; `v` is the keypoint's confidence (or the
  annotation visibility 0/1/2 in ground-truth style files).
- OpenPose (`read_openpose_json`): one `<name>_keypoints.json` per frame (`--write_json`),
  `{"people": [{"pose_keypoints_2d": [x, y, c] * K, ...}]}` with K = 25 (BODY_25, the
  default model) or K = 18 (the COCO model); undetected keypoints are written as 0, 0, 0.

Both return keypoints in the COCO-17 order (`epoch_jax.geometry.keypoints.COCO17_NAMES`) as numpy
float32, to be converted with `keypoints.h36m_from_coco17`. A file that is not JSON, lacks a
field, has a keypoint list of the wrong length or NaN / inf values raises
`DatasetFormatError` naming the file and the field. Missing people are not an error: an
image or frame with nobody gives an empty list.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np
import orjson

from epoch_jax.data.errors import DatasetFormatError, DatasetNotFoundError
from epoch_jax.geometry import keypoints

# COCO's "person" category (the only one with keypoints).
COCO_PERSON_CATEGORY = 1


class Person(NamedTuple):
    """One detected person: kp (17, 2) px and conf (17,) in the COCO-17 order, score."""

    kp: np.ndarray
    conf: np.ndarray
    score: float


def _load_json(path: Path, what: str, layout: str, source: str):
    if not path.is_file():
        raise DatasetNotFoundError(what, path, layout, source)
    data = path.read_bytes()
    try:
        # orjson: strict JSON (no NaN / Infinity), ~4x faster than json on a long video's
        # detections (BENCHMARKS.md, "lift_video's speed").
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        pass  # json names what is wrong, and reads a file that starts with a UTF-8 BOM
    try:
        # parse_constant: JSON has no NaN; Python's json accepts "NaN" / "Infinity" unless told.
        return json.loads(data.decode("utf-8-sig"), parse_constant=_reject_constant)
    except _NonFinite as err:
        raise DatasetFormatError(path, "<file>", f"non-finite number {err} in the JSON") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetFormatError(path, "<file>", f"not a JSON file ({err})") from None


class _NonFinite(ValueError):
    pass


def _reject_constant(name: str):
    raise _NonFinite(name)


_NUMBER_TYPES = frozenset((int, float))  # what JSON numbers parse to (bool is neither)


def _triplets(path: Path, field: str, values, allowed: tuple[int, ...]) -> np.ndarray:
    """A flat [x, y, c] * K list -> (K, 3) float32, K in `allowed`."""
    # The set of the values' types, not an isinstance per value: 3x faster on long files.
    if not isinstance(values, list) or not set(map(type, values)) <= _NUMBER_TYPES:
        raise DatasetFormatError(path, field, "expected a flat list of numbers [x, y, c, ...]")
    if len(values) % 3 or len(values) // 3 not in allowed:
        want = " or ".join(f"{3 * k} ({k} keypoints x 3)" for k in allowed)
        raise DatasetFormatError(path, field, f"expected {want} numbers, got {len(values)}")
    arr = np.asarray(values, np.float64).reshape(-1, 3)
    if not np.isfinite(arr).all():
        raise DatasetFormatError(path, field, "NaN or inf values")
    return arr.astype(np.float32)


COCO_LAYOUT = (
    '[{"image_id": int, "category_id": 1, "keypoints": [x, y, v] * 17, "score": float}, ...]'
)
COCO_SOURCE = "a COCO-17 keypoint detector's results file (mmpose, detectron2, ultralytics)"


def read_coco_results(path: str | os.PathLike) -> dict[int | str, list[Person]]:
    """A COCO keypoint results JSON -> {image_id: [Person, ...]} in file order.

    Entries of other categories are skipped (only the person category has keypoints). Image
    ids that appear with no person are not in the file, so callers look up their own ids
    with `.get(image_id, [])`.
    """
    path = Path(path)
    data = _load_json(path, "COCO keypoint results", COCO_LAYOUT, COCO_SOURCE)
    if not isinstance(data, list):
        raise DatasetFormatError(
            path, "<file>", f"expected a JSON list of detections, got {type(data).__name__}"
        )
    out: dict[int | str, list[Person]] = {}
    for i, det in enumerate(data):
        field = f"[{i}]"
        if not isinstance(det, dict):
            raise DatasetFormatError(path, field, "expected an object per detection")
        for key in ("image_id", "keypoints"):
            if key not in det:
                raise DatasetFormatError(path, f"{field}.{key}", "missing")
        if det.get("category_id", COCO_PERSON_CATEGORY) != COCO_PERSON_CATEGORY:
            continue
        kp = _triplets(path, f"{field}.keypoints", det["keypoints"], (keypoints.NUM_COCO17,))
        score = det.get("score", 1.0)
        if not isinstance(score, int | float) or not math.isfinite(score):
            raise DatasetFormatError(path, f"{field}.score", f"expected a number, got {score!r}")
        image_id = det["image_id"]
        if not isinstance(image_id, int | str) or isinstance(image_id, bool):
            raise DatasetFormatError(path, f"{field}.image_id", f"expected an id, got {image_id!r}")
        out.setdefault(image_id, []).append(Person(kp[:, :2], kp[:, 2], float(score)))
    return out


OPENPOSE_LAYOUT = (
    '<frame>_keypoints.json: {"people": [{"pose_keypoints_2d": [x, y, c] * 25 (BODY_25) or '
    "* 18 (COCO)}]}, or a folder of such files (frames in name order)"
)
OPENPOSE_SOURCE = (
    "OpenPose with --write_json (https://github.com/CMU-Perceptual-Computing-Lab/openpose)"
)


def _natural_key(p: Path):
    # frame_2 before frame_10, as the frames were written.
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def read_openpose_frame(path: str | os.PathLike) -> list[Person]:
    """One OpenPose JSON file -> [Person, ...] (COCO-17 order; BODY_25 or COCO-18 input)."""
    path = Path(path)
    data = _load_json(path, "OpenPose keypoints", OPENPOSE_LAYOUT, OPENPOSE_SOURCE)
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise DatasetFormatError(path, "people", "expected an object with a 'people' list")
    people = []
    for i, person in enumerate(data["people"]):
        field = f"people[{i}].pose_keypoints_2d"
        if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
            raise DatasetFormatError(path, field, "missing")
        kp = _triplets(path, field, person["pose_keypoints_2d"], (25, 18))
        table = keypoints.BODY25_TO_COCO17 if len(kp) == 25 else keypoints.COCO18_TO_COCO17
        coco = kp[np.asarray(table)]
        # OpenPose has no per-person score: the mean confidence of the detected keypoints.
        detected = kp[:, 2] > 0
        score = float(kp[detected, 2].mean()) if detected.any() else 0.0
        people.append(Person(coco[:, :2], coco[:, 2], score))
    return people


def read_openpose_json(path_or_dir: str | os.PathLike) -> list[list[Person]]:
    """OpenPose output -> one [Person, ...] per frame.

    `path_or_dir`: one JSON file (one frame) or a folder of `*.json` files, read in natural
    name order (`frame_2` before `frame_10`).
    """
    return [read_openpose_frame(f) for f in openpose_frame_files(path_or_dir)]


def openpose_frame_files(path_or_dir: str | os.PathLike) -> list[Path]:
    """The files `read_openpose_json` reads, one per frame, in its order."""
    path = Path(path_or_dir)
    if not path.is_dir():
        return [path]
    files = sorted(path.glob("*.json"), key=_natural_key)
    if not files:
        raise DatasetNotFoundError(
            "OpenPose keypoints", path, OPENPOSE_LAYOUT, OPENPOSE_SOURCE, ["*.json"]
        )
    return files
