"""Train one model: `python train.py --model=flow|liftnet|regnet [--workdir=...] [--config=...]`.

`--config` defaults to `configs/<model>.py`; `--config=configs/liftnet.py:mocap` passes
`"mocap"` to `get_config`; `--config.train.steps=100` overrides a field (the config is
locked, so a misspelt field fails). `--workdir` defaults to `workdirs/<model>`; rerunning the
same command resumes from its newest checkpoint. `--model` also accepts a task class spec,
`package.module:TaskClass`, which then needs an explicit `--config`.

Exit status (`epoch_jax.cli`): 0 when training finished; 2 for an error the user can fix (a
bad flag or config value, a missing or damaged dataset file, the workdir of another model:
one message, no traceback); 1 for a runtime failure (a non-finite loss, a full disk).
`--verbosity=1` or `EPOCH_JAX_DEBUG=1` shows the traceback.
"""

from __future__ import annotations

from pathlib import Path

from absl import app, flags
from ml_collections import config_flags

from epoch_jax import cli as cli_lib
from epoch_jax.training import registry, run

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def parse_flags(argv: list[str], flag_values: flags.FlagValues, config_dir: Path = CONFIG_DIR):
    """Define and parse this script's flags on `flag_values`; return (model, workdir, config).

    `--model` is parsed first because it picks the default `--config` file.
    """
    models = ", ".join(registry.available_models())
    help_model = f"model to train: {models} (or package.module:Task)"
    flags.DEFINE_string("model", None, help_model, flag_values=flag_values)
    help_workdir = "run directory (default workdirs/<model>)"
    flags.DEFINE_string("workdir", None, help_workdir, flag_values=flag_values)
    flag_values(argv, known_only=True)
    try:
        given = cli_lib.has_flag(argv, "config")
        default_config = run.default_config_file(flag_values.model, config_dir, config_given=given)
    except ValueError as err:
        raise flags.Error(str(err)) from None
    try:
        # The default config is loaded (and overridden) as soon as the flag is defined.
        config_flags.DEFINE_config_file(
            "config",
            None if default_config is None else str(default_config),
            "config file (configs/<model>.py[:variant]); override fields with --config.a.b=v",
            flag_values=flag_values,
            lock_config=True,
            sys_argv=argv,  # where it looks for the --config.* overrides (default: sys.argv)
        )
        rest = flag_values(argv)
    except (AttributeError, KeyError) as err:
        # How ml_collections reports a --config.* override naming no field (a typo); bad
        # values and config-file errors already arrive as flags.Error.
        text = cli_lib.config_override_message(err)
        raise flags.Error(f"--config override of a field the config does not have: {text}") from err
    if len(rest) > 1:
        raise flags.Error(f"unexpected positional arguments: {rest[1:]}")
    # ml_collections defers a missing or broken config file's error to the first field access.
    config_file = (flag_values["config"].config_filename or "").split(":", 1)[0]
    if config_file and not Path(config_file).is_file():
        raise flags.Error(f"--config: no such config file {config_file!r}")
    return flag_values.model, flag_values.workdir, flag_values.config


def main(parsed) -> None:
    # The shared boundary: user errors as one message (exit 2), quiet third-party logging.
    cli_lib.run_cli(run.train, *parsed, prog="train.py")


def _parse_or_exit(argv: list[str]):
    return cli_lib.parse_or_exit(parse_flags, argv, flags.FLAGS, prog="train.py")


if __name__ == "__main__":
    app.run(main, flags_parser=_parse_or_exit)
