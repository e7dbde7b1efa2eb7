"""A video's 2D keypoints to motion in the world: one body per person, one static camera found
from the people, smooth motion, feet on the floor (`refine_video`; design: docs/video_refine.md).

    result = epoch_jax.refine_video(x2d, conf, image_size, filled=filled, valid=valid, fps=20)

Input: (T, P, 17, 2) H36M-17 pixels (`in_the_wild.convert_coco17`'s `x2d`), (T, P, 17)
confidences, optional (T, P, 17) `filled` flags (joints a detector did not see) and (T, P)
`valid` (the person is in the frame). One optimisation per clip, jitted, batched over people
and over camera restarts, no Python loop over frames, Adam (optax) from the bundled LiftNet's
lifts. Unknowns and terms (docs/video_refine.md argues each):
- per person, one skeleton: 16 bone lengths, left = right by default (10 free lengths), the
  clip's overall scale fixed by the lift's (a monocular camera cannot know it) or by a given
  stature (`person_height_mm`);
- per frame and person: the root's pixel, its log-depth (relative to the focal length, so a
  focal change keeps the 2D and moves only depth) and 16 unit bone directions in the camera
  frame; joints = root + the ancestors' bone vectors, so the bones are constant by
  construction;
- one static camera shared by everyone: focal length (square pixels, principal point at the
  image centre), pitch, roll, height above the floor (the world: z up, floor z = 0, the camera
  at (0, 0, height) looking along +y when level; yaw and floor position are the world's
  gauge);
- terms: Geman-McClure 2D reprojection weighted by confidence (filled joints x `FILLED_WEIGHT`)
  on the scale of each person's keypoint noise, measured on the clip (`keypoint_noise_px`);
  the bone directions near LiftNet's (it resolves depth); Charbonnier acceleration; joint
  limits (a knee bent backwards about the hip line, `losses.knee_hyperextension`) and an
  upright spine (gravity; for people who walk a flat floor only); the floor: a foot in contact is at
  ankle height above it and does not slide; no foot below the floor. Contacts come first
  from the lift under the initial floor (`initial_contacts`), then, halfway through the
  steps, from the refined 3D.

The camera: the initial floor from the lifted ankles and spines (`initial_floor`), the lift
redone under its pitch and roll (`RELIFT` times: LiftNet's people stand upright in the world
of the camera it is given, so under a level guess a tilted camera's people lean). The focal
length is assumed unless given: a clip of people does not determine it (with
`estimate_focal=True`, `RESTART_FOV_DEG` focal lengths start the same optimisation (vmapped);
the lowest loss wins, and the restarts within `EQUAL_LOSS` of it measure how well the clip
determined each value (their spread); on no clip of `benchmarks/video.py` did they agree).
A clip that does not determine the rest (shorter than `MIN_CAMERA_FRAMES`, feet that cover
less than `MIN_GROUND_MM` of ground, a spread beyond `DETERMINED`, no flat floor: the lower
ankle's height spread beyond `FLAT_FLOOR_MM`, then without the floor terms) keeps the
assumption for that value (`ASSUMED_FOV_DEG` across the long side, level,
`ASSUMED_HEIGHT_MM`) and says so in one line (`RefinedVideo.warnings`); where the feet fix no
floor tilt the pitch (and, without a flat floor, the height) comes instead from the feet's
depth below a phone's usual height (`pitch_from_height`). Values given by the
user stay fixed. A camera that moves is refused (`MIN_CONTACT_SHARE`: no foot then stands
still in the static camera's world): the per-frame lifts with a warning.

Bad input: a clip of one frame, a person seen in fewer than `MIN_FRAMES` frames or with every
keypoint filled, a result that is not finite: that person's per-frame lift (under the camera
the others found, or the assumed one) with a one-line warning; never NaN where `valid`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from epoch_jax.data import bodies
from epoch_jax.geometry import camera, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter
from epoch_jax.motion import animation
from epoch_jax.objectives import losses
from epoch_jax.runtime import xla_options

# ----------------------------------------------------------------------------- constants
# Fields of view across the image's long side the restarts start from (phones and webcams
# film at 60-80 deg, a zoomed or older camera narrower), and the one assumed where the clip
# does not determine it and no --fov is given (`camera.from_image_size`'s image diagonal is
# ~47 deg across the long side of a 16:9 image; 65 deg is a phone's main camera's).
RESTART_FOV_DEG = (45.0, 60.0, 75.0)
ASSUMED_FOV_DEG = 65.0
ASSUMED_HEIGHT_MM = 1600.0  # camera.from_image_size's default: a standing person's eye level
# Restarts whose final loss is within this fraction of the best are "equally good" (with
# fewer than two such, every restart counts: the others must have come to the same values).
EQUAL_LOSS = 0.02
# The spread (max - min over the equally good restarts) under which a value is determined:
# focal length (relative), pitch and roll (deg), height (mm); the accuracy targets.
DETERMINED = {"focal": 0.10, "pitch": 3.0, "roll": 3.0, "height": 150.0}
MIN_FRAMES = 3  # a person seen in fewer frames has no velocity or acceleration to refine
# A jump of the keypoints between two frames (a cut, or a tracker that switched people):
# the median joint's move at least JUMP_MIN of the person's image height and JUMP_RATIO times
# the median move over the JUMP_WINDOW frame pairs on either side. Fast motion is fast over
# several frames; a cut is one frame's. Measured on the CMU dev motion's sequences joined end
# to end (`benchmarks/lift_video_speed.py`'s clip, BENCHMARKS.md "Video refinement"): real
# motion's largest ratio 5.9 in 10,000 frames, the joins' median 17.7.
JUMP_MIN = 0.05
JUMP_RATIO = 8.0
JUMP_WINDOW = 10
MIN_CAMERA_FRAMES = 20  # a shorter clip keeps the assumed camera
CAMERA_FRAMES = 256  # the restarts see at most this many (evenly strided) frames
MIN_CONTACT_SHARE = 0.1  # of the frames with a foot standing still: fewer means the camera
# moves (a planted foot then slides in the static camera's world) or there is no floor
MIN_GROUND_MM = 1000.0  # feet covering less ground give no floor tilt nor focal length
# The lower ankle's height spread (`lower_ankle_spread`) above which there is no flat floor:
# 16-28 mm on the benchmark's walks (53 on the test's), 92-177 on its climbing clips.
# The floor's up may lean this far from the people's mean spine (walkers lean forward ~5-10
# deg, the initial floor of a walk is within ~2-4 deg of the truth); further, the feet's plane
# is not a floor under them (an 85 deg roll came from a clip whose walk ran into the camera).
MAX_FLOOR_TILT_DEG = 30.0
FLAT_FLOOR_MM = 80.0  # a person whose root moves less over the clip gives no focal length
FILLED_WEIGHT = 0.1  # a filled joint's reprojection weight relative to a detected one
# Adam steps (half with the 2D contacts, half with the 3D ones). 600: on the tuning draw of
# `benchmarks/video.py` 300 -> 600 -> 1,000 gave world errors of 39.8 / 39.2 / 39.2 mm and
# acceleration errors of 9.0 / 8.0 / 7.9 mm/frame^2 (BENCHMARKS.md, "Video refinement").
STEPS = 600
LEARNING_RATE = 0.02
# The lift's bone directions, averaged over 2 frames each side, start and anchor the solve
# (measured in BENCHMARKS.md, "Video refinement": less jitter and sliding, same PA-MPJPE).
LIFT_SMOOTH = 2
RELIFT = 2  # times the lift is redone under the floor's pitch and roll (`_run`; 3 gains nothing)
# Ankle joint height above the floor of a foot standing on it (the H36M ankle joint).
# Measured: the median height of a still ankle (moving < 5 mm/frame) on the train split of
# the CMU dev set (../shared/data/cmu_mocap17_dev.npz): 90.0 mm (10th-25th percentile 82-85).
ANKLE_MM = 90.0
# Term scales (each term is a mean of squared residuals over these).
# The 2D scale follows each person's keypoint noise measured on the clip (`keypoint_noise_px`):
# SIGMA_2D of the person's height in the image at `benchmarks/video.py`'s detector noise,
# NOMINAL_NOISE of the height, and in proportion to the noise elsewhere (a Gaussian's weight
# goes as 1 / sigma^2), never under MIN_SIGMA_2D (the strongest 2D term measured: at 0.3%
# noise). Against the fixed scale on the tuning draws (seeds 1 / 2, BENCHMARKS.md "Video
# refinement"), with the weight 2 it allows: world error at 0.3% noise -2.3 / -1.1 mm, at 0.6%
# -0.5 / -0.3, at 1.2% +0.2 / -0.1 with the acceleration error 9.9 / 10.0 -> 8.9 / 8.9
# mm/frame^2. Where the noise cannot be measured (no 3 frames of detected joints), SIGMA_2D.
SIGMA_2D = 0.01
NOMINAL_NOISE = 0.006
MIN_SIGMA_2D = 0.005
GM_SCALE = 3.0  # Geman-McClure: residuals beyond ~3 sigma count less and less
SIGMA_DIR = 0.2  # bone-direction deviation from the lift (unit vectors; ~11 deg)
SIGMA_ACC_MM_S2 = 2000.0  # joint acceleration (5 mm/frame^2 at 20 fps), Charbonnier
SIGMA_FLOOR_MM = 20.0  # contact foot height
SIGMA_SLIDE_MM_S = 100.0  # contact foot horizontal speed (5 mm/frame at 20 fps)
SIGMA_UP_DEG = 10.0  # the pelvis-neck line's lean from the vertical (gravity: people stand)
# The camera's roll: a phone held to film is level within a few degrees (a stronger roll shows
# as a crooked horizon). A prior, for the clips whose people lean (bending, sport): their floor
# alone rolled it by 13 deg on one benchmark clip.
SIGMA_ROLL_DEG = 5.0
# Where the feet do not fix the floor's tilt (they cover under MIN_GROUND_MM, or there is no
# flat floor), the pitch is the most probable one given the feet's height below the camera
# and these priors (`pitch_from_height`): a phone held to film by a standing adult, between
# chest (~1.2 m) and eye height (~1.6 m), or on a tripod (the phone-like cameras:
# 1.0-1.8 m), and aimed at people within about 10 deg of level. At 5 m, 300 mm of height is
# 3.4 deg of pitch: half the level assumption's error on the benchmark's tuning draw
# (BENCHMARKS.md, "Video refinement").
PRIOR_HEIGHT_MM = 1500.0
SIGMA_PRIOR_HEIGHT_MM = 300.0
SIGMA_PRIOR_PITCH_DEG = 10.0
PITCH_GRID_DEG = 0.25  # the pitch's resolution in `pitch_from_height`'s search
# There the ground is the 80th percentile of the lower ankle's depth below the camera (the
# lowest fifth of the feet; averaged over 9 frames first, against the lift's depth noise):
# people on these clips climb onto things and the phone's holder stands on the ground. On the
# tuning draws (seeds 1 / 2) against the 60th percentile of a walk's floor: world error 38.33
# / 43.60 -> 37.94 / 43.30 mm, the unseen clips' pitch 1.70 / 3.80 -> 1.45 / 3.31 deg off at
# the median; the 90th and 97th gave the pitch closer still but the spine leaned more.
PRIOR_FEET_PERCENTILE = 80.0
PRIOR_FEET_SMOOTH = 4
# With the camera height given, what is left is the lifted feet's depth: at the true pitch
# the floor under them was a median 69 mm off the true height on the tuning draw of
# `benchmarks/video.py` (the twin's lifts; 330 and 1,000 mm on two unseen seated windows).
SIGMA_FEET_HEIGHT_MM = 100.0
# The 2D weight 2 (was 1) spends some of the acceleration headroom the 600 steps gave: on
# the tuning draw world error 39.2 -> 38.2 mm, acceleration 8.0 -> 8.6 mm/frame^2. On a fixed
# 2D scale it had to be 1.5: at twice the benchmark's noise 2 gave an acceleration error of
# 11.0 against 9.9; on the measured noise's scale (SIGMA_2D above) 8.9 (BENCHMARKS.md).
WEIGHTS = {
    "2d": 2.0,
    "lift": 1.0,
    "accel": 0.3,
    "limbs": 1.0,
    "floor": 1.0,
    "slide": 0.3,
    "upright": 0.3,
}
# Contact: a foot within CONTACT_HEIGHT_MM above ankle height and slower than
# CONTACT_SPEED_MM_S horizontally (`_contacts_3d`).
CONTACT_HEIGHT_MM = 60.0
CONTACT_SPEED_MM_S = 300.0
# An ankle keypoint that moves under 0.5% of the person's image height per frame (3-frame
# smoothed; the detector noise is ~0.6% per frame before smoothing) is a contact too when the
# lifted foot is within CONTACT_HEIGHT_2D_MM of ankle height, on a floor whose tilt is known:
# the lift's depth noise moves planted feet in 3D (`still_2d`; BENCHMARKS.md "Video
# refinement": on the tuning draw's walks, lifted by the held-out twin, sliding 5.0 -> 1.4).
STILL_2D = 0.005
CONTACT_HEIGHT_2D_MM = 150.0
FEET = (3, 6)  # RFoot, LFoot (ankles)
_MIN_DEPTH_MM = 100.0
_PAD_FRAMES = 64  # clips are padded to a multiple (fewer compilations)


def _bone_groups(symmetric: bool) -> np.ndarray:
    """(16,) the length group of each bone (bone b = child joint b + 1)."""
    canon = list(range(1, skeleton.NUM_JOINTS))
    if symmetric:
        for left, right in zip(skeleton.JOINTS_LEFT, skeleton.JOINTS_RIGHT, strict=True):
            canon[right - 1] = left
    _, groups = np.unique(np.asarray(canon), return_inverse=True)
    return groups.astype(np.int32)


def _ancestry() -> np.ndarray:
    """(17, 16): A[j, b] = 1 when bone b lies on the path from the root to joint j."""
    A = np.zeros((skeleton.NUM_JOINTS, len(skeleton.BONES)), np.float32)
    for j in range(skeleton.NUM_JOINTS):
        k = j
        while skeleton.PARENTS[k] >= 0:
            A[j, k - 1] = 1.0
            k = skeleton.PARENTS[k]
    return A


def rotation(pitch, roll) -> jax.Array:
    """World-to-camera R of `camera.from_image_size` (Rz(roll) Rx(pitch) GAMMA), radians."""
    return camera.rot_z(roll) @ camera.rot_x(pitch) @ jnp.asarray(camera.GAMMA_FROM_WORLD)


def make_camera(image_size, focal: float, pitch_deg: float, roll_deg: float, height_mm: float):
    """The `Camera` (numpy float32) of the refinement's parameters."""
    W, H = (float(v) for v in image_size)
    fov = camera.fov_from_focal(W, focal)
    return camera.from_image_size(
        W, H, fov_deg=fov, pitch_deg=pitch_deg, roll_deg=roll_deg, height_mm=height_mm
    )


# ----------------------------------------------------------------------------- the result
@dataclasses.dataclass
class RefinedVideo:
    """What `refine_video` returns (numpy; NaN only where `valid` is False).

    pose_world (T, P, 17, 3) mm: z up, floor z = 0, the camera at (0, 0, height_mm).
    pose_camera (T, P, 17, 3) mm: x right, y down, z forward.
    bone_lengths (P, 16) mm (order of `skeleton.BONES`); contact (T, P, 2) bool (RFoot,
    LFoot on the floor); valid (T, P); refined (P,) bool (False: that person's per-frame
    lift); reprojection_px (T, P) mean 2D error of the detected joints.
    camera: the `Camera`; focal_px, fov_deg, pitch_deg, roll_deg, height_mm its values;
    camera_from {name: "estimated" | "given" | "assumed" | "prior" (`pitch_from_height`)};
    spread {name: the spread of the equally good restarts, relative for the focal length, deg,
    mm; for a "prior" value twice its posterior standard deviation}; determined {name: bool};
    restarts: number of focal-length restarts tried (1: the focal length given or assumed);
    warnings: one line each; terms: the final loss terms; keypoint_noise_px (P,): each
    person's measured keypoint noise (`keypoint_noise_px`, NaN where not measurable), which
    scales the 2D term; jumps (T, P) bool: frames whose keypoints jumped from the frame
    before (`keypoint_jumps`: a cut or a switch of people), not smoothed across.
    """

    pose_world: np.ndarray
    pose_camera: np.ndarray
    bone_lengths: np.ndarray
    contact: np.ndarray
    valid: np.ndarray
    refined: np.ndarray
    reprojection_px: np.ndarray
    camera: Camera
    focal_px: float
    fov_deg: float
    pitch_deg: float
    roll_deg: float
    height_mm: float
    camera_from: dict
    spread: dict
    determined: dict
    restarts: int
    warnings: list
    terms: dict = dataclasses.field(default_factory=dict)
    keypoint_noise_px: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    jumps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), bool))

    def camera_record(self) -> dict:
        """The camera estimate as JSON-ready values (a spread not measured: None)."""

        def safe(v):
            return float(v) if math.isfinite(v) else None

        return {
            "focal_px": self.focal_px,
            "fov_deg": self.fov_deg,
            "pitch_deg": self.pitch_deg,
            "roll_deg": self.roll_deg,
            "height_mm": self.height_mm,
            "from": dict(self.camera_from),
            "spread": {k: safe(v) for k, v in self.spread.items()},
            "determined": dict(self.determined),
            "restarts": int(self.restarts),
        }


# ----------------------------------------------------------------------------- the model
def _lengths(loglen, loglen0, groups, height, has_height, scale_free):
    """(P, G) log lengths -> (P, 16) mm with the scale gauge (module docstring)."""
    L = jnp.exp(loglen[:, groups])
    given = has_height[:, None]
    L_given = L * (height / bodies.stature_mm(L))[:, None]
    gauge = jnp.mean(loglen - loglen0)
    # The scale: a given stature, else a given camera height (`scale_free`), else the lift's.
    L_free = jnp.where(jnp.any(has_height) | scale_free, L, L * jnp.exp(-gauge))
    return jnp.where(given, L_given, L_free)


def _joints_camera(theta, data, cam_values, groups, ancestry):
    """(T, P, 17, 3) camera-frame joints of the parameters."""
    f = cam_values["f"]
    c = data["c"]
    L = _lengths(
        theta["loglen"],
        data["loglen0"],
        groups,
        data["height"],
        data["has_height"],
        data["scale_free"],
    )
    d = theta["dirs"]
    d = d / jnp.sqrt(jnp.sum(d * d, -1, keepdims=True) + 1e-12)
    bones = d * L[None, :, :, None]  # (T, P, 16, 3)
    uv = theta["root_uv"] * data["uv_unit"] + c  # (T, P, 2) px
    z = jnp.exp(theta["root_logz"]) * (f / data["f0"])  # depth follows the focal length
    root = jnp.concatenate([(uv - c) / f * z[..., None], z[..., None]], -1)
    joints = root[..., None, :] + jnp.einsum("jb,tpbk->tpjk", ancestry, bones)
    return joints, d, L


def _camera_values(theta_cam, given, fixed):
    raw = {
        "f": jnp.exp(theta_cam["logf"]),
        "pitch": theta_cam["pitch"],
        "roll": theta_cam["roll"],
        "height": theta_cam["height_m"] * 1000.0,
    }
    return {k: jnp.where(fixed[k], given[k], v) for k, v in raw.items()}


def _world(joints_c, cam):
    R = rotation(cam["pitch"], cam["roll"])
    return jnp.einsum("ij,tpki->tpkj", R, joints_c) + jnp.stack([0.0, 0.0, cam["height"]]).astype(
        joints_c.dtype
    )


def _gm(r2):
    return r2 / (1.0 + r2 / GM_SCALE**2)


def _slide_axes(floor_on):
    """(3,) the axes a contact foot must not move along: the floor's two, or all three where
    there is no floor (a foot planted on a step or a box stands still too)."""
    return jnp.stack([1.0, 1.0, 1.0 - jnp.asarray(floor_on, jnp.float32)])


def still_2d(
    x2d: np.ndarray, valid: np.ndarray, height_px: np.ndarray, link: np.ndarray | None = None
) -> np.ndarray:
    """(T, P, 2) soft stillness of the ankles in the image: (T, P, 17, 2) px keypoints smoothed
    over 3 frames, a speed under `STILL_2D` of the person's image height per frame. `link`:
    (T, P) `_links` (None: every frame follows on from the one before)."""
    feet = np.asarray(x2d, np.float64)[:, :, list(FEET)]
    if link is None:
        feet = _smooth(feet, 1)
    else:
        feet = np.stack(
            [_smooth_within(feet[:, p], link[:, p], 1) for p in range(feet.shape[1])], 1
        )
    grad = np.gradient(feet, axis=0) if link is None else _gradient_within(feet, link, np)
    speed = np.linalg.norm(grad, axis=-1) / height_px[None, :, None]
    still = 1.0 / (1.0 + np.exp(np.minimum((speed - STILL_2D) / (0.25 * STILL_2D), 50.0)))
    return (still * valid[..., None]).astype(np.float32)


def _contacts_3d(feet, fps, floor_on=True, still2d=None, link=None):
    """(T, P, 2) soft contacts of the feet from their (T, P, 2, 3) world positions: low and
    still on a floor, still (in 3D) without one; with `still2d` ((T, P, 2), `still_2d`), also
    a foot still in the image near the floor. `link` (T, P): `_links` (None: no jumps)."""
    z = feet[..., 2] - ANKLE_MM
    grad = jnp.gradient(feet, axis=0) if link is None else _gradient_within(feet, link, jnp)
    vel = grad * fps * _slide_axes(floor_on)
    speed = jnp.sqrt(jnp.sum(vel * vel, -1) + 1e-6)
    low = jnp.where(floor_on, jax.nn.sigmoid((CONTACT_HEIGHT_MM - z) / 15.0), 1.0)
    still = jax.nn.sigmoid((CONTACT_SPEED_MM_S - speed) / 50.0)
    if still2d is None:
        return low * still
    low2 = jnp.where(floor_on, jax.nn.sigmoid((CONTACT_HEIGHT_2D_MM - z) / 15.0), 1.0)
    return jnp.maximum(low * still, still2d * low2)


def _loss(theta, data, given, fixed, contact, groups, ancestry, fps, weights):
    cam = _camera_values(theta["cam"], given, fixed)
    joints, d, _ = _joints_camera(theta, data, cam, groups, ancestry)
    w2 = data["w2d"]  # (T, P, 17)
    z = jnp.maximum(joints[..., 2], _MIN_DEPTH_MM)
    proj = cam["f"] * joints[..., :2] / z[..., None] + data["c"]
    r2 = jnp.sum((proj - data["x2d"]) ** 2, -1) / data["sigma_px"][None, :, None] ** 2
    e2d = jnp.sum(w2 * _gm(r2)) / jnp.maximum(jnp.sum(w2), 1.0)
    frame_w = data["frame_w"]  # (T, P) 1 for frames inside the person's span
    dl = jnp.sum((d - data["dirs_lift"]) ** 2, -1) / SIGMA_DIR**2  # (T, P, 16)
    lw = data["valid_w"][..., None]
    elift = jnp.sum(lw * dl) / jnp.maximum(jnp.sum(lw) * dl.shape[-1], 1.0)
    acc = (joints[2:] - 2.0 * joints[1:-1] + joints[:-2]) * fps**2 / SIGMA_ACC_MM_S2
    link = data["link"]  # (T, P) 1 where frame t follows on from frame t - 1 (no jump)
    aw = (frame_w[2:] * frame_w[1:-1] * frame_w[:-2] * link[2:] * link[1:-1])[..., None]
    # Charbonnier (quadratic for jitter, linear for a heel strike's true spike).
    rho = 2.0 * (jnp.sqrt(1.0 + jnp.sum(acc**2, -1)) - 1.0)
    eacc = jnp.sum(aw * rho) / jnp.maximum(jnp.sum(aw) * 17.0, 1.0)
    bent_back = jax.nn.relu(losses.knee_hyperextension(joints)) / 0.1  # (T, P, 2)
    elimb = jnp.sum(frame_w[..., None] * bent_back**2) / jnp.maximum(jnp.sum(frame_w) * 2.0, 1.0)
    # Only the feet and the spine's ends are needed in the world: 4 of 17 joints per step.
    key = jnp.stack([joints[:, :, j] for j in (*FEET, skeleton.ROOT, skeleton.NECK)], 2)
    key = _world(key, cam)
    feet = key[:, :, :2]
    fz = (feet[..., 2] - ANKLE_MM) / SIGMA_FLOOR_MM
    cw = contact * frame_w[..., None]
    below = jax.nn.relu(-fz - 1.0)
    efloor = (jnp.sum(cw * fz**2) + jnp.sum(frame_w[..., None] * below**2)) / jnp.maximum(
        jnp.sum(frame_w) * 2.0, 1.0
    )
    step = (feet[1:] - feet[:-1]) * _slide_axes(data["floor_on"]) * fps / SIGMA_SLIDE_MM_S
    sw = cw[1:] * cw[:-1] * link[1:, :, None]
    # Geman-McClure: a "contact" foot that moves far is a wrong label, not a slide to undo.
    eslide = jnp.sum(sw * _gm(jnp.sum(step**2, -1))) / jnp.maximum(jnp.sum(frame_w) * 2.0, 1.0)
    spine = key[:, :, 3] - key[:, :, 2]
    cos_up = spine[..., 2] / jnp.sqrt(jnp.sum(spine * spine, -1) + 1e-6)
    lean = (1.0 - cos_up) / (1.0 - math.cos(math.radians(SIGMA_UP_DEG)))
    eup = jnp.sum(frame_w * _gm(lean)) / jnp.maximum(jnp.sum(frame_w), 1.0)
    terms = {
        "2d": e2d,
        "lift": elift,
        "accel": eacc,
        "limbs": elimb,
        "floor": efloor,
        "slide": eslide,
        "upright": eup,
    }
    total = sum(weights[k] * v for k, v in terms.items())
    return total, (terms, feet)


def _solve(theta0, data, given, fixed, contact0, weights, groups, steps, fps):
    """One restart: Adam for `steps` (2D contacts for the first half, 3D ones after)."""
    ancestry = _ancestry()
    schedule = optax.cosine_decay_schedule(LEARNING_RATE, steps, alpha=0.05)
    opt = optax.adam(schedule)

    # Jitted inner functions: the two scans share one trace of the step, and the two forward
    # passes one of the loss (tracing is a cost of every run, BENCHMARKS.md "lift_video's
    # speed"); XLA inlines them.
    @jax.jit
    def loss_fn(theta, contact):
        return _loss(theta, data, given, fixed, contact, groups, ancestry, fps, weights)

    grad_fn = jax.grad(lambda th, ct: loss_fn(th, ct)[0])

    @jax.jit
    def run(carry, _):
        theta, state, contact = carry
        updates, state = opt.update(grad_fn(theta, contact), state, theta)
        return (optax.apply_updates(theta, updates), state, contact), None

    state = opt.init(theta0)
    half = steps // 2
    (theta, state, _), _ = jax.lax.scan(run, (theta0, state, contact0), None, length=half)
    _, (_, feet) = loss_fn(theta, contact0)
    contact = _contacts_3d(feet, fps, data["floor_on"], data["still2d"], data["link"])
    (theta, state, _), _ = jax.lax.scan(run, (theta, state, contact), None, length=steps - half)
    return _solution(theta, contact, loss_fn, data, given, fixed, groups, ancestry)


def _solution(theta, contact, loss_fn, data, given, fixed, groups, ancestry) -> dict:
    """What a solve returns of its final parameters (`loss_fn(theta, contact)`: `_loss`)."""
    total, (terms, _) = loss_fn(theta, contact)
    cam = _camera_values(theta["cam"], given, fixed)
    joints, _, L = _joints_camera(theta, data, cam, groups, ancestry)
    world = _world(joints, cam)
    return {
        "theta": theta,
        "loss": total,
        "terms": terms,
        "joints": joints,
        "world": world,
        "lengths": L,
        "cam": cam,
        "contact": contact,  # the labels the floor terms used
    }


def _solve_restarts(
    theta0, data, per_restart, given, fixed, contact0, weights, fps, *, groups, steps
):
    """`_solve` vmapped over the restarts (leading axis of theta0, per_restart, contact0);
    jitted by `_solver`."""
    groups = np.asarray(groups, np.int32)

    def one(theta, restart, contact):
        return _solve(
            theta, {**data, **restart}, given, fixed, contact, weights, groups, steps, fps
        )

    return jax.vmap(one)(theta0, per_restart, contact0)


@functools.lru_cache(maxsize=1)
def _solver():
    """`_solve_restarts` jitted, without XLA:CPU's YNN fusions: the step's norms and sums over
    (..., 3) points run several times faster without them (`runtime.xla_options`)."""
    return jax.jit(
        _solve_restarts,
        static_argnames=("groups", "steps"),
        compiler_options=xla_options.without_ynn_fusions(),
    )


# ----------------------------------------------------------------------------- set-up
def keypoint_noise_px(x2d: np.ndarray, valid: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """(P,) px: each person's keypoint noise (one coordinate's standard deviation) from the
    clip's (T, P, 17, 2) keypoints, `valid` (T, P), `filled` (T, P, 17): the median absolute
    second difference over frames of the detected joints, / (0.6745 sqrt 6) (i.i.d. noise of
    sigma gives second differences of sigma sqrt 6, whose median absolute is 0.6745 of that:
    robust to a fast limb's own acceleration). The motion adds ~0.15% of the person's height
    at 20 fps (the benchmark's clips without noise). NaN with no three consecutive frames."""
    T, P = x2d.shape[:2]
    ok = valid[..., None] & ~filled  # (T, P, 17)
    out = np.full(P, np.nan)
    if T < 3:
        return out
    acc = x2d[2:] - 2.0 * x2d[1:-1] + x2d[:-2]  # (T - 2, P, 17, 2)
    seen = ok[2:] & ok[1:-1] & ok[:-2]
    for p in range(P):
        a = np.abs(acc[:, p][seen[:, p]]).ravel()
        if a.size:
            out[p] = float(np.median(a)) / (0.6745 * math.sqrt(6.0))
    return out


def keypoint_jumps(x2d: np.ndarray, valid: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """(T, P) bool: frame t's keypoints jumped from frame t - 1's (`JUMP_MIN`, `JUMP_RATIO`:
    a cut or a switch of people, across which the motion is not smoothed), and stayed for at
    least `MIN_FRAMES` frames (a shorter stay is a detector's glitch). (T, P, 17, 2) px,
    `valid` (T, P), `filled` (T, P, 17); only pairs of consecutive frames with the person in
    both, over the joints detected in both."""
    T, P = x2d.shape[:2]
    out = np.zeros((T, P), bool)
    if T < 2:
        return out
    seen = valid[..., None] & ~filled
    ok = seen[1:] & seen[:-1]  # (T - 1, P, 17): the joints detected in both frames
    move = np.linalg.norm(np.diff(np.asarray(x2d, np.float64), axis=0), axis=-1)
    move = np.where(ok, move, np.nan)
    none = ~ok.any(-1)  # no joint seen in both frames: no jump (and no all-NaN median)
    move[none] = 0.0
    move = np.where(none, np.nan, np.nanmedian(move, axis=-1))  # (T - 1, P)
    for p in range(P):
        m = move[:, p] / _person_height_px(x2d[:, p], valid[:, p])
        pairs = np.flatnonzero(np.isfinite(m) & (m > JUMP_MIN))
        for i in pairs:
            around = np.r_[m[max(0, i - JUMP_WINDOW) : i], m[i + 1 : i + 1 + JUMP_WINDOW]]
            around = around[np.isfinite(around)]
            if around.size and m[i] > JUMP_RATIO * max(np.median(around), 1e-6):
                out[i + 1, p] = True
        # A "shot" of fewer than MIN_FRAMES frames is a detector's glitch (one frame on someone
        # else, then back), not a cut: no jump at either end, so that the smoothness holds the
        # glitch's frames to their neighbours as before.
        starts = np.r_[0, np.flatnonzero(out[:, p]), T]
        for a, b in itertools.pairwise(starts):
            if b - a < MIN_FRAMES:
                out[[k for k in (a, b) if 0 < k < T], p] = False
    return out


def _segments(jumps: np.ndarray) -> np.ndarray:
    """(T, P) bool `keypoint_jumps` -> (T, P) int: the shot each frame is in (0, 1, ...)."""
    return np.cumsum(jumps, axis=0)


def _smooth_within(x: np.ndarray, link: np.ndarray, k: int) -> np.ndarray:
    """`_smooth` of (T, ...) within each shot of `link` ((T,) `_links`): not across a jump."""
    out = np.empty(x.shape, np.float64)
    cuts = np.flatnonzero(np.asarray(link)[1:] == 0) + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(x)]):
        out[a:b] = _smooth(x[a:b], k)
    return out


def _links(segment: np.ndarray) -> np.ndarray:
    """(T, P) `_segments` -> (T, P) float32: 1 where frame t follows on from frame t - 1 in
    the same shot (and at t = 0), 0 at a jump."""
    link = np.ones(segment.shape, np.float32)
    link[1:] = segment[1:] == segment[:-1]
    return link


def _gradient_within(x, link, xp):
    """`xp.gradient(x, axis=0)` of (T, P, ...) with one-sided differences at the frames next
    to a jump (`link` (T, P) 0 there): the same values where nothing jumps."""
    central = xp.gradient(x, axis=0)
    if x.shape[0] < 2:
        return central
    step = x[1:] - x[:-1]  # (T - 1, P, ...): frame t - 1 to t
    zero = xp.zeros_like(x[:1])
    back = xp.concatenate([zero, step])  # into frame t
    ahead = xp.concatenate([step, zero])  # out of frame t
    link = xp.asarray(link)[(slice(None), slice(None)) + (None,) * (x.ndim - 2)] > 0
    ok_back = link  # frame t follows on from t - 1
    ok_ahead = xp.concatenate([link[1:], xp.ones_like(link[:1])])  # t + 1 follows on from t
    one_sided = xp.where(ok_back, back, xp.where(ok_ahead, ahead, 0.0))
    return xp.where(ok_back & ok_ahead, central, one_sided)


def _person_height_px(x2d: np.ndarray, valid: np.ndarray) -> float:
    ext = x2d.max(-2) - x2d.min(-2)  # (T, 2)
    size = np.max(ext, -1)[valid]
    return float(max(np.median(size), 10.0)) if size.size else 100.0


def _smooth(x: np.ndarray, k: int = 2) -> np.ndarray:
    """(T, ...) centred moving average over 2k + 1 frames (shorter at the ends)."""
    return animation.smooth_valid(x, np.ones(len(x), bool), 2 * k + 1).astype(np.float64)


def up_vector(pitch, roll) -> np.ndarray:
    """(3,) the world's up direction in the camera frame of `rotation(pitch, roll)`."""
    return np.array(
        [math.sin(roll) * math.cos(pitch), -math.cos(roll) * math.cos(pitch), -math.sin(pitch)]
    )


def initial_floor(lifts: list, pitch=None, roll=None, height=None):
    """(pitch, roll, height mm) of the floor under per-frame lifts (camera frame), or None.

    `lifts`: each person's (N, 17, 3) lifted frames. The up direction minimises
    `n^T (C + lam (I - s s^T)) n` over unit n: C the covariance of each frame's lower ankle
    over `SIGMA_FLOOR_MM^2` (the feet lie on the floor: it fixes the tilt along the ground
    they cover, and a straight walk covers a line) and s the mean pelvis-to-neck direction
    (people stand upright: it fixes the tilt across that line), lam = 1 / sin^2(SIGMA_UP_DEG
    / 2); with the roll free, plus (n_x / sin SIGMA_ROLL_DEG)^2 (`SIGMA_ROLL_DEG`). The
    height is the 60th percentile of the lower ankle's distance below the camera plus
    `ANKLE_MM` (at most one foot is in the air at a time when walking). Given values
    (radians, mm) are kept.
    """
    lifts = [np.asarray(lp, np.float64) for lp in lifts if len(lp)]
    if not lifts:
        return None
    spine = np.concatenate([lp[:, skeleton.NECK] - lp[:, skeleton.ROOT] for lp in lifts])
    s = np.mean(spine / np.linalg.norm(spine, axis=-1, keepdims=True), 0)
    s /= max(np.linalg.norm(s), 1e-9)
    if pitch is not None and roll is not None:
        up = up_vector(pitch, roll)
    else:
        low = []
        for lp in lifts:
            feet = lp[:, list(FEET)]
            k = np.argmin(feet @ s, axis=-1)  # the lower foot (furthest along -up)
            low.append(feet[np.arange(len(lp)), k])
        pts = np.concatenate(low)
        C = np.cov((pts - pts.mean(0)).T) / SIGMA_FLOOR_MM**2 if len(pts) > 2 else 0.0
        lam = 1.0 / math.sin(math.radians(SIGMA_UP_DEG / 2.0)) ** 2
        M = C + lam * (np.eye(3) - np.outer(s, s))
        up = np.linalg.eigh(M)[1][:, 0]
        if abs(up @ s) < math.cos(math.radians(MAX_FLOOR_TILT_DEG)):
            # The feet's own plane is not under the people (keypoints off, or no floor); asked
            # before the roll prior, which would level any plane.
            return None
        if roll is None:  # up's component along the camera's x axis is sin(roll) cos(pitch)
            M[0, 0] += 1.0 / math.sin(math.radians(SIGMA_ROLL_DEG)) ** 2
            up = np.linalg.eigh(M)[1][:, 0]
        up = up if up @ s > 0 else -up
    p_est = math.asin(float(np.clip(-up[2], -1.0, 1.0)))
    r_est = math.atan2(float(up[0]), float(-up[1]))
    if pitch is not None:
        p_est = pitch
    if roll is not None:
        r_est = roll
    up = up_vector(p_est, r_est)
    if height is None:
        height = float(floor_height(lifts, up[:, None])[0])
    if not (np.isfinite([p_est, r_est, height]).all() and height > 0):
        return None
    return p_est, r_est, float(height)


def floor_height(lifts: list, ups: np.ndarray, percentile: float = 60.0, smooth: int = 0):
    """(G,) mm: the camera's height above the floor under the feet of `lifts` (each person's
    (N, 17, 3) camera-frame frames) for each candidate up direction `ups` (3, G): the 60th
    percentile of each frame's lower ankle below the camera, plus `ANKLE_MM` (at most one foot
    is in the air at a time when walking). `percentile`, `smooth`: another percentile, of the
    feet averaged over 2 smooth + 1 frames first (a high percentile would pick the lift's
    depth noise)."""
    feet = [np.asarray(lp, np.float64)[:, list(FEET)] for lp in lifts if len(lp)]
    feet = np.concatenate([_smooth(f, smooth) if smooth else f for f in feet])
    below = np.max(-(feet @ ups), axis=1)  # (N, G): the lower ankle's depth below the camera
    return np.percentile(below, percentile, axis=0) + ANKLE_MM


def pitch_from_height(lifts: list, roll: float, height=None) -> tuple[float, ...]:
    """(pitch rad, height mm, sigma rad, sigma mm): the most probable pitch where the feet do
    not fix the floor's tilt, and the floor's height under it.

    A camera pitched down sees the floor under feet at a given place as nearer to it: under
    pitch p the feet of `lifts` (camera frame) lie `floor_height` below the camera, h(p),
    which grows with the feet's distance times p; the ground is where the lowest feet are
    (`PRIOR_FEET_PERCENTILE`: people climb onto things, the filmer stands on the ground).
    The pitch minimises `((h(p) - h0) / sigma_h)^2 + (p / SIGMA_PRIOR_PITCH_DEG)^2` over a
    grid within `MAX_FLOOR_TILT_DEG`: h0, sigma_h the phone's usual height (`PRIOR_HEIGHT_MM`,
    `SIGMA_PRIOR_HEIGHT_MM`), or a given `height` (mm) within `SIGMA_FEET_HEIGHT_MM`. `roll`
    (rad) is held. sigma: the pitch's posterior standard deviation from the cost's curvature
    at its minimum (how well the feet and the priors determine it), and the height's through
    h(p)'s slope there (0 for a given height).
    """
    grid = np.radians(np.arange(-MAX_FLOOR_TILT_DEG, MAX_FLOOR_TILT_DEG + 1e-9, PITCH_GRID_DEG))
    ups = np.stack([up_vector(g, roll) for g in grid], axis=1)
    h = floor_height(lifts, ups, PRIOR_FEET_PERCENTILE, PRIOR_FEET_SMOOTH)
    h0, sigma_h = (
        (PRIOR_HEIGHT_MM, SIGMA_PRIOR_HEIGHT_MM)
        if height is None
        else (height, SIGMA_FEET_HEIGHT_MM)
    )
    cost = ((h - h0) / sigma_h) ** 2 + (grid / math.radians(SIGMA_PRIOR_PITCH_DEG)) ** 2
    k = int(np.argmin(cost))
    i = min(max(k, 1), len(grid) - 2)  # the finite differences' centre, inside the grid
    step = grid[1] - grid[0]
    curvature = (cost[i + 1] - 2 * cost[i] + cost[i - 1]) / step**2  # d2 cost / dp2 = 2 / sigma^2
    sigma = math.sqrt(2.0 / curvature) if curvature > 0 else float("inf")
    if height is not None:
        return float(grid[k]), float(height), sigma, 0.0
    slope = (h[i + 1] - h[i - 1]) / (2 * step)  # mm per rad: the height moves with the pitch
    return float(grid[k]), float(h[k]), sigma, abs(float(slope)) * sigma


def ground_covered(lifts: list, plane) -> float:
    """The extent (mm, 5th to 95th percentile along its main direction) of the ground the
    lower ankles (smoothed over 9 frames) cover on the floor `plane`: a floor tilt and a focal
    length need feet that go places."""
    up = up_vector(plane[0], plane[1])
    pts = []
    for lp in lifts:
        if len(lp):
            feet = lp[:, list(FEET)]
            k = np.argmax(-(feet @ up), axis=-1)
            # Smoothed over 9 frames: a lift's depth noise at 10 m alone spans a metre.
            pts.append(_smooth(feet[np.arange(len(lp)), k], 4))
    if not pts:
        return 0.0
    pts = np.concatenate(pts)
    flat = pts - np.outer(pts @ up, up)
    flat = flat - flat.mean(0)
    if len(flat) < 3:
        return 0.0
    axis = np.linalg.eigh(flat.T @ flat)[1][:, -1]
    return float(np.subtract(*np.percentile(flat @ axis, [95, 5])))


def lower_ankle_spread(lifts: list, plane) -> float:
    """The interquartile range (mm) of each frame's lower ankle height above the floor
    `plane` (pitch, roll, height): ~20 mm for people walking on one flat floor, 90 and more
    for people climbing onto things."""
    up = up_vector(plane[0], plane[1])
    z = np.concatenate(
        [plane[2] - np.max(-(lp[:, list(FEET)] @ up), -1) for lp in lifts if len(lp)]
    )
    return float(np.subtract(*np.percentile(z, [75, 25]))) if len(z) else float("inf")


def initial_contacts(
    lift: np.ndarray, pitch, roll, height, fps, floor_on=True, still2d=None, link=None
) -> np.ndarray:
    """(T, 2) contacts of one person's (T, 17, 3) camera-frame lift (invalid frames
    interpolated) under the initial floor: `_contacts_3d` of the 5-frame-smoothed feet.
    `link`: (T,) `_links` of the person (None: no jumps), the smoothing within each shot."""
    R = np.asarray(rotation(np.float32(pitch), np.float32(roll)), np.float64)
    lift = np.asarray(lift, np.float64)
    smooth = _smooth(lift) if link is None else _smooth_within(lift, link, 2)
    world = smooth @ R + np.array([0.0, 0.0, height])
    feet = jnp.asarray(world[:, None, list(FEET)], jnp.float32)
    s2 = None if still2d is None else jnp.asarray(still2d[:, None], jnp.float32)
    link2 = None if link is None else jnp.asarray(link[:, None], jnp.float32)
    c = _contacts_3d(feet, np.float32(fps), floor_on, s2, link2)
    return np.asarray(c[:, 0], np.float32)


def _check_inputs(x2d, conf, filled, valid, image_size):
    x2d = np.asarray(x2d, np.float32)
    if x2d.ndim != 4 or x2d.shape[2:] != (skeleton.NUM_JOINTS, 2):
        raise ValueError(f"x2d: expected (T, P, 17, 2) H36M-17 pixels, got {x2d.shape}")
    T, P = x2d.shape[:2]
    conf = np.broadcast_to(np.asarray(conf, np.float32), (T, P, 17)).copy()
    filled = (
        np.zeros((T, P, 17), bool)
        if filled is None
        else np.broadcast_to(np.asarray(filled, bool), (T, P, 17)).copy()
    )
    valid = (
        np.ones((T, P), bool)
        if valid is None
        else np.broadcast_to(np.asarray(valid, bool), (T, P)).copy()
    )
    valid &= np.isfinite(x2d).all(axis=(-1, -2))
    size = np.asarray(image_size, np.float64)
    if size.shape != (2,) or not np.all(size > 0):
        raise ValueError(f"image_size: expected (W, H) > 0 px, got {image_size!r}")
    return x2d, np.nan_to_num(conf), filled, valid


def _lift(params, x2d, valid, cam, cache: dict | None = None) -> np.ndarray:
    """(T, P, 17, 3) camera-frame lifts of the valid poses (NaN elsewhere). `cache`: a dict of
    one refinement's lifts by poses and camera: the floor checks, the pitch prior and the solve
    lift the same poses under the same camera more than once (the same numbers)."""
    out = np.full((*x2d.shape[:-1], 3), np.nan, np.float32)
    if valid.any():
        poses = np.ascontiguousarray(x2d[valid], np.float32)
        key = None
        if cache is not None:
            fields = (cam.f, cam.c, cam.R, cam.t)
            digest = hashlib.blake2b(poses.tobytes(), digest_size=16)
            for a in fields:
                digest.update(np.ascontiguousarray(a, np.float32).tobytes())
            key = digest.hexdigest()
        if key is not None and key in cache:
            out[valid] = cache[key]
            return out
        world = lifter.lift_batches(params, poses, cam, lifter.HOST_BATCH)
        out[valid] = np.asarray(camera.to_camera_frame(world, cam), np.float32)
        if key is not None:
            cache[key] = out[valid]
    return out


# ----------------------------------------------------------------------------- the entry
def refine_video(
    x2d,
    conf,
    image_size,
    *,
    filled=None,
    valid=None,
    fps: float = 30.0,
    params=None,
    fov_deg: float | None = None,
    pitch_deg: float | None = None,
    roll_deg: float | None = None,
    camera_height_mm: float | None = None,
    person_height_mm=None,
    symmetric: bool = True,
    estimate_focal: bool = False,
    steps: int = STEPS,
    weights: dict | None = None,
    restart_fov_deg=RESTART_FOV_DEG,
) -> RefinedVideo:
    """Refine a clip's per-frame lifts into one body per person in one static camera's world.

    Args:
      x2d: (T, P, 17, 2) H36M-17 px; conf (T, P, 17); filled (T, P, 17) bool; valid (T, P)
        bool (the person is in the frame; non-finite 2D counts as absent).
      image_size: (W, H) px (the principal point is its centre).
      fps: frames per second (the smoothness and contact scales are per second).
      params: a `LiftNetParams` (None: the bundled LiftNet).
      fov_deg, pitch_deg, roll_deg, camera_height_mm: given camera values (fixed); None:
        estimated from the people (or assumed where the clip does not determine them).
      person_height_mm: a stature per person (P,) (or one for all; NaN / None: unknown)
        fixing the scale; without any, the scale is the lift's (a mean body).
      symmetric: left and right bones of equal length.
      estimate_focal: try to find the focal length from the people (the `RESTART_FOV_DEG`
        restarts); off by default: on no clip of `benchmarks/video.py` did they agree
        (docs/video_refine.md), so the focal length is assumed (`ASSUMED_FOV_DEG`) unless
        `fov_deg` gives it, and the refinement runs once.
      steps, restart_fov_deg: the optimisation (module constants by default).
      weights: {term: weight} over `WEIGHTS`, entry by entry. Pass only the terms you change:
        an "upright" entry holds that term at its value on every clip, where by default the
        floor checks turn it off for people who do not walk a flat floor (so a copy of the
        whole of `WEIGHTS` turns it back on for them). The floor terms are off without a
        flat floor whatever `weights` says.
    Returns:
      a `RefinedVideo`.
    """
    x2d, conf, filled, valid = _check_inputs(x2d, conf, filled, valid, image_size)
    W, H = (float(v) for v in image_size)
    T, P = x2d.shape[:2]
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps}")
    if params is None:
        params = lifter.load_liftnet()[0]
    heights = np.full(P, np.nan, np.float64)
    if person_height_mm is not None:
        heights[:] = np.broadcast_to(np.asarray(person_height_mm, np.float64), (P,))
    warnings: list[str] = []
    # Who can be refined.
    detected = valid[..., None] & ~filled
    refinable = (valid.sum(0) >= MIN_FRAMES) & detected.any(axis=(0, 2)) & (T >= MIN_FRAMES)
    for p in np.flatnonzero(~refinable & valid.any(0)):
        why = (
            f"fewer than {MIN_FRAMES} frames"
            if valid[:, p].sum() < MIN_FRAMES
            else "every keypoint filled"
        )
        warnings.append(f"person {p}: not refined ({why}): the per-frame lift")
    given = {"fov": fov_deg, "pitch": pitch_deg, "roll": roll_deg, "height": camera_height_mm}
    assumed = {
        "focal": camera.focal_from_fov(W, fov_deg)
        if fov_deg is not None
        else camera.focal_from_fov(max(W, H), ASSUMED_FOV_DEG),
        "pitch": math.radians(pitch_deg or 0.0),
        "roll": math.radians(roll_deg or 0.0),
        "height": float(camera_height_mm or ASSUMED_HEIGHT_MM),
    }
    fixed = {
        "focal": fov_deg is not None,
        "pitch": pitch_deg is not None,
        "roll": roll_deg is not None,
        "height": camera_height_mm is not None,
    }
    people = np.flatnonzero(refinable)
    noise = keypoint_noise_px(x2d, valid, filled)
    jumps = keypoint_jumps(x2d, valid, filled)
    for p in np.flatnonzero(jumps[:, people].any(0)):
        frames = np.flatnonzero(jumps[:, people[p]])
        shown = ", ".join(str(t) for t in frames[:5]) + (", ..." if len(frames) > 5 else "")
        warnings.append(
            f"person {people[p]}: the keypoints jump at frame{'s' * (len(frames) > 1)} {shown} "
            "(a cut, or the tracker switched people): the motion is not smoothed across; one "
            "camera for the whole clip"
        )
    focal_held = fov_deg is None and not estimate_focal
    if focal_held and len(people):
        warnings.append(
            f"camera: the focal length is assumed ({ASSUMED_FOV_DEG:.0f} deg across the long "
            "side; people do not determine it): give the field of view (--fov) if known"
        )
        fixed["focal"] = True
    # Can the clip determine the camera at all?
    reason = None
    if len(people) == 0:
        reason = "nobody to refine"
    elif T < MIN_CAMERA_FRAMES:
        reason = f"{T} frames (fewer than {MIN_CAMERA_FRAMES})"
    result, held = None, set()
    if len(people):
        free = [k for k in fixed if not fixed[k]]
        held = {"focal"} if focal_held else set()
        if reason is not None and free:
            warnings.append(f"camera: {reason}: keeping the assumed {', '.join(free)}")
            fixed = dict.fromkeys(fixed, True)
            held |= set(free)
        result = _refine(
            x2d[:, people],
            conf[:, people],
            filled[:, people],
            valid[:, people],
            (W, H),
            fps,
            params,
            assumed,
            fixed,
            heights[people],
            symmetric,
            steps,
            weights,
            restart_fov_deg,
            noise[people],
            warnings,
            _segments(jumps[:, people]),
        )
    if result is not None:
        result["held"] = set(result["held"]) | held
    out = _assemble(result, people, x2d, valid, (W, H), params, assumed, given, warnings)
    # The refined people's (the others' per-frame lifts are smoothed nowhere).
    jumps = jumps & out.refined[None, :]
    return dataclasses.replace(out, keypoint_noise_px=noise.astype(np.float32), jumps=jumps)


def _refine(
    x2d,
    conf,
    filled,
    valid,
    size,
    fps,
    params,
    assumed,
    fixed,
    heights,
    symmetric,
    steps,
    weights,
    restart_fov,
    noise,
    warnings,
    segment=None,
):
    """The floor checks (on the lift, before any solve), the focal-length restarts (on at
    most `CAMERA_FRAMES` evenly strided frames) and their determinacy check, and the final
    run on every frame where the restarts did not give it: one solve unless the focal length
    is searched."""
    free = [k for k in fixed if not fixed[k]]
    fixed_height = fixed["height"]
    held, why, no_floor = [], "", False
    f0 = assumed["focal"] if fixed["focal"] else camera.focal_from_fov(max(size), restart_fov[0])
    # On every clip, a given camera too: knowing the camera does not make the floor flat, and
    # the floor terms on a clip without one (climbing, a box) bent the people (BENCHMARKS.md).
    cache: dict = {}  # the lifts of this clip by camera (`_lift`): the solve's reuse the checks'
    _, _, floor_spread, coverage = _floor_lift(
        params, x2d, valid, size, f0, assumed, fixed, checks=True, cache=cache
    )
    if floor_spread > FLAT_FLOOR_MM or coverage < MIN_GROUND_MM:
        # People who climb, sit on things or stay in place (bending, washing) need not hold
        # their spine upright: the term bent them (BENCHMARKS.md, "Video refinement"). It
        # stays for people who walk a flat floor, unless the caller's weights set it.
        weights = {**WEIGHTS, "upright": 0.0, **(weights or {})}
    if floor_spread > FLAT_FLOOR_MM:
        # No flat floor under the people: its terms would bend them; the camera is assumed.
        held, no_floor = free, True
        weights = {**WEIGHTS, **(weights or {}), "floor": 0.0}
        why = (
            f"the lower foot's height varies by {floor_spread:.0f} mm (over "
            f"{FLAT_FLOOR_MM:.0f}): no flat floor, still feet held in place"
            if math.isfinite(floor_spread)
            else "no floor fits under the lifted feet and spines: still feet held in place"
        )
        if not free:
            warnings.append(f"floor: {why}")
    elif free and coverage < MIN_GROUND_MM:
        # Feet that cover no ground give no floor tilt and no focal length.
        held = [k for k in free if k != "height"]
        why = (
            f"the feet cover {coverage / 1000:.2f} m of ground (under {MIN_GROUND_MM / 1000:.1f} m)"
        )
        if fixed["height"] and {"pitch", "roll"} & set(held):
            # A given height under an assumed tilt puts the floor where the feet are not (3 deg
            # of pitch is 260 mm at 5 m): no contacts, and the clip was refused as a moving
            # camera. An estimated height follows the feet; a given one cannot.
            no_floor = True
            weights = {**WEIGHTS, **(weights or {}), "floor": 0.0}
            why += "; under the given camera height no floor terms: still feet held in place"
    prior = {}
    if "pitch" in held:
        # The feet fix no tilt here, but their depth below the camera under a phone's usual
        # height (or the given one) still tells the pitch, if roughly: better than level.
        # Under the assumed focal length, which the clip keeps (it is held with the pitch), not
        # the search's first start that the checks lifted under (`estimate_focal`): the lift's
        # depth, and so the pitch, moves with the focal length.
        f_prior = assumed["focal"]
        pitch, floor_h, sigma_p, sigma_h = _prior_pitch(
            params, x2d, valid, size, f_prior, assumed, fixed, cache
        )
        assumed = dict(assumed, pitch=pitch)
        prior["pitch"] = (math.degrees(pitch), 2.0 * math.degrees(sigma_p))
        if "height" in held:  # no flat floor: the floor under the lower feet
            assumed["height"] = floor_h
            prior["height"] = (floor_h, 2.0 * sigma_h)
    fixed = dict(fixed, **dict.fromkeys(held, True))
    focal_starts = (
        [assumed["focal"]]
        if fixed["focal"]
        else [camera.focal_from_fov(max(size), v) for v in restart_fov]
    )
    stride = max(1, -(-len(x2d) // CAMERA_FRAMES)) if len(focal_starts) > 1 else 1
    sub = slice(None, None, stride)
    common = (size, fps / stride, params, assumed, fixed, heights, symmetric, steps, weights)
    # Feet still in the image are contacts too, on a floor whose tilt is known (given or
    # estimated): pulled onto an assumed floor they bent the people. Without floor terms they
    # are held still where they are, which needs no floor: the lift's depth jitter (~100 mm
    # per frame at 5 m) hides a planted foot from the 3D test alone.
    contacts_2d = no_floor or not {"pitch", "roll"} & set(held)
    out = _run(
        x2d[sub], conf[sub], filled[sub], valid[sub], *common, focal_starts, noise,
        contacts_2d, None if segment is None else segment[sub], cache,
    )  # fmt: skip
    out["no_floor"] = no_floor
    # Without a focal length the spread of the others measures the focal's: held first.
    searched = [k for k in free if k not in held]
    undetermined = [k for k in searched if not out["determined"][k]]
    if "focal" in undetermined:
        undetermined = ["focal"]
        why = "the restarts disagree"
    held = [*held, *undetermined]
    out["held"] = set(held)
    if held:
        warnings.append(_held_line(held, why, prior, fixed_height))
    out["restarts"] = len(focal_starts)
    if not undetermined and stride == 1:
        return _with_prior(out, prior)
    fixed2 = dict(fixed, **dict.fromkeys([*undetermined, "focal"], True))
    focal = assumed["focal"] if fixed["focal"] or "focal" in undetermined else out["focal"]
    spread, determined = dict(out["spread"]), dict(out["determined"])
    if "focal" in undetermined:  # the others' spread was the focal length's: not measured
        for k in searched:
            if k != "focal":
                spread[k], determined[k] = float("nan"), True
    final = _run(
        x2d, conf, filled, valid, size, fps, params, dict(assumed, focal=focal), fixed2,
        heights, symmetric, steps, weights, [focal], noise,
        contacts_2d and not {"pitch", "roll"} & set(held), segment, cache,
    )  # fmt: skip
    final.update(spread=spread, determined=determined, held=set(held), no_floor=no_floor)
    final["restarts"] = len(focal_starts)  # the search's, not the final run's one
    return _with_prior(final, prior)


def _prior_pitch(params, x2d, valid, size, f0, assumed, fixed, cache=None):
    """`pitch_from_height` on the clip's lift, lifted again under each pitch found (`RELIFT`
    times, as `_floor_lift`: LiftNet's people stand upright in the camera it is given).
    `cache`: `_lift`'s (the floor checks' level lift is the first one here)."""
    P = x2d.shape[1]
    roll, pitch = assumed["roll"], assumed["pitch"]
    height = assumed["height"] if fixed["height"] else None
    for _ in range(RELIFT + 1):
        cam = make_camera(size, f0, math.degrees(pitch), math.degrees(roll), ASSUMED_HEIGHT_MM)
        lift = _lift(params, x2d, valid, cam, cache)
        found = pitch_from_height([lift[valid[:, p], p] for p in range(P)], roll, height)
        if found[0] == pitch:
            break  # lifted under the pitch it gives: another pass would give the same
        pitch = found[0]
    return found


def _held_line(held, why, prior, height_given) -> str:
    """The one warning line of the camera values the clip does not determine."""
    line = f"camera: the clip does not determine the {', '.join(held)} ({why})"
    kept = [k for k in held if k not in prior]
    if prior:
        below = (
            "the given camera height"
            if height_given
            else f"a phone's usual height ({PRIOR_HEIGHT_MM / 1000:.1f} +- "
            f"{SIGMA_PRIOR_HEIGHT_MM / 1000:.1f} m)"
        )
        pitch, width = prior["pitch"]
        line += (
            f": the {' and '.join(prior)} from the feet's depth below {below}, pitch "
            f"{pitch:.1f} +- {width / 2:.1f} deg"
        )
    if kept:
        line += ("; " if prior else ": ") + "keeping the assumed value" + "s" * (len(kept) > 1)
        if prior:
            line += " of the " + ", ".join(kept)
    return line


def _with_prior(out: dict, prior: dict) -> dict:
    """The values from the priors (`pitch_from_height`) with their spread (twice their
    posterior standard deviation) and whether that is within `DETERMINED`."""
    out["prior"] = set(prior)
    for k, (_, width) in prior.items():
        out["spread"][k] = width
        out["determined"][k] = bool(width <= DETERMINED[k])
    return out


def _floor_lift(params, x2d, valid, size, f0, assumed, fixed, checks=False, cache=None):
    """The lift (camera frame, (T, P, 17, 3)) under the floor found from it and that floor
    (pitch, roll, height mm, or None): lifted level first, then `RELIFT` times under the
    floor's pitch and roll (LiftNet's people stand upright in the world of the camera it is
    given, so under a level guess a tilted camera's people lean). With `checks`, also the
    lower ankle's height spread and the ground the feet cover on that floor (inf, 0 without
    one). `cache`: `_lift`'s."""
    P = x2d.shape[1]

    def floor_of(lift):
        return initial_floor(
            [lift[valid[:, p], p] for p in range(P)],
            assumed["pitch"] if fixed["pitch"] else None,
            assumed["roll"] if fixed["roll"] else None,
            assumed["height"] if fixed["height"] else None,
        )

    lift = _lift(params, x2d, valid, make_camera(size, f0, 0.0, 0.0, ASSUMED_HEIGHT_MM), cache)
    plane = floor_of(lift)
    for k in range(RELIFT if plane is not None else 0):
        if k and all(fixed[v] for v in ("pitch", "roll", "height")):
            break  # a given floor: the first lift under it is the last
        cam = make_camera(size, f0, math.degrees(plane[0]), math.degrees(plane[1]), plane[2])
        lift = _lift(params, x2d, valid, cam, cache)
        plane = floor_of(lift) or plane
    if not checks:
        return lift, plane
    if plane is None:
        return lift, plane, float("inf"), 0.0
    lifts = [lift[valid[:, p], p] for p in range(P)]
    return lift, plane, lower_ankle_spread(lifts, plane), ground_covered(lifts, plane)


def _run(
    x2d,
    conf,
    filled,
    valid,
    size,
    fps,
    params,
    assumed,
    fixed,
    heights,
    symmetric,
    steps,
    weights,
    focal_starts,
    noise_px,
    contacts_2d=False,
    segment=None,
    cache=None,
):
    """The batched restarts of one camera set-up: the best one and the spreads. `noise_px`:
    (P,) `keypoint_noise_px` of the whole clip (not of these frames, which may be strided).
    `segment`: (T, P) `_segments` of these frames (None: no jumps); `cache`: `_lift`'s (the
    floor checks' lifts, where the camera set-up stayed as it was checked)."""
    W, H = size
    T0, P = x2d.shape[:2]
    Tp = -(-T0 // _PAD_FRAMES) * _PAD_FRAMES
    pad = Tp - T0
    x2d = np.concatenate([x2d, np.repeat(x2d[-1:], pad, 0)])
    conf = np.concatenate([conf, np.zeros((pad, *conf.shape[1:]), np.float32)])
    filled = np.concatenate([filled, np.ones((pad, *filled.shape[1:]), bool)])
    valid_p = np.concatenate([valid, np.zeros((pad, P), bool)])
    x2d = np.where(valid_p[..., None, None], x2d, 0.0).astype(np.float32)
    seg = np.zeros((T0, P), np.int64) if segment is None else np.asarray(segment, np.int64)
    seg = np.concatenate([seg, np.repeat(seg[-1:], pad, 0)])
    link = _links(seg)
    groups = _bone_groups(symmetric)
    n_groups = int(groups.max()) + 1
    c = np.asarray([W / 2.0, H / 2.0], np.float32)
    uv_unit = 0.01 * float(np.hypot(W, H))
    height_px = np.array([_person_height_px(x2d[:, p], valid_p[:, p]) for p in range(P)])
    sigma = np.where(
        np.isfinite(noise_px),
        np.maximum(SIGMA_2D / NOMINAL_NOISE * noise_px, MIN_SIGMA_2D * height_px),
        SIGMA_2D * height_px,
    )
    sigma_px = np.maximum(sigma, 1.0).astype(np.float32)
    still = still_2d(x2d, valid_p, height_px, link) * np.float32(contacts_2d)
    span = np.zeros((Tp, P), bool)
    for p in range(P):
        idx = np.flatnonzero(valid_p[:, p])
        span[idx[0] : idx[-1] + 1, p] = True
    w2d = (conf * np.where(filled, FILLED_WEIGHT, 1.0)) * valid_p[..., None]
    # Without floor terms (no flat floor) a still foot is held still in 3D instead.
    floor_on = float(dict(WEIGHTS, **(weights or {}))["floor"]) > 0.0
    thetas, contacts, inits = [], [], []

    for f0 in focal_starts:
        lift, plane = _floor_lift(params, x2d, valid_p, size, f0, assumed, fixed, cache=cache)
        root_uv = np.zeros((Tp, P, 2), np.float32)
        logz = np.zeros((Tp, P), np.float32)
        dirs = np.zeros((Tp, P, 16, 3), np.float32)
        loglen = np.zeros((P, n_groups), np.float32)
        contact = np.zeros((Tp, P, 2), np.float32)
        # Each person's lift with the frames they are missing from interpolated.
        filled_lifts = [animation.fill_missing(lift[:, p], valid_p[:, p]) for p in range(P)]
        for p, lp in enumerate(filled_lifts):
            v = valid_p[:, p]
            bones = lp[:, skeleton.BONE_CHILDREN] - lp[:, skeleton.BONE_PARENTS]
            blen = np.linalg.norm(bones, axis=-1)
            d = bones / np.maximum(blen[..., None], 1e-6)
            if LIFT_SMOOTH:
                d = _smooth_within(d, link[:, p], LIFT_SMOOTH)
                d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
            dirs[:, p] = d
            med = np.median(blen[v], axis=0)
            loglen[p] = np.log([med[groups == g].mean() for g in range(n_groups)])
            z = np.maximum(lp[:, 0, 2], _MIN_DEPTH_MM)
            root_uv[:, p] = (f0 * lp[:, 0, :2] / z[:, None]) / uv_unit
            logz[:, p] = np.log(z)
        # Initial camera: the floor under the lifts (`initial_floor`), else the assumption.
        if plane is None:
            plane = (assumed["pitch"], assumed["roll"], assumed["height"])
        for p, lp in enumerate(filled_lifts):
            contact[:, p] = initial_contacts(lp, *plane, fps, floor_on, still[:, p], link[:, p])
        pitch0 = assumed["pitch"] if fixed["pitch"] else plane[0]
        roll0 = assumed["roll"] if fixed["roll"] else plane[1]
        height0 = assumed["height"] if fixed["height"] else plane[2]
        thetas.append(
            {
                "root_uv": root_uv,
                "root_logz": logz,
                "dirs": dirs,
                "loglen": loglen,
                "cam": {
                    "logf": np.float32(np.log(f0)),
                    "pitch": np.float32(pitch0),
                    "roll": np.float32(roll0),
                    "height_m": np.float32(height0 / 1000.0),
                },
            }
        )
        inits.append(dirs)
        contacts.append(contact)
    theta0 = jax.tree.map(lambda *a: np.stack(a), *thetas)
    has_h = np.isfinite(heights)
    data = {
        "x2d": x2d,
        "w2d": w2d.astype(np.float32),
        "c": c,
        "uv_unit": np.float32(uv_unit),
        "sigma_px": sigma_px,
        "f0": np.asarray([f for f in focal_starts], np.float32),
        "valid_w": valid_p.astype(np.float32),
        "frame_w": span.astype(np.float32),
        "link": link,
        "loglen0": np.stack([t["loglen"] for t in thetas]),
        "height": np.where(has_h, heights, 1.0).astype(np.float32),
        "has_height": has_h,
        "scale_free": np.bool_(fixed["height"]),
        "floor_on": np.bool_(floor_on),
        "still2d": still,
    }
    # The lift's directions and the gauge differ per restart: vmapped with theta.
    per_restart = {
        "dirs_lift": np.stack(inits),
        "f0": data.pop("f0"),
        "loglen0": data.pop("loglen0"),
    }
    given = {
        "f": np.float32(assumed["focal"]),
        "pitch": np.float32(assumed["pitch"]),
        "roll": np.float32(assumed["roll"]),
        "height": np.float32(assumed["height"]),
    }
    fixed_j = {
        "f": fixed["focal"],
        "pitch": fixed["pitch"],
        "roll": fixed["roll"],
        "height": fixed["height"],
    }
    w = {k: np.float32(v) for k, v in dict(WEIGHTS, **(weights or {})).items()}
    out = _solver()(
        theta0,
        data,
        per_restart,
        given,
        {k: np.bool_(v) for k, v in fixed_j.items()},
        np.stack(contacts),
        w,
        np.float32(fps),
        groups=tuple(int(g) for g in groups),
        steps=int(steps),
    )
    out = jax.device_get(out)
    loss = np.asarray(out["loss"], np.float64)
    loss = np.where(np.isfinite(loss), loss, np.inf)
    best = int(np.argmin(loss))
    good = np.flatnonzero(loss <= loss[best] * (1.0 + EQUAL_LOSS) + 1e-9)
    if len(good) < 2:  # one restart ahead of the others is no agreement: all finite ones
        good = np.flatnonzero(np.isfinite(loss))
    cams = out["cam"]
    f = np.asarray(cams["f"], np.float64)
    vals = {
        "focal": np.log(f[good]),
        "pitch": np.degrees(np.asarray(cams["pitch"], np.float64)[good]),
        "roll": np.degrees(np.asarray(cams["roll"], np.float64)[good]),
        "height": np.asarray(cams["height"], np.float64)[good],
    }
    spread = {k: float(np.ptp(v)) for k, v in vals.items()}
    spread["focal"] = float(np.expm1(spread["focal"]))
    if len(focal_starts) == 1:  # one restart measures no spread (NaN): taken as determined
        spread = {k: (0.0 if fixed[k] else float("nan")) for k in spread}
    determined = {k: bool(not np.isfinite(spread[k]) or spread[k] <= DETERMINED[k]) for k in spread}
    return {
        "joints": _best(out["joints"], best, T0),
        "world": _best(out["world"], best, T0),
        "lengths": np.asarray(out["lengths"])[best],
        "contact": _best(out["contact"], best, T0) > 0.5,
        "focal": float(f[best]),
        "pitch": float(np.asarray(cams["pitch"])[best]),
        "roll": float(np.asarray(cams["roll"])[best]),
        "height": float(np.asarray(cams["height"])[best]),
        "loss": float(loss[best]),
        "terms": {k: float(np.asarray(v)[best]) for k, v in out["terms"].items()},
        "spread": spread,
        "determined": determined,
        "restarts": len(focal_starts),
    }


def _best(a, best: int, T: int) -> np.ndarray:
    return np.asarray(a)[best][:T]


def _assemble(result, people, x2d, valid, size, params, assumed, given, warnings):
    """The `RefinedVideo`: the refined people, the per-frame lift for the others."""
    W, H = size
    T, P = x2d.shape[:2]
    if result is not None:
        focal, pitch, roll, height = (result[k] for k in ("focal", "pitch", "roll", "height"))
        ok = np.all(np.isfinite([focal, pitch, roll, height])) and focal > 0 and height > 0
        finite = np.isfinite(result["joints"][valid[:, people]]).all()
        if not (ok and finite):
            warnings.append("refinement: no finite solution: the per-frame lifts, assumed camera")
            result = None
        elif len(valid) >= MIN_CAMERA_FRAMES and not result.get("no_floor"):
            share = np.nanmax(
                [result["contact"][valid[:, q], i].any(-1).mean() for i, q in enumerate(people)]
            )
            if share < MIN_CONTACT_SHARE:
                warnings.append(
                    f"refinement: the feet stand still in {100 * share:.0f}% of the frames (a "
                    "moving camera, or no floor?): the per-frame lifts, assumed camera"
                )
                result = None
    if result is None:
        focal, pitch, roll, height = (assumed[k] for k in ("focal", "pitch", "roll", "height"))
        held = set(DETERMINED)
        spread = dict.fromkeys(DETERMINED, float("nan"))
        determined = {k: given[_GIVEN_NAME[k]] is not None for k in DETERMINED}
        restarts, terms = 0, {}
        people = np.zeros(0, np.int64)
    else:
        held, spread, terms = result["held"], result["spread"], result["terms"]
        determined, restarts = result["determined"], result["restarts"]
    prior = set() if result is None else result.get("prior", set())
    camera_from = {
        k: "given"
        if given[_GIVEN_NAME[k]] is not None
        else "prior"
        if k in prior
        else "assumed"
        if k in held
        else "estimated"
        for k in DETERMINED
    }
    cam = make_camera(size, focal, math.degrees(pitch), math.degrees(roll), height)
    pose_c = np.full((T, P, 17, 3), np.nan, np.float32)
    lengths = np.full((P, 16), np.nan, np.float32)
    contact = np.zeros((T, P, 2), bool)
    refined = np.zeros(P, bool)
    if result is not None and len(people):
        pose_c[:, people] = result["joints"]
        lengths[people] = result["lengths"]
        contact[:, people] = result["contact"]
        refined[people] = True
    others = np.flatnonzero(~refined & valid.any(0))
    if len(others):
        lift = _lift(params, x2d[:, others], valid[:, others], cam)
        pose_c[:, others] = lift
        for i, p in enumerate(others):
            lengths[p] = animation.bone_lengths(lift[:, i], valid[:, p], symmetric=False)
    pose_c[~valid] = np.nan
    contact &= valid[..., None]
    pose_w = np.array(camera.from_camera_frame(np.nan_to_num(pose_c), cam), np.float32)
    pose_w[~valid] = np.nan
    z = np.maximum(pose_c[..., 2], _MIN_DEPTH_MM)
    proj = float(focal) * pose_c[..., :2] / z[..., None] + np.asarray([W / 2, H / 2])
    reproj = np.linalg.norm(np.nan_to_num(proj - x2d), axis=-1).mean(-1)
    reproj = np.where(valid, reproj, np.nan).astype(np.float32)
    fov = camera.fov_from_focal(W, focal)
    return RefinedVideo(
        pose_world=pose_w,
        pose_camera=pose_c,
        bone_lengths=lengths,
        contact=contact,
        valid=valid,
        refined=refined,
        reprojection_px=reproj,
        camera=cam,
        focal_px=float(focal),
        fov_deg=fov,
        pitch_deg=math.degrees(pitch),
        roll_deg=math.degrees(roll),
        height_mm=float(height),
        camera_from=camera_from,
        spread=spread,
        determined=determined,
        restarts=restarts,
        warnings=warnings,
        terms=terms,
    )


_GIVEN_NAME = {"focal": "fov", "pitch": "pitch", "roll": "roll", "height": "height"}
