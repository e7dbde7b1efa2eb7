"""Evaluate a trained model by the protocol of a dataset's papers.

    python evaluate.py --dataset=mpi_inf_3dhp|h36m|3dpw|mocap|synthetic|synthetic_images
        [--workdir=DIR] [--out=ODIR] [--model=liftnet|regnet|epoch|oracle] [--input=gt|pred]
        [--regnet_workdir=RDIR] [--config.data.path=...] [--config.data.split=...]
        [--config.data.<field>=...]

Without `--workdir`, `--model=liftnet` evaluates the LiftNet bundled with the package
(`epoch_jax/pretrained/`) and writes into `./eval/`; `--out=ODIR` puts the outputs elsewhere.

Prints a table (overall, per joint set, per action / sequence / activity), and writes
`DIR/eval/<dataset>.json` (see `epoch_jax.evaluation.SUMMARY_SCHEMA`) and the PNGs
`DIR/eval/<dataset>_per_joint.png`, `<dataset>_pck.png`, `<dataset>_cases.png` (the worst
and median frames: 2D input, predicted vs ground-truth 3D). The protocols are
`epoch_jax.evaluation.PROTOCOLS`; the metrics are `evaluation.pose_metrics` (the per-sample
metrics function meant to be shared with training validation).

- `--config.data.*` overrides fields of the data config (`pipeline.default_data_config()`);
  fields the training run set for the same dataset (`DIR/config.json`) are used unless
  overridden, so evaluation renders the data as training did (the mocap camera rig and
  placement, for instance).
- The split is the protocol's test split (Human3.6M S9, S11; MPI-INF-3DHP TS1-TS6; the 3DPW
  test set); for `mocap` the whole file unless `--config.data.split` names one.
- `--input=gt` (default) lifts the dataset's 2D ground truth (Human3.6M's published 2D; for
  its CPN detections pass `--config.data.input_2d=cpn`) through the dataset's cameras.
- From images (the datasets with images: `epoch_jax.data.pipeline.IMAGE_DATASETS`):
  `--model=epoch` (or `--model=liftnet --input=pred`, the same thing: the paper's "Pred"
  rows) runs RegNet on each frame's crop for the 2D pose and the camera and lifts them with
  the LiftNet of DIR; `--model=regnet` scores RegNet's own 3D pose (DIR is then the RegNet
  run). The RegNet run is `--regnet_workdir`, by default the one the LiftNet was trained on
  (`config.data.regnet_workdir` of DIR, for `--config.data.input=regnet` runs), else
  `workdirs/regnet`. The image data settings (crop size, synthetic image set) come from the
  RegNet run's config; `--config.data.path` / `image_root` / `split` override them.
  Predictions are camera-frame poses, reported in the dataset's world through the
  ground-truth extrinsics (`evaluation.load_image_data`).
- `--model=oracle` is a testing / debugging model that returns the ground-truth 3D pose
  (every error 0, PCK 100; AUC 100 * 30/31 since no error is below the 0 mm threshold). It
  needs no checkpoint.

Exit status (`epoch_jax.cli`): 0 on success; 2 for an error the user can fix (a missing or
damaged dataset file or checkpoint, a run of another model, a bad flag, an unavailable
option: one message, no traceback); 1 for a runtime failure. `--verbosity=1` or
`EPOCH_JAX_DEBUG=1` shows the traceback.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import TextIO

from absl import app, flags
from ml_collections import config_dict, config_flags

from epoch_jax import cli as cli_lib
from epoch_jax.cli import UserError  # the error type of this script's checks (exit 2)

MODELS = ("liftnet", "regnet", "epoch", "oracle")
INPUTS = ("gt", "pred")
EVAL_DIR = "eval"  # DIR/eval/


@dataclasses.dataclass(frozen=True)
class Args:
    dataset: str
    workdir: Path | None  # None: the bundled LiftNet
    model: str
    input: str
    config: config_dict.ConfigDict
    overrides: tuple[str, ...]  # the --config.* fields given on the command line
    batch_size: int
    progress: bool
    worst: int
    median: int
    regnet_workdir: Path | None = None
    out: Path | None = None  # None: WORKDIR/eval, or ./eval for the bundled model

    def out_dir(self) -> Path:
        """Where the outputs go (`--out`; default WORKDIR/eval, ./eval without a workdir)."""
        if self.out is not None:
            return self.out
        return (self.workdir / EVAL_DIR) if self.workdir is not None else Path(EVAL_DIR)


# Loader options that `pipeline.default_data_config()` does not list, settable from the
# command line (unset: the loader's default). See the loaders' `load` docstrings.
LOADER_OPTIONS = {
    "input_2d": str,  # Human3.6M 2D: "gt" (default), "cpn" (detections), "projected"
    "subsample": int,  # keep every k-th frame (all loaders; default 1)
    "univ": bool,  # MPI-INF-3DHP ground truth: univ_annot3 (default True) or annot3
    "image_root": str,  # Human3.6M images: the folder holding images/ (data/images.py)
    "image_layout": str,  # Human3.6M images: "mmpose" or a str.format template
}
IMAGE_MODELS = ("regnet", "epoch")  # models that read images


def default_config() -> config_dict.ConfigDict:
    """What `--config.*` overrides: `{"data": pipeline.default_data_config()}`, with `split` a
    single name ("" for the protocol's split) instead of the training roles' mapping, and
    the `LOADER_OPTIONS`."""
    from epoch_jax.data import pipeline

    data = config_dict.ConfigDict(pipeline.default_data_config().to_dict())
    with data.unlocked():
        del data["split"]
        data.split = ""
        for name, kind in LOADER_OPTIONS.items():
            if name not in data:
                data[name] = config_dict.placeholder(kind)
    return config_dict.ConfigDict({"data": data})


def parse_flags(argv: list[str], flag_values: flags.FlagValues) -> Args:
    """Define and parse this script's flags on `flag_values` (a fresh `FlagValues` in tests)."""
    from epoch_jax import evaluation

    flags.DEFINE_enum(
        "dataset",
        None,
        list(evaluation.PROTOCOLS),
        "dataset to evaluate on (its protocol: epoch_jax.evaluation.PROTOCOLS)",
        flag_values=flag_values,
    )
    flags.DEFINE_string(
        "workdir",
        None,
        "training run directory (checkpoint in, eval/ out); omitted with --model=liftnet: "
        "the LiftNet bundled with the package",
        flag_values=flag_values,
    )
    flags.DEFINE_string(
        "out", None, "output folder (default: WORKDIR/eval, or ./eval)", flag_values=flag_values
    )
    flags.DEFINE_enum(
        "model",
        "liftnet",
        MODELS,
        "model to evaluate; 'oracle' returns the ground truth (testing / debugging)",
        flag_values=flag_values,
    )
    flags.DEFINE_enum(
        "input",
        "gt",
        INPUTS,
        "2D input: ground truth or RegNet predictions",
        flag_values=flag_values,
    )
    flags.DEFINE_integer(
        "batch_size",
        evaluation.DEFAULT_BATCH_SIZE,
        "frames per jitted call",
        flag_values=flag_values,
    )
    flags.DEFINE_string(
        "regnet_workdir",
        None,
        "RegNet run for --model=epoch / --input=pred (default: the LiftNet run's "
        "config.data.regnet_workdir, else workdirs/regnet)",
        flag_values=flag_values,
    )
    flags.DEFINE_bool("progress", True, "show a progress bar on stderr", flag_values=flag_values)
    flags.DEFINE_integer("worst", 4, "worst frames in the cases picture", flag_values=flag_values)
    flags.DEFINE_integer("median", 2, "median frames in the cases picture", flag_values=flag_values)
    try:
        # ml_collections reports a misspelt or mistyped --config.* override as one of these,
        # at definition (it parses the command line then) or at parsing.
        config_flags.DEFINE_config_dict(
            "config",
            default_config(),
            "data settings; override with --config.data.<field>=value",
            flag_values=flag_values,
            lock_config=True,
            sys_argv=list(argv),  # the overrides come from `argv`, not from sys.argv
        )
        rest = flag_values(argv)
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise flags.Error(f"bad --config override: {err}") from err
    if len(rest) > 1:
        raise flags.Error(f"unexpected positional arguments: {rest[1:]}")
    if not flag_values.dataset:
        raise flags.Error("--dataset is required")
    bundled_ok = flag_values.model in ("liftnet", "oracle") and flag_values.input == "gt"
    if not flag_values.workdir and not bundled_ok:
        raise flags.Error(
            f"--workdir is required for --model={flag_values.model} --input={flag_values.input} "
            "(only --model=liftnet has a bundled model)"
        )
    if flag_values.batch_size < 1:
        raise flags.Error(f"--batch_size must be >= 1, got {flag_values.batch_size}")
    # Dotted field paths of the --config.* overrides ("data.path").
    overrides = tuple(_flatten_keys(config_flags.get_override_values(flag_values["config"])))
    return Args(
        dataset=flag_values.dataset,
        workdir=Path(flag_values.workdir) if flag_values.workdir else None,
        model=flag_values.model,
        input=flag_values.input,
        config=flag_values.config,
        overrides=overrides,
        batch_size=flag_values.batch_size,
        progress=flag_values.progress,
        worst=flag_values.worst,
        median=flag_values.median,
        regnet_workdir=Path(flag_values.regnet_workdir) if flag_values.regnet_workdir else None,
        out=Path(flag_values.out) if flag_values.out else None,
    )


def _flatten_keys(tree: dict, prefix: str = "") -> list[str]:
    keys = []
    for k, v in tree.items():
        if isinstance(v, dict):
            keys += _flatten_keys(v, f"{prefix}{k}.")
        else:
            keys.append(f"{prefix}{k}")
    return keys


# ----------------------------------------------------------------------------- data
def data_config(args: Args, run_config: dict | None) -> config_dict.ConfigDict:
    """The data config: defaults < the training run's (same dataset) < the command line."""
    config = args.config.data.copy_and_resolve_references()
    given = {k.split(".", 1)[1] for k in args.overrides if k.startswith("data.")}
    run_data = ((run_config or {}).get("config") or {}).get("data") or {}
    with config.unlocked():
        if run_data.get("name") == args.dataset:
            for key, value in run_data.items():
                if key in config and key not in given and key not in ("name", "split"):
                    config[key] = value
        config.name = args.dataset
    return config


def image_data_config(args: Args, regnet_run: dict | None) -> config_dict.ConfigDict:
    """The data config of an image model: the RegNet run's (its crop size and image set)
    with `name` = the dataset and the command line's `--config.data.*` on top."""
    run_data = dict(((regnet_run or {}).get("config") or {}).get("data") or {})
    given = {k.split(".", 1)[1] for k in args.overrides if k.startswith("data.")}
    for key in given:
        run_data[key] = args.config.data[key]
    run_data["name"] = args.dataset
    run_data["split"] = args.config.data.split or ""
    return config_dict.ConfigDict(run_data)


def load_data(args: Args, run_config: dict | None):
    """Load the evaluation data; a missing dataset becomes a `UserError` with the layout."""
    from epoch_jax import evaluation
    from epoch_jax.data.errors import DatasetFormatError, DatasetNotFoundError

    try:
        if reads_images(args):
            from epoch_jax.training import loop

            rdir = regnet_workdir(args, run_config)
            config = image_data_config(args, loop.read_run_config(rdir))
            try:
                return evaluation.load_image_data(config, config.split or None), config
            except ValueError as err:
                raise UserError(str(err), exit_code=2) from None
        config = data_config(args, run_config)
        return evaluation.load_data(config, config.split or None), config
    except DatasetNotFoundError as err:
        raise UserError(
            f"Dataset not found.\n{err}\nPass its location with --config.data.path=PATH."
        ) from None
    except DatasetFormatError as err:
        raise UserError(f"Dataset file has an unexpected format.\n{err}") from None


# ----------------------------------------------------------------------------- models
def _oracle(y3d):
    """The testing model: the ground truth itself."""
    return y3d


def _lift_with(params, x2d, cam):
    from epoch_jax import inference

    return inference.lift(x2d, cam, params)


def _train_hint(workdir: Path) -> str:
    return f"Train one with: python train.py --model=liftnet --workdir={workdir}"


def reads_images(args: Args) -> bool:
    """Whether the evaluated model reads images (RegNet, EPOCH) rather than 2D poses."""
    return args.model in IMAGE_MODELS or (args.model == "liftnet" and args.input == "pred")


def regnet_workdir(args: Args, run_config: dict | None) -> Path:
    """The RegNet run of an image model (module docstring)."""
    if args.model == "regnet":
        return args.workdir
    if args.regnet_workdir is not None:
        return args.regnet_workdir
    data = ((run_config or {}).get("config") or {}).get("data") or {}
    if data.get("regnet_workdir"):
        return Path(data["regnet_workdir"])
    from epoch_jax.end_to_end import DEFAULT_REGNET_WORKDIR

    return Path(DEFAULT_REGNET_WORKDIR)


def _regnet_predict(params, image, box, image_size, cam):
    """RegNet's own 3D pose, camera frame -> the dataset's world (`load_image_data`)."""
    from epoch_jax import camera, end_to_end

    out = end_to_end.regnet_from_crops(image, box, image_size, params)
    return camera.from_camera_frame(camera.to_camera_frame(out.pose_world, out.cam), cam)


def _epoch_predict(params, image, box, image_size, cam):
    """EPOCH's 3D pose (RegNet -> LiftNet), camera frame -> the dataset's world."""
    from epoch_jax import camera, end_to_end

    out = end_to_end.estimate_from_crops(image, box, image_size, params)
    return camera.from_camera_frame(out.pose_camera, cam)


def _load_liftnet_params(workdir: Path, run_config: dict | None):
    """(LiftNetParams, checkpoint steps) of a LiftNet run, or a `UserError`."""
    from epoch_jax.training.checkpoints import CHECKPOINT_DIR, CheckpointError

    ckpt_dir = workdir / CHECKPOINT_DIR
    steps = [p for p in ckpt_dir.iterdir() if p.name.isdigit()] if ckpt_dir.is_dir() else []
    if not steps:
        raise UserError(
            f"No checkpoint in {workdir} (looked for {ckpt_dir}/<step>/).\n" + _train_hint(workdir)
        )
    trained = (run_config or {}).get("model")
    if trained not in (None, "liftnet"):
        raise UserError(
            f"{workdir} holds a run of model {trained!r}, not LiftNet.\n" + _train_hint(workdir)
        )
    try:
        from epoch_jax import inference
    except ImportError as err:
        raise UserError(
            f"LiftNet inference is not available in this installation ({err})."
        ) from None
    try:
        # (params, meta); ValueError: not a LiftNet run, or parameters that do not fit it.
        params, _ = inference.load_liftnet(workdir)
    except (FileNotFoundError, CheckpointError, ValueError) as err:
        raise UserError(
            f"No usable checkpoint in {workdir}: {err}\n" + _train_hint(workdir)
        ) from None
    return params, sorted(int(p.name) for p in steps)


def _load_regnet_params(workdir: Path):
    """(RegNetParams, load meta) of a RegNet run, or a `UserError`."""
    from epoch_jax import end_to_end
    from epoch_jax.training.checkpoints import CheckpointError

    try:
        return end_to_end.load_regnet(workdir)
    except (FileNotFoundError, CheckpointError, ValueError) as err:
        raise UserError(
            f"No usable RegNet run in {workdir}: {err}\n"
            f"Train one with: python train.py --model=regnet --workdir={workdir}"
        ) from None


def load_predictor(args: Args, run_config: dict | None):
    """(predict_fn, input_keys, meta) for `--model` / `--input`, or a `UserError`."""
    import jax

    if args.input == "pred" and args.model not in ("liftnet", "epoch"):
        raise UserError(
            f"--input=pred lifts RegNet's 2D with LiftNet; it does not apply to "
            f"--model={args.model} (use --model=epoch).",
            exit_code=2,
        )
    if args.model == "oracle":
        return _oracle, ("y3d",), {"model": "oracle (returns the ground truth)"}
    if reads_images(args):
        rdir = regnet_workdir(args, run_config)
        reg_params, reg_meta = _load_regnet_params(rdir)
        meta = {"regnet": {"workdir": str(rdir), "step": reg_meta.get("step")}}
        keys = ("image", "box", "image_size", "cam")
        if args.model == "regnet":
            fn = jax.tree_util.Partial(_regnet_predict, reg_params)
            return fn, keys, {"model": "regnet", **meta}
        from epoch_jax import end_to_end

        lift_params, steps = _load_liftnet_params(args.workdir, run_config)
        fn = jax.tree_util.Partial(_epoch_predict, end_to_end.EpochParams(reg_params, lift_params))
        return fn, keys, {"model": "epoch", "checkpoint_steps": steps, **meta}
    if args.workdir is None:
        from epoch_jax import inference

        params, bundle = inference.load_liftnet()  # PretrainedModelError: names the file
        meta = {"model": "liftnet (bundled)", "bundle": bundle["workdir"]}
        return jax.tree_util.Partial(_lift_with, params), ("x2d", "cam"), meta
    params, steps = _load_liftnet_params(args.workdir, run_config)
    # A Partial: the parameters are traced arguments of the jitted step, not constants.
    fn = jax.tree_util.Partial(_lift_with, params)
    return fn, ("x2d", "cam"), {"model": "liftnet", "checkpoint_steps": steps}


# ----------------------------------------------------------------------------- run
def run(args: Args, out: TextIO = sys.stdout) -> dict[str, Path]:
    """Evaluate and write the outputs; raises `UserError` for a missing dataset / checkpoint."""
    from epoch_jax import evaluation
    from epoch_jax.training import loop

    if reads_images(args):
        from epoch_jax.data.pipeline import IMAGE_DATASETS

        if args.dataset not in IMAGE_DATASETS:
            raise UserError(
                f"--model={args.model} --input={args.input} reads images; --dataset="
                f"{args.dataset} has none here (datasets with images: "
                f"{', '.join(IMAGE_DATASETS)}).",
                exit_code=2,
            )
    has_run = args.workdir is not None and args.workdir.is_dir()
    run_config = loop.read_run_config(args.workdir) if has_run else None
    predict_fn, input_keys, meta = load_predictor(args, run_config)
    data, config = load_data(args, run_config)
    results = evaluation.evaluate(
        predict_fn,
        data,
        args.dataset,
        batch_size=args.batch_size,
        input_keys=input_keys,
        progress=args.progress,
        meta={
            **meta,
            # What was run (rig or random cameras, split, 2D and camera source).
            "protocol": evaluation.describe_run(
                args.dataset,
                config,
                split=data["report"]["split"],
                input=args.input,
                model=args.model,
            ),
            "input": args.input,
            "split": data["report"]["split"],
            "workdir": str(args.workdir) if args.workdir else "bundled (epoch_jax/pretrained)",
            "data_config": config.to_dict(),
        },
    )
    out.write(evaluation.format_table(results) + "\n")
    paths = evaluation.write_outputs(
        results, data, args.out_dir(), worst=args.worst, median=args.median
    )
    for kind, path in paths.items():
        out.write(f"wrote {kind}: {path}\n")
    return paths


def main(args: Args) -> None:
    # The shared boundary: user errors as one message (exit 2), quiet third-party logging.
    cli_lib.run_cli(run, args, prog="evaluate.py")


def _parse_or_exit(argv: list[str]) -> Args:
    return cli_lib.parse_or_exit(parse_flags, argv, flags.FLAGS, prog="evaluate.py")


if __name__ == "__main__":
    app.run(main, flags_parser=_parse_or_exit)
