"""epoch_jax.data.keypoint_files: COCO results and OpenPose JSON readers on fixtures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_keypoints import frontal_pose, level_camera

from epoch_jax.data import keypoint_files
from epoch_jax.data.errors import DatasetFormatError, DatasetNotFoundError
from epoch_jax.geometry import camera, keypoints


def _coco_kp(shift_x: float = 0.0) -> np.ndarray:
    """(17, 2) px: a projected mocap-style pose in the COCO-17 order."""
    y = frontal_pose() + np.float32([shift_x, 0.0, 0.0])
    return np.asarray(camera.project(keypoints.coco17_from_h36m(y), level_camera()))


def _coco_entry(image_id, kp, conf, score):
    flat = np.concatenate([kp, conf[:, None]], axis=1).ravel().tolist()
    return {"image_id": image_id, "category_id": 1, "keypoints": flat, "score": score}


@pytest.fixture
def coco_file(tmp_path):
    """Image 1: two people, one with zero-confidence wrists; image 2 has nobody (absent)."""
    a, b = _coco_kp(-600.0), _coco_kp(600.0)
    conf_a = np.full(17, 0.9)
    conf_b = np.full(17, 0.8)
    conf_b[[keypoints.C_LWRI, keypoints.C_RWRI]] = 0.0
    b = b.copy()
    b[[keypoints.C_LWRI, keypoints.C_RWRI]] = 0.0  # how exporters write an undetected joint
    entries = [
        _coco_entry(1, a, conf_a, 0.95),
        _coco_entry(1, b, conf_b, 0.7),
        _coco_entry(3, a, conf_a, 0.5),
    ]
    path = tmp_path / "results.json"
    path.write_text(json.dumps(entries))
    return path, a, b


def test_coco_results_two_people_one_image_and_an_empty_image(coco_file):
    path, a, _ = coco_file
    people = keypoint_files.read_coco_results(path)
    assert sorted(people) == [1, 3]
    assert people.get(2, []) == []
    first, second = people[1]
    np.testing.assert_allclose(first.kp, a, atol=1e-3)
    np.testing.assert_allclose(first.conf, 0.9, atol=1e-6)
    assert first.score == pytest.approx(0.95) and second.score == pytest.approx(0.7)
    assert first.kp.shape == (17, 2) and first.kp.dtype == np.float32
    # Zero-confidence joints come through as such; the conversion fills and marks them.
    out = keypoints.h36m_from_coco17(second.kp, second.conf)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(out.filled)), [13, 16])
    assert np.isfinite(np.asarray(out.x2d)).all()
    full = np.asarray(keypoints.h36m_joints_from_coco17(_coco_kp(600.0)))
    # Plausible: the wrists hang from the elbows, within 0.3 torso lengths of the truth.
    torso = np.linalg.norm(full[8] - full[0])
    assert (
        np.linalg.norm(np.asarray(out.x2d)[[13, 16]] - full[[13, 16]], axis=-1).max() < 0.3 * torso
    )


def test_coco_results_skip_other_categories(tmp_path):
    entry = _coco_entry(5, _coco_kp(), np.ones(17), 0.9)
    other = dict(entry, category_id=2)
    path = tmp_path / "r.json"
    path.write_text(json.dumps([other, entry]))
    assert len(keypoint_files.read_coco_results(path)[5]) == 1


def _body25(kp17: np.ndarray, conf17: np.ndarray) -> list[float]:
    body = np.zeros((25, 3))
    body[list(keypoints.BODY25_TO_COCO17), :2] = kp17
    body[list(keypoints.BODY25_TO_COCO17), 2] = conf17
    body[1] = [*kp17[[5, 6]].mean(0), 0.9]  # Neck
    body[8] = [*kp17[[11, 12]].mean(0), 0.9]  # MidHip
    return body.ravel().tolist()


def test_openpose_body25_frames_in_a_folder(tmp_path):
    kp = _coco_kp()
    conf = np.full(17, 0.8)
    conf[keypoints.C_LEAR] = 0.0  # undetected: 0, 0, 0
    kp_written = kp.copy()
    kp_written[keypoints.C_LEAR] = 0.0
    frames = [
        {"people": [{"pose_keypoints_2d": _body25(kp_written, conf)}]},
        {"people": []},
        {"people": [{"pose_keypoints_2d": _body25(kp, np.full(17, 0.6))}] * 2},
    ]
    for i, frame in enumerate(frames):  # frame_10 after frame_2: natural order
        (tmp_path / f"video_{[0, 2, 10][i]:d}_keypoints.json").write_text(json.dumps(frame))
    got = keypoint_files.read_openpose_json(tmp_path)
    assert [len(f) for f in got] == [1, 0, 2]
    person = got[0][0]
    np.testing.assert_allclose(person.kp, kp_written, atol=1e-3)
    np.testing.assert_allclose(person.conf, conf, atol=1e-6)
    assert person.score == pytest.approx(0.8 * 16 / 18 + 0.9 * 2 / 18, abs=1e-5)
    out = keypoints.h36m_from_coco17(person.kp, person.conf)
    assert np.flatnonzero(np.asarray(out.filled)).tolist() == [9, 10]  # the head joints
    # One file reads as one frame.
    one = keypoint_files.read_openpose_json(tmp_path / "video_0_keypoints.json")
    assert len(one) == 1 and len(one[0]) == 1


def test_openpose_coco18_is_read_in_the_coco17_order(tmp_path):
    kp = _coco_kp()
    coco18 = np.zeros((18, 3))
    coco18[list(keypoints.COCO18_TO_COCO17), :2] = kp
    coco18[:, 2] = 0.7
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"people": [{"pose_keypoints_2d": coco18.ravel().tolist()}]}))
    (person,) = keypoint_files.read_openpose_json(path)[0]
    np.testing.assert_allclose(person.kp, kp, atol=1e-3)


@pytest.mark.parametrize(
    "content, field",
    [
        ("not json {", "<file>"),
        ('{"image_id": 1}', "<file>"),
        ('[{"image_id": 1, "keypoints": [1, 2, 3]}]', "[0].keypoints"),
        ('[{"image_id": 1, "keypoints": [' + ", ".join(["NaN"] * 51) + "]}]", "<file>"),
        ('[{"keypoints": []}]', "[0].image_id"),
        # Not numbers, whatever the rest: a JSON true (a bool, not 1), a string, a list.
        (
            '[{"image_id": 1, "keypoints": ' + json.dumps([1.0] * 50 + [True]) + "}]",
            "[0].keypoints",
        ),
        ('[{"image_id": 1, "keypoints": ' + json.dumps(["1"] + [1.0] * 50) + "}]", "[0].keypoints"),
        ('[{"image_id": 1, "keypoints": ' + json.dumps([[1.0]] * 51) + "}]", "[0].keypoints"),
        # Over float64's range: json's reading (orjson refuses the number) is inf.
        (
            '[{"image_id": 1, "keypoints": ' + json.dumps([1.0] * 51) + ', "score": 1e400}]',
            "[0].score",
        ),
        (
            '[{"image_id": 1, "keypoints": ' + json.dumps([1.0] * 51) + ', "score": "x"}]',
            "[0].score",
        ),
    ],
)
def test_bad_coco_files_name_the_file_and_field(tmp_path, content, field):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(DatasetFormatError) as err:
        keypoint_files.read_coco_results(path)
    assert err.value.field == field and str(path) in str(err.value)


@pytest.mark.parametrize(
    "content, field",
    [
        ("\x00\x01", "<file>"),
        ('{"persons": []}', "people"),
        (
            '{"people": [{"pose_keypoints_2d": ' + json.dumps([1.0] * 60) + "}]}",
            "people[0].pose_keypoints_2d",
        ),
        ('{"people": [{"face_keypoints_2d": []}]}', "people[0].pose_keypoints_2d"),
    ],
)
def test_bad_openpose_files_name_the_file_and_field(tmp_path, content, field):
    path = tmp_path / "bad_keypoints.json"
    path.write_text(content)
    with pytest.raises(DatasetFormatError, match=r"75 \(25 keypoints x 3\)|people|JSON") as err:
        keypoint_files.read_openpose_json(tmp_path)
    assert err.value.field == field and str(path) in str(err.value)


def test_coco_results_with_a_byte_order_mark_are_read(tmp_path):
    # Windows tools may start UTF-8 with a BOM; orjson (the fast reader) refuses it, json reads.
    path = tmp_path / "bom.json"
    text = json.dumps([{"image_id": 3, "keypoints": [2.0] * 51, "score": 0.5}])
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    people = keypoint_files.read_coco_results(path)
    assert list(people) == [3] and people[3][0].score == 0.5
    np.testing.assert_array_equal(people[3][0].kp, np.full((17, 2), 2.0, np.float32))


def test_missing_files_are_not_found_errors(tmp_path):
    with pytest.raises(DatasetNotFoundError):
        keypoint_files.read_coco_results(tmp_path / "none.json")
    with pytest.raises(DatasetNotFoundError):
        keypoint_files.read_openpose_json(tmp_path)  # a folder without JSON files
