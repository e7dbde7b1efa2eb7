"""The installed commands (`epoch-jax train|evaluate|demo|lift-video|export|export-onnx`), one
argparse stack (`epoch_jax.runtime.arguments`) and one error boundary (`epoch_jax.runtime.cli`)
for all of them.

`python train.py` and `python evaluate.py` in the checkout are thin wrappers of
`commands.train.main` and `commands.evaluate.main`; `python -m epoch_jax.apps.demo`,
`python -m epoch_jax.apps.lift_video` and `python -m epoch_jax.apps.export_pretrained` stay as well.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

PROG = "epoch-jax"
# Subcommand -> (the module whose `main(argv, prog=...)` runs it, one line of help). Imported
# when chosen, so that a command starts without the others' imports (the demo's matplotlib).
COMMANDS = {
    "train": ("epoch_jax.commands.train", "train one model (flow, liftnet, regnet)"),
    "evaluate": ("epoch_jax.commands.evaluate", "evaluate a run or the bundled model"),
    "demo": ("epoch_jax.apps.demo", "lift the person in one photo"),
    "lift-video": ("epoch_jax.apps.lift_video", "lift a detector's keypoints of a video"),
    "export": ("epoch_jax.apps.export_pretrained", "export a LiftNet run as a model bundle"),
    "export-onnx": ("epoch_jax.commands.export_onnx", "export a LiftNet as one ONNX file"),
}
# The commands whose work is written and closed when their `main` returns: the console script
# ends them at once (`console`), as their `python -m` does.
EXIT_AT_ONCE = frozenset({"lift-video"})
USAGE = f"usage: {PROG} {{{','.join(COMMANDS)}}} [--help] ...\n\n" + "\n".join(
    f"  {name:<11} {text}" for name, (_, text) in COMMANDS.items()
)


def main(argv: Sequence[str] | None = None) -> None:
    """`epoch-jax COMMAND ARGS...`: run COMMAND's `main(ARGS)`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE + "\n")
        raise SystemExit(0 if argv else 2)
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        sys.stderr.write(
            f"{PROG}: error: unknown command {name!r}; choose one of {list(COMMANDS)}\n"
        )
        raise SystemExit(2)
    importlib.import_module(COMMANDS[name][0]).main(rest, prog=f"{PROG} {name}")


def console(argv: Sequence[str] | None = None) -> None:
    """The `epoch-jax` console script: `main`, then, after a command of `EXIT_AT_ONCE` that
    succeeded, `runtime.cli.exit_now` (the interpreter's ~1 s teardown skipped, as
    `python -m epoch_jax.apps.lift_video` does). Only the installed script calls it."""
    argv = sys.argv[1:] if argv is None else list(argv)
    main(argv)
    if argv[0] in EXIT_AT_ONCE:
        from epoch_jax.runtime import cli  # here, as the commands: `--help` needs none of it

        cli.exit_now()
