"""Evaluate a trained model by the protocol of a dataset's papers.

    python evaluate.py --dataset=mpi_inf_3dhp|h36m|3dpw|mocap|synthetic|synthetic_images
        [--workdir=DIR] [--out=ODIR] [--model=liftnet|regnet|epoch|oracle] [--input=gt|pred]
        [--regnet_workdir=RDIR] [--config.data.path=...] [--config.data.split=...]
        [--config.data.<field>=...]

Without `--workdir`, `--model=liftnet` evaluates the LiftNet bundled with the package
(`epoch_jax/pretrained/`) and writes into `./eval/`; `--out=ODIR` puts the outputs elsewhere.

Prints a table (overall, per joint set, per action / sequence / activity), and writes
`DIR/eval/<dataset>.json` (`epoch_jax.evaluation.SUMMARY_SCHEMA`) and the PNGs
`<dataset>_per_joint.png`, `<dataset>_pck.png`, `<dataset>_cases.png` (the worst and median
frames). The protocols are `epoch_jax.evaluation.PROTOCOLS` (the split is the protocol's test
split; for `mocap` the whole file unless `--config.data.split` names one).

- `--config.data.*` overrides fields of the data config; fields the training run set for the
  same dataset (`DIR/config.json`) are used unless overridden (`evaluation.command`).
- `--input=gt` (default) lifts the dataset's 2D ground truth (Human3.6M's CPN detections:
  `--config.data.input_2d=cpn`) through the dataset's cameras.
- From images (`epoch_jax.data.pipeline.IMAGE_DATASETS`): `--model=epoch` (or `--model=liftnet
  --input=pred`, the paper's "Pred" rows) lifts RegNet's 2D pose and camera with the LiftNet
  of DIR; `--model=regnet` scores RegNet's own 3D pose (DIR is then the RegNet run). The
  RegNet run is `--regnet_workdir`, else the one the LiftNet was trained on, else
  `workdirs/regnet`; its config gives the image data settings (`epoch_jax.predictors`).
- `--model=oracle` returns the ground-truth 3D pose (testing / debugging; no checkpoint).

Exit status (`epoch_jax.cli`): 0 on success; 2 for an error the user can fix (a missing or
damaged dataset file or checkpoint, a run of another model, a bad flag, an unavailable
option: one message, no traceback); 1 for a runtime failure. `--verbosity=1` or
`EPOCH_JAX_DEBUG=1` shows the traceback.
"""

from __future__ import annotations

from pathlib import Path

from absl import app, flags
from ml_collections import config_flags

from epoch_jax import cli as cli_lib
from epoch_jax import evaluation, predictors
from epoch_jax.evaluation import command


def parse_flags(argv: list[str], flag_values: flags.FlagValues) -> command.EvalRequest:
    """Define and parse this script's flags on `flag_values` (a fresh `FlagValues` in tests)."""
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
        predictors.MODELS,
        "model to evaluate; 'oracle' returns the ground truth (testing / debugging)",
        flag_values=flag_values,
    )
    inputs, help_input = predictors.INPUTS, "2D input: ground truth or RegNet predictions"
    flags.DEFINE_enum("input", "gt", inputs, help_input, flag_values=flag_values)
    batch = evaluation.DEFAULT_BATCH_SIZE
    flags.DEFINE_integer("batch_size", batch, "frames per jitted call", flag_values=flag_values)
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
            command.default_config(),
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
    fv = flag_values
    if not fv.dataset:
        raise flags.Error("--dataset is required")
    if not fv.workdir and not (fv.model in ("liftnet", "oracle") and fv.input == "gt"):
        raise flags.Error(
            f"--workdir is required for --model={fv.model} --input={fv.input} "
            "(only --model=liftnet has a bundled model)"
        )
    if fv.batch_size < 1:
        raise flags.Error(f"--batch_size must be >= 1, got {fv.batch_size}")
    # Dotted field paths of the --config.* overrides ("data.path").
    overrides = tuple(_flatten_keys(config_flags.get_override_values(fv["config"])))
    path = lambda value: Path(value) if value else None
    return command.EvalRequest(
        dataset=fv.dataset,
        workdir=path(fv.workdir),
        model=fv.model,
        input=fv.input,
        config=fv.config,
        overrides=overrides,
        batch_size=fv.batch_size,
        progress=fv.progress,
        worst=fv.worst,
        median=fv.median,
        regnet_workdir=path(fv.regnet_workdir),
        out=path(fv.out),
    )


def _flatten_keys(tree: dict, prefix: str = "") -> list[str]:
    keys = []
    for k, v in tree.items():
        keys += _flatten_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"]
    return keys


def main(request: command.EvalRequest) -> None:
    # The shared boundary: user errors as one message (exit 2), quiet third-party logging.
    cli_lib.run_cli(command.run, request, prog="evaluate.py")


def _parse_or_exit(argv: list[str]) -> command.EvalRequest:
    return cli_lib.parse_or_exit(parse_flags, argv, flags.FLAGS, prog="evaluate.py")


if __name__ == "__main__":
    app.run(main, flags_parser=_parse_or_exit)
