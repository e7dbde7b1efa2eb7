"""The error boundary and the quiet logging that every command shares.

Every command (`epoch-jax train|evaluate|demo|lift-video|export`, `python train.py`,
`python evaluate.py`, the benchmarks' command lines) runs its work through `run_cli`, which
maps an exception to an exit status by its type alone (`epoch_jax.runtime.errors`):

- the user's error (`UserError` and its family: a bad flag or config value, a missing,
  corrupt, truncated or foreign file, the workdir of another model): one short message, no
  traceback, `EXIT_USER` (2);
- a run's failure (`RunFailure`: a non-finite loss, a checkpoint that could not be written;
  or a full disk): `PROG: failed: Type: message`, `EXIT_RUNTIME` (1);
- anything else is a bug of ours: `PROG: internal error: Type: message (...)`, exit 1, with
  how to get the traceback;
- `--verbosity=1` (`-v 1`) or `EPOCH_JAX_DEBUG=1` prints the traceback of every error first;
- drops the INFO lines of third-party libraries (`QuietThirdPartyInfo`: orbax's checkpoint
  manager chatter, JAX's "Unable to initialize backend 'tpu'" probe, matplotlib's font cache)
  and repeats of their warnings; epoch_jax's own log lines and every warning stay.

Library code raises the `epoch_jax.runtime.errors` types and never exits; only the entry points call
`run_cli`.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import sys
import sysconfig
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from absl import flags as absl_flags
from absl import logging as absl_logging

from epoch_jax.runtime import errors
from epoch_jax.runtime.errors import EXIT_RUNTIME, EXIT_USER, UserError

__all__ = ["EXIT_RUNTIME", "EXIT_USER", "UserError", "classify", "run_cli"]

DEBUG_ENV = "EPOCH_JAX_DEBUG"
FLAGS_HINT = "(--help lists the flags)"
_DISK_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)

_PACKAGE_DIR = Path(__file__).resolve().parents[1]  # epoch_jax/
# Where third-party code lives: site-packages and the standard library.
_LIBRARY_DIRS = tuple(
    {str(Path(p).resolve()) for k, p in sysconfig.get_paths().items() if k.endswith("lib")}
)


# ----------------------------------------------------------------------------- logging
def is_third_party(path: str) -> bool:
    """Whether a source file belongs to an installed library (not epoch_jax, not a script)."""
    resolved = os.path.realpath(path) if path else ""
    if resolved.startswith(str(_PACKAGE_DIR) + os.sep):
        return False
    return (
        f"{os.sep}site-packages{os.sep}" in resolved
        or f"{os.sep}dist-packages{os.sep}" in resolved
        or resolved.startswith(_LIBRARY_DIRS)
    )


class QuietThirdPartyInfo(logging.Filter):
    """Drop third-party records below WARNING, and third-party warnings already shown once.

    Records are told apart by the file that logged them (absl's logger is shared by every
    library that calls `absl.logging`, so the logger name does not say who logged).
    """

    def __init__(self):
        super().__init__()
        self._seen: set[tuple[str, int, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if not is_third_party(record.pathname):
            return True
        if record.levelno < logging.WARNING:
            return False
        key = (record.pathname, record.lineno, record.getMessage())
        if key in self._seen:
            return False
        self._seen.add(key)
        return True


def install_quiet_logging() -> QuietThirdPartyInfo | None:
    """Put one `QuietThirdPartyInfo` on absl's handler and the root logger's handlers
    (idempotent); nothing in debug mode (`debug_requested`). Returns the filter."""
    if debug_requested():
        return None
    handlers = [*logging.getLogger().handlers, absl_logging.get_absl_handler()]
    quiet = next(
        (f for h in handlers for f in h.filters if isinstance(f, QuietThirdPartyInfo)), None
    )
    quiet = quiet or QuietThirdPartyInfo()
    for handler in handlers:
        if quiet not in handler.filters:
            handler.addFilter(quiet)
    return quiet


def setup_logging() -> None:
    """epoch_jax's INFO lines on stderr (absl's handler, as an absl app has them), the
    third-party ones quiet (`install_quiet_logging`)."""
    # absl's handler formats as an absl app's ("I1220 16:38:48.71 file.py:6] ..."); its
    # flags are not ours (arguments.py parses the command line), so mark them parsed to keep
    # the defaults without its "logging before flag parsing" notice.
    if not absl_flags.FLAGS.is_parsed():
        absl_flags.FLAGS.mark_as_parsed()
    absl_logging.use_absl_handler()
    absl_logging.set_verbosity(absl_logging.INFO)
    absl_logging.set_stderrthreshold(absl_logging.INFO)
    install_quiet_logging()


# ----------------------------------------------------------------------------- errors
def debug_requested(argv: Sequence[str] | None = None) -> bool:
    """`EPOCH_JAX_DEBUG` set (not "" / "0"), or `--verbosity` / `-v` >= 1 on the command line
    (`argv`, default `sys.argv[1:]`)."""
    if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
        return True
    args = list(sys.argv[1:] if argv is None else argv)
    for i, arg in enumerate(args):
        name, eq, value = arg.partition("=")
        if name in ("--verbosity", "-v"):
            value = value if eq else (args[i + 1] if i + 1 < len(args) else "")
            try:
                if int(value) >= 1:
                    return True
            except ValueError:
                pass
    return False


def classify(err: BaseException) -> int:
    """The exit status of `err`, from its type alone (`epoch_jax.runtime.errors`).

    `EXIT_USER` only for the user's errors (`UserError` and its family: bad flags, configs,
    inputs and files, missing datasets and checkpoints). `EXIT_RUNTIME` for a `RunFailure`
    (a non-finite loss, a failed checkpoint write), a full disk, and anything else: a bug
    (`is_bug`).
    """
    if isinstance(err, errors.RunFailure):
        return EXIT_RUNTIME
    if isinstance(err, errors.UserError):
        return err.exit_code
    return EXIT_RUNTIME


def is_bug(err: BaseException) -> bool:
    """Neither the user's error nor a run's failure: an error in epoch_jax itself."""
    if isinstance(err, errors.UserError | errors.RunFailure):
        return False
    return not (isinstance(err, OSError) and err.errno in _DISK_FULL)


def message(err: BaseException) -> str:
    """The text printed for an error (its own message; a usage error adds how to get help)."""
    text = str(err).strip() or type(err).__name__
    if isinstance(err, errors.UsageError):
        text += " " + FLAGS_HINT
    return text


def report(err: BaseException, prog: str, code: int, *, debug: bool = False) -> None:
    """Write `err` to stderr as `PROG: error: message` (a user error), `PROG: failed:
    ErrorType: message` (a runtime failure) or `PROG: internal error: ...` (a bug: how to
    get the traceback), after its traceback if `debug`."""
    if debug:
        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    first = (str(err).strip().splitlines() or [""])[0]
    if is_bug(err):
        hint = "" if debug else f" (a bug in epoch_jax; rerun with {DEBUG_ENV}=1 for the traceback)"
        line = f"internal error: {type(err).__name__}: {first}{hint}"
    elif code == EXIT_USER:
        line = f"error: {message(err)}"
    else:  # the type says what failed (NonFiniteLossError, CheckpointWriteError, OSError)
        line = f"failed: {type(err).__name__}: {message(err)}"
    sys.stderr.write(f"{prog}: {line}\n")
    sys.stderr.flush()


def run_cli(fn: Callable[..., Any], *args, prog: str | None = None, **kwargs) -> Any:
    """`fn(*args, **kwargs)` inside the boundary (module docstring); its result on success.

    Every exception becomes one reported line (`report`) and `SystemExit` with its status
    (`classify`); `SystemExit` and `KeyboardInterrupt` pass through.
    """
    prog = prog or os.path.basename(sys.argv[0]) or "epoch_jax"
    install_quiet_logging()
    try:
        return fn(*args, **kwargs)
    except Exception as err:
        code = classify(err)
        report(err, prog, code, debug=debug_requested())
        raise SystemExit(code) from None


def exit_now(code: int = 0) -> None:
    """End a command whose work is done, written and closed, at once: flush stdout, stderr and
    the logging handlers, then `os._exit(code)`. The interpreter's own shutdown after a run that
    used JAX tears down its runtime and every module, ~1 s of `lift_video`'s 25-30 s on the
    2-core CPU (BENCHMARKS.md, "lift_video's speed"), and does nothing a finished command
    needs. Only for `__main__` blocks and the console script (`commands.console`): never from
    a function a caller may run in its process.
    Under a profiler or a tracer (cProfile, coverage), which write their results at exit, it
    returns and the interpreter ends as usual."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def has_flag(argv: Sequence[str], name: str) -> bool:
    """Whether `argv` (argv[0] the program) gives `--name` (or `-name`), with or without a value."""
    return any(a.lstrip("-").split("=", 1)[0] == name for a in argv[1:] if a.startswith("-"))


def config_override_message(err: BaseException) -> str:
    """The one-line message of ml_collections' error for a `--config.*` override naming no
    field: it raises AttributeError(KeyError("'name'\\nDid you mean ...")), nested."""
    while err.args and isinstance(err.args[0], BaseException):
        err = err.args[0]
    text = err.args[0] if err.args and isinstance(err.args[0], str) else str(err)
    return " ".join(text.split())
