"""epoch_jax.refine_video (issue 32): a clip whose true camera and body are known (CMU walking
from the committed excerpt, projected through a phone-like camera with detector-grade noise),
degenerate clips, given camera values. Two compilations at one padded clip length (1 restart,
shared by a module-scoped fixture; 3 restarts for the focal-length search)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from committed_data import MOCAP_NPZ

import epoch_jax
from epoch_jax.data import cameras
from epoch_jax.geometry import camera, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import lifter, video_refine
from epoch_jax.objectives import losses, metrics

SIZE = (1920, 1080)
FPS = 20.0
TRUE = {"fov": 70.0, "pitch": 6.0, "roll": 1.5, "height": 1300.0}
# `refine_video`'s keywords that give it the true camera.
GIVEN = {
    "fov_deg": TRUE["fov"],
    "pitch_deg": TRUE["pitch"],
    "roll_deg": TRUE["roll"],
    "camera_height_mm": TRUE["height"],
}


def _walk() -> np.ndarray:
    d = np.load(MOCAP_NPZ)
    i = list(d["seq_name"]).index("cmu_07_11_iclone")  # walking, 53 frames at 20 fps
    a, n = int(d["seq_start"][i]), int(d["seq_len"][i])
    return d["poses"][a : a + n].astype(np.float32)


def _camera(poses: np.ndarray) -> Camera:
    W, H = SIZE
    f = W / 2 / math.tan(math.radians(TRUE["fov"]) / 2)
    root = poses[:, 0].mean(0)
    centre = np.array([root[0] + 1500.0, root[1] - 4000.0, TRUE["height"]])
    fwd = np.array([-1500.0, 4000.0, 0.0]) / np.hypot(1500.0, 4000.0)
    fwd[2] = -math.tan(math.radians(TRUE["pitch"]))
    R, t = cameras.look_at(
        centre[None], (centre + 1000 * fwd)[None], roll=np.array([math.radians(TRUE["roll"])])
    )
    return Camera(
        np.full(2, f, np.float32),
        np.asarray([W / 2, H / 2], np.float32),
        R[0].astype(np.float32),
        t[0].astype(np.float32),
    )


@pytest.fixture(scope="module")
def clip():
    poses = _walk()
    cam = _camera(poses)
    x2d = np.asarray(camera.project(poses, cam), np.float32)
    hpx = float(np.median(np.ptp(x2d[..., 1], axis=-1)))
    rng = np.random.default_rng(0)
    x2d = x2d + 0.006 * hpx * rng.standard_normal(x2d.shape).astype(np.float32)
    conf = np.full(x2d.shape[:2], 0.9, np.float32)
    free = epoch_jax.refine_video(x2d[:, None], conf[:, None], SIZE, fps=FPS)
    given = epoch_jax.refine_video(x2d[:, None], conf[:, None], SIZE, fps=FPS, **GIVEN)
    level = camera.from_image_size(*SIZE, fov_deg=TRUE["fov"])
    lift = np.asarray(epoch_jax.lift(x2d, level))
    return {
        "poses": poses,
        "x2d": x2d,
        "conf": conf,
        "free": free,
        "given": given,
        "lift": lift,
        # Camera frames: the accelerations are compared there (each world has its own yaw).
        "poses_cam": np.asarray(camera.to_camera_frame(poses, cam)),
        "lift_cam": np.asarray(camera.to_camera_frame(lift, level)),
    }


def _accel(p):
    rel = p - p[:, :1]
    return rel[2:] - 2 * rel[1:-1] + rel[:-2]


def _accel_error(pred_cam, gt_cam) -> float:
    """Mean |acceleration error| (mm/frame^2) of the root-relative joints, both (T, 17, 3) in
    one camera frame (two worlds would differ by a turn about the vertical, which turns the
    accelerations too)."""
    return float(np.linalg.norm(_accel(pred_cam) - _accel(gt_cam), axis=-1).mean())


def test_given_camera_values_are_kept_and_the_body_is_recovered(clip):
    res, gt = clip["given"], clip["poses"]
    assert res.camera_from == dict.fromkeys(("focal", "pitch", "roll", "height"), "given")
    np.testing.assert_allclose(res.fov_deg, TRUE["fov"], rtol=1e-5)
    np.testing.assert_allclose(
        [res.pitch_deg, res.roll_deg], [TRUE["pitch"], TRUE["roll"]], atol=1e-4
    )
    np.testing.assert_allclose(res.height_mm, TRUE["height"], rtol=1e-5)
    pw = res.pose_world[:, 0]
    assert np.isfinite(pw).all() and res.refined.all() and not res.warnings
    # Constant, symmetric bones, by construction.
    bones = np.linalg.norm(pw[:, skeleton.BONE_CHILDREN] - pw[:, skeleton.BONE_PARENTS], axis=-1)
    assert bones.std(0).max() < 0.5
    left = [b - 1 for b in skeleton.JOINTS_LEFT]
    right = [b - 1 for b in skeleton.JOINTS_RIGHT]
    np.testing.assert_allclose(res.bone_lengths[0][left], res.bone_lengths[0][right], rtol=1e-5)
    # Better than the per-frame lift through the same camera, and smooth.
    pa = float(np.mean(metrics.pa_mpjpe(pw, gt)))
    pa_lift = float(np.mean(metrics.pa_mpjpe(clip["lift"], gt)))
    assert pa < pa_lift, (pa, pa_lift)
    acc = _accel_error(res.pose_camera[:, 0], clip["poses_cam"])
    acc_lift = _accel_error(clip["lift_cam"], clip["poses_cam"])
    assert acc < acc_lift / 3, (acc, acc_lift)
    # Feet on the floor (ankle height) where in contact, and not sliding.
    feet = pw[:, list(video_refine.FEET)]
    c = res.contact[:, 0]
    assert c.any()
    np.testing.assert_allclose(feet[..., 2][c], video_refine.ANKLE_MM, atol=40.0)
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    assert step[c[1:] & c[:-1]].mean() <= 5.0
    # The world height of the root follows the true one (the camera height fixes the scale).
    assert abs(np.median(pw[:, 0, 2]) - np.median(gt[:, 0, 2])) < 100.0


@pytest.mark.xfail(
    strict=True,
    reason="issue 32: 10.7 mm/frame^2 on this 53-frame clip (BENCHMARKS.md, 'Video refinement')",
)
def test_acceleration_error_within_the_issue_target(clip):
    for res in (clip["given"], clip["free"]):
        acc = _accel_error(res.pose_camera[:, 0], clip["poses_cam"])
        assert acc <= 10.0, acc


@pytest.mark.xfail(
    strict=True,
    reason="issue 32: the focal length is assumed, not found from the people (BENCHMARKS.md, "
    "'Video refinement')",
)
def test_camera_within_the_issue_targets(clip):
    res = clip["free"]
    f_true = SIZE[0] / 2 / math.tan(math.radians(TRUE["fov"]) / 2)
    assert abs(res.focal_px / f_true - 1) <= 0.10
    assert abs(res.pitch_deg - TRUE["pitch"]) <= 3.0
    assert abs(res.roll_deg - TRUE["roll"]) <= 3.0
    assert abs(res.height_mm - TRUE["height"]) <= 150.0


@pytest.mark.xfail(strict=True, reason="issue 32: the contact labels are 70% precise here")
def test_contact_labels_are_feet_on_the_floor(clip):
    gt, c = clip["poses"], clip["given"].contact[:, 0]
    gt_low = gt[:, list(video_refine.FEET), 2] < gt[:, list(video_refine.FEET), 2].min(0) + 50.0
    assert c.any() and gt_low[c].mean() >= 0.9


def test_free_camera_reports_its_determinacy_and_never_nan(clip):
    res = clip["free"]
    assert set(res.camera_from) == {"focal", "pitch", "roll", "height"}
    assert set(res.camera_from.values()) <= {"estimated", "assumed"}
    assert res.restarts >= 1 and set(res.spread) == set(res.determined)
    assert np.isfinite([res.focal_px, res.pitch_deg, res.roll_deg, res.height_mm]).all()
    assert np.isfinite(res.pose_world).all() and np.isfinite(res.pose_camera).all()
    for k in res.camera_from:
        if res.camera_from[k] == "assumed":
            assert any(k in w for w in res.warnings), res.warnings
    rec = res.camera_record()
    assert rec["from"] == res.camera_from and "spread" in rec


def test_one_frame_all_filled_and_short_people_fall_back_with_a_warning(clip):
    x2d, conf = clip["x2d"], clip["conf"]
    one = epoch_jax.refine_video(x2d[:1, None], conf[:1, None], SIZE, fps=FPS)
    assert not one.refined.any() and one.warnings and np.isfinite(one.pose_world).all()
    json.dumps(one.camera_record(), allow_nan=False)  # JSON without NaN
    assert set(one.camera_from.values()) == {"assumed"}
    # Two people: one all filled, one in 2 frames only.
    T = len(x2d)
    two = np.stack([x2d, x2d + 300.0], 1)
    filled = np.zeros((T, 2, 17), bool)
    filled[:, 0] = True
    valid = np.ones((T, 2), bool)
    valid[2:, 1] = False
    res = epoch_jax.refine_video(
        two[:2], np.stack([conf, conf], 1)[:2], SIZE, fps=FPS, filled=filled[:2], valid=valid[:2]
    )
    assert not res.refined.any() and len(res.warnings) >= 2
    assert np.isfinite(res.pose_world[res.valid]).all()
    assert np.isnan(res.pose_world[~res.valid]).all()


def test_by_default_the_focal_length_is_assumed_in_one_line_and_solved_once(clip):
    res = clip["free"]
    assert res.restarts == 1 and res.camera_from["focal"] == "assumed"
    assumed = camera.focal_from_fov(max(SIZE), video_refine.ASSUMED_FOV_DEG)
    np.testing.assert_allclose(res.focal_px, assumed, rtol=1e-5)
    assert sum("focal length is assumed" in w for w in res.warnings) == 1, res.warnings
    # The given camera says nothing of it.
    assert not any("focal" in w for w in clip["given"].warnings)


def test_static_person_keeps_the_assumed_camera_before_any_search(clip):
    x2d, conf = clip["x2d"], clip["conf"]
    still = np.repeat(x2d[:1], len(x2d), 0)
    rng = np.random.default_rng(1)
    still = still + rng.normal(0, 2.0, still.shape).astype(np.float32)
    res = epoch_jax.refine_video(still[:, None], conf[:, None], SIZE, fps=FPS, estimate_focal=True)
    # Feet that cover no ground decide it on the lift: no restarts are solved. The roll is
    # assumed; the pitch comes from the feet's depth below a phone's usual height.
    assert res.restarts == 1 and res.camera_from["focal"] == "assumed"
    assert res.camera_from["roll"] == "assumed" and res.camera_from["pitch"] == "prior"
    assert any("ground" in w and "focal" in w for w in res.warnings), res.warnings
    assert sum("phone's usual height" in w and "pitch" in w for w in res.warnings) == 1
    assumed = camera.focal_from_fov(max(SIZE), video_refine.ASSUMED_FOV_DEG)
    np.testing.assert_allclose(res.focal_px, assumed, rtol=1e-5)
    # The spread of a prior's value is twice its posterior standard deviation: the feet only
    # narrow the pitch prior's.
    width = res.spread["pitch"]
    assert 0.0 < width < 2 * video_refine.SIGMA_PRIOR_PITCH_DEG
    assert res.determined["pitch"] == (width <= video_refine.DETERMINED["pitch"])
    assert np.isfinite(res.pose_world).all() and abs(res.pitch_deg) < 30.0
    # Held, the focal length is the assumed one for the pitch prior too, as without the search.
    default = epoch_jax.refine_video(still[:, None], conf[:, None], SIZE, fps=FPS)
    assert default.camera_from == res.camera_from
    np.testing.assert_allclose(res.pitch_deg, default.pitch_deg, atol=1e-6)
    np.testing.assert_allclose(res.height_mm, default.height_mm, rtol=1e-6)


def test_pitch_from_the_feet_below_a_known_or_usual_camera_height(clip, monkeypatch):
    """The truth's own feet (camera frame) under TRUE's camera, pitched 6 deg down: with the
    height given the pitch is the one that puts that height under the feet; with the priors
    it lies between level and the truth, nearer the truth where the prior's height is TRUE's."""
    gt = clip["poses"][:10]  # a few frames: feet that cover no ground
    lifted = np.asarray(camera.to_camera_frame(gt, _camera(gt)), np.float64)
    roll = math.radians(TRUE["roll"])
    pitch, height, sigma, sigma_h = video_refine.pitch_from_height([lifted], roll, TRUE["height"])
    assert abs(math.degrees(pitch) - TRUE["pitch"]) < 0.5 and height == TRUE["height"]
    # 100 mm of feet depth error is ~1 deg of pitch 4-7 m away.
    assert 0.5 < math.degrees(sigma) < 2.0 and sigma_h == 0.0
    monkeypatch.setattr(video_refine, "PRIOR_HEIGHT_MM", TRUE["height"])
    pitch, height, sigma, sigma_h = video_refine.pitch_from_height([lifted], roll)
    # ~4 m away, 300 mm of height is ~4 deg of pitch; the 10 deg pitch prior shrinks it ~15%.
    assert 0.7 * TRUE["pitch"] < math.degrees(pitch) < TRUE["pitch"]
    assert 2.0 < math.degrees(sigma) < video_refine.SIGMA_PRIOR_PITCH_DEG
    assert abs(height - TRUE["height"]) < video_refine.SIGMA_PRIOR_HEIGHT_MM and sigma_h > 0
    # The same feet seen from a camera pitched 12 deg further up (-6 deg): the other sign.
    turn = np.asarray(camera.rot_z(roll) @ camera.rot_x(math.radians(-12.0)) @ camera.rot_z(-roll))
    up_pitch = video_refine.pitch_from_height([lifted @ turn.T], roll, TRUE["height"])[0]
    assert abs(math.degrees(up_pitch) + TRUE["pitch"]) < 0.5


def test_the_pitch_prior_takes_the_ground_under_people_on_a_platform(clip, monkeypatch):
    """The truth's first 10 frames (feet that cover no ground) under TRUE's camera, 30% of them
    on the ground and the rest on a platform 600 mm up: with the height given, the pitch
    prior puts that height under the lowest feet (the ground the filmer stands on); the
    walk's floor percentile (the 60th) would take the platform and tilt the camera ~7 deg."""
    gt = np.repeat(clip["poses"][:10], 5, 0)  # 50 frames, still-ish feet
    gt[15:, :, 2] += 600.0
    lifted = np.asarray(camera.to_camera_frame(gt, _camera(gt)), np.float64)
    roll = math.radians(TRUE["roll"])
    pitch = video_refine.pitch_from_height([lifted], roll, TRUE["height"])[0]
    assert abs(math.degrees(pitch) - TRUE["pitch"]) < 1.0, math.degrees(pitch)
    monkeypatch.setattr(video_refine, "PRIOR_FEET_PERCENTILE", 60.0)
    pitch60 = video_refine.pitch_from_height([lifted], roll, TRUE["height"])[0]
    assert abs(math.degrees(pitch60) - TRUE["pitch"]) > 4.0, math.degrees(pitch60)


def test_the_focal_length_search_reports_its_restarts_and_spread(clip):
    res = epoch_jax.refine_video(
        clip["x2d"][:, None], clip["conf"][:, None], SIZE, fps=FPS, estimate_focal=True
    )
    assert res.restarts == len(video_refine.RESTART_FOV_DEG)
    f = res.spread["focal"]
    assert math.isfinite(f) and f >= 0.0
    assert res.determined["focal"] == (f <= video_refine.DETERMINED["focal"])
    assert res.camera_from["focal"] == ("estimated" if res.determined["focal"] else "assumed")
    assert np.isfinite(res.pose_world).all()


def test_initial_floor_of_a_clip_and_of_feet_that_are_no_floor(clip):
    gt = clip["poses"]
    cam = _camera(gt)
    lifted = np.asarray(camera.to_camera_frame(gt, cam), np.float64)  # the truth, camera frame
    pitch, roll, height = video_refine.initial_floor([lifted])
    assert abs(math.degrees(pitch) - TRUE["pitch"]) < 2.0
    assert abs(math.degrees(roll) - TRUE["roll"]) < 2.0
    # The issue's camera-height target; a 1 deg tilt error alone moves a floor 4 m away by 70 mm.
    assert abs(height - TRUE["height"]) < 150.0
    # Feet spread over a vertical plane beside upright spines (keypoints of a walk that ran
    # into the camera gave this: an 85 deg roll): no floor.
    rng = np.random.default_rng(0)
    bad = np.repeat(lifted[:1], 60, 0)
    for foot in video_refine.FEET:
        bad[:, foot] = np.stack(
            [rng.normal(0, 20, 60), rng.uniform(-600, 600, 60), rng.uniform(3000, 7000, 60)], -1
        )
    assert video_refine.initial_floor([bad]) is None


def test_contacts_on_a_floor_and_without_one():
    """On a floor a contact foot is low and still horizontally; without one (climbing, a box)
    it is still in 3D, at any height, and it must not move along any axis."""
    T = 9
    world = np.zeros((T, 1, 17, 3), np.float32)
    t = np.arange(T, dtype=np.float32)
    right, left = video_refine.FEET
    world[:, 0, right] = [0.0, 0.0, 400.0]  # still, on a box 310 mm above ankle height
    world[:, 0, left] = np.stack([0 * t, 0 * t, video_refine.ANKLE_MM + 30.0 * t], -1)  # rising
    feet = world[:, :, list(video_refine.FEET)]
    on = np.asarray(video_refine._contacts_3d(feet, 20.0, True))[:, 0]
    off = np.asarray(video_refine._contacts_3d(feet, 20.0, False))[:, 0]
    assert (on[:, 0] < 0.01).all() and (off[:, 0] > 0.99).all()  # the foot on the box
    # The rising foot (600 mm/s upwards) does not move horizontally: only without a floor is
    # it seen to move.
    assert (off[:, 1] < 0.01).all() and on[1, 1] > 0.5
    np.testing.assert_array_equal(np.asarray(video_refine._slide_axes(True)), [1, 1, 0])
    np.testing.assert_array_equal(np.asarray(video_refine._slide_axes(False)), [1, 1, 1])


def test_without_floor_terms_the_still_feet_stay_still_in_3d(clip):
    x2d, conf = clip["x2d"][:, None], clip["conf"][:, None]
    res = epoch_jax.refine_video(x2d, conf, SIZE, fps=FPS, weights={"floor": 0.0}, **GIVEN)
    feet = res.pose_world[:, 0, list(video_refine.FEET)]
    c = res.contact[:, 0]
    both = c[1:] & c[:-1]
    assert both.any()
    step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)  # all three axes
    assert step[both].mean() <= 5.0, step[both].mean()
    pa = float(np.mean(metrics.pa_mpjpe(res.pose_world[:, 0], clip["poses"])))
    assert pa < float(np.mean(metrics.pa_mpjpe(clip["lift"], clip["poses"])))


def test_feet_still_in_the_image_are_contacts_on_a_known_floor():
    """A lift's depth error moves a planted foot in 3D; its ankle keypoint stays still in the
    image, which makes it a contact near the floor (`CONTACT_HEIGHT_2D_MM`)."""
    T = 12
    x2d = np.zeros((T, 1, 17, 2), np.float32)
    x2d[..., 1] = np.linspace(0.0, 500.0, 17)  # a person 500 px tall
    left = video_refine.FEET[1]
    x2d[:, 0, left, 0] = 40.0 * np.arange(T)  # 8% of the height per frame
    valid = np.ones((T, 1), bool)
    valid[-1] = False
    s = video_refine.still_2d(x2d, valid, np.array([500.0]))
    assert (s[:-1, 0, 0] > 0.95).all() and (s[:, 0, 1] < 0.01).all() and (s[-1] == 0).all()
    feet = np.zeros((T, 1, 2, 3), np.float32)
    feet[..., 2] = video_refine.ANKLE_MM + 80.0  # above CONTACT_HEIGHT_MM, near the floor
    feet[:, 0, 0, 1] = 30.0 * np.arange(T)  # drifting in depth by 30 mm per frame
    feet[:, 0, 1, 0] = 30.0 * np.arange(T)  # the other foot swings
    alone = np.asarray(video_refine._contacts_3d(feet, 20.0, True))
    both = np.asarray(video_refine._contacts_3d(feet, 20.0, True, s))
    assert alone[:, 0, 0].max() < 0.01 and both[:-1, 0, 0].min() > 0.9
    assert both[:, 0, 1].max() < 0.01  # the ankle moving in the image is no contact


def test_a_given_camera_over_no_flat_floor_drops_the_floor_terms(clip):
    """The floor checks run when the camera is given too: the same walk climbing 400 mm over
    the clip (a ramp) through the true camera keeps its climb, with one line saying why."""
    poses = clip["poses"].copy()
    rise = np.linspace(0.0, 400.0, len(poses), dtype=np.float32)
    poses[..., 2] += rise[:, None]
    x2d = np.asarray(camera.project(poses, _camera(clip["poses"])), np.float32)
    res = epoch_jax.refine_video(x2d[:, None], clip["conf"][:, None], SIZE, fps=FPS, **GIVEN)
    assert any(w.startswith("floor: ") and "no flat floor" in w for w in res.warnings)
    # Not bent onto the level floor: as close to the truth as the same walk on the flat.
    climb = float(np.mean(metrics.pa_mpjpe(res.pose_world[:, 0], poses)))
    flat = float(np.mean(metrics.pa_mpjpe(clip["given"].pose_world[:, 0], clip["poses"])))
    assert climb <= 1.1 * flat, (climb, flat)


def test_keypoint_noise_is_measured_from_the_detected_joints():
    """A still person with +-1 px of alternating jitter on every coordinate: second differences
    of +-4 px, median 4 / (0.6745 sqrt 6) = 2.42 px; filled joints and absent frames, whatever
    their values, do not count; fewer than 3 frames measure nothing."""
    T = 12
    x2d = np.full((T, 2, 17, 2), 500.0)
    x2d[:, 0] += np.where(np.arange(T) % 2, 1.0, -1.0)[:, None, None]
    x2d[:, 1] += np.random.default_rng(0).normal(0.0, 3.0, (T, 17, 2))
    valid = np.ones((T, 2), bool)
    filled = np.zeros((T, 2, 17), bool)
    filled[::3, 0, 5] = True
    x2d[::3, 0, 5] = 9000.0
    valid[4, 0] = False
    x2d[4, 0] = -9000.0
    noise = video_refine.keypoint_noise_px(x2d, valid, filled)
    np.testing.assert_allclose(noise[0], 4.0 / (0.6745 * math.sqrt(6.0)), rtol=1e-6)
    assert 2.0 < noise[1] < 4.0, noise[1]  # Gaussian 3 px, from 340 second differences
    assert np.isnan(video_refine.keypoint_noise_px(x2d[:2], valid[:2], filled[:2])).all()


def test_the_2d_term_follows_the_measured_noise(clip):
    """The walk with twice the keypoint noise: the measured noise is the true one within 15%
    at both levels (the walk's own motion adds ~13% at the lower), and the 2D term, on the
    scale of that noise, fits as well as before (on a fixed scale it grew 2.6x)."""
    poses = clip["poses"]
    x2d0 = np.asarray(camera.project(poses, _camera(poses)), np.float32)
    noise = clip["x2d"] - x2d0
    x2d = x2d0 + 2.0 * noise
    noisy = epoch_jax.refine_video(x2d[:, None], clip["conf"][:, None], SIZE, fps=FPS, **GIVEN)
    sigma = float(np.std(noise))
    np.testing.assert_allclose(clip["given"].keypoint_noise_px[0], sigma, rtol=0.15)
    np.testing.assert_allclose(noisy.keypoint_noise_px[0], 2.0 * sigma, rtol=0.15)
    e2d, e2d0 = noisy.terms["2d"], clip["given"].terms["2d"]
    assert 0.7 < e2d / e2d0 < 1.4, (e2d, e2d0)


def test_the_roll_prior_pulls_a_leaning_crowd_toward_a_level_camera(monkeypatch):
    """People who lean sideways (spines 12 deg towards the camera's x axis) on a walk straight
    away from a level camera: their feet leave the roll free, their spines alone would roll
    the floor by ~12 deg; the prior (`SIGMA_ROLL_DEG`) keeps it nearer level."""
    n = 40
    lift = np.zeros((n, 17, 3))
    z = np.linspace(3000.0, 8000.0, n)
    lean = math.radians(12.0)
    lift[:, skeleton.ROOT] = np.stack([np.zeros(n), np.full(n, 700.0), z], -1)
    lift[:, skeleton.NECK] = lift[:, skeleton.ROOT] + 500.0 * np.array(
        [math.sin(lean), -math.cos(lean), 0.0]
    )
    for foot in video_refine.FEET:  # both on the walk's line, on the floor 1.6 m below
        lift[:, foot] = np.stack([np.zeros(n), np.full(n, 1510.0), z], -1)
    _, roll, _ = video_refine.initial_floor([lift])
    monkeypatch.setattr(video_refine, "SIGMA_ROLL_DEG", 90.0)  # no prior
    _, roll_free, _ = video_refine.initial_floor([lift])
    assert abs(math.degrees(roll_free)) > 10.0, math.degrees(roll_free)
    assert abs(roll) < 0.6 * abs(roll_free), (math.degrees(roll), math.degrees(roll_free))


def test_a_given_height_over_an_assumed_tilt_is_refined_without_floor_terms(clip):
    """Someone bending in place (feet still, no ground covered: the tilt is assumed level) seen
    by the 6 deg pitched camera with only its height given: the level floor at that height
    lies ~0.45 m off the feet, which found no contacts and refused the clip as a moving
    camera; without the floor terms it is refined, the feet held still."""
    stand = clip["poses"][0].copy()
    T = len(clip["poses"])
    a = np.radians(20.0) * np.sin(np.linspace(0.0, 2.0 * np.pi, T))
    upper = np.arange(skeleton.SPINE, skeleton.NUM_JOINTS)
    rel = stand[upper] - stand[skeleton.ROOT]
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    poses = np.repeat(stand[None], T, 0)
    poses[:, upper, 1] = stand[skeleton.ROOT, 1] + c * rel[:, 1] - s * rel[:, 2]
    poses[:, upper, 2] = stand[skeleton.ROOT, 2] + s * rel[:, 1] + c * rel[:, 2]
    x2d = np.asarray(camera.project(poses, _camera(clip["poses"])), np.float32)
    x2d = x2d + np.random.default_rng(1).normal(0.0, 2.0, x2d.shape).astype(np.float32)
    res = epoch_jax.refine_video(
        x2d[:, None], clip["conf"][:, None], SIZE, fps=FPS, camera_height_mm=TRUE["height"]
    )
    assert not any("feet stand still" in w for w in res.warnings), res.warnings
    assert any("no floor terms" in w for w in res.warnings), res.warnings
    assert res.refined[0] and res.camera_from["height"] == "given"
    feet = res.pose_world[:, 0, list(video_refine.FEET)]
    assert np.linalg.norm(np.diff(feet, axis=0), axis=-1).mean() < 5.0
    # The pitch from the feet's depth below the given height: within the issue's 3 deg.
    assert res.camera_from["pitch"] == "prior" and abs(res.pitch_deg - TRUE["pitch"]) <= 3.0
    assert res.determined["pitch"] == (res.spread["pitch"] <= video_refine.DETERMINED["pitch"])


def test_someone_bending_in_place_is_not_pulled_upright(clip):
    """The upright term is for people who walk a flat floor: a person bent 40 deg forward,
    feet still (no ground covered), keeps more of the lift's bend without it than with it."""
    pose = clip["poses"][:1].copy()
    upper = [skeleton.SPINE, skeleton.THORAX, *range(skeleton.THORAX + 1, 17)]
    side = pose[0, 1] - pose[0, 4]  # RHip - LHip, horizontal: the bend's axis
    side[2] = 0.0
    side /= np.linalg.norm(side)
    k = np.array([[0, -side[2], side[1]], [side[2], 0, -side[0]], [-side[1], side[0], 0]])
    a = math.radians(40.0)  # Rodrigues: a turn by a about `side`
    turn = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)
    root = pose[0, skeleton.ROOT]
    pose[0, upper] = (pose[0, upper] - root) @ turn.T + root
    seq = np.repeat(pose, len(clip["poses"]), 0)
    x2d = np.asarray(camera.project(seq, _camera(clip["poses"])), np.float32)
    x2d = x2d + np.random.default_rng(0).normal(0, 2.0, x2d.shape).astype(np.float32)
    conf = np.full(x2d.shape[:2], 0.9, np.float32)

    def lean(world):
        s = world[:, skeleton.THORAX] - world[:, skeleton.ROOT]
        return float(np.degrees(np.arccos(s[:, 2] / np.linalg.norm(s, axis=-1))).mean())

    bent = lean(seq)
    off = epoch_jax.refine_video(x2d[:, None], conf[:, None], SIZE, fps=FPS, **GIVEN)
    on = epoch_jax.refine_video(
        x2d[:, None], conf[:, None], SIZE, fps=FPS, weights={"upright": 0.3}, **GIVEN
    )
    assert abs(bent - 40.0) < 1.0
    assert lean(on.pose_world[:, 0]) + 2.0 < lean(off.pose_world[:, 0]) < bent


def test_the_joint_limits_keep_hands_behind_the_head(clip, monkeypatch):
    """The knees' hinge test holds in any posture (`losses.knee_hyperextension`): a person
    standing with both hands behind the head (the forearms behind the raised upper arms, which
    `losses.limb_fold` counts as elbows folding the wrong way), lifted exactly (an oracle
    lifter), keeps their forearms where the refinement without the term puts them. Under
    `limb_fold` the forearms turned 15 deg further off."""
    pose = clip["poses"][:1].copy()
    forward = np.asarray(losses.body_normal(pose[0]), np.float64)
    forward[2] = 0.0
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    for shoulder, elbow, wrist in ((11, 12, 13), (14, 15, 16)):
        pose[0, elbow] = pose[0, shoulder] + 280.0 * up
        pose[0, wrist] = pose[0, elbow] + 250.0 * (up - forward) / math.sqrt(2.0)
    assert np.all(np.asarray(losses.limb_fold(pose[0]))[2:] > 0.7)
    seq = np.repeat(pose, len(clip["poses"]), 0)
    cam = _camera(clip["poses"])
    x2d = np.asarray(camera.project(seq, cam), np.float32)
    x2d = x2d + np.random.default_rng(0).normal(0, 2.0, x2d.shape).astype(np.float32)
    conf = np.full(x2d.shape[:2], 0.9, np.float32)
    truth = np.asarray(camera.to_camera_frame(seq, cam), np.float32)

    def oracle(params, x, valid, cam, cache=None):
        # The solve lifts its frames padded to `_PAD_FRAMES` (invalid, NaN there).
        out = np.full((len(x), 1, 17, 3), np.nan, np.float32)
        n = min(len(x), len(truth))
        out[:n] = np.where(valid[:n, :, None, None], truth[:n, None], np.nan)
        return out

    monkeypatch.setattr(video_refine, "_lift", oracle)

    def forearm_error(world):
        err = []
        for elbow, wrist in ((12, 13), (15, 16)):
            a, b = world[:, wrist] - world[:, elbow], seq[:, wrist] - seq[:, elbow]
            cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
            err.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
        return np.asarray(err)

    on = epoch_jax.refine_video(x2d[:, None], conf[:, None], SIZE, fps=FPS, **GIVEN)
    off = epoch_jax.refine_video(
        x2d[:, None], conf[:, None], SIZE, fps=FPS, weights={"limbs": 0.0}, **GIVEN
    )
    np.testing.assert_allclose(
        forearm_error(on.pose_world[:, 0]), forearm_error(off.pose_world[:, 0]), atol=1.0
    )


def test_keypoint_jumps_find_a_cut_and_not_fast_motion():
    """A person 300 px tall walking 1% of their height per frame, cut at frame 30 to 40% of
    their height away: one jump, at 30. The same person moving 10% of their height every frame
    (fast, but every frame): none. One or two frames away and back (a detector's glitch), a
    shot of two frames at the end, a frame the person is missing from, filled joints and a
    clip of one frame: none."""
    T = 60
    pose = np.random.default_rng(0).uniform(0.0, 1.0, (17, 2)) * [100.0, 300.0]
    pose[0], pose[1] = [0.0, 0.0], [0.0, 300.0]  # the height spans 300 px
    x2d = pose + np.arange(T)[:, None, None] * [3.0, 0.0] + 500.0
    x2d = x2d + np.random.default_rng(1).normal(0.0, 1.0, x2d.shape)  # ~0.3% noise
    cut = x2d.copy()
    cut[30:, :, 0] += 120.0
    fast = pose + np.arange(T)[:, None, None] * [30.0, 0.0] + 500.0
    x2d, cut, fast = (a[:, None] for a in (x2d, cut, fast))
    valid, filled = np.ones((T, 1), bool), np.zeros((T, 1, 17), bool)
    # A detector's glitch: frame 30 alone on someone else (or two frames), then back: no cut.
    glitch, glitch2, late = cut.copy(), cut.copy(), cut.copy()
    glitch[31:, ..., 0] -= 120.0
    glitch2[32:, ..., 0] -= 120.0
    late[..., 0] = x2d[..., 0]
    late[58:, ..., 0] += 120.0  # a cut two frames before the end: too short a shot to tell
    for a, want in ((x2d, []), (cut, [30]), (fast, []), (glitch, []), (glitch2, []), (late, [])):
        jumps = video_refine.keypoint_jumps(a, valid, filled)
        assert np.flatnonzero(jumps[:, 0]).tolist() == want
    # Absent at 29: 28 -> 30 is no pair of consecutive frames; filled joints do not count.
    gap = valid.copy()
    gap[29] = False
    assert not video_refine.keypoint_jumps(cut, gap, filled).any()
    all_filled = filled.copy()
    all_filled[30] = True
    assert not video_refine.keypoint_jumps(cut, valid, all_filled).any()
    assert not video_refine.keypoint_jumps(cut[:1], valid[:1], filled[:1]).any()


def test_gradients_and_smoothing_stop_at_a_jump():
    x = np.array([0.0, 1.0, 3.0, 100.0, 104.0, 110.0])[:, None]  # (T, P=1), a jump at 3
    link = np.ones((6, 1), np.float32)
    np.testing.assert_array_equal(
        video_refine._gradient_within(x, link, np), np.gradient(x, axis=0)
    )
    link[3] = 0.0
    np.testing.assert_allclose(
        video_refine._gradient_within(x, link, np)[:, 0], [1.0, 1.5, 2.0, 4.0, 5.0, 6.0]
    )
    smooth = video_refine._smooth_within(x, link[:, 0], 1)[:, 0]
    np.testing.assert_allclose(smooth, [0.5, 4 / 3, 2.0, 102.0, 314 / 3, 107.0])


def test_a_cut_is_not_smoothed_across(clip, monkeypatch):
    """The walk through the true camera, 1.5 m to the side from frame 26 on (a cut): one line
    names the frame, and the poses around it are as good as elsewhere; smoothed across (the
    jump not found) they were half as bad again (PA-MPJPE 51 against 33 mm there)."""
    poses = clip["poses"].copy()
    C = 26
    poses[C:, :, 0] += 1500.0
    x2d = np.asarray(camera.project(poses, _camera(clip["poses"])), np.float32)
    x2d = x2d + (clip["x2d"] - np.asarray(camera.project(clip["poses"], _camera(clip["poses"]))))
    conf = clip["conf"][:, None]

    def near_and_elsewhere(res):
        pa = np.asarray(metrics.pa_mpjpe(res.pose_world[:, 0], poses))
        near = np.zeros(len(pa), bool)
        near[C - 3 : C + 3] = True
        return float(pa[near].mean()), float(pa[~near].mean())

    res = epoch_jax.refine_video(x2d[:, None], conf, SIZE, fps=FPS, **GIVEN)
    assert [w for w in res.warnings if "jump" in w] == [
        "person 0: the keypoints jump at frame 26 (a cut, or the tracker switched people): the "
        "motion is not smoothed across; one camera for the whole clip"
    ]
    assert np.flatnonzero(res.jumps[:, 0]).tolist() == [C] and res.jumps.shape == (len(poses), 1)
    assert not clip["given"].jumps.any()
    near, elsewhere = near_and_elsewhere(res)
    monkeypatch.setattr(
        video_refine, "keypoint_jumps", lambda x, valid, f: np.zeros(valid.shape, bool)
    )
    across, _ = near_and_elsewhere(
        epoch_jax.refine_video(x2d[:, None], conf, SIZE, fps=FPS, **GIVEN)
    )
    assert near < 1.25 * elsewhere and near < 0.8 * across, (near, elsewhere, across)


def test_a_refinement_lifts_the_same_poses_under_the_same_camera_once(clip, monkeypatch):
    """`_lift`'s cache: the same poses and camera give the first lift's numbers without a
    second call; another camera or other poses are lifted."""
    params = lifter.load_liftnet()[0]
    calls = []
    lift_batches = lifter.lift_batches
    monkeypatch.setattr(
        lifter, "lift_batches", lambda *a, **k: calls.append(1) or lift_batches(*a, **k)
    )
    x2d = clip["x2d"][:, None]
    valid = np.ones(x2d.shape[:2], bool)
    level = video_refine.make_camera(SIZE, 1500.0, 0.0, 0.0, 1600.0)
    tilted = video_refine.make_camera(SIZE, 1500.0, 5.0, 0.0, 1600.0)
    cache = {}
    first = video_refine._lift(params, x2d, valid, level, cache)
    again = video_refine._lift(params, x2d, valid, level, cache)
    assert len(calls) == 1
    np.testing.assert_array_equal(again, first)
    video_refine._lift(params, x2d, valid, tilted, cache)
    fewer = valid.copy()
    fewer[0] = False
    video_refine._lift(params, x2d, fewer, level, cache)
    assert len(calls) == 3
    np.testing.assert_array_equal(video_refine._lift(params, x2d, valid, level), first)
    assert len(calls) == 4  # no cache given: lifted
