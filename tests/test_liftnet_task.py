"""LiftNet training (epoch_jax/training/liftnet_task.py), its config and inference."""

import functools
import importlib.util
import json
import shutil
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from epoch_jax.data import mocap, pipeline, synthetic
from epoch_jax.geometry import camera, keypoints
from epoch_jax.inference import lifter
from epoch_jax.objectives import losses
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.training import liftnet_task, loop

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "liftnet.py"


def get_config(arg=None):
    spec = importlib.util.spec_from_file_location("liftnet_config", CONFIG)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.get_config(arg)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One tiny end-to-end training run (quick flow prior, 6 steps, 2 evaluations)."""
    workdir = tmp_path_factory.mktemp("liftnet")
    task = liftnet_task.LiftNetTask()
    config = get_config("tiny")
    state = loop.fit(task, config, workdir, progress=False)
    _, val = task.load_data(config)
    return task, config, state, workdir, val


def test_config_fields():
    config = get_config()
    assert config.train.batch_size == 256 and config.dtype == "auto"
    assert config.model.camera_model == "full" and config.supervision == "none"
    assert config.optim.weight_decay == 1e-5 and config.flow.workdir == ""
    # The paper's model, optimizer and weights (supplementary): lambda = 10 on L2D and
    # L_bone, 0.1 on L_limbs, 1 elsewhere, but w_nf = 10, without which it does not train
    # (BENCHMARKS.md, "Which departures from the paper matter").
    paper = get_config("paper")
    assert paper.model.dim_l == 1024 and paper.model.num_blocks == 3
    assert paper.optim.lr == 2e-4 and paper.optim.weight_decay == 1e-5
    assert {k: paper.loss[k] for k in losses.DEFAULT_WEIGHTS} == {
        "w_2d": 10.0, "w_3d": 1.0, "w_nf": 10.0, "w_bone": 10.0, "w_limbs": 0.1, "w_def": 1.0
    }  # fmt: skip
    assert paper.data.name == "h36m" and paper.flow.workdir and paper.loss.bone_prior == "h36m"
    # The paper's formulations (issue 20; BENCHMARKS.md, "Which departures from the paper
    # matter"), and the defaults that depart from them.
    formulation = ("model.camera_input", "model.scale", "cycle.second_lift_root",
                   "loss.l2d_unit", "loss.limbs", "flow.frame")  # fmt: skip
    pick = lambda c: tuple(c[f.split(".")[0]][f.split(".")[1]] for f in formulation)
    assert pick(paper) == ("paper", "free", "estimate", "pose", "paper", "image")
    assert pick(config) == ("invariant", "bone", "first", "pose", "unit", "viewing")
    mocap = get_config("mocap")
    assert mocap.data.name == "mocap"
    # A full-size stand-in prior on random-camera views (the flow config's size).
    assert mocap.flow.quick_rig == "random" and mocap.flow.quick_steps == 3000
    assert (mocap.flow.quick_num_steps, mocap.flow.quick_hidden) == (8, 512)
    pred = get_config("pred")
    assert pred.data.input == "regnet" and pred.data.regnet_workdir == "workdirs/regnet"
    assert get_config().data.input == "gt"
    with pytest.raises(ValueError, match="unknown preset"):
        get_config("papr")


def test_fit_logs_every_term_and_evaluates(run):
    _, config, state, workdir, _ = run
    assert int(state.step) == config.train.steps
    records = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["split"] == "train"]
    val = [r for r in records if r["split"] == "val"]
    assert {*losses.TERMS, "loss", "grad_norm", "mpjpe_mm", "n_mpjpe_mm"} <= set(train[-1])
    assert [r["step"] for r in val] == [3, 6]
    for key in ("pa_mpjpe_mm", "n_mpjpe_mm", "mpjpe_mm"):
        assert 0.0 < val[-1][key] < 1000.0
    assert (workdir / liftnet_task.LIFTED_PNG).stat().st_size > 10_000


def test_evaluate_matches_metrics_on_predictions(run):
    task, config, state, _, val = run
    model = liftnet_task.make_model(config)
    pred = task.predict_dataset(model, state, val, 48)  # two padded batches
    chex.assert_shape(pred, val["y3d"].shape)
    # The lift reproduces its 2D input through the dataset's cameras.
    np.testing.assert_allclose(camera.project(pred, val["cam"]), val["x2d"], atol=0.05)
    results = task.evaluate(state, val, config)
    from epoch_jax.objectives import metrics

    expected = float(jnp.mean(metrics.pa_mpjpe(jnp.asarray(pred), jnp.asarray(val["y3d"]))))
    np.testing.assert_allclose(results["pa_mpjpe_mm"], expected, rtol=1e-4)


def test_load_liftnet_and_lift(run):
    _, config, state, workdir, val = run
    params, meta = lifter.load_liftnet(workdir)
    assert meta["step"] == config.train.steps
    assert meta["model_config"]["dim_l"] == config.model.dim_l
    x2d, cam = val["x2d"][:5], jax.tree.map(lambda a: a[:5], val["cam"])
    model = liftnet_task.make_model(config)
    expected = jax.jit(functools.partial(liftnet_task.predict, model))(state.params, x2d, cam)
    lift = jax.jit(lifter.lift)  # the params are traced arguments
    np.testing.assert_allclose(lift(x2d, cam, params), expected, rtol=1e-5, atol=1e-2)
    # Leading dimensions and vmap.
    two = lift(np.stack([x2d, x2d]), cam[None], params)
    chex.assert_shape(two, (2, 5, 17, 3))
    vmapped = jax.jit(jax.vmap(lambda x, c: lifter.lift(x, c, params)))(x2d, cam)
    np.testing.assert_allclose(vmapped, expected, rtol=1e-5, atol=1e-2)
    # Differentiable with respect to the 2D input.
    grad = jax.jit(jax.grad(lambda x: jnp.sum(lifter.lift(x, cam, params)[..., 2])))
    chex.assert_tree_all_finite(grad(jnp.asarray(x2d)))
    with pytest.raises(TypeError, match="LiftNetParams"):
        lifter.lift(x2d, cam, params.variables)


def test_load_liftnet_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"config\.json"):
        lifter.load_liftnet(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"model": "flow", "config": {}}))
    with pytest.raises(ValueError, match="not 'liftnet'"):
        lifter.load_liftnet(tmp_path)


def test_step_variants_trace_once(run):
    """The W row's camera and the supervised baseline (one compilation for both switches):
    finite steps, the supervised loss alone, and the step traces once."""
    _, _, _, _, data = run
    config = get_config("tiny")
    config.model.camera_model = "weak"
    config.supervision = "full"
    config.flow.quick_steps = 0
    config.loss.w_nf = 0.0
    task = liftnet_task.LiftNetTask()
    state, train_step = task.init_state(config, jax.random.key(0), data)
    assert train_step.func is liftnet_task.train_step
    chex.clear_trace_counter()
    # The module's step, counted, with the network and settings the task bound.
    counted = chex.assert_max_traces(liftnet_task.train_step, n=1)
    step = jax.jit(functools.partial(counted, *train_step.args))
    for i in range(2):
        batch = jax.tree.map(lambda a, i=i: a[16 * i : 16 * (i + 1)], data)
        state, metrics = step(state, batch, jax.random.key(i))
        chex.assert_tree_all_finite(metrics)
    np.testing.assert_allclose(metrics["loss"], metrics["sup"], rtol=1e-6)  # w_3d = 1


def test_quick_prior_views_cover_every_azimuth(tmp_path):
    """A fixed rig's training split is rendered again through random cameras for the stand-in
    prior (LiftNetTask.prior_views); random-rig data and `quick_rig = ""` keep the 2D as is."""
    from epoch_jax.data import mocap, pipeline, synthetic
    from epoch_jax.geometry import skeleton

    # Every pose faces world +x, as a subject who keeps its heading: the four H36M cameras
    # then never see it from the side.
    poses = jnp.asarray(synthetic.sample_poses(0, 50))
    normal = losses.body_normal(poses)
    poses = np.asarray(
        camera.rotate_about_vertical(poses, -jnp.arctan2(normal[:, 1], normal[:, 0]))
    )
    poses = (poses + np.array([0.0, 0.0, 1000.0 - poses[:, :, 2].min()])).astype(np.float32)
    path = tmp_path / "m.npz"
    mocap.save_npz(
        path, [poses[:40], poses[40:]], seq_name=["a", "b"], subject=["s", "t"],
        split=["train", "val"], fps=[20.0, 20.0],
    )  # fmt: skip
    config = get_config("mocap")
    config.data.path = str(path)
    train = pipeline.make_lifting_data(config.data, "train")
    views = liftnet_task.LiftNetTask.prior_views(config, train)["x2d"]
    assert views.shape[1:] == (skeleton.NUM_JOINTS, 2)
    # Four random cameras per pose (a few may leave the image).
    assert 0.9 * 4 * 40 <= views.shape[0] <= 4 * 40

    def facing(x2d):  # the 2D hip vector's x extent over its length: 0 in a side view
        hips = x2d[:, skeleton.HIPS[1]] - x2d[:, skeleton.HIPS[0]]
        return np.abs(hips[:, 0]) / np.linalg.norm(hips, axis=-1)

    assert np.min(facing(train["x2d"])) > 0.7  # the rig: no side view
    assert np.min(facing(views)) < 0.2 and np.max(facing(views)) > 0.9
    config.flow.quick_rig = ""
    assert liftnet_task.LiftNetTask.prior_views(config, train)["x2d"] is train["x2d"]
    synthetic_config = get_config("tiny")
    same = {"x2d": np.zeros((3, 17, 2), np.float32), "cam": train["cam"]}
    assert liftnet_task.LiftNetTask.prior_views(synthetic_config, same)["x2d"] is same["x2d"]
    config.flow.quick_rig = "h36m"
    with pytest.raises(ValueError, match="quick_rig"):
        liftnet_task.LiftNetTask.prior_views(config, train)


def test_settings_errors():
    config = get_config("tiny")
    config.supervision = "some"
    with pytest.raises(ValueError, match="supervision"):
        liftnet_task.settings_from_config(config)
    config = get_config("tiny")
    config.model.camera_model = "ortho"
    with pytest.raises(ValueError, match="camera_model"):
        liftnet_task.settings_from_config(config)
    config = get_config("tiny")
    config.loss.bone_prior = "cmu"
    with pytest.raises(ValueError, match="bone_prior"):
        liftnet_task.settings_from_config(config)
    for field, bad in (("cycle.second_lift_root", "guess"), ("loss.l2d_unit", "mm"),
                       ("loss.limbs", "cosine")):  # fmt: skip
        config = get_config("tiny")
        block, name = field.split(".")
        config[block][name] = bad
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            liftnet_task.settings_from_config(config)


def _mocap_npz(path, stretch_z):
    """A small mocap npz (two train sequences, one val) of procedural poses, their heights
    times `stretch_z` (other bone ratios than the unstretched file's)."""
    poses = synthetic.sample_poses(0, 36) * np.array([1.0, 1.0, stretch_z], np.float32)
    seqs = [poses[:12], poses[12:24], poses[24:]]
    mocap.save_npz(path, seqs, seq_name=["a", "b", "c"], subject=["s1", "s1", "s2"],
                   split=["train", "train", "val"])  # fmt: skip
    return str(path)


def _mocap_config(path):
    config = get_config("tiny")
    config.data.name, config.data.path = "mocap", path
    return config


@pytest.mark.parametrize("kind", ["data", "range"])
def test_the_bone_target_from_another_file_is_that_file_as_the_training_set(tmp_path, kind):
    train_path = _mocap_npz(tmp_path / "train.npz", 1.0)
    other_path = _mocap_npz(tmp_path / "other.npz", 1.3)
    config = _mocap_config(train_path)
    config.loss.bone_prior = kind
    train = pipeline.make_lifting_data(config.data, "train")
    own = np.asarray(liftnet_task.LiftNetTask.bone_prior(config, train))
    other_config = _mocap_config(other_path)
    other_config.loss.bone_prior = kind
    expected = liftnet_task.LiftNetTask.bone_prior(
        other_config, pipeline.make_lifting_data(other_config.data, "train")
    )
    config.loss.bone_prior_data = other_path
    got = np.asarray(liftnet_task.LiftNetTask.bone_prior(config, train))
    np.testing.assert_array_equal(got, np.asarray(expected))
    assert np.abs(got - own).max() > 0.02  # the file's proportions, not the training set's


def test_the_rig_balance_never_reweights_the_bone_targets_file(tmp_path):
    """data.balance_rigs repeats the training set's rare rig; the target's file is read as
    it is (it was chosen for its skeletons' proportions)."""
    path = tmp_path / "rigs.npz"
    poses = synthetic.sample_poses(0, 24)
    mocap.save_npz(path, [poses[:20], poses[20:]], seq_name=["a", "b"], subject=["s"] * 2,
                   split=["train"] * 2, extra={"rig": ["base", "own"]})  # fmt: skip
    config = _mocap_config(str(path))
    config.data.balance_rigs = 1.0
    config.loss.bone_prior_data = str(path)
    balanced = pipeline.make_lifting_data(config.data, "train")["y3d"].shape[0]
    plain = liftnet_task.bone_prior_data(config)["y3d"].shape[0]
    config.data.balance_rigs = 0.0
    assert plain == pipeline.make_lifting_data(config.data, "train")["y3d"].shape[0] < balanced


def test_a_bad_bone_prior_data_is_a_config_error_before_the_prior_fit(tmp_path):
    path = _mocap_npz(tmp_path / "train.npz", 1.0)
    config = _mocap_config(path)
    assert config.loss.bone_prior_data == "" and get_config("anyone").loss.bone_prior_data == ""
    config.loss.bone_prior_data = str(tmp_path / "missing.npz")
    with pytest.raises(ConfigError, match=r"bone_prior_data: no such file .*missing\.npz"):
        liftnet_task.LiftNetTask().prepare(config, tmp_path / "run", jax.random.key(0), None)
    config.loss.bone_prior_data, config.loss.bone_prior = path, "h36m"
    with pytest.raises(ConfigError, match=r"only the .* bone priors .* is 'h36m'"):
        liftnet_task.LiftNetTask.bone_prior(config, None)
    config = get_config("tiny")  # synthetic data
    config.loss.bone_prior_data = path
    with pytest.raises(ConfigError, match=r"config\.data\.name is 'synthetic'"):
        liftnet_task.bone_prior_source(config)


def test_paper_formulations_train(run):
    """Every paper formulation at once (free root depth, re-estimated second root, L2D in
    pixels, eq. 3's limbs, the raw [R|t]): a finite step, and a first lift whose size follows
    the network, not the bone length."""
    _, _, _, _, data = run
    config = get_config("tiny")
    config.model.scale = "free"
    config.cycle.second_lift_root = "estimate"
    config.model.camera_input = "paper"
    config.loss.l2d_unit = "px"
    config.loss.limbs = "paper"
    config.flow.quick_steps = 0
    config.loss.w_nf = 0.0
    task = liftnet_task.LiftNetTask()
    state, train_step = task.init_state(config, jax.random.key(0), data)
    # The step is the module's pure function with the config's network and settings bound.
    assert train_step.func is liftnet_task.train_step
    model, settings = train_step.args
    assert model == liftnet_task.make_model(config)
    assert settings.second_lift_root == "estimate" and settings.limbs == "paper"
    batch = jax.tree.map(lambda a: a[:16], data)
    state, metrics = jax.jit(train_step)(state, batch, jax.random.key(0))
    chex.assert_tree_all_finite(metrics)
    # A free first lift starts about a metre from the camera (a near-zero head output), far
    # from the bone-length size of the synthetic people, several metres away.
    depth = model.apply({"params": state.params}, batch["x2d"], batch["cam"])
    config.model.scale = "bone"
    bone = liftnet_task.make_model(config).apply(
        {"params": state.params}, batch["x2d"], batch["cam"]
    )
    np.testing.assert_allclose(depth[:, 0], 1000.0, rtol=0.2)
    assert float(jnp.min(bone[:, 0])) > 2000.0


def test_augment_2d_is_detector_like_noise_in_units_of_the_pose_size():
    from epoch_jax.geometry import normalization

    rng = np.random.default_rng(0)
    x2d = jnp.asarray(rng.normal(0, 100, (4000, 17, 2)) + 500.0, jnp.float32)
    scale = np.asarray(normalization.pose_scale(x2d))
    key = jax.random.key(0)
    clean = liftnet_task.augment_2d(key, x2d, (0.0, 0.0, 0.0, 0.0))
    np.testing.assert_array_equal(clean, x2d)
    noisy = np.asarray(liftnet_task.augment_2d(key, x2d, (0.1, 0.0, 0.0, 0.0)))
    rel = (noisy - np.asarray(x2d)) / scale[:, None, None]
    # Per-pose std ~ U[0, 0.1]: overall variance 0.1^2 / 3.
    np.testing.assert_allclose(np.std(rel), 0.1 / np.sqrt(3.0), rtol=0.05)
    out = np.asarray(liftnet_task.augment_2d(key, x2d, (0.0, 0.05, 1.0, 0.0)))
    moved = np.any(out != np.asarray(x2d), axis=-1)
    np.testing.assert_allclose(moved.mean(), 0.05, atol=0.01)  # outlier joints


def test_a_run_owns_its_prior_and_a_resume_fits_none(run, monkeypatch, tmp_path):
    """The stand-in prior is fitted once into WORKDIR/flow_prior/ (a flow run's files, its
    settings in their config.json); config.json names it; resuming reads it and fits nothing."""
    from epoch_jax.objectives import flows
    from epoch_jax.runtime import run_files
    from epoch_jax.runtime.errors import ConfigError
    from epoch_jax.training import flow_task

    task, config, state, workdir, _ = run
    standin = workdir / flow_task.STANDIN_DIR
    assert run_files.read_run_config(standin)["model"] == "flow"
    saved = run_files.read_run_config(workdir)["config"]
    assert saved["flow"]["workdir"] == str(standin.resolve())
    prior = flows.load_prior_from_workdir(standin)
    np.testing.assert_array_equal(
        jax.tree.leaves(prior["params"])[0],
        jax.tree.leaves(state.extra["flow_prior"]["params"])[0],
    )

    def no_fit(*args, **kwargs):
        raise AssertionError("a resumed run fitted a prior")

    workdir = tmp_path / "run"  # a copy: the module's run stays at its step
    shutil.copytree(run[3], workdir)
    monkeypatch.setattr(flow_task, "quick_flow_prior", no_fit)
    monkeypatch.setattr(task, "prior_views", no_fit)  # nor renders its views
    # The run is at its last step: the resume restores and finalizes (no step to compile).
    out = loop.fit(task, config.copy_and_resolve_references(), workdir, progress=False)
    assert int(out.step) == config.train.steps
    # Other stand-in settings than the run started with: refused, not silently refitted.
    other = config.copy_and_resolve_references()
    other.flow.quick_steps += 1
    with pytest.raises(ConfigError, match="stand-in flow prior was fitted with"):
        loop.fit(task, other, workdir, progress=False)


def test_a_resumed_fine_tuning_run_does_not_read_its_source(run, tmp_path):
    """Issue 34: `loop.fit` tells `init_state` it is resuming, so a fine-tuning run whose
    `train.init_from` source was deleted since resumes from its own checkpoint; a new run
    with that source is still refused by name."""
    task, config, state, source_run, _ = run
    tuned = config.copy_and_resolve_references()
    tuned.train.init_from = str(tmp_path / "deleted_source")
    train, _ = task.load_data(tuned)
    with pytest.raises(ValueError, match="init_from"):
        task.init_state(tuned, jax.random.key(0), train)
    workdir = tmp_path / "tuned"  # a copy of a finished run: fit restores and finalizes
    shutil.copytree(source_run, workdir)
    out = loop.fit(task, tuned, workdir, progress=False)
    assert int(out.step) == config.train.steps
    chex.assert_trees_all_close(out.params, state.params)


def test_init_from_a_run_starts_from_its_params(run):
    """`train.init_from`: fine-tuning starts from the run's newest params (optimizer fresh);
    a run of another model is refused by name."""
    task, config, state, workdir, _ = run
    tuned = config.copy_and_resolve_references()
    tuned.train.init_from = str(workdir)
    train, _ = task.load_data(tuned)
    start, _ = task.init_state(tuned, jax.random.key(7), train)
    chex.assert_trees_all_close(start.params, state.params)
    assert int(start.step) == 0
    fresh, _ = task.init_state(config, jax.random.key(7), train)
    assert not np.allclose(jax.tree.leaves(fresh.params)[0], jax.tree.leaves(state.params)[0])
    other = tuned.copy_and_resolve_references()
    other.model.dim_l = config.model.dim_l * 2
    with pytest.raises(ValueError, match=r"init_from.*\['dim_l'\]"):
        task.init_state(other, jax.random.key(7), train)
    other.train.init_from = str(workdir / "nowhere")
    other.model.dim_l = config.model.dim_l
    with pytest.raises(ValueError, match="init_from"):
        task.init_state(other, jax.random.key(7), train)


def test_a_step_with_the_confidence_input_trains_its_rows(run, monkeypatch):
    """`model.confidence_input` with the 2D noise on: the step hands the loss the noise
    model's confidences of its noisy 2D, and the loss reaches the embedding's rows of them
    (the first lift sees them, `liftnet.depth_fn`)."""
    _, _, _, _, data = run
    config = get_config("tiny")
    config.model.confidence_input = True
    config.data.noise_2d.std = 0.08
    config.data.noise_2d.outlier_prob = 0.05
    config.data.noise_2d.outlier_std = 0.3
    config.flow.quick_steps = 0
    config.loss.w_nf = 0.0
    state, train_step = liftnet_task.LiftNetTask().make_state(config, jax.random.key(0), None, None)
    model, settings = train_step.args
    assert model.confidence_input
    batch = jax.tree.map(lambda a: a[:16], data)
    seen_batches = []
    loss = liftnet_task.loss

    def spy(*args):
        seen_batches.append(args[4])
        return loss(*args)

    monkeypatch.setattr(liftnet_task, "loss", spy)
    jax.eval_shape(train_step, state, batch, jax.random.key(0))  # traced, not compiled
    (traced,) = seen_batches
    assert traced["seen_conf"].shape == (16, 17) and traced["seen_x2d"].shape == (16, 17, 2)
    seen = liftnet_task.augment_2d(jax.random.key(1), batch["x2d"], settings.noise_2d)
    conf = keypoints.simulated_confidence(jax.random.key(2), seen, batch["x2d"])
    assert float(jnp.min(conf)) < 0.5
    noisy = {**batch, "seen_x2d": seen, "seen_conf": conf}
    angle = jnp.full(16, 0.5)
    grad = jax.jit(jax.grad(lambda p: loss(model, settings, p, state.extra, noisy, angle)[0]))
    grads = grad(state.params)
    chex.assert_tree_all_finite(grads)
    rows = grads["embed"]["kernel"][2 * 17 + 1 :]
    assert rows.shape == (17, config.model.dim_l) and float(jnp.max(jnp.abs(rows))) > 0.0
