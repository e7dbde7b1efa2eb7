"""Config of LiftNet (`python train.py --model=liftnet`).

`get_config(arg)`: `arg` picks a preset.
- None (default): the fresh-machine run on the embedded synthetic poses (random cameras),
  unsupervised, with a stand-in flow prior fitted first; a few minutes on a 2-core CPU. Three
  settings differ from the paper's so that 2,000 steps give a useful model: dim_l = 512 (a
  1024-wide step is ~2.5x slower on a CPU; the paper gives no width), lr = 1e-3 and w_nf = 10
  (with the supplementary's w_nf = 1 the cycle terms are best reduced by implausible poses
  that a weak prior does not rule out). BENCHMARKS.md ("LiftNet on the embedded synthetic
  data", "Which departures from the paper matter") has the measurements behind them.
- "paper": the paper's formulation and training (Sec. 3-4; the supplementary's weights):
  dim_l 1024, AdamW lr 2e-4, weight decay 1e-5, batch 256, 100 epochs of the Human3.6M
  training set (`data.path` = the VideoPose3D npz folder), bf16 compute on GPU, the raw
  [R|t], f, c, s camera input with an image-plane prior, the root depth from the network and
  re-estimated by the second lift, eq. 3's limbs loss, Human3.6M's bone ratios, and the flow
  prior of a flow run on the 2D poses (`flow.workdir`, default workdirs/flow: first
  `python train.py --model=flow --workdir=workdirs/flow --config.data.name=h36m
  --config.data.path=<the same folder> --config.flow.frame=image`). It departs from the
  paper twice, where the paper's setting does not train: w_nf = 10 and L2D in units of the
  pose's 2D size (below, BENCHMARKS.md). Its absolute size is free (the paper's root depth
  from the network), so only PA-MPJPE and N-MPJPE are meaningful for it, not MPJPE.
- "h36m": the paper's Human3.6M result as a recipe (README, "Reproducing the paper on
  Human3.6M"), in the honest unsupervised setting: the ground-truth 2D of the training
  subjects S1, S5, S6, S7, S8 (`data.path` = the VideoPose3D npz folder; every frame, all
  four cameras, no 3D), the flow prior of `configs/flow.py:h36m` fitted on those 2D poses
  alone (`flow.workdir` = workdirs/flow_h36m, that preset's run; no stand-in), Human3.6M's
  bone ratios (`loss.bone_prior`), 40,000 steps of 256; otherwise the default's settings
  (dim_l 512, lr 1e-3, w_nf 10, the invariant camera input, the bone-length scale, whose
  size is the synthetic template's 253.6 mm: the figures below were measured with it, and it
  sets only MPJPE's absolute size). Written to workdirs/liftnet_h36m. Measured outside the
  project with these settings: S9 / S11 30.3 mm PA-MPJPE, 37.4 N-MPJPE, 22.5 min on a 2-core
  CPU (the paper: 30.7 / 50.8).
- "h36m_cpn": the same on the CPN detections (`data.input_2d = "cpn"`,
  data_2d_h36m_cpn_ft_h36m_dbb.npz), with the same ground-truth-2D prior; written to
  workdirs/liftnet_h36m_cpn. Not measured.
- "mocap": the mocap npz at `--config.data.path` rendered through the four Human3.6M cameras
  (the placement protocol of `data/render.py`), its train / val splits; a full-size stand-in
  prior (below); otherwise the default's settings.
- "release": the first stage of the bundled model: the CMU dev mocap, every subject, through
  cameras as people have them, half through the COCO-detector route, detector-like 2D noise,
  8,000 steps.
- "anyone": the second stage, the model bundled in epoch_jax/pretrained/ (MODEL_CARD.md): the
  "release" run (`train.init_from`) fine-tuned for 4,000 steps on its poses augmented for any
  person (other bodies, postures, joint angles, mirror images: data/augment.py).
- "pred": LiftNet on RegNet's estimates (the paper's "Pred" rows).
- "tiny": a seconds-long smoke run (tests).

Every preset but "paper" uses the invariant camera input (`model.camera_input`) and a prior
in the viewing frame (`flow.frame`).

Ablations are overrides: `--config.model.camera_model=weak` (the W row),
`--config.loss.w_nf=0` (and every other `loss.w_*`), the supervised baseline
`--config.supervision=full`, and each paper formulation (`model.scale`,
`cycle.second_lift_root`, `loss.l2d_unit`, `loss.limbs`, `model.camera_input`,
`loss.bone_prior`, `data.camera_noise`; benchmarks/paper_departures.py).
"""

from __future__ import annotations

import ml_collections

from epoch_jax.data import pipeline
from epoch_jax.geometry import skeleton
from epoch_jax.models import liftnet
from epoch_jax.objectives import cycle, flows, losses
from epoch_jax.runtime.errors import ConfigError
from epoch_jax.training import sharding

PAPER_EPOCHS = 100
PAPER_BATCH = 256
# Human3.6M training 2D poses (S1, S5, S6, S7, S8 x 4 cameras, 50 fps), the set lifting
# papers train on (e.g. Martinez et al. 2017, VideoPose3D).
_H36M_TRAIN_POSES = 1_559_752
# Mean bone lengths (mm) of the training populations, the size of a first lift
# (models/liftnet.py, "Scale"): the synthetic generator's template (data/synthetic.py,
# mean of 20,000 poses of `sample_poses(0, .)`, std 5.6% per person) and the CMU dev data
# (train split).
_SYNTHETIC_BONE_MM = 253.6
_CMU_BONE_MM = 264.0
# The "h36m" presets' flow prior: the run of configs/flow.py's "h36m" preset (its
# H36M_WORKDIR; tests/test_h36m_recipe.py checks that the two agree).
_H36M_FLOW_WORKDIR = "workdirs/flow_h36m"
_H36M_STEPS = 40_000  # the schedule the recipe's figures were measured with (README)


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict()
    config.seed = 0
    config.dtype = (
        "auto"  # bf16 compute on GPU/TPU, float32 on CPU (epoch_jax/runtime/precision.py)
    )
    config.supervision = "none"  # "none" (the method) or "full" (the supervised baseline)

    # ------------------------------------------------------------------ data
    # Every reader option (pipeline.default_data_config: name, path, split, rig, input_2d,
    # subsample, subjects, ...), so that each is a --config.data.<field> flag; below, what
    # LiftNet adds or sets otherwise.
    config.data = pipeline.default_data_config()
    config.data.num_val = 5_000  # synthetic validation poses: half the default, evaluated often
    # "gt": 2D rendered / labelled through the dataset's cameras; "regnet": the estimates of
    # the RegNet run `regnet_workdir` on its own image set (epoch_jax/inference/regnet_inputs.py,
    # the paper's "Pred" rows; the other data fields are then unused).
    config.data.input = "gt"
    config.data.regnet_workdir = ""
    # Detector-like 2D noise added to every training batch (training/liftnet_task.augment_2d),
    # in units of the pose's 2D size (mean root-to-joint distance): 0 = off (paper presets).
    # Only the network sees the noise; the cycle keeps the clean 2D (liftnet_task.augment_2d).
    # `joint_profile`: "uniform" or "detector" (per-joint std, wrists and ankles noisiest:
    # keypoints.detector_noise_profile); `swap_prob`: a pose's arms or legs swapped left-right.
    config.data.noise_2d = ml_collections.ConfigDict(
        {
            "std": 0.0,
            "outlier_prob": 0.0,
            "outlier_std": 0.0,
            "joint_profile": "uniform",
            "swap_prob": 0.0,
        }
    )
    # data.coco_fraction / coco_missing_prob (the COCO-detector route), data.augment /
    # data.proportions (3D augmentation, data/augment.py: the release preset turns it on) and
    # data.camera_noise ("estimated cameras": the model is given a perturbed camera while the
    # 2D was rendered through the true one; cameras.estimated_camera_noise_config() holds a
    # plausible level) are off by default, as in the paper presets.

    # ------------------------------------------------------------------ model
    # Exactly `models/liftnet.LiftNet`'s constructor arguments but the dtype
    # (`liftnet.MODEL_ARGS`; `liftnet.model_spec` reads them): the run's config.json and the
    # bundle's model.json store this block, and the readers rebuild the network from it.
    config.model = ml_collections.ConfigDict()
    config.model.dim_l = 512  # the paper gives none; Martinez, ElePose and the reference: 1024
    config.model.num_blocks = 3  # paper: 3 residual blocks
    config.model.num_joints = skeleton.NUM_JOINTS  # H36M-17
    config.model.negative_slope = 0.01
    config.model.camera_model = "full"  # "full" perspective or "weak" (the ablation's W row)
    config.model.bone_length_mm = _SYNTHETIC_BONE_MM
    config.model.scale_correction = 0.0  # learned log-size bound; 0 unsupervised (liftnet.py)
    # "invariant": rays in the upright frame looking at the root + gravity (any camera, any
    # world frame); "paper": the raw [R|t], f, c, s of the paper (models/liftnet.py).
    config.model.camera_input = "invariant"
    config.model.max_depth_offset = liftnet.DEFAULT_MAX_DEPTH_OFFSET  # 0: unbounded offsets
    # The detection's per-joint confidences as an input (models/liftnet.py): trained with the
    # confidences of `data.noise_2d` (keypoints.simulated_confidence; 1 where it is off), so
    # it needs that noise on to learn anything from them.
    config.model.confidence_input = False
    # "bone": a first lift's size from the population bone length; "free": the paper's root
    # depth from the network (models/liftnet.py, "Scale").
    config.model.scale = "bone"

    config.cycle = ml_collections.ConfigDict()
    # Rotation about the vertical: the paper's range for RegNet's rotated view (cycle.py).
    config.cycle.angle_range_deg = cycle.ANGLE_RANGE_DEG
    # "first": the cycle's second lift is given the first lift's root depth; "estimate": it
    # re-estimates it, as the paper's Algorithm 1 (cycle.py).
    config.cycle.second_lift_root = "first"

    # ------------------------------------------------------------------ losses
    # Weights of the supplementary: lambda = 10 on L2D and L_bone, 0.1 on L_limbs.
    config.loss = ml_collections.ConfigDict(dict(losses.DEFAULT_WEIGHTS))
    config.loss.w_nf = 10.0  # the supplementary: 1, which does not train (see the docstring)
    # "h36m", "data", "range" or "batch" (training/liftnet_task.py)
    config.loss.bone_prior = "data"
    # "data" / "range": '' computes the target from the training set; a mocap npz's path from
    # that file's training role instead (the same data config, its path swapped).
    config.loss.bone_prior_data = ""
    config.loss.bone_symmetry = 1.0  # "range": weight of its left = right term (losses.py)
    config.loss.l2d_unit = "pose"  # "pose": in units of the 2D pose's size; "px": the paper's
    config.loss.limbs = "unit"  # "unit": cosines, per-limb fold sign; "paper": eq. 3 as written

    # ------------------------------------------------------------------ flow prior
    config.flow = ml_collections.ConfigDict()
    config.flow.workdir = ""  # a `train.py --model=flow` run; '' = the quick stand-in below
    # The stand-in has the flow config's size (8 steps of width 512); 1,000 steps of fitting
    # are nearly as good as 3,000 on the synthetic data (BENCHMARKS.md).
    config.flow.quick_steps = 1000  # 0: no stand-in (then L_NF needs a workdir or w_nf = 0)
    config.flow.quick_num_steps = flows.DEFAULT_NUM_STEPS
    config.flow.quick_hidden = flows.DEFAULT_HIDDEN
    config.flow.quick_batch_size = 256
    config.flow.quick_lr = 1e-3
    # The stand-in's schedule and optimiser (as configs/flow.py's): warmup over the first 10%
    # of its steps, cosine decay to 1% of quick_lr, AdamW weight decay, gradient clipping.
    config.flow.quick_warmup_fraction = 0.1
    config.flow.quick_end_lr_factor = 0.01
    config.flow.quick_weight_decay = 1e-5
    config.flow.quick_grad_clip = 10.0
    config.flow.quick_init_batch = 4096  # poses for ActNorm's data-dependent init (at most)
    config.flow.quick_eval_batch_size = 4096  # poses per jitted NLL for the prior's (low, span)
    config.flow.noise_std = 0.01  # as configs/flow.py
    config.flow.frame = "viewing"  # the stand-in's coordinates (configs/flow.py)
    # The stand-in's 2D poses: "random" renders a fixed rig's training split again through
    # random cameras so that the prior knows the side views the cycle rotates to
    # (LiftNetTask.prior_views); "" fits it on the training 2D as they are.
    config.flow.quick_rig = "random"
    config.flow.quick_cameras_per_pose = 4  # as many views as the Human3.6M rig

    # ------------------------------------------------------------------ optimisation
    # AdamW lr 2e-4, weight decay 1e-5 (paper). No schedule is given; a short warmup, then a
    # cosine decay to lr x end_lr_factor (1.0: constant).
    config.optim = ml_collections.ConfigDict()
    config.optim.lr = 1e-3  # paper: 2e-4 (the "paper" preset)
    config.optim.weight_decay = 1e-5
    config.optim.warmup_steps = 100
    config.optim.end_lr_factor = 0.1
    config.optim.grad_clip = 10.0  # global-norm clip: guards against rare outlier batches

    config.train = ml_collections.ConfigDict()
    config.train.steps = 2000
    config.train.batch_size = 256
    config.train.log_every = 100
    config.train.eval_every = 500
    config.train.ckpt_every = 500
    config.train.keep_checkpoints = 2
    config.train.eval_batch_size = 1000
    # Start from a trained LiftNet instead of a random one (fine-tuning; the optimizer starts
    # fresh): '' = random init, "bundled" = the model in epoch_jax/pretrained/, else a LiftNet
    # run's workdir. Its model config must equal config.model.
    config.train.init_from = ""
    # The run folder when train.py gets no --workdir ('' = workdirs/liftnet; training/run.py).
    config.train.workdir = ""

    # Data parallelism over all local devices by default (docs/distributed.md).
    config.parallel = sharding.default_parallel_config()

    if arg == "paper":
        config.data.name = "h36m"
        config.model.dim_l = 1024
        # Two departures it cannot train without (BENCHMARKS.md, "Which departures from the
        # paper matter"): w_nf = 10, not the supplementary's 1, and L2D in units of the 2D
        # pose's size, not pixels (each alone doubles the error; both: no better than a flat
        # lift), weightings that the paper's unstated NF scaling and 2D units decide.
        config.loss.w_nf = 10.0
        config.optim.lr = 2e-4
        config.model.bone_length_mm = liftnet.DEFAULT_BONE_LENGTH_MM
        config.model.camera_input = "paper"  # the raw [R|t], f, c, s of the paper
        config.model.scale = "free"  # Sec. 3.2: the network outputs every depth
        config.cycle.second_lift_root = "estimate"  # Algorithm 1, step 4
        config.loss.limbs = "paper"  # eq. 3 as written
        config.flow.frame = "image"
        config.loss.bone_prior = "h36m"
        config.flow.workdir = "workdirs/flow"
        config.flow.quick_steps = 0
        config.optim.warmup_steps = 1000
        config.optim.end_lr_factor = 1.0
        config.train.batch_size = PAPER_BATCH
        config.train.steps = PAPER_EPOCHS * (_H36M_TRAIN_POSES // PAPER_BATCH)
        config.train.log_every = 500
        config.train.eval_every = 20_000
        config.train.ckpt_every = 20_000
        config.train.keep_checkpoints = 3
        config.train.eval_batch_size = 4096
    elif arg in ("h36m", "h36m_cpn"):
        config.data.name = "h36m"
        config.data.input_2d = "cpn" if arg == "h36m_cpn" else "gt"
        config.loss.bone_prior = "h36m"
        config.flow.workdir = _H36M_FLOW_WORKDIR
        config.flow.quick_steps = 0  # a missing prior is an error, not a stand-in
        config.train.steps = _H36M_STEPS
        config.train.workdir = f"workdirs/liftnet_{arg}"
    elif arg == "mocap":
        config.data.name = "mocap"
        config.model.bone_length_mm = _CMU_BONE_MM
        # Without a flow run the stand-in trains as long as a flow run (3,000 steps) on
        # random-camera views of the training split (BENCHMARKS.md, "LiftNet accuracy").
        config.flow.quick_steps = 3000
    elif arg == "release":
        # The model bundled in epoch_jax/pretrained/ (its MODEL_CARD.md has the command): the
        # CMU dev mocap, every subject ("all"; tune with --config.data.split.train=train),
        # through cameras as people have them (cameras.any_cameras, 8 per pose), half of the
        # 2D through the COCO-detector route and detector-like noise on every batch, so that
        # it lifts a phone's or a detector's 2D as well as a studio's. The stand-in prior
        # sees the same views (the training 2D), in the viewing frame.
        config.data.name = "mocap"
        config.data.path = "../shared/data/cmu_mocap17_dev.npz"
        config.data.rig = "any"
        config.data.cameras_per_pose = 8
        config.data.coco_fraction = 0.5
        config.data.split = ml_collections.ConfigDict({"train": "all", "val": "val"})
        config.data.noise_2d.std = 0.08
        config.data.noise_2d.outlier_prob = 0.01
        config.data.noise_2d.outlier_std = 0.3
        config.model.bone_length_mm = _CMU_BONE_MM
        config.flow.quick_steps = 3000
        config.train.steps = 8000
        config.train.eval_every = 2000
        config.train.ckpt_every = 2000
    elif arg == "anyone":
        # The bundled model (MODEL_CARD.md; BENCHMARKS.md, "A lifter for anyone"): a `release`
        # run fine-tuned on its 3D poses augmented before rendering, each pose 8 times, each
        # copy with its own body (an adult population at 0.75x its spreads), posture, joint
        # angles and mirror image, then its own camera. From the plain-data model, because
        # training on the augmented poses from a random init settled in a depth-flipped lift
        # or stayed worse on every body; the data bone prior (the augmented poses' mean
        # ratios), because the band let the ratios drift through high and wide cameras; L_limbs
        # 10x the supplementary's weight, the term that tells the flipped lift apart. A quarter
        # of the copies plain and lr 1e-4 (3e-4 and none before issue 33's bundle): on augmented
        # poses alone, at 3e-4, the fine-tuning forgot 3-6 mm of stage 1's own-skeleton and
        # noise figures (BENCHMARKS.md, "Stage 2 without the cost").
        config = get_config("release")
        config.train.init_from = "workdirs/release"  # `--config=configs/liftnet.py:release`
        config.train.steps = 4000
        config.optim.lr = 1e-4
        config.data.augment.plain_fraction = 0.25
        config.data.cameras_per_pose = 1
        config.data.augment.copies = 8
        config.data.augment.posture_prob = 0.25
        config.data.augment.angle_prob = 0.25
        config.data.augment.angle_max_deg = 40.0
        config.data.augment.mirror_prob = 0.5
        config.data.proportions.spread = 0.75
        config.loss.w_limbs = 1.0
    elif arg == "pred":
        # The paper's "Pred" setting: LiftNet on RegNet's 2D and cameras
        # (epoch_jax/inference/regnet_inputs.py) from the RegNet run train.py writes by default; the
        # default's other settings.
        config.data.input = "regnet"
        config.data.regnet_workdir = "workdirs/regnet"
    elif arg == "tiny":
        # One device: the test suite runs with 8 fake CPU devices on 2 cores.
        config.parallel.num_devices = 1
        config.data.num_train = 256
        config.data.num_val = 64
        config.model.dim_l = 32
        config.flow.quick_steps = 10
        config.flow.quick_num_steps = 2
        config.flow.quick_hidden = 16
        config.optim.warmup_steps = 2
        config.train.steps = 6
        config.train.batch_size = 32
        config.train.log_every = 2
        config.train.eval_every = 3
        config.train.ckpt_every = 0  # the last step only
        config.train.eval_batch_size = 64
    elif arg not in (None, ""):
        raise ConfigError(
            f"configs/liftnet.py: unknown preset {arg!r}; expected None, 'paper', 'h36m', "
            "'h36m_cpn', 'mocap', 'release', 'anyone', 'pred' or 'tiny'"
        )
    return config
