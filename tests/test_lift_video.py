"""`python -m epoch_jax.apps.lift_video`: a sequence of detector keypoints to poses.npz / JSON /
MP4.

Fixtures (tests/fixtures_keypoints.py): 8 CMU frames projected through the camera the command
assumes for a 64 x 48 video, as a detector-style COCO results file (a frame with nobody, a
frame whose only person has two confident keypoints, a distractor, zero-confidence wrists),
an OpenPose BODY_25 folder and a tiny mp4v video. `main(argv)` runs in this process on a tiny
untrained LiftNet run (tests/test_end_to_end.py `make_liftnet_run`): the checks are about the
command (shapes, masks, the camera, consistency, errors), not the lift's accuracy. One
subprocess checks the `python -m` entry point on an error path.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from fixtures_keypoints import (
    coco_entry,
    coco_kp,
    mocap_clip,
    openpose_person,
    write_json,
    write_video,
)
from test_end_to_end import make_liftnet_run

from epoch_jax.apps import lift_video
from epoch_jax.data.keypoint_files import Person
from epoch_jax.geometry import camera, keypoints, skeleton
from epoch_jax.geometry.camera import Camera
from epoch_jax.inference import in_the_wild, video_people
from epoch_jax.motion import animation
from epoch_jax.runtime import cli
from tests import script_modules
from tests.committed_data import MOCAP_NPZ

REPO = Path(__file__).resolve().parents[1]
T, SIZE = 8, (64, 48)
NOBODY, TOO_FEW = 3, 6  # frames of the COCO fixture without a liftable person
EXPECTED_VALID = [t not in (NOBODY, TOO_FEW) for t in range(T)]


@pytest.fixture(scope="module")
def liftnet_run(tmp_path_factory):
    return make_liftnet_run(tmp_path_factory.mktemp("lift_video") / "liftnet")


@pytest.fixture(scope="module")
def clip():
    """(kp (T, 17, 2) px, conf (T, 17)) of the subject, and the world poses."""
    y3d = mocap_clip(T)
    kp = coco_kp(y3d, camera.from_image_size(*SIZE))
    return kp, np.full((T, 17), 0.9, np.float32), y3d


def _coco_entries(kp, conf, noise: float = 0.0):
    rng = np.random.default_rng(0)
    kp = kp + rng.normal(0.0, noise, kp.shape).astype(np.float32) if noise else kp
    entries = []
    for t in range(T):
        name = f"frame_{t:06d}.jpg"
        if t == NOBODY:
            continue
        c = conf[t].copy()
        if t == TOO_FEW:
            c[2:] = 0.0  # two confident keypoints: cannot be placed
        if t == 5:
            c[[keypoints.C_LWRI, keypoints.C_RWRI]] = 0.0
            # A smaller, higher-scoring person further right: --person=largest skips them.
            small = (kp[t] - kp[t].mean(0)) * 0.5 + kp[t].mean(0) + np.float32([20.0, 0.0])
            entries.append(coco_entry(name, small, conf[t], 0.99))
        entries.append(coco_entry(name, kp[t], c, 0.8))
    return entries


@pytest.fixture(scope="module")
def files(tmp_path_factory, clip):
    kp, conf, _ = clip
    base = tmp_path_factory.mktemp("kp_files")
    coco = write_json(base / "results.json", _coco_entries(kp, conf))
    noisy = write_json(base / "noisy.json", _coco_entries(kp, conf, noise=0.8))
    openpose = base / "openpose"
    openpose.mkdir()
    for t in range(T):
        people = [] if t == NOBODY else [openpose_person(kp[t], conf[t])]
        write_json(openpose / f"clip_{t:012d}_keypoints.json", {"version": 1.3, "people": people})
    video = write_video(base / "clip.mp4", T, SIZE)
    return {"coco": coco, "noisy": noisy, "openpose": openpose, "video": video, "base": base}


def _run(liftnet_run, *argv) -> dict:
    """`lift_video` per frame (`--no_refine`) unless the test asks for the default (`--refine`):
    the refinement has its own tests (test_video_refine.py) and one compilation here."""
    argv = [*map(str, argv)]
    if "--refine" in argv:
        argv.remove("--refine")
    else:
        argv.append("--no_refine")
    return lift_video.main([*argv, f"--liftnet={liftnet_run}"])


def test_coco_file_with_a_video(liftnet_run, files, clip, tmp_path):
    summary = _run(liftnet_run, files["coco"], f"--video={files['video']}", f"--out={tmp_path}")
    assert summary["num_frames"] == T and summary["num_valid"] == sum(EXPECTED_VALID)
    out = np.load(tmp_path / "poses.npz")
    for key, shape in (("pose_camera", (T, 17, 3)), ("pose_world", (T, 17, 3)),
                       ("x2d", (T, 17, 2)), ("conf", (T, 17)), ("filled", (T, 17)),
                       ("valid", (T,)), ("person", (T,))):  # fmt: skip
        assert out[key].shape == shape, key
    valid = out["valid"]
    assert valid.tolist() == EXPECTED_VALID
    assert np.isfinite(out["pose_camera"][valid]).all()
    assert np.isnan(out["pose_camera"][~valid]).all() and out["filled"][~valid].all()
    # The largest person, not the higher-scoring distractor; its wrists filled in.
    assert out["person"][5] == 1 and out["person"][NOBODY] == -1
    np.testing.assert_array_equal(np.flatnonzero(out["filled"][5]), [13, 16])
    assert out["filled"][valid].any(axis=1).tolist() == [t == 5 for t in range(T) if valid[t]]
    # The camera of the frame size; the poses project onto the 2D and agree between frames.
    cam = Camera(out["camera_f"], out["camera_c"], out["camera_R"], out["camera_t"])
    np.testing.assert_allclose(out["camera_f"], [80.0, 80.0])  # the image diagonal
    np.testing.assert_allclose(out["camera_c"], [32.0, 24.0])
    world, cam_frame = out["pose_world"][valid], out["pose_camera"][valid]
    np.testing.assert_allclose(camera.project(world, cam), out["x2d"][valid], atol=1e-2)
    np.testing.assert_allclose(camera.to_camera_frame(world, cam), cam_frame, atol=0.1)
    kp, conf, _ = clip
    want = in_the_wild.convert_coco17(kp, conf, keypoints.DEFAULT_MIN_CONF).x2d
    np.testing.assert_allclose(out["x2d"][valid & (np.arange(T) != 5)],
                               want[valid & (np.arange(T) != 5)], atol=1e-2)  # fmt: skip
    assert out["image_size"].tolist() == list(SIZE) and float(out["fps"]) == pytest.approx(10.0)
    # The JSON holds the same, null where not valid.
    record = json.loads((tmp_path / "poses.json").read_text())
    assert record["valid"] == EXPECTED_VALID and record["num_frames"] == T
    assert record["frame_ids"][NOBODY] is None and record["frame_ids"][0] == "frame_000000.jpg"
    assert record["pose_camera_mm"][NOBODY] is None and record["pose_world_mm"][TOO_FEW] is None
    np.testing.assert_allclose(record["pose_camera_mm"][0], out["pose_camera"][0], atol=1e-3)
    # To 0.001 (`JSON_DECIMALS`), not float32's float64 digits: the same numbers as rounded.
    for key, name in (("pose_world_mm", "pose_world"), ("x2d_px", "x2d")):
        want = np.round(out[name][0].astype(np.float64), lift_video.JSON_DECIMALS)
        assert record[key][0] == want.tolist(), key
    assert record["camera"]["focal_from"] == "image diagonal"
    assert record["models"]["liftnet"] == {"workdir": str(liftnet_run), "step": 1}
    # The video: the frame beside two square 3D panels, one output frame per input frame.
    cap = cv2.VideoCapture(str(tmp_path / "skeleton.mp4"))
    n, shape = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n, shape = n + 1, frame.shape
    cap.release()
    assert n == T and shape == (SIZE[1], SIZE[0] + 2 * SIZE[1], 3)


def test_openpose_folder_without_a_video(liftnet_run, files, clip, tmp_path):
    argv = [files["openpose"], f"--out={tmp_path}", "--image_size=64,48", "--fps=25"]
    summary = _run(liftnet_run, *argv)
    out = np.load(tmp_path / "poses.npz")
    assert summary["num_valid"] == T - 1 and out["valid"].tolist() == [
        t != NOBODY for t in range(T)
    ]
    kp, conf, _ = clip
    want = in_the_wild.convert_coco17(kp, conf, keypoints.DEFAULT_MIN_CONF).x2d
    valid = out["valid"]
    np.testing.assert_allclose(out["x2d"][valid], want[valid], atol=1e-2)
    record = json.loads((tmp_path / "poses.json").read_text())
    assert record["frame_ids"][0] == "clip_000000000000_keypoints" and record["fps"] == 25.0
    cap = cv2.VideoCapture(str(tmp_path / "skeleton.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == T
    cap.release()


def _jitter(poses, valid) -> float:
    """Mean frame-to-frame joint displacement over consecutive valid frames (mm)."""
    pairs = valid[1:] & valid[:-1]
    step = np.linalg.norm(np.diff(poses, axis=0), axis=-1)[pairs]
    return float(step.mean())


def test_smoothing_reduces_jitter(liftnet_run, files, tmp_path):
    raw = tmp_path / "raw"
    smooth = tmp_path / "smooth"
    _run(liftnet_run, files["noisy"], f"--out={raw}", "--image_size=64,48")
    _run(liftnet_run, files["noisy"], f"--out={smooth}", "--image_size=64,48", "--smooth=5")
    a, b = np.load(raw / "poses.npz"), np.load(smooth / "poses.npz")
    assert a["valid"].tolist() == b["valid"].tolist() == EXPECTED_VALID and int(b["smooth"]) == 5
    valid = a["valid"]
    assert _jitter(b["x2d"], valid) < 0.6 * _jitter(a["x2d"], valid)
    assert _jitter(b["pose_camera"], valid) < 0.8 * _jitter(a["pose_camera"], valid)


def test_smooth_valid_uses_valid_frames_only():
    x = np.arange(7, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32)
    valid = np.array([True, True, False, True, True, True, True])
    x[2] = 1e6  # an invalid frame's value never leaks into its neighbours
    out = animation.smooth_valid(x, valid, 3)
    np.testing.assert_allclose(out[:, 0], [0.5, 0.5, 1e6, 3.5, 4.0, 5.0, 5.5])
    np.testing.assert_array_equal(animation.smooth_valid(x, valid, 1), x)


def test_frame_index_and_person_choice(clip):
    assert [in_the_wild.frame_index(i) for i in (0, 12, "frame_000012.jpg", "v2_f7", "x")] == [
        0, 12, 12, 7, None
    ]  # fmt: skip
    kp, conf, _ = clip
    big = Person(kp[0], conf[0], 0.5)
    small = Person((kp[0] - kp[0].mean(0)) * 0.5, conf[0], 0.9)
    few = Person(kp[0] * 3.0, np.r_[np.ones(2), np.zeros(15)].astype(np.float32), 1.0)
    people = [small, few, big]
    assert in_the_wild.select_person(people, "largest", 0.3) == 2
    assert in_the_wild.select_person(people, "score", 0.3) == 0  # `few` cannot be lifted
    assert in_the_wild.select_person(people, 1, 0.3) == 1
    assert in_the_wild.select_person(people, 3, 0.3) is None
    assert in_the_wild.select_person([], "largest", 0.3) is None
    assert in_the_wild.parse_person(" Score ") == "score" and in_the_wild.parse_person("2") == 2
    with pytest.raises(ValueError, match="--person: expected largest, score or an index"):
        in_the_wild.parse_person("-1")


def test_person_sizes_of_a_whole_video_match_one_person_at_a_time(clip):
    kp, conf, _ = clip
    # By hand: a 30 x 40 px box of the visible joints (a far joint below min_conf is left out).
    box = np.tile(np.float32([100.0, 200.0]), (17, 1))
    box[1], box[2], box[3] = [130.0, 200.0], [100.0, 240.0], [900.0, 900.0]
    box_conf = np.full(17, 0.9, np.float32)
    box_conf[3] = 0.1
    assert in_the_wild.person_size(Person(box, box_conf, 1.0), 0.3) == pytest.approx(1200.0)
    # Varying people per frame (nobody, one, three); `few` cannot be lifted (size 0).
    few_conf = np.r_[np.ones(2), np.zeros(15)].astype(np.float32)
    frames = [[], [Person(kp[0], conf[0], 0.2)]]
    frames += [
        [Person(kp[t] * 0.5, conf[t], 0.9), Person(kp[t] * 3.0, few_conf, 1.0),
         Person(kp[t], conf[t], 0.1 * t)]
        for t in range(1, 5)
    ]  # fmt: skip
    flat = [p for people in frames for p in people]
    sizes = in_the_wild.person_sizes(
        np.stack([p.kp for p in flat]), np.stack([p.conf for p in flat]), 0.3
    )
    np.testing.assert_array_equal(sizes, [in_the_wild.person_size(p, 0.3) for p in flat])
    assert sizes[2] == 0.0 and sizes[1] > 0.0  # `few`; the half-size one beside it
    for how in ("largest", "score", 0, 2):
        _, _, person, score = video_people.choose(frames, how, 0.3)
        want = [in_the_wild.select_person(people, how, 0.3) for people in frames]
        assert person.tolist() == [-1 if i is None else i for i in want], how
        chosen = person >= 0
        assert np.isnan(score[~chosen]).all()
        want_scores = [frames[t][person[t]].score for t in np.flatnonzero(chosen)]
        np.testing.assert_array_equal(score[chosen], np.float32(want_scores))


def _exit_message(capfd, argv) -> str:
    with pytest.raises(SystemExit) as info:
        lift_video.main([str(a) for a in argv])
    assert info.value.code == cli.EXIT_USER
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_bad_inputs_give_one_message(liftnet_run, files, tmp_path, capfd, monkeypatch):
    base, out = files["base"], tmp_path / "out"
    lift = f"--liftnet={liftnet_run}"
    notjson = base / "notes.json"
    notjson.write_text("image_id,x,y\n1,2,3\n")
    err = _exit_message(capfd, [notjson, f"--out={out}", "--image_size=64,48", lift])
    assert "notes.json" in err and "not a JSON file" in err
    short = write_json(base / "short.json", [{"image_id": 0, "keypoints": [1.0] * 48}])
    err = _exit_message(capfd, [short, f"--out={out}", "--image_size=64,48", lift])
    assert "expected 51 (17 keypoints x 3) numbers, got 48" in err
    (base / "bad.mp4").write_text("not a video")
    err = _exit_message(capfd, [files["coco"], f"--out={out}", f"--video={base / 'bad.mp4'}"])
    assert "bad.mp4: cannot read the video" in err
    entries = json.loads(files["coco"].read_text())
    late = write_json(base / "late.json", [*entries, {**entries[0], "image_id": "frame_9.jpg"}])
    err = _exit_message(capfd, [late, f"--out={out}", f"--video={files['video']}", lift])
    assert "frame count mismatch" in err and "frame 9 ('frame_9.jpg'), the video has 8" in err
    short_video = write_video(base / "short.mp4", T - 2, SIZE)
    err = _exit_message(capfd, [files["openpose"], f"--out={out}", f"--video={short_video}"])
    assert "frame count mismatch" in err and "8 OpenPose frames, the video 6" in err
    err = _exit_message(capfd, [files["coco"], f"--out={out}"])
    assert "--image_size=W,H is needed without --video" in err
    err = _exit_message(capfd, [files["coco"], f"--out={out}", "--smooth=4", lift])
    assert "--smooth" in err and "odd" in err
    err = _exit_message(capfd, [files["coco"], f"--out={out}", "--image_size=64,48",
                                 f"--liftnet={tmp_path / 'no_run'}"])  # fmt: skip
    assert "--liftnet=" in err and "python train.py --model=liftnet" in err

    # No --liftnet and no bundled model (this checkout's load_liftnet needs a workdir).
    def no_bundled(workdir=None, *a, **k):
        raise FileNotFoundError("no epoch_jax/pretrained/liftnet")

    monkeypatch.setattr(in_the_wild.lifter, "load_liftnet", no_bundled)
    err = _exit_message(capfd, [files["coco"], f"--out={out}", "--image_size=64,48"])
    assert "no LiftNet" in err and "--liftnet=WORKDIR" in err
    assert not out.exists()  # nothing written on an error


def test_python_m_entry_point(tmp_path):
    # PYTHONPATH: this checkout's epoch_jax, whatever the environment's editable install.
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "epoch_jax.apps.lift_video", "nope.json", "--out=out"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert proc.returncode == cli.EXIT_USER, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [
        "python -m epoch_jax.apps.lift_video: error: nope.json: no such keypoints file or folder"
    ]
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- issue 25
def _motion_fixtures():
    return script_modules.benchmark("motion_fixtures")


def _bvh_joints(path) -> np.ndarray:
    """data/bvh.py's reading of an exported BVH (Y up, metres) as H36M joints, world mm."""
    from epoch_jax.data import bvh
    from epoch_jax.motion import animation, motion_files

    skel, motion, _ = bvh.parse_bvh(path)
    pos, _ = bvh.forward_kinematics(skel, motion)
    idx = [skel.names.index(animation.RIG_NAMES[k] + ("_End" if end else ""))
           for k, end in animation.H36M_IN_RIG]  # fmt: skip
    return pos[:, idx] @ motion_files.axis_matrix("y") * 1000.0


def test_bvh_and_glb_beside_the_poses(liftnet_run, files, tmp_path):
    from epoch_jax.motion import animation

    summary = _run(liftnet_run, files["coco"], f"--video={files['video']}", f"--out={tmp_path}",
                   "--bvh", "--glb")  # fmt: skip
    assert summary["outputs"]["bvh"] == str(tmp_path / "person.bvh")
    assert (tmp_path / "person.glb").stat().st_size > 1000
    out = np.load(tmp_path / "poses.npz")
    text = (tmp_path / "person.bvh").read_text()
    assert f"Frames: {T}\nFrame Time: 0.10000000" in text and "nan" not in text.lower()
    # The frames without a person are filled in; FK gives the constant-bone skeleton.
    anim = animation.solve(out["pose_world"], out["valid"])
    assert anim.filled.tolist() == [not v for v in EXPECTED_VALID]
    np.testing.assert_allclose(_bvh_joints(tmp_path / "person.bvh"), anim.constant_joints,
                               atol=0.01)  # fmt: skip


def test_every_person_tracked_across_a_crossing(liftnet_run, tmp_path):
    fx = _motion_fixtures()
    n, size = 24, (320, 240)
    _, kp, _ = fx.crossing_pair(n, size, path=MOCAP_NPZ)
    conf = np.full(17, 0.9, np.float32)
    # The detector lists the pair in an order that changes from frame to frame; person 1 is
    # missed for 3 frames after the crossing.
    entries = [coco_entry(t, kp[p, t], conf, 0.9) for t in range(n)
               for p in ((0, 1) if t % 3 else (1, 0)) if not (p == 1 and 14 <= t < 17)]  # fmt: skip
    path = write_json(tmp_path / "pair.json", entries)
    out = tmp_path / "out"
    summary = _run(liftnet_run, path, f"--out={out}", "--image_size=320,240", "--person=all",
                   "--bvh", "--fps=25")  # fmt: skip
    assert sorted(summary["tracks"]) == ["person_0", "person_1"]
    record = json.loads((out / "tracks.json").read_text())
    order = [[p for p in ((0, 1) if t % 3 else (1, 0)) if not (p == 1 and 14 <= t < 17)]
             for t in range(n)]  # fmt: skip
    # Frame 0 lists person 1 first: track 0 is person 1 in every frame it is seen.
    seen = {name: {order[t][i] for t, i in enumerate(row) if i is not None}
            for name, row in record["tracks"].items()}  # fmt: skip
    assert seen == {"person_0": {1}, "person_1": {0}}
    assert [record["tracks"]["person_0"][t] for t in (14, 15, 16)] == [None] * 3
    track = np.load(out / "person_0_poses.npz")  # person 1 keeps track 0 across the gap
    assert track["valid"].sum() == n - 3 and not track["valid"][14:17].any()
    for name in ("person_0", "person_1"):
        assert (out / f"{name}_poses.json").is_file() and (out / f"{name}_skeleton.mp4").is_file()
        assert "Frames: 24\nFrame Time: 0.04000000" in (out / f"{name}.bvh").read_text()


def test_one_frame_and_bad_motion_flags(liftnet_run, files, clip, tmp_path, capfd):
    kp, conf, _ = clip
    one = write_json(tmp_path / "one.json", [coco_entry(0, kp[0], conf[0], 0.9)])
    summary = _run(liftnet_run, one, f"--out={tmp_path / 'one'}", "--image_size=64,48", "--glb",
                   "--bvh", "--up=z", "--bvh_units=cm")  # fmt: skip
    assert summary["num_frames"] == 1
    text = (tmp_path / "one" / "person.bvh").read_text()
    assert "Frames: 1\n" in text and "Zrotation Xrotation Yrotation" in text
    lift = f"--liftnet={liftnet_run}"
    err = _exit_message(capfd, [one, f"--out={tmp_path / 'x'}", "--image_size=64,48", "--up=x",
                                lift])  # fmt: skip
    assert "--up" in err and "invalid choice" in err
    err = _exit_message(capfd, [one, f"--out={tmp_path / 'x'}", "--image_size=64,48",
                                "--person=everyone", lift])  # fmt: skip
    assert "--person" in err and "(or all)" in err
    # Nobody liftable in any frame, with --person=all: the one-line error, no file.
    few = np.r_[np.ones(2), np.zeros(15)].astype(np.float32)
    nobody = write_json(tmp_path / "nobody.json", [coco_entry(0, kp[0], few, 0.9)])
    err = _exit_message(capfd, [nobody, f"--out={tmp_path / 'x'}", "--image_size=64,48",
                                "--person=all", "--bvh", lift])  # fmt: skip
    assert "no frame of 1 has a person" in err
    assert not (tmp_path / "x").exists()


def test_convert_coco17_in_padded_batches_is_the_direct_conversion(monkeypatch):
    """More poses than one batch, not a multiple of it: the same rows as one direct call."""
    monkeypatch.setattr(in_the_wild, "BATCH", 4)
    rng = np.random.default_rng(0)
    kp = rng.uniform(0.0, 200.0, (10, 17, 2)).astype(np.float32)
    conf = rng.uniform(0.0, 1.0, (10, 17)).astype(np.float32)
    got = in_the_wild.convert_coco17(kp, conf, keypoints.DEFAULT_MIN_CONF)
    want = keypoints.h36m_from_coco17(kp, conf, min_conf=keypoints.DEFAULT_MIN_CONF)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, np.asarray(w), atol=1e-5)
    empty = in_the_wild.convert_coco17(kp[:0], conf[:0], keypoints.DEFAULT_MIN_CONF)
    assert empty.x2d.shape == (0, 17, 2) and empty.filled.shape == (0, 17)


# ----------------------------------------------------------------------------- issue 32
def test_the_skeleton_video_is_h264_and_off_with_no_video(liftnet_run, files, tmp_path):
    summary = _run(liftnet_run, files["coco"], f"--out={tmp_path / 'a'}", "--image_size=64,48")
    cap = cv2.VideoCapture(summary["outputs"]["mp4"])
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode().lower()
    assert fourcc in ("avc1", "h264") and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == T
    cap.release()
    summary = _run(liftnet_run, files["coco"], f"--out={tmp_path / 'b'}", "--image_size=64,48",
                   "--no_video", "--bvh")  # fmt: skip
    assert "mp4" not in summary["outputs"] and "bvh" in summary["outputs"]
    assert not (tmp_path / "b" / "skeleton.mp4").exists()
    assert (tmp_path / "b" / "poses.npz").is_file()


def test_skeleton_video_layout_and_the_mp4v_fallback(tmp_path, monkeypatch, capfd):
    from epoch_jax.drawing import skeleton_video

    # A 1080p frame: scaled to 360 px high beside two 360 px panels (was 4,080 x 1,080).
    lay = skeleton_video.layout((1920, 1080))
    assert lay.size == (1360, 360) and lay.image == (640, 360) and lay.panel == 360
    assert skeleton_video.layout((1081, 1921)).size[0] % 2 == 0  # even for yuv420p
    assert skeleton_video.layout((64, 48)) == skeleton_video.Layout(1.0, (64, 48), 48, (160, 48))
    # Without imageio-ffmpeg: OpenCV's mp4v, the same frames, one warning line.
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    n = 3
    x2d = np.tile(np.linspace(10.0, 40.0, 17)[:, None], (n, 1, 2)).astype(np.float32)
    result = {"image_size": np.array(SIZE), "valid": np.array([True, False, True]), "x2d": x2d,
              "pose_world": np.zeros((n, 17, 3)), "filled": np.zeros((n, 17), bool)}  # fmt: skip
    path = tmp_path / "fallback.mp4"
    skeleton_video.render(path, result, camera.from_image_size(*SIZE), None, 10.0, lambda k: 0)
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "imageio-ffmpeg is not installed" in err
    cap = cv2.VideoCapture(str(path))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode().lower()
    assert fourcc in ("mp4v", "fmp4") and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == n
    cap.release()


def test_numpy_missing_keypoints_are_the_jax_ones():
    rng = np.random.default_rng(1)
    kp = rng.uniform(-5.0, 5.0, (6, 17, 2)).astype(np.float32)
    kp[0, 3] = 0.0
    kp[1, 2, 0] = np.nan
    conf = rng.uniform(0.0, 1.0, (6, 17)).astype(np.float32)
    conf[2, 4] = np.nan
    got = keypoints.missing_keypoints(kp, conf, 0.3, xp=np)
    assert isinstance(got, np.ndarray)
    np.testing.assert_array_equal(got, np.asarray(keypoints.missing_keypoints(kp, conf, 0.3)))


def test_an_out_that_is_a_file_and_keypoints_far_outside(liftnet_run, files, clip, tmp_path, capfd):
    lift = f"--liftnet={liftnet_run}"
    a_file = tmp_path / "taken.txt"
    a_file.write_text("mine")
    err = _exit_message(capfd, [files["coco"], f"--out={a_file}", "--image_size=64,48", lift])
    assert f"--out={a_file}: is a file, not a folder" in err
    err = _exit_message(capfd, [files["coco"], f"--out={a_file / 'x'}", "--image_size=64,48",
                                lift])  # fmt: skip
    assert f"is inside {a_file}, a file" in err and a_file.read_text() == "mine"
    # Keypoints of a 640 x 480 video given --image_size=64,48: refused, nothing written.
    kp, conf, _ = clip
    wide = write_json(tmp_path / "wide.json", [coco_entry(t, kp[t] * 10.0 + 200.0, conf[t], 0.9)
                                               for t in range(T)])  # fmt: skip
    out = tmp_path / "out"
    err = _exit_message(capfd, [wide, f"--out={out}", "--image_size=64,48", lift])
    assert "far outside the 64 x 48 px frame" in err and "--image_size" in err
    assert not out.exists()
    # Two frames of eight far outside: lifted, with one warning line.
    some = write_json(tmp_path / "some.json", [
        coco_entry(t, kp[t] + (300.0 if t in (2, 4) else 0.0), conf[t], 0.9) for t in range(T)
    ])  # fmt: skip
    capfd.readouterr()
    summary = _run(liftnet_run, some, f"--out={out}", "--image_size=64,48", "--no_video")
    assert summary["num_valid"] == T
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "person: in 2 of 8 frames every keypoint" in err, err
    assert in_the_wild.far_outside(
        np.array([[[-40.0, 10.0], [-33.0, 30.0]], [[-40.0, 10.0], [10.0, 30.0]]]),
        np.ones((2, 2), bool),
        (64, 48),
    ).tolist() == [True, False]


def test_the_trajectory_figure_and_the_reprojection_error(liftnet_run, files, clip, tmp_path):
    summary = _run(liftnet_run, files["noisy"], f"--out={tmp_path}", "--image_size=64,48",
                   "--smooth=5", "--no_video")  # fmt: skip
    png = cv2.imread(summary["outputs"]["figure"])
    assert png is not None and png.shape[0] > 200 and png.shape[1] > 400
    out = np.load(tmp_path / "poses.npz")
    cam = Camera(out["camera_f"], out["camera_c"], out["camera_R"], out["camera_t"])
    valid, world = out["valid"], out["pose_world"]
    seen = valid[:, None] & ~out["filled"]
    # Against the 2D it lifted: zero (a lift projects onto its input); against the detected
    # (unsmoothed) keypoints: the smoothing's change, as the figure shows it.
    lifted = lift_video.reprojection_error(world, out["x2d"], seen, cam)
    assert np.isnan(lifted[~valid]).all() and np.nanmax(lifted) < 0.01
    kp, conf, _ = clip
    noisy = kp + np.random.default_rng(0).normal(0.0, 0.8, kp.shape).astype(np.float32)
    detected = in_the_wild.convert_coco17(noisy, conf, keypoints.DEFAULT_MIN_CONF).x2d
    err = lift_video.reprojection_error(world, detected, seen, cam)
    want = np.linalg.norm(out["x2d"] - detected, axis=-1)
    np.testing.assert_allclose(err[valid], np.nanmean(np.where(seen, want, np.nan)[valid], -1),
                               atol=0.01)  # fmt: skip
    assert np.nanmean(err) > 0.1


def test_a_large_video_is_scaled_into_the_skeleton_video(tmp_path):
    from epoch_jax.drawing import skeleton_video
    from epoch_jax.runtime import errors

    size, n = (800, 600), 2
    frames = [np.full((600, 800, 3), (30, 90, 200), np.uint8) for _ in range(n)]
    x2d = np.tile(np.linspace(100.0, 500.0, 17)[:, None], (n, 1, 2)).astype(np.float32)
    result = {"image_size": np.array(size), "valid": np.ones(n, bool), "x2d": x2d,
              "pose_world": np.zeros((n, 17, 3)), "filled": np.zeros((n, 17), bool)}  # fmt: skip
    path = tmp_path / "big.mp4"
    cam = camera.from_image_size(*size)
    lay = skeleton_video.render(path, result, cam, frames, 10.0, lambda k: 0)
    assert lay.size == (480 + 720, 360) and lay.scale == pytest.approx(0.6)
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (360, 1200, 3)
    # The video's frame fills the left 480 x 360 (its colour, away from the skeleton).
    np.testing.assert_allclose(frame[300:350, 400:470].mean(axis=(0, 1)), (30, 90, 200), atol=12)
    # ffmpeg cannot write there: the run's failure, naming the file.
    with pytest.raises(errors.RunFailure, match=r"no_dir/x\.mp4: ffmpeg could not write"):
        skeleton_video.render(tmp_path / "no_dir" / "x.mp4", result, cam, frames, 10.0, abs)


def test_refine_writes_the_refined_motion_and_its_camera(liftnet_run, files, tmp_path, capsys):
    argv = [files["coco"], f"--out={tmp_path}", "--image_size=64,48", "--refine", "--bvh"]
    _run(liftnet_run, *argv, "--person_height=1700")
    out = np.load(tmp_path / "poses.npz")
    valid = out["valid"]
    assert valid.tolist() == EXPECTED_VALID and bool(out["refined"])
    assert np.isfinite(out["pose_world"][valid]).all() and np.isnan(out["pose_world"][~valid]).all()
    bones = np.linalg.norm(
        out["pose_world"][valid][:, skeleton.BONE_CHILDREN]
        - out["pose_world"][valid][:, skeleton.BONE_PARENTS],
        axis=-1,
    )
    np.testing.assert_allclose(bones, np.broadcast_to(out["bone_lengths"], bones.shape), atol=0.5)
    assert out["contact"].shape == (T, 2)
    text = (tmp_path / "poses.json").read_text()
    record = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in poses.json"))
    assert record["camera_estimate"]["from"]["focal"] == "assumed"  # 8 frames: too short
    # The measured keypoint jitter that scaled the 2D term, in both files.
    noise = float(out["keypoint_noise_px"])
    assert math.isfinite(noise) and noise > 0.0
    assert record["keypoint_noise_px"] == pytest.approx(noise)
    # No cut in this clip: no frame whose keypoints jumped, in either file.
    assert out["keypoint_jumps"].shape == (T,) and not out["keypoint_jumps"].any()
    assert record["keypoint_jumps"] == []
    assert "camera:" in capsys.readouterr().err and (tmp_path / "person.bvh").is_file()


def test_a_failure_in_the_video_process_is_one_line(liftnet_run, files, tmp_path, capfd):
    """The skeleton video is drawn in a second process (`runtime.worker`) while this one writes
    the other files: its failure (here ffmpeg cannot write over a folder) ends the command as
    in one process, one line and exit 1, the other files written."""
    (tmp_path / "skeleton.mp4").mkdir()
    argv = [files["coco"], f"--out={tmp_path}", "--image_size=64,48", "--bvh"]
    with pytest.raises(SystemExit) as info:
        _run(liftnet_run, *argv)
    assert info.value.code == cli.EXIT_RUNTIME
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"failed: RunFailure: {tmp_path / 'skeleton.mp4'}: ffmpeg could not write" in err
    assert (tmp_path / "poses.json").is_file() and (tmp_path / "person.bvh").is_file()


def test_the_incremental_conversion_gives_the_whole_frames_bytes(monkeypatch):
    """`skeleton_video` converts to I420 only where the last frame and this one drew
    (`IncrementalI420`): the frames ffmpeg gets are byte for byte those of a whole copy and
    conversion per frame, on a blank canvas and over a video's frames, through frames without
    a person, a joint at NaN, a pose far outside, filled-in joints."""
    import contextlib

    from epoch_jax.drawing import skeleton_video

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (96, 200, 3), np.uint8)
    yuv = skeleton_video.IncrementalI420(img)
    img[10:50, 3:77] = rng.integers(0, 256, (40, 74, 3), np.uint8)
    img[61:90, 150:200] = 7
    yuv.update([(3, 10, 77, 50), (151, 61, 200, 90), (-5, -5, 0, 0)])
    np.testing.assert_array_equal(yuv.image, cv2.cvtColor(img, cv2.COLOR_BGR2YUV_I420))

    n, cam = 24, camera.from_image_size(1920, 1080)
    world = mocap_clip(n)
    x2d = np.asarray(camera.project(world, cam), np.float64)
    valid, filled = np.ones(n, bool), np.zeros((n, 17), bool)
    valid[[4, 5, 11]] = False
    filled[::3, 6] = True
    x2d[7, 3], x2d[9] = np.nan, x2d[9] + 5000.0
    result = {"image_size": np.array((1920, 1080)), "valid": valid, "x2d": x2d,
              "pose_world": world, "filled": filled}  # fmt: skip
    got = []

    @contextlib.contextmanager
    def capture(path, size, fps):
        yield (lambda bgr: got.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420).tobytes()),
               lambda i420: got.append(i420.tobytes()))  # fmt: skip

    monkeypatch.setattr(skeleton_video, "_open_writer", capture)
    axes = skeleton_video.view_axes(cam)
    frames = [rng.integers(0, 256, (1080, 1920, 3), np.uint8) for _ in range(2)]
    for source in (None, frames):
        runs = []
        for incremental in (True, False):
            got.clear()
            video = None if source is None else [source[t % 2] for t in range(n)]
            skeleton_video.render_axes("x.mp4", result, axes, video, 10.0, abs, incremental)
            runs.append(list(got))
        assert len(runs[0]) == n and runs[0] == runs[1]
