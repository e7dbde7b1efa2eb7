"""People tracked across a video's frames: each frame's detections assigned to tracks.

`track(frames)`: `frames[t]` is a list of detections of frame t, each (kp (17, 2) px,
visible (17,) bool). Every track predicts where its person is now (its last box and
keypoints moved by its velocity, the box centre's mean motion per frame, times the frames
since it was seen), and each frame's detections are assigned to the tracks by the Hungarian
method (`scipy.optimize.linear_sum_assignment`) on the cost

    (1 - IoU(predicted box, box)) + mean distance of the keypoints visible in both
    / the predicted box's diagonal,

an assignment whose keypoints are further apart than `MAX_KEYPOINT_DISTANCE` diagonals
being refused. A detection left over starts a new track. A track not seen for more than
`max_gap` frames (default `MAX_GAP_FRAMES`) is closed: a person who comes back within the
gap keeps their track, one who comes back later gets a new one. Tracks are numbered in the
order they start. Boxes are those of the visible keypoints.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

# One second at 30 fps: an occlusion of up to a second (someone walking behind another)
# keeps the identity.
MAX_GAP_FRAMES = 30
# A detection whose visible keypoints lie on average more than this many predicted-box
# diagonals from the prediction is not the same person.
MAX_KEYPOINT_DISTANCE = 0.75
# Weight of the newest velocity against the track's previous one (exponential smoothing).
VELOCITY_SMOOTHING = 0.5


@dataclasses.dataclass
class _Track:
    kp: np.ndarray  # (17, 2) last keypoints
    visible: np.ndarray  # (17,) bool
    box: np.ndarray  # (4,) x0, y0, x1, y1
    last: int  # the frame it was last seen in
    velocity: np.ndarray  # (2,) px per frame


def box_of(kp: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(17, 2), (17,) -> (4,) x0, y0, x1, y1 of the visible keypoints."""
    pts = kp[visible]
    return np.concatenate([pts.min(axis=0), pts.max(axis=0)])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (4,) x0, y0, x1, y1 boxes (0 for empty boxes)."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def _cost(tr: _Track, t: int, kp: np.ndarray, visible: np.ndarray) -> float:
    shift = tr.velocity * (t - tr.last)
    box, pred = tr.box + np.tile(shift, 2), tr.kp + shift
    diag = max(float(np.hypot(box[2] - box[0], box[3] - box[1])), 1.0)
    both = tr.visible & visible
    if not both.any():
        return np.inf
    dist = float(np.linalg.norm(pred[both] - kp[both], axis=-1).mean()) / diag
    if dist > MAX_KEYPOINT_DISTANCE:
        return np.inf
    return (1.0 - iou(box, box_of(kp, visible))) + dist


def track(
    frames: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]], max_gap: int = MAX_GAP_FRAMES
) -> np.ndarray:
    """Detections per frame (module docstring) -> (K, T) int: the detection index of track k
    in frame t, -1 where the track has none."""
    if max_gap < 0:
        raise ValueError(f"max_gap: expected a number of frames >= 0, got {max_gap}")
    T = len(frames)
    tracks: list[_Track] = []
    rows: list[np.ndarray] = []
    for t, dets in enumerate(frames):
        live = [k for k, tr in enumerate(tracks) if t - tr.last <= max_gap + 1]
        cost = np.full((len(live), len(dets)), np.inf)
        for a, k in enumerate(live):
            for b, (kp, vis) in enumerate(dets):
                cost[a, b] = _cost(tracks[k], t, np.asarray(kp), np.asarray(vis, bool))
        matched: dict[int, int] = {}
        if cost.size and np.isfinite(cost).any():
            big = np.where(np.isfinite(cost), cost, 1e9)
            for a, b in zip(*linear_sum_assignment(big)):
                if np.isfinite(cost[a, b]):
                    matched[b] = live[a]
        for b, (kp, vis) in enumerate(dets):
            kp, vis = np.asarray(kp, np.float64), np.asarray(vis, bool)
            box = box_of(kp, vis)
            if b in matched:
                tr = tracks[matched[b]]
                step = ((box[:2] + box[2:]) - (tr.box[:2] + tr.box[2:])) / 2.0 / (t - tr.last)
                tr.velocity = VELOCITY_SMOOTHING * step + (1 - VELOCITY_SMOOTHING) * tr.velocity
                tr.kp, tr.visible, tr.box, tr.last = kp, vis, box, t
                rows[matched[b]][t] = b
            else:
                tracks.append(_Track(kp, vis, box, t, np.zeros(2)))
                rows.append(np.full(T, -1, np.int64))
                rows[-1][t] = b
    return np.stack(rows) if rows else np.zeros((0, T), np.int64)
