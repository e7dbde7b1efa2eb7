"""make_lifting_data: synthetic and mocap through rigs, defaults, dispatch, errors."""

import logging
import sys
import types

import ml_collections
import numpy as np
import pytest

from epoch_jax.data import batching, cameras, mocap, pipeline, render
from epoch_jax.data.errors import DatasetNotFoundError
from epoch_jax.geometry import skeleton
from epoch_jax.geometry.camera import Camera
from tests.committed_data import MOCAP_NPZ

KEYS = {"x2d", "y3d", "cam", "image_size", "frame", "camera_index", "seq_index"}


def _small(**fields):
    cfg = pipeline.default_data_config()
    cfg.num_train, cfg.num_val = 300, 200
    for k, v in fields.items():
        setattr(cfg, k, v)
    return cfg


def _check_consistent(data):
    """Arrays share M; x2d is y3d projected through cam; everything is host numpy."""
    assert set(data) == KEYS
    m = data["x2d"].shape[0]
    assert data["x2d"].shape == (m, 17, 2) and data["x2d"].dtype == np.float32
    assert data["y3d"].shape == (m, 17, 3) and data["y3d"].dtype == np.float32
    assert isinstance(data["cam"], Camera) and data["cam"].batch_shape == (m,)
    assert isinstance(data["cam"].R, np.ndarray)
    uv, z = render.project_numpy(data["y3d"], data["cam"])
    np.testing.assert_allclose(data["x2d"], uv, atol=1e-2)
    assert (z > 0).all()
    assert ((data["x2d"] >= 0) & (data["x2d"] <= data["image_size"][:, None])).all()
    assert batching.leading_dim(data) == m


def test_synthetic_default_random_cameras():
    cfg = _small()
    train, report = pipeline.make_lifting_data(cfg, "train", return_report=True)
    _check_consistent(train)
    assert report["dataset"] == "synthetic" and report["num_poses"] == 300
    drops = report["drops"]
    assert drops["total"] == 300 and drops["kept"] == train["x2d"].shape[0]
    assert drops["kept"] >= 290  # the default ranges keep nearly every pose in view
    np.testing.assert_array_equal(train["seq_index"], train["frame"])
    np.testing.assert_array_equal(train["camera_index"], 0)
    # Deterministic; val differs from train; another seed differs.
    again = pipeline.make_lifting_data(cfg, "train")
    np.testing.assert_array_equal(again["x2d"], train["x2d"])
    val = pipeline.make_lifting_data(cfg, "val")
    assert val["y3d"].shape[0] <= 200 and not np.allclose(val["y3d"][:50], train["y3d"][:50])
    other = pipeline.make_lifting_data(_small(seed=1), "train")
    assert not np.allclose(other["y3d"][:50], train["y3d"][:50])


def test_synthetic_through_the_h36m_rig_and_several_cameras_per_pose():
    data = pipeline.make_lifting_data(_small(rig="h36m"), "val")
    _check_consistent(data)
    assert data["x2d"].shape[0] <= 4 * 200 and data["x2d"].shape[0] > 3.9 * 200
    rig = cameras.h36m_rig("S1")
    np.testing.assert_array_equal(data["cam"].R, np.asarray(rig.R)[data["camera_index"]])
    np.testing.assert_array_equal(data["image_size"], cameras.H36M_IMAGE_SIZE[data["camera_index"]])
    multi = pipeline.make_lifting_data(_small(cameras_per_pose=3), "val")
    _check_consistent(multi)
    assert set(np.unique(multi["camera_index"])) == {0, 1, 2}
    # One pose seen by its 3 cameras: the same 3D, different 2D.
    rows = np.flatnonzero(multi["frame"] == multi["frame"][0])
    assert len(rows) >= 2
    np.testing.assert_array_equal(multi["y3d"][rows[0]], multi["y3d"][rows[1]])
    assert not np.allclose(multi["x2d"][rows[0]], multi["x2d"][rows[1]])


def test_partial_configs_take_the_defaults():
    cfg = ml_collections.ConfigDict({"name": "synthetic", "val_split": "val", "num_val": 50})
    data = pipeline.make_lifting_data(cfg, "val")
    _check_consistent(data)
    resolved = pipeline.resolve_config({"random_cameras": {"focal_px": (500.0, 600.0)}})
    assert resolved["random_cameras"]["focal_px"] == (500.0, 600.0)
    assert resolved["random_cameras"]["image_size"] == (1000, 1000)  # merged key by key
    assert resolved["name"] == "synthetic" and resolved["rig_subject"] == "S1"
    narrow = pipeline.make_lifting_data(
        {"num_val": 50, "random_cameras": {"focal_px": (500.0, 600.0)}}, "val"
    )
    assert narrow["cam"].f.min() >= 500.0 and narrow["cam"].f.max() <= 600.0


def _mocap_fixture(path):
    """Two walking-like sequences far from the origin (x = 3-7 m) and one val sequence."""
    rng = np.random.default_rng(0)
    base = np.zeros((17, 3))
    base[:, 2] = np.linspace(100.0, 1700.0, 17)
    base[skeleton.JOINTS_LEFT, 1] += 150.0
    seqs = []
    for start in (3000.0, -7000.0, 0.0):
        t = np.arange(20)
        traj = np.stack([start + 200.0 * t, 500.0 + 0 * t, 0 * t], -1)
        seqs.append((base + traj[:, None] + rng.normal(0, 5, (20, 17, 3))).astype(np.float32))
    mocap.save_npz(
        path, seqs, seq_name=["w1", "w2", "v1"], subject=["a", "b", "c"],
        split=["train", "train", "val"], fps=[20.0] * 3,
    )  # fmt: skip
    return seqs


def test_mocap_is_placed_and_rendered_through_the_rig(tmp_path):
    path = tmp_path / "mocap.npz"
    seqs = _mocap_fixture(path)
    cfg = _small(name="mocap", path=str(path))
    data, report = pipeline.make_lifting_data(cfg, "train", return_report=True)
    _check_consistent(data)
    assert report["num_poses"] == 40 and report["drops"]["total"] == 160
    assert report["drops"]["nan_frames_at_load"] == 0
    # Placement: each sequence's pelvis x-y range is centred on the origin.
    for s in (0, 1):
        pelvis = data["y3d"][data["seq_index"] == s, 0]
        mid = (pelvis.min(0) + pelvis.max(0)) / 2
        np.testing.assert_allclose(mid[:2], 0.0, atol=1e-2)
    stored = np.concatenate(seqs[:2])[data["frame"]]
    np.testing.assert_array_equal(data["y3d"][..., 2], stored[..., 2])  # heights kept
    # Unplaced, the same frames fall outside the volume: the placement is what keeps them.
    _, rep = pipeline.make_lifting_data(
        _small(name="mocap", path=str(path), placement="none"), "train", return_report=True
    )
    assert rep["drops"]["kept"] < report["drops"]["kept"]
    val = pipeline.make_lifting_data(cfg, "val")
    np.testing.assert_array_equal(np.unique(val["seq_index"]), [0])
    rand = pipeline.make_lifting_data(_small(name="mocap", path=str(path), rig="random"), "train")
    _check_consistent(rand)
    assert rand["x2d"].shape[0] <= 40


def test_rig_of_resolves_auto_per_dataset():
    assert pipeline.rig_of(_small()) == "random"
    assert pipeline.rig_of(_small(rig="h36m")) == "h36m"
    assert pipeline.rig_of({"name": "mocap"}) == "h36m"
    assert pipeline.rig_of({"name": "mocap", "rig": "random"}) == "random"
    for name in ("h36m", "mpi_inf_3dhp", "3dpw"):  # their own cameras and 2D
        assert pipeline.rig_of({"name": name, "rig": "random"}) is None


def test_camera_noise_perturbs_only_the_given_camera(tmp_path):
    exact = pipeline.make_lifting_data(_small(), "val")
    cfg = _small()
    cfg.camera_noise.focal_rel_std = 0.05
    cfg.camera_noise.rotation_deg_std = 1.0
    noisy = pipeline.make_lifting_data(cfg, "val")
    np.testing.assert_array_equal(noisy["x2d"], exact["x2d"])  # 2D from the true camera
    np.testing.assert_array_equal(noisy["y3d"], exact["y3d"])
    rel = noisy["cam"].f / exact["cam"].f - 1.0
    assert 0.02 < np.std(rel) < 0.08
    assert not np.allclose(noisy["cam"].R, exact["cam"].R)


def test_errors_and_lazy_dispatch(tmp_path, monkeypatch, caplog):
    with pytest.raises(DatasetNotFoundError, match="mocap npz"):
        pipeline.make_lifting_data(_small(name="mocap", path=str(tmp_path / "x.npz")), "train")
    with pytest.raises(ValueError, match=r"config\.data\.name"):
        pipeline.make_lifting_data(_small(name="coco"), "train")
    with pytest.raises(ValueError, match=r"config\.data\.rig"):
        pipeline.make_lifting_data(_small(rig="fisheye"), "train")
    with pytest.raises(ValueError, match="num_extra"):
        pipeline.make_lifting_data(_small(), "extra")
    # A real-dataset name imports its loader only when asked; a loader's report is kept
    # out of the batched arrays and logged.
    fake = types.ModuleType("epoch_jax.data.pw3d")
    n = 6
    cam = cameras.random_cameras(np.random.default_rng(0), n)
    y3d = np.zeros((n, 17, 3), np.float32) + np.array([0.0, 0.0, 900.0], np.float32)
    uv, _ = render.project_numpy(y3d, cam)
    fake.load = lambda config_data, split: {
        "x2d": uv.astype(np.float32), "y3d": y3d, "cam": cam,
        "image_size": np.full((n, 2), 1000.0, np.float32), "report": {"nan": 2},
    }  # fmt: skip
    monkeypatch.setitem(sys.modules, "epoch_jax.data.pw3d", fake)
    with caplog.at_level(logging.WARNING):
        data, report = pipeline.make_lifting_data(_small(name="3dpw"), "test", return_report=True)
    assert "report" not in data and report["drops"] == {"nan": 2}
    assert batching.leading_dim(data) == n
    assert "3dpw/test" in caplog.text


def test_cmu_dev_data_through_the_h36m_rig():
    cfg = _small(name="mocap", path=str(MOCAP_NPZ))
    data, report = pipeline.make_lifting_data(cfg, "val", return_report=True)
    _check_consistent(data)
    drops = report["drops"]
    n_val = mocap.load_npz(MOCAP_NPZ, "val").num_frames
    assert drops["total"] == 4 * n_val and drops["behind_camera"] == 0
    assert drops["kept"] > 0.95 * drops["total"]
    assert set(np.unique(data["camera_index"])) == {0, 1, 2, 3}


def test_label_balancing_repeats_the_training_roles_rare_labels(tmp_path):
    """data.balance_labels: the training role's sitting sequence (the excerpt's first 12
    frames of a val walk, relabelled) repeated to the walking's frame count; val unchanged."""
    src = mocap.load_npz(MOCAP_NPZ, "val")
    walk, sit = src.sequence(0), src.sequence(1)[:12]
    path = tmp_path / "labelled.npz"
    mocap.save_npz(path, [walk, sit, walk], seq_name=["w", "s", "v"], subject=["a"] * 3,
                   split=["train", "train", "val"],
                   extra={"label": ["locomotion", "sitting", "locomotion"]})  # fmt: skip
    cfg = _small(name="mocap", path=str(path), rig="any", balance_labels=1.0)
    train = pipeline.make_lifting_data(cfg, "train")
    counts = np.bincount(train["seq_index"])
    assert counts[1] == round(len(walk) / 12) * 12 and counts[0] == len(walk)
    val = pipeline.make_lifting_data(cfg, "val")
    assert len(val["x2d"]) == len(walk)
    cfg.balance_labels = 0.0
    assert len(pipeline.make_lifting_data(cfg, "train")["x2d"]) == len(walk) + 12
    # data.balance_subjects alone: the short sequence's performer repeated the same way.
    mocap.save_npz(path, [walk, sit, walk], seq_name=["w", "s", "v"], subject=["a", "b", "a"],
                   split=["train", "train", "val"], extra={"label": ["x"] * 3})  # fmt: skip
    cfg.balance_subjects = 1.0
    counts = np.bincount(pipeline.make_lifting_data(cfg, "train")["seq_index"])
    assert counts[1] == round(len(walk) / 12) * 12 and counts[0] == len(walk)


def test_any_rig_and_the_coco_route(tmp_path):
    """rig="any" renders through `cameras.any_cameras` (per-pose image sizes); coco_fraction
    replaces that share of the 2D by the COCO-detector route and leaves the rest alone."""
    from epoch_jax.geometry import keypoints

    cfg = _small(rig="any", cameras_per_pose=2)
    data = pipeline.make_lifting_data(cfg, "val")
    _check_consistent(data)
    assert len(np.unique(data["image_size"], axis=0)) > 3
    cfg.coco_fraction = 0.5
    route = pipeline.make_lifting_data(cfg, "val")
    changed = np.abs(route["x2d"] - data["x2d"]).max(axis=(1, 2)) > 1e-3
    assert 0.35 < changed.mean() < 0.65
    expected = np.asarray(
        keypoints.coco_like_h36m_2d(data["y3d"][changed], data["cam"][np.flatnonzero(changed)])
    )
    np.testing.assert_allclose(route["x2d"][changed], expected, atol=1e-3)
    np.testing.assert_array_equal(route["x2d"][~changed], data["x2d"][~changed])
    cfg.coco_fraction = 1.5
    with pytest.raises(ValueError, match="coco_fraction"):
        pipeline.make_lifting_data(cfg, "val")
