"""Mocap npz and BVH loading: fixtures in the exact formats, errors, and the real CMU files."""

import numpy as np
import pytest

from epoch_jax.data import bvh, mocap
from epoch_jax.data.errors import DatasetFormatError, DatasetNotFoundError
from epoch_jax.geometry import skeleton
from tests.committed_data import BVH_CMU, BVH_ICLONE, MOCAP_NPZ


# ----------------------------------------------------------------------------- npz
def _sequences(rng, lengths):
    up = np.array([0.0, 0.0, 900.0])
    return [(rng.normal(0, 300, (n, 17, 3)) + up).astype(np.float32) for n in lengths]


def _write(path, **override):
    """A valid npz with 3 sequences (train, val, train), optionally with fields replaced."""
    rng = np.random.default_rng(0)
    seqs = _sequences(rng, [4, 3, 5])
    mocap.save_npz(
        path, seqs, seq_name=["a", "b", "c"], subject=["s1", "s2", "s1"],
        split=["train", "val", "train"], fps=[20.0, 30.0, 20.0],
    )  # fmt: skip
    if override:
        with np.load(path) as d:
            fields = {k: d[k] for k in d.files}
        for k, v in override.items():
            if v is None:
                fields.pop(k)
            else:
                fields[k] = v
        np.savez(path, **fields)
    return seqs


def test_npz_roundtrip_and_split_selection(tmp_path):
    path = tmp_path / "mocap.npz"
    seqs = _write(path)
    all_ = mocap.load_npz(path)
    assert all_.num_frames == 12 and all_.num_sequences == 3
    np.testing.assert_array_equal(all_.poses, np.concatenate(seqs))
    np.testing.assert_array_equal(all_.seq_index, [0] * 4 + [1] * 3 + [2] * 5)
    assert all_.dropped == {"nan": 0}
    train = mocap.load_npz(path, "train")
    assert train.seq_name.tolist() == ["a", "c"] and train.subject.tolist() == ["s1", "s1"]
    np.testing.assert_array_equal(train.seq_start, [0, 4])
    np.testing.assert_array_equal(train.seq_len, [4, 5])
    np.testing.assert_array_equal(train.seq_index, [0] * 4 + [1] * 5)
    np.testing.assert_array_equal(train.sequence(1), seqs[2])
    np.testing.assert_array_equal(train.fps, [20.0, 20.0])
    both = mocap.load_npz(path, ["val", "train"])
    assert both.num_sequences == 3
    assert mocap.load_npz(path, "val").poses.dtype == np.float32
    with pytest.raises(AttributeError):
        train.poses = None  # frozen


def test_npz_missing_file_names_dataset_layout_and_source(tmp_path):
    with pytest.raises(DatasetNotFoundError) as err:
        mocap.load_npz(tmp_path / "nowhere.npz")
    message = str(err.value)
    for part in ("mocap npz", "nowhere.npz", "poses (N, 17, 3)", "seq_start", "mocap.cs.cmu.edu"):
        assert part in message
    assert isinstance(err.value, FileNotFoundError)


@pytest.mark.parametrize(
    "override, field, text",
    [
        ({"seq_len": None}, "seq_len", "missing key"),
        ({"poses": np.zeros((12, 16, 3), np.float32)}, "poses", r"\(N, 17, 3\), got \(12, 16, 3\)"),
        ({"poses": np.zeros((12, 17, 3), np.int32)}, "poses", "floats"),
        ({"seq_name": np.array(["a", "b"])}, "seq_name", r"expected shape \(3\)"),
        ({"seq_len": np.array([4, 3, 6])}, "seq_start/seq_len", "outside poses' 12 frames"),
        ({"seq_start": np.array([0, 3, 7])}, "seq_start/seq_len", "overlap"),
        ({"seq_start": np.array([0.0, 4.0, 7.0])}, "seq_start", "integers"),
        ({"joint_names": np.array(list(skeleton.JOINT_NAMES[::-1]))}, "joint_names", "H36M-17"),
        ({"parents": np.arange(17)}, "parents", "expected"),
        ({"units": np.array("m")}, "units", "'mm'"),
    ],
)
def test_npz_format_errors_name_the_file_and_field(tmp_path, override, field, text):
    path = tmp_path / "bad.npz"
    _write(path, **override)
    with pytest.raises(DatasetFormatError, match=text) as err:
        mocap.load_npz(path)
    assert err.value.field == field and err.value.path == str(path)
    assert str(path) in str(err.value)


def test_npz_unknown_split_and_nan_frames(tmp_path):
    path = tmp_path / "m.npz"
    seqs = _write(path)
    with pytest.raises(DatasetFormatError, match=r"split \['test'\].*\['train', 'val'\]"):
        mocap.load_npz(path, "test")
    poses = np.concatenate(seqs)
    poses[5, 3, 1] = np.nan  # sequence "b", its frame 1
    poses[6] = np.inf
    _write(path, poses=poses)
    with pytest.raises(DatasetFormatError, match=r"2 frame\(s\).*'b'.*frame 1") as err:
        mocap.load_npz(path)
    assert err.value.field == "poses"
    dropped = mocap.load_npz(path, nan_policy="drop")
    assert dropped.dropped == {"nan": 2} and dropped.num_frames == 10
    np.testing.assert_array_equal(dropped.seq_len, [4, 1, 5])
    assert mocap.load_npz(path, "train").num_frames == 9  # the NaNs are all in "val"
    not_npz = tmp_path / "text.npz"
    not_npz.write_text("hello")
    with pytest.raises(DatasetFormatError, match="not a readable npz"):
        mocap.load_npz(not_npz)


def test_all_leaves_out_the_held_out_and_benchmark_only_sequences(tmp_path):
    """split="all" (what the release presets train on) is every sequence but those of
    `mocap.NOT_IN_ALL`; None is every sequence."""
    path = tmp_path / "m.npz"
    splits = ["train", "val", "heldout", "benchmark"]
    mocap.save_npz(path, [np.full((2, 17, 3), k, np.float32) for k in range(4)],
                   seq_name=splits, subject=["a", "b", "c", "d"], split=splits)  # fmt: skip
    assert mocap.load_npz(path, "all").split.tolist() == ["train", "val"]
    assert mocap.load_npz(path, None).split.tolist() == splits
    assert mocap.load_npz(path, ["heldout"]).seq_name.tolist() == ["heldout"]


def test_label_balanced_frames_repeat_the_rare_labels(tmp_path):
    """A file's per-sequence `label`: 40 frames of walking in two sequences, 5 of sitting, 10
    of a floor clip. Strength 1 repeats each label up to the walking's 40 frames (capped),
    0.5 by the square root; the pipeline's training role repeats them, validation does not."""
    path = tmp_path / "m.npz"
    seqs = [np.full((n, 17, 3), k, np.float32) for k, n in enumerate((20, 20, 5, 10))]
    labels = ["locomotion", "locomotion", "sitting", "floor"]
    mocap.save_npz(path, seqs, seq_name=["a", "b", "c", "d"], subject=["s"] * 4,
                   split=["train"] * 4, extra={"label": labels})  # fmt: skip
    data = mocap.load_npz(path, "train")
    assert data.label.tolist() == labels
    frames, repeats = mocap.label_balanced_frames(data, 1.0, 20)
    assert repeats == {"floor": 4, "locomotion": 1, "sitting": 8}
    assert np.bincount(data.seq_index[frames]).tolist() == [20, 20, 40, 40]
    assert mocap.label_balanced_frames(data, 1.0, 5)[1]["sitting"] == 5
    assert mocap.label_balanced_frames(data, 0.5, 20)[1] == {
        "floor": 2, "locomotion": 1, "sitting": 3
    }  # fmt: skip
    assert mocap.label_balanced_frames(data, 0.0, 20)[0].tolist() == list(range(55))
    with pytest.raises(ValueError, match="strength"):
        mocap.label_balanced_frames(data, 1.5, 20)
    # A file without labels: one label, every frame once.
    plain = tmp_path / "plain.npz"
    mocap.save_npz(plain, seqs, seq_name=["a", "b", "c", "d"], subject=["s"] * 4,
                   split=["train"] * 4)  # fmt: skip
    assert mocap.label_balanced_frames(mocap.load_npz(plain), 1.0, 20)[0].size == 55


def test_subject_balance_multiplies_in_per_performer(tmp_path):
    """subject_strength: performer "a" has 40 frames (two rigs' trials), "b" 10; the factors
    multiply before the rounding and share the cap; 0 is the labels alone, bit for bit."""
    path = tmp_path / "m.npz"
    seqs = [np.full((n, 17, 3), k, np.float32) for k, n in enumerate((20, 20, 5, 5))]
    labels = ["locomotion", "locomotion", "locomotion", "sitting"]
    mocap.save_npz(path, seqs, seq_name=["a1", "a2", "b1", "b2"], subject=["a", "a", "b", "b"],
                   split=["train"] * 4, extra={"label": labels})  # fmt: skip
    data = mocap.load_npz(path, "train")
    frames, repeats = mocap.label_balanced_frames(data, 0.0, 20, subject_strength=1.0)
    assert repeats == {"locomotion/a": 1, "locomotion/b": 4, "sitting/b": 4}
    assert np.bincount(data.seq_index[frames]).tolist() == [20, 20, 20, 20]
    # label factor sqrt(45 / 5) = 3 times subject factor 2 for the sitting clip; capped at 5.
    assert mocap.label_balanced_frames(data, 0.5, 20, subject_strength=0.5)[1]["sitting/b"] == 6
    assert mocap.label_balanced_frames(data, 0.5, 5, subject_strength=0.5)[1]["sitting/b"] == 5
    for k in (0.5, 1.0):
        off, on = (
            mocap.label_balanced_frames(data, k, 20),
            mocap.label_balanced_frames(data, k, 20, subject_strength=0.0),
        )
        assert off[1] == on[1] and off[0].tolist() == on[0].tolist()
    with pytest.raises(ValueError, match="subject_strength"):
        mocap.label_balanced_frames(data, 0.5, 20, subject_strength=-0.1)


def test_rig_balance_multiplies_in_per_skeleton(tmp_path):
    """rig_strength: the npz's per-sequence `rig` ("base" 30 frames, "own" 10), read by
    `load_npz` ("" where a file has none); its factor multiplies in with the others'."""
    path = tmp_path / "m.npz"
    seqs = [np.full((n, 17, 3), k, np.float32) for k, n in enumerate((30, 5, 5))]
    mocap.save_npz(path, seqs, seq_name=["a", "b", "c"], subject=["p", "p", "q"],
                   split=["train"] * 3, extra={"rig": ["base", "own", "own"]})  # fmt: skip
    data = mocap.load_npz(path, "train")
    assert data.rig.tolist() == ["base", "own", "own"]
    frames, repeats = mocap.label_balanced_frames(data, 0.0, 20, rig_strength=1.0)
    assert repeats == {"/base": 1, "/own": 3}
    assert np.bincount(data.seq_index[frames]).tolist() == [30, 15, 15]
    # subject q: 5 frames against p's 35 (x7); with the rig's x3, capped at 20.
    both = mocap.label_balanced_frames(data, 0.0, 20, subject_strength=1.0, rig_strength=1.0)
    assert both[1] == {"/p/base": 1, "/p/own": round(35 / 35 * 3), "/q/own": 20}
    plain = tmp_path / "plain.npz"
    mocap.save_npz(plain, seqs, seq_name=["a", "b", "c"], subject=["p"] * 3, split=["train"] * 3)
    assert mocap.load_npz(plain).rig.tolist() == [""] * 3


def test_load_the_committed_cmu_excerpt():
    train, val = mocap.load_npz(MOCAP_NPZ, "train"), mocap.load_npz(MOCAP_NPZ, "val")
    assert (train.num_sequences, train.num_frames) == (37, 1963)
    assert (val.num_sequences, val.num_frames) == (12, 493)
    assert set(val.subject.tolist()) == {"cmu07"}
    np.testing.assert_allclose(train.fps, 20.0, atol=0.01)


# ----------------------------------------------------------------------------- BVH fixture
def _bvh(frames, names=None, frame_time=1.0 / 60.0, n_frames=None):
    """A tiny Y-up BVH in cm (CMU-style names): rest pose = T-pose, legs 45 + 45 cm."""
    n = {
        "LeftUpLeg": "LeftUpLeg", "LeftLeg": "LeftLeg", "LeftFoot": "LeftFoot",
        "RightUpLeg": "RightUpLeg", "RightLeg": "RightLeg", "RightFoot": "RightFoot",
        "LeftArm": "LeftArm", "LeftForeArm": "LeftForeArm", "LeftHand": "LeftHand",
        "RightArm": "RightArm", "RightForeArm": "RightForeArm", "RightHand": "RightHand",
        "Head": "Head",
    }  # fmt: skip
    n.update(names or {})
    rot = "CHANNELS 3 Zrotation Yrotation Xrotation"

    def chain(names_offsets, end):
        text, close = "", ""
        for name, off in names_offsets:
            text += f"JOINT {name}\n{{\nOFFSET {off}\n{rot}\n"
            close += "}\n"
        return text + f"End Site\n{{\nOFFSET {end}\n}}\n" + close

    def limb(side, x):
        sign = "" if x > 0 else "-"
        leg = chain(
            [
                (n[f"{side}UpLeg"], f"{x} 0 0"),
                (n[f"{side}Leg"], "0 -45 0"),
                (n[f"{side}Foot"], "0 -45 0"),
            ],
            "0 -5 10",
        )
        arm = chain(
            [
                (n[f"{side}Arm"], f"{sign}18 38 0"),
                (n[f"{side}ForeArm"], f"{sign}28 0 0"),
                (n[f"{side}Hand"], f"{sign}25 0 0"),
            ],
            f"{sign}5 0 0",
        )
        return leg, arm

    (left_leg, left_arm), (right_leg, right_arm) = limb("Left", 10), limb("Right", -10)
    hierarchy = (
        "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\n"
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
        + left_leg + right_leg
        + f"JOINT Spine\n{{\nOFFSET 0 10 0\n{rot}\n"
        + chain([("Neck", "0 40 0"), (n["Head"], "0 10 0")], "0 10 0")
        + left_arm + right_arm
        + "}\n}\n"
    )  # fmt: skip
    lines = [" ".join(f"{v:g}" for v in f) for f in frames]
    count = len(frames) if n_frames is None else n_frames
    return (
        hierarchy + f"MOTION\nFrames: {count}\nFrame Time: {frame_time}\n" + "\n".join(lines) + "\n"
    )


# Channel columns: root 0-5; per joint 3 (Z, Y, X) in file order: LeftUpLeg 6, LeftLeg 9,
# LeftFoot 12, RightUpLeg 15, RightLeg 18, RightFoot 21, Spine 24, Neck 27, Head 30,
# LeftArm 33, LeftForeArm 36, LeftHand 39, RightArm 42, RightForeArm 45, RightHand 48.
NUM_CHANNELS = 51


def _frame(arms_down=True, left_knee=0.0, root=(0.0, 95.0, 0.0)):
    f = np.zeros(NUM_CHANNELS)
    f[0:3] = root
    if arms_down:
        f[33], f[42] = -90.0, 90.0  # Zrotation of LeftArm / RightArm: arms hang down
    f[9 + 2] = left_knee  # LeftLeg Xrotation: folds the shin backwards (-Z, facing +Z)
    return f


def _expected(left_knee_bent):
    """Hand forward kinematics of `_frame(True, 90 or 0)`: file cm -> (x, -z, y) mm."""
    file_cm = {
        "pelvis": (0, 95, 0), "rhip": (-10, 95, 0), "rknee": (-10, 50, 0), "rankle": (-10, 5, 0),
        "lhip": (10, 95, 0), "lknee": (10, 50, 0),
        "lankle": (10, 50, -45) if left_knee_bent else (10, 5, 0),
        "spine": (0, 119, 0), "thorax": (0, 143, 0), "neck": (0, 155, 0), "head": (0, 165, 0),
        "lsh": (18, 143, 0), "lel": (18, 115, 0), "lwr": (18, 90, 0),
        "rsh": (-18, 143, 0), "rel": (-18, 115, 0), "rwr": (-18, 90, 0),
    }  # fmt: skip
    order = ["pelvis", "rhip", "rknee", "rankle", "lhip", "lknee", "lankle", "spine", "thorax",
             "neck", "head", "lsh", "lel", "lwr", "rsh", "rel", "rwr"]  # fmt: skip
    p = np.array([file_cm[k] for k in order], np.float64)
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], -1) * 10.0


def test_bvh_forward_kinematics_units_axes_and_tpose(tmp_path):
    path = tmp_path / "fixture.bvh"
    frames = [_frame(arms_down=False), _frame(), _frame(left_knee=90.0), _frame(root=(20, 95, 0))]
    path.write_text(_bvh(frames))
    poses, info = bvh.load_bvh(path, return_info=True)
    assert info["dropped"] == {"tpose": 1}  # the leading T-pose frame
    assert (info["units"], info["up_axis"]) == ("cm", "+Y")
    assert info["fps"] == pytest.approx(60.0)
    assert poses.shape == (3, 17, 3) and poses.dtype == np.float32
    np.testing.assert_allclose(poses[0], _expected(False), atol=1e-3)
    np.testing.assert_allclose(poses[1], _expected(True), atol=1e-3)
    np.testing.assert_allclose(poses[2, :, 0], _expected(False)[:, 0] + 200.0, atol=1e-3)
    # Left is left: facing file +Z = our -y, the left hip is on the +x side, and the body
    # normal (right hip -> left hip) x (pelvis -> thorax) points where the character faces;
    # the bent left knee put its ankle behind (+y).
    p = poses[1]
    normal = np.cross(p[4] - p[1], p[8] - p[0])
    np.testing.assert_allclose(normal / np.linalg.norm(normal), [0, -1, 0], atol=1e-6)
    assert p[6, 1] - p[5, 1] == pytest.approx(450.0, abs=1e-3)
    # The T-pose is kept on request; the lowest ankle sits 50 mm over the floor (no shift).
    kept = bvh.load_bvh(path, drop_tpose=False)
    assert kept.shape[0] == 4
    assert np.abs(kept[0, 11, 2] - kept[0, 12, 2]) < 1e-3  # arms horizontal in frame 0
    assert poses[:, [3, 6], 2].min() == pytest.approx(50.0, abs=1e-3)


def test_bvh_resampling_floor_and_explicit_units(tmp_path):
    path = tmp_path / "fixture.bvh"
    frames = [_frame(root=(x, 95, 0)) for x in range(7)]  # 1 cm per frame at 60 fps
    path.write_text(_bvh(frames))
    sub = bvh.load_bvh(path, target_fps=20.0, centre_first_frame=False)
    np.testing.assert_allclose(sub[:, 0, 0], [0.0, 30.0, 60.0], atol=1e-3)  # every 3rd
    interp = bvh.load_bvh(path, target_fps=25.0, centre_first_frame=False)
    np.testing.assert_allclose(interp[:, 0, 0], np.arange(0, 6.01, 60 / 25) * 10, atol=1e-3)
    np.testing.assert_allclose(
        bvh.resample(np.arange(4.0)[:, None, None], 30, 20)[:, 0, 0], [0, 1.5, 3]
    )
    # Explicit units override the detection (inches here: 2.54x the cm result).
    inch = bvh.load_bvh(path, units="inch", floor="keep", centre_first_frame=False)
    cm = bvh.load_bvh(path, floor="keep", centre_first_frame=False)
    np.testing.assert_allclose(inch, cm * 2.54, rtol=1e-5)
    # A hip-centred export (root at y = 0): the floor is moved so that the ankle is at 80 mm.
    path.write_text(_bvh([_frame(root=(0, 0, 0))] * 3))
    poses, info = bvh.load_bvh(path, return_info=True)
    assert poses[:, [3, 6], 2].min() == pytest.approx(80.0, abs=1e-3)
    assert info["floor_shift_mm"] == pytest.approx(80.0 + 900.0, abs=1e-3)
    assert bvh.load_bvh(path, floor="keep")[:, 3, 2].min() == pytest.approx(-900.0, abs=1e-3)


def test_bvh_rig_name_matching():
    cases = {
        "CC_Base_L_Thigh": ("left", "thigh"),
        "CC_Base_R_Forearm": ("right", "forearm"),
        "mixamorig:LeftUpLeg": ("left", "upleg"),
        "mixamorig:RightForeArm": ("right", "forearm"),
        "Bip01 L Thigh": ("left", "thigh"),
        "Bip01 R UpperArm": ("right", "upperarm"),
        "thigh.L": ("left", "thigh"),
        "upperarm_r": ("right", "upperarm"),
        "LHipJoint": ("left", "hipjoint"),
        "CC_Base_L_ThighTwist01": ("left", "thightwist01"),
        "Head": (None, "head"),
    }
    for name, want in cases.items():
        assert bvh._normalize_name(name) == want, name


def test_bvh_retargeted_names_unknown_joints_and_joint_map(tmp_path):
    path = tmp_path / "rig.bvh"
    names = {"LeftUpLeg": "CC_Base_L_Thigh", "LeftLeg": "CC_Base_L_Calf", "RightArm": "R_Upperarm"}
    path.write_text(_bvh([_frame()] * 2, names))
    poses, info = bvh.load_bvh(path, return_info=True)
    assert info["joints"]["left_hip"] == "CC_Base_L_Thigh"
    assert info["joints"]["right_shoulder"] == "R_Upperarm"
    np.testing.assert_allclose(poses[0], _expected(False), atol=1e-3)
    path.write_text(_bvh([_frame()] * 2, {"LeftForeArm": "Gizmo7"}))
    with pytest.raises(DatasetFormatError, match=r"left_elbow.*Gizmo7") as err:
        bvh.load_bvh(path)
    assert err.value.path == str(path) and "left_elbow" in err.value.field
    fixed = bvh.load_bvh(path, joint_map={"left_elbow": "Gizmo7"})
    np.testing.assert_allclose(fixed[0], _expected(False), atol=1e-3)
    with pytest.raises(DatasetFormatError, match="Nope"):
        bvh.load_bvh(path, joint_map={"left_elbow": "Nope"})


def test_bvh_format_errors(tmp_path):
    path = tmp_path / "bad.bvh"
    path.write_text(_bvh([_frame()] * 2, n_frames=3))
    with pytest.raises(DatasetFormatError, match=r"'Frames: 3' but 2 lines"):
        bvh.load_bvh(path)
    text = _bvh([_frame()] * 2)
    path.write_text(text.replace("\n0 95 0 ", "\nnan 95 0 ", 1))
    with pytest.raises(DatasetFormatError, match="NaN/inf channel values, first in frame 0"):
        bvh.load_bvh(path)
    path.write_text(text.replace(f"{_frame()[0]:g} 95 0 ", "0 95 ", 1))
    with pytest.raises(DatasetFormatError, match="51 values per frame"):
        bvh.load_bvh(path)
    path.write_text(text.replace("MOTION", "MOTIONS").replace("MOTIONS", ""))
    with pytest.raises(DatasetFormatError, match="MOTION"):
        bvh.load_bvh(path)
    path.write_text(
        text.replace(
            "Zrotation Yrotation Xrotation\nJOINT LeftLeg",
            "Zrot Yrotation Xrotation\nJOINT LeftLeg",
            1,
        )
    )
    with pytest.raises(DatasetFormatError, match="unknown channel"):
        bvh.load_bvh(path)
    with pytest.raises(DatasetNotFoundError, match="BVH"):
        bvh.load_bvh(tmp_path / "missing.bvh")


# ----------------------------------------------------------------------------- real BVH files
def _forward(p):
    """Body forward normal (right hip -> left hip) x (pelvis -> thorax), unit, (T, 3)."""
    n = np.cross(p[:, 4] - p[:, 1], p[:, 8] - p[:, 0])
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize("path, units, walk", [(BVH_CMU, "cmu", False), (BVH_ICLONE, "cm", True)])
def test_real_bvh_files_are_plausible(path, units, walk):
    poses, info = bvh.load_bvh(path, target_fps=20.0, return_info=True)
    assert info["units"] == units and info["up_axis"] == "+Y"
    p = poses.astype(np.float64)
    bones = np.linalg.norm(p[:, skeleton.BONE_CHILDREN] - p[:, skeleton.BONE_PARENTS], axis=-1)
    median = dict(zip(skeleton.BONE_CHILDREN.tolist(), np.median(bones, 0), strict=True))
    for child, lo, hi in [(2, 350, 550), (3, 350, 550), (5, 350, 550), (6, 350, 550),
                          (12, 220, 330), (15, 220, 330), (13, 170, 300), (16, 170, 300),
                          (1, 50, 150), (4, 50, 150)]:  # fmt: skip
        assert lo < median[child] < hi, (child, median[child])
    assert 1550 < np.percentile(p[:, 10, 2], 95) < 1950  # standing head-top height
    # Feet near the floor.
    ankle = np.minimum(p[:, 3, 2], p[:, 6, 2])
    assert 30 < np.percentile(ankle, 2) < 150 and np.median(ankle) < 250
    # Left is left: bent knees point where the body faces...
    fwd = _forward(p)
    for hip, knee, ankle_j in ((1, 2, 3), (4, 5, 6)):
        thigh, shin = p[:, knee] - p[:, hip], p[:, ankle_j] - p[:, knee]
        cos = (
            np.sum(thigh * shin, -1)
            / np.linalg.norm(thigh, axis=-1)
            / np.linalg.norm(shin, axis=-1)
        )
        bent = cos < np.cos(np.radians(20))
        ahead = np.sum((p[:, knee] - (p[:, hip] + p[:, ankle_j]) / 2) * fwd, -1)
        assert bent.sum() > 10 and np.mean(ahead[bent] > 0) > 0.9
    # ...and a walker moves where it faces.
    if walk:
        vel = np.diff(p[:, 0, :2], axis=0)
        cos = np.sum(vel * fwd[1:, :2], -1) / (
            np.linalg.norm(vel, axis=-1) * np.linalg.norm(fwd[1:, :2], axis=-1)
        )
        assert np.median(cos) > 0.8


def test_real_cmu_bvh_drops_its_tpose():
    poses, info = bvh.load_bvh(BVH_CMU, return_info=True)
    assert info["dropped"] == {"tpose": 1} and poses.shape[0] == 480  # the excerpt: 481 frames
    assert "restored the CMU thorax bone (cgspeed BVH)" in info["notes"]
    first = bvh.load_bvh(BVH_CMU, drop_tpose=False)[0]
    assert bvh._is_tpose(first[None]).all()


@pytest.mark.parametrize(
    "path, name", [(BVH_CMU, "cmu_01_01_orig"), (BVH_ICLONE, "cmu_02_01_iclone")]
)
def test_real_bvh_reproduces_the_dev_data_conversion(path, name):
    """The dev npz was converted from these very files at 20 fps (dataset-formats.md §1.5);
    the excerpt keeps both the files' first frames and those sequences' (tests/data/README.md)."""
    dev = mocap.load_npz(MOCAP_NPZ)
    want = dev.sequence(int(np.flatnonzero(dev.seq_name == name)[0]))
    got = bvh.load_bvh(path, target_fps=20.0)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=0.5)
