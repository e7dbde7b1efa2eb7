"""benchmarks/cameras.py (issue 15's cross-camera benchmark) on 20 fixture poses and a tiny,
untrained LiftNet run (written as `training.loop.fit` writes one, without training)."""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax.data import mocap, pipeline, render, synthetic
from epoch_jax.inference import lifter
from epoch_jax.models import liftnet
from epoch_jax.runtime import run_files
from epoch_jax.training.liftnet_task import LiftNetTask

REPO = Path(__file__).resolve().parents[1]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench():
    return _load(REPO / "benchmarks" / "cameras.py", "bench_cameras")


@pytest.fixture(scope="module")
def npz(tmp_path_factory):
    """20 val poses in two 'walks' along y (and 6 train poses), the mocap npz format."""
    poses = synthetic.sample_poses(0, 26)
    poses[:, :, 1] += np.linspace(-1500.0, 1500.0, 26, dtype=np.float32)[:, None]
    path = tmp_path_factory.mktemp("cam_bench") / "mocap.npz"
    mocap.save_npz(
        path, [poses[:10], poses[10:20], poses[20:]], seq_name=["a", "b", "c"],
        subject=["s1", "s1", "s2"], split=["val", "val", "train"],
    )  # fmt: skip
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny LiftNet run (configs/liftnet.py:tiny), one checkpoint, untrained."""
    config = _load(REPO / "configs" / "liftnet.py", "liftnet_config").get_config("tiny")
    state, _ = LiftNetTask().make_state(config, jax.random.key(0), None, None)
    workdir = tmp_path_factory.mktemp("cam_bench_run")
    run_files.write_run_config(workdir, "liftnet", config)
    with run_files.Checkpointer(workdir / run_files.CHECKPOINT_DIR) as ckpt:
        ckpt.save(1, jax.tree.map(jnp.asarray, state), metadata={"model": "liftnet", "step": 1})
    return workdir


def test_every_row_finite_with_ratios_json_and_plot(bench, npz, run, tmp_path, capsys):
    out = tmp_path / "out"
    result = bench.main(
        [f"--workdir={run}", f"--data={npz}", "--split=val", "--batch=64", f"--out={out}"]
    )
    stdout = capsys.readouterr().out
    assert result["num_poses"] == 20
    lines = [json.loads(ln) for ln in stdout.splitlines() if ln.startswith("{")]
    assert [ln["row"] for ln in lines] == list(bench.ROWS)
    saved = json.loads((out / "cameras.json").read_text())
    (label,) = saved["models"]
    rows = saved["models"][label]["rows"]
    assert set(rows) == set(bench.ROWS) == set(saved["rows"])
    for name, r in rows.items():
        assert all(math.isfinite(r[k]) for k in ("pa_mpjpe", "n_mpjpe", "ratio_pa_mpjpe")), name
        assert saved["rows"][name]["kept"] > 0
    assert rows["h36m_rig"]["ratio_pa_mpjpe"] == 1.0
    assert rows["h36m_rig_noise5"]["target_ratio"] == 1.3
    assert rows["ceiling"]["target_ratio"] == 1.1
    assert saved["rows"]["h36m_rig_noise5"]["person_height_px"] > 100
    assert "| h36m_rig |" in stdout and (out / "cameras.png").stat().st_size > 0


def test_rig_row_is_the_mocap_pipeline_data(bench, npz):
    poses, _ = bench.lifters.load_poses(str(npz), "val")
    rig = bench.build_rows(poses)["h36m_rig"]
    ref = pipeline.make_lifting_data({"name": "mocap", "path": str(npz), "rig": "h36m"}, "val")
    np.testing.assert_array_equal(rig["x2d"], ref["x2d"])
    np.testing.assert_array_equal(rig["y3d"], ref["y3d"])


def test_family_cameras_keep_their_ranges_and_see_the_whole_person(bench, npz):
    poses, _ = bench.lifters.load_poses(str(npz), "val")
    rows = bench.build_rows(poses, cameras_per_pose=2)
    for name, cfg in bench.camera_families().items():
        row = rows[name]
        assert row["meta"]["dropped"] == 0 and row["meta"]["kept"] == 40, name
        cam, size = row["cam"], row["image_size"]
        hfov = np.degrees(2 * np.arctan(size[:, 0] / (2 * cam.f[:, 0])))
        centre = -np.einsum("nji,nj->ni", cam.R, cam.t)
        sight = centre - row["y3d"][:, 0]
        distance = np.linalg.norm(sight, axis=-1)
        elevation = np.degrees(np.arcsin(sight[:, 2] / distance))
        for value, (lo, hi), tol in (
            (hfov, cfg.hfov_deg, 1e-3),
            (distance, cfg.distance_mm, 1.0),
            (elevation, cfg.elevation_deg, 1e-3),
        ):
            assert np.all(value >= lo - tol) and np.all(value <= hi + tol), name
        sizes = {tuple(s) for s in cfg.image_sizes}
        if cfg.portrait_fraction > 0:
            sizes |= {s[::-1] for s in sizes}
        assert {tuple(s) for s in size.astype(int).tolist()} <= sizes, name
        assert np.all(row["x2d"] >= 0) and np.all(row["x2d"] <= size[:, None]), name


def test_3dhp_cameras_see_the_person_upright(bench, npz):
    poses, _ = bench.lifters.load_poses(str(npz), "val")
    row = bench.build_rows(poses)["mpi_inf_3dhp_test"]
    assert row["meta"]["kept"] > 0.8 * 2 * 20  # both cameras see most of the walk
    # The world's up (z) is up in both images (image y points down): a point 0.5 m above
    # each pelvis projects above it.
    pelvis = row["y3d"][:, 0]
    above = render.project_numpy(
        np.stack([pelvis, pelvis + np.array([0.0, 0.0, 500.0])], 1), row["cam"]
    )[0]
    assert np.all(above[:, 1, 1] < above[:, 0, 1] - 50)


# ----------------------------------------------------------------------------- bodies.py
def test_bodies_benchmark_rows_ratios_and_body_lengths(npz, run, tmp_path, capsys):
    """benchmarks/bodies.py (issue 24) from a fresh clone: every row finite, each body type
    the poses with exactly its bone lengths, the `own` rows the reference of the ratios."""
    bodies = _load(REPO / "benchmarks" / "bodies.py", "bench_bodies")
    out = tmp_path / "bodies"
    result = bodies.main(
        [f"--workdir={run}", f"--data={npz}", "--split=val", "--unseen-split=train",
         "--batch=64", f"--out={out}"]
    )  # fmt: skip
    stdout = capsys.readouterr().out
    expected = [f"{b}_{c}" for b in bodies.BODIES for c in bodies.CAMERA_SETS]
    expected += [*bodies.NOISE_ROWS, "unseen_rig", "unseen_any"]
    assert list(result["rows"]) == expected
    saved = json.loads((out / "bodies.json").read_text())
    (label,) = saved["models"]
    for name, r in saved["models"][label].items():
        assert math.isfinite(r["pa_mpjpe"]) and math.isfinite(r["ratio"]), name
    assert saved["models"][label]["own_rig"]["ratio"] == 1.0
    assert saved["rows"]["noise5"]["floor_pa_mpjpe"] > 0
    assert "| hips_wide_rig |" in stdout and (out / "bodies.png").stat().st_size > 0
    # The body types: h36m's ratios, a stature of 1.5 m, wide hips 1.25x h36m's.
    from epoch_jax.data.bodies import BONE_GROUPS
    from epoch_jax.geometry import skeleton

    poses, _ = bodies.lifters.load_poses(str(npz), "val")
    types = bodies.body_types(poses)
    ratios = types["h36m"] / types["h36m"].mean(1, keepdims=True)
    np.testing.assert_allclose(
        ratios, np.broadcast_to(skeleton.BONE_RATIO_PRIOR, ratios.shape), atol=1e-5
    )
    np.testing.assert_allclose(bodies.stature_mm(types["adult_1.50m"]), 1500.0, rtol=1e-9)
    hips = list(BONE_GROUPS["hip_width"])
    np.testing.assert_allclose(types["hips_wide"][:, hips], 1.25 * types["h36m"][:, hips])
    rows = bodies.build_rows(poses, None)
    got = synthetic.bone_lengths(rows["limbs_long_rig"]["y3d"])
    want = types["limbs_long"][rows["limbs_long_rig"]["frame"]]
    np.testing.assert_allclose(got, want, rtol=1e-4)


def test_bodies_motion_holdout_moves_the_named_sequences_out_of_their_split(npz, tmp_path):
    bodies = _load(REPO / "benchmarks" / "bodies.py", "bench_bodies_holdout")
    dst = tmp_path / "holdout.npz"
    assert bodies.write_motion_holdout(str(npz), str(dst), names=("b",)) == 10
    data = mocap.load_npz(dst, None)
    assert data.split.tolist() == ["val", "unseen", "train"]
    np.testing.assert_array_equal(data.poses, mocap.load_npz(npz, None).poses)
    # Every other field is kept: the per-sequence labels the balanced sampling reads.
    labelled = tmp_path / "labelled.npz"
    poses = mocap.load_npz(npz, None).poses
    mocap.save_npz(
        labelled, [poses[:10], poses[10:20], poses[20:]], seq_name=["a", "b", "c"],
        subject=["s1", "s1", "s2"], split=["val", "val", "train"],
        extra={"label": ["sitting", "floor", "locomotion"], "license": ["CC0", "CC0", "MIT"]},
    )  # fmt: skip
    bodies.write_motion_holdout(str(labelled), str(dst), names=("b",))
    with np.load(dst) as got, np.load(labelled) as want:
        assert sorted(got.files) == sorted(want.files)
        assert got["label"].tolist() == ["sitting", "floor", "locomotion"]
        assert got["split"].tolist() == ["val", "unseen", "train"]
    assert mocap.load_npz(dst, None).label.tolist() == ["sitting", "floor", "locomotion"]
    # The same CMU trial from another source (its subject's own skeleton) is held out with it.
    trials = tmp_path / "trials.npz"
    mocap.save_npz(
        trials, [poses[:10], poses[10:20], poses[20:]],
        seq_name=["cmu_01_08_iclone", "cmu_asfamc_01_08", "cmu_asfamc_01_09"],
        subject=["1", "1", "1"], split=["train", "train", "train"],
    )  # fmt: skip
    assert bodies.write_motion_holdout(str(trials), str(dst), names=("cmu_01_08_iclone",)) == 20
    assert mocap.load_npz(dst, None).split.tolist() == ["unseen", "unseen", "train"]
    with pytest.raises(ValueError, match="no sequence"):
        bodies.write_motion_holdout(str(npz), str(dst), names=("zz",))


def test_bodies_per_label_holdout_and_rows(npz, tmp_path):
    """`--holdout-labels` holds out every second clip by name of each held label, never the
    dev character's or a CMU subject's own skeleton (held out by trial); `--by-label` rows
    are the unseen poses of one label each."""
    bodies = _load(REPO / "benchmarks" / "bodies.py", "bench_bodies_labels")
    poses = mocap.load_npz(npz, None).poses
    names = ["ual_sit_c", "ual_sit_a", "base_sit", "ual_sit_b", "ad_wave", "asf_daily", "pymo"]
    cut = [0, 3, 6, 9, 12, 15, 18, 26]
    labelled = tmp_path / "labelled.npz"
    mocap.save_npz(
        labelled, [poses[a:b] for a, b in itertools.pairwise(cut)], seq_name=names,
        subject=["u"] * 7, split=["train"] * 7,
        extra={"label": ["sitting", "sitting", "sitting", "sitting", "gesture", "daily",
                         "locomotion"],
               "rig": ["ual", "ual", "base", "ual", "ad", "cmu_asfamc", "pymo"]},
    )  # fmt: skip
    held = bodies.label_holdout_names(str(labelled))
    assert held == ("ual_sit_b",)  # sorted a, b, c: the second; one gesture clip: none
    assert bodies.label_holdout_names(str(npz)) == ()  # no labels: nothing
    dst = tmp_path / "held.npz"
    assert bodies.write_motion_holdout(str(labelled), str(dst), names=(*held, "ad_wave")) == 6
    got, labels, source = bodies.load_unseen([(str(dst), "unseen"), (str(npz), None)])
    assert labels.tolist() == ["sitting"] * 3 + ["gesture"] * 3 + [""] * 26  # unlabelled file
    assert source.tolist() == [0] * 6 + [1] * 26
    got, labels = got[:6], labels[:6]
    by_label = {lab: got[labels == lab] for lab in ("gesture", "sitting")}
    rows = bodies.build_rows(got, got, unseen_by_label=by_label)
    assert list(rows)[-6:] == [
        "unseen_rig", "unseen_any", "unseen_gesture_rig", "unseen_gesture_any",
        "unseen_sitting_rig", "unseen_sitting_any",
    ]  # fmt: skip
    np.testing.assert_array_equal(
        rows["unseen_sitting_rig"]["y3d"],
        rows["unseen_rig"]["y3d"][rows["unseen_rig"]["frame"] < 3],
    )
    assert bodies.reference_row("unseen_sitting_any") == "own_rig"


def test_bodies_noise_confidence_rows(npz, run):
    """`--noise-confidence`: each noise row carries the noise model's confidences of its 2D
    and a `_conf1` row with confidence 1 follows it; a network without the confidence input
    scores both alike, one with it does not."""
    bodies = _load(REPO / "benchmarks" / "bodies.py", "bench_bodies_conf")
    poses, _ = bodies.lifters.load_poses(str(npz), "val")  # as the test above: its shapes
    rows = bodies.build_rows(poses, None, noise_confidence=True)
    names = [*bodies.NOISE_ROWS, *bodies.OUTLIER_ROWS]
    noise = [m for n in names for m in (n, n + bodies.CONF1_SUFFIX)]
    assert list(rows)[-len(noise) :] == noise and len(rows) == 2 * len(bodies.BODIES) + len(noise)
    for name in names:
        conf, ones = rows[name]["conf"], rows[f"{name}_conf1"]["conf"]
        assert conf.shape == rows[name]["x2d"].shape[:-1] and 0.0 < conf.mean() < 1.0
        np.testing.assert_array_equal(ones, 1.0)
        np.testing.assert_array_equal(rows[f"{name}_conf1"]["x2d"], rows[name]["x2d"])
        assert bodies.reference_row(f"{name}_conf1") == "own_rig"
    # The larger noise, the lower the confidence; the outliers' the lowest.
    assert rows["noise10"]["conf"].mean() < rows["noise5"]["conf"].mean()
    moved = np.any(rows["outliers5"]["x2d"] != rows["detector5"]["x2d"], axis=-1)
    np.testing.assert_allclose(moved.mean(), 0.05, atol=0.02)  # detector5's 2D plus outliers
    assert rows["outliers5"]["conf"][moved].mean() < 0.2 < rows["outliers5"]["conf"][~moved].mean()
    plain, _ = lifter.load_liftnet(run)
    score = lambda params, name: bodies.lifters.score_row(params, rows[name], 64)["pa_mpjpe"]
    assert score(plain, "noise5") == score(plain, "noise5_conf1")
    model = liftnet.LiftNet(dim_l=16, num_blocks=1, confidence_input=True)
    variables = liftnet.init(model, jax.random.key(0))["params"]
    with_conf = lifter.liftnet_params(variables, {"dim_l": 16, "num_blocks": 1,
                                                  "confidence_input": True})  # fmt: skip
    assert score(with_conf, "noise5") != score(with_conf, "noise5_conf1")
