"""People tracked across a video's frames: each frame's detections assigned to tracks.

`track(frames)`: `frames[t]` is a list of detections of frame t, each (kp (17, 2) px,
visible (17,) bool) or (kp, visible, floor), `floor` (2,) mm the person's position on the
floor (x, y of the pelvis in the world, e.g. from a single-frame lift) or None. Tracking
stays in the image and these numbers: it knows nothing of lifting.

Motion model: each track runs two constant-velocity Kalman filters (`_ConstantVelocity`,
white-noise acceleration; one covariance for both axes, the noise being isotropic): one on
the centre of its visible keypoints in the image (noise in units of the person's box
diagonal, `IMAGE_ACCEL` / `IMAGE_NOISE`), one on its floor position when detections have
one (`FLOOR_ACCEL_MM` / `FLOOR_NOISE_MM`). A track predicts where its person is now, and each
frame's detections are assigned to the live tracks by the Hungarian method
(`scipy.optimize.linear_sum_assignment`) on the cost

    mean distance of the keypoints visible in both, from the track's smoothed pose moved
      to the predicted centre, / the track's box diagonal
    + MOTION_WEIGHT * (Mahalanobis distance^2 of the centre
                       + that of the floor position, at most FLOOR_CLIP) / 2,

an assignment being refused when the keypoints are further apart than
`MAX_KEYPOINT_DISTANCE` diagonals or the centre lies beyond the `GATE` (chi^2, 2 degrees of
freedom) of its prediction. Two people who cross keep their velocities through the frames
where they overlap, and two at different depths keep their floor positions. (The boxes'
overlap, once a term of the cost, is not: with a detector's noise on the extreme keypoints
it favoured the wrong person where two overlap, BENCHMARKS.md.) A detection
left over starts a new track. A track not seen for more than `max_gap` frames (default
`MAX_GAP_FRAMES`) is closed: a person who comes back within the gap keeps their track, one
who comes back later gets a new one. Tracks are numbered in the order they start. Boxes
are those of the visible keypoints. BENCHMARKS.md ("Tracking in 3D") has the crossing,
same-depth and overtaking pairs with detector noise that set these numbers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

# One second at 30 fps: an occlusion of up to a second (someone walking behind another)
# keeps the identity.
MAX_GAP_FRAMES = 30
# A detection whose visible keypoints lie on average more than this many predicted-box
# diagonals from the prediction is not the same person.
MAX_KEYPOINT_DISTANCE = 0.75
# Weight of the newest keypoints in a track's smoothed (centred) pose.
POSE_SMOOTHING = 0.5
# The image filter, in box diagonals: white-noise acceleration per frame^2 and the noise of
# the keypoints' centre (a detector's few px on a person ~100 px tall).
IMAGE_ACCEL = 0.01
IMAGE_NOISE = 0.02
# A new track's velocity: unknown, up to a few hundredths of its diagonal per frame (a walk).
IMAGE_VELOCITY = 0.03
# The floor filter, mm: a walker's acceleration per frame^2 (the pelvis sways with each
# step), a single-frame lift's floor position error at a few metres (~5% of the depth).
FLOOR_ACCEL_MM = 3.0
FLOOR_NOISE_MM = 300.0
FLOOR_VELOCITY_MM = 60.0
# Mahalanobis distances^2: the gate of the centre (chi^2 with 2 dof, p = 1e-4), the most a
# floor position (a lift can be far off) adds, and the motion terms' weight in the cost.
GATE = 18.4
FLOOR_CLIP = 18.4
MOTION_WEIGHT = 0.1


@dataclasses.dataclass
class _ConstantVelocity:
    """A 2D constant-velocity Kalman filter: position, velocity (2,) and their shared 2 x 2
    covariance P (the same for both axes: isotropic noise)."""

    pos: np.ndarray
    vel: np.ndarray
    P: np.ndarray

    @classmethod
    def start(cls, z: np.ndarray, noise: float, velocity: float) -> _ConstantVelocity:
        return cls(np.asarray(z, np.float64), np.zeros(2), np.diag([noise**2, velocity**2]))

    def predicted(self, dt: float, accel: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (2,), covariance (2, 2)) `dt` frames on: F = [[1, dt], [0, 1]], the
        white-noise acceleration's Q = accel^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]."""
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = accel**2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        return self.pos + dt * self.vel, F @ self.P @ F.T + Q

    def distance2(self, z: np.ndarray, dt: float, accel: float, noise: float) -> float:
        """Mahalanobis distance^2 of a measured position from the prediction."""
        pos, P = self.predicted(dt, accel)
        return float(np.sum((np.asarray(z) - pos) ** 2) / (P[0, 0] + noise**2))

    def update(self, z: np.ndarray, dt: float, accel: float, noise: float) -> None:
        pos, P = self.predicted(dt, accel)
        S = P[0, 0] + noise**2
        K = P[:, 0] / S
        y = np.asarray(z, np.float64) - pos
        self.pos, self.vel = pos + K[0] * y, self.vel + K[1] * y
        self.P = P - np.outer(K, P[0])


@dataclasses.dataclass
class _Track:
    pose: np.ndarray  # (17, 2) smoothed keypoints relative to the centre
    visible: np.ndarray  # (17,) bool
    box: np.ndarray  # (4,) x0, y0, x1, y1, last seen
    last: int  # the frame it was last seen in
    image: _ConstantVelocity  # the centre of the visible keypoints, px
    floor: _ConstantVelocity | None  # the floor position, mm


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


def _diagonal(box: np.ndarray) -> float:
    return max(float(np.hypot(box[2] - box[0], box[3] - box[1])), 1.0)


def _detection(det) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    kp, vis = np.asarray(det[0], np.float64), np.asarray(det[1], bool)
    floor = det[2] if len(det) > 2 else None
    floor = None if floor is None else np.asarray(floor, np.float64)
    if floor is not None and (floor.shape != (2,) or not np.isfinite(floor).all()):
        floor = None  # a lift that could not place the person
    return kp, vis, floor, kp[vis].mean(axis=0)


def _cost(tr: _Track, t: int, kp, vis, floor, centre) -> float:
    dt = t - tr.last
    diag = _diagonal(tr.box)
    pred_centre, _ = tr.image.predicted(dt, IMAGE_ACCEL * diag)
    d2 = tr.image.distance2(centre, dt, IMAGE_ACCEL * diag, IMAGE_NOISE * diag)
    if d2 > GATE:
        return np.inf
    both = tr.visible & vis
    if not both.any():
        return np.inf
    dist = float(np.linalg.norm(tr.pose[both] + pred_centre - kp[both], axis=-1).mean()) / diag
    if dist > MAX_KEYPOINT_DISTANCE:
        return np.inf
    motion = d2
    if tr.floor is not None and floor is not None:
        motion += min(tr.floor.distance2(floor, dt, FLOOR_ACCEL_MM, FLOOR_NOISE_MM), FLOOR_CLIP)
    return dist + MOTION_WEIGHT * motion / 2.0


def _start(t: int, kp, vis, floor, centre) -> _Track:
    box = box_of(kp, vis)
    diag = _diagonal(box)
    image = _ConstantVelocity.start(centre, IMAGE_NOISE * diag, IMAGE_VELOCITY * diag)
    floor_kf = None
    if floor is not None:
        floor_kf = _ConstantVelocity.start(floor, FLOOR_NOISE_MM, FLOOR_VELOCITY_MM)
    pose = np.where(vis[:, None], kp - centre, 0.0)
    return _Track(pose, vis, box, t, image, floor_kf)


def _update(tr: _Track, t: int, kp, vis, floor, centre) -> None:
    dt = t - tr.last
    diag = _diagonal(tr.box)
    tr.image.update(centre, dt, IMAGE_ACCEL * diag, IMAGE_NOISE * diag)
    if floor is not None:
        if tr.floor is None:
            tr.floor = _ConstantVelocity.start(floor, FLOOR_NOISE_MM, FLOOR_VELOCITY_MM)
        else:
            tr.floor.update(floor, dt, FLOOR_ACCEL_MM, FLOOR_NOISE_MM)
    rel = kp - centre
    seen_both = tr.visible & vis
    pose = np.where(vis[:, None], rel, tr.pose)
    pose[seen_both] = POSE_SMOOTHING * rel[seen_both] + (1 - POSE_SMOOTHING) * tr.pose[seen_both]
    tr.pose, tr.visible, tr.box, tr.last = pose, tr.visible | vis, box_of(kp, vis), t


def track(frames: Sequence[Sequence[tuple]], max_gap: int = MAX_GAP_FRAMES) -> np.ndarray:
    """Detections per frame (module docstring) -> (K, T) int: the detection index of track k
    in frame t, -1 where the track has none."""
    if max_gap < 0:
        raise ValueError(f"max_gap: expected a number of frames >= 0, got {max_gap}")
    # On use: scipy.optimize is 0.24 s of every `lift_video`'s start, which tracks only with
    # --person=all (BENCHMARKS.md, "lift_video's speed").
    from scipy.optimize import linear_sum_assignment

    T = len(frames)
    tracks: list[_Track] = []
    rows: list[np.ndarray] = []
    for t, raw in enumerate(frames):
        dets = [_detection(d) for d in raw]
        live = [k for k, tr in enumerate(tracks) if t - tr.last <= max_gap + 1]
        cost = np.full((len(live), len(dets)), np.inf)
        for a, k in enumerate(live):
            for b, det in enumerate(dets):
                cost[a, b] = _cost(tracks[k], t, *det)
        matched: dict[int, int] = {}
        if cost.size and np.isfinite(cost).any():
            big = np.where(np.isfinite(cost), cost, 1e9)
            for a, b in zip(*linear_sum_assignment(big)):
                if np.isfinite(cost[a, b]):
                    matched[b] = live[a]
        for b, det in enumerate(dets):
            if b in matched:
                _update(tracks[matched[b]], t, *det)
                rows[matched[b]][t] = b
            else:
                tracks.append(_start(t, *det))
                rows.append(np.full(T, -1, np.int64))
                rows[-1][t] = b
    return np.stack(rows) if rows else np.zeros((0, T), np.int64)
