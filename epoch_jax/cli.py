"""The error boundary and the quiet logging that every command shares.

`train.py`, `evaluate.py`, `python -m epoch_jax.demo` and the benchmarks' command lines run
their work through `run_cli`, which:

- prints an error the user can fix (a missing, corrupt, truncated or foreign file, a bad flag
  or config value, the workdir of another model: `classify`) as one short message, without a
  traceback, and exits with `EXIT_USER` (2);
- does the same for a runtime failure (a non-finite loss, a full disk) with `EXIT_RUNTIME` (1);
- lets anything else (a bug) end in its traceback as usual;
- shows the traceback of every error with `--verbosity=1` (absl's flag) or
  `EPOCH_JAX_DEBUG=1`;
- drops the INFO lines of third-party libraries (`QuietThirdPartyInfo`: orbax's checkpoint
  manager chatter, JAX's "Unable to initialize backend 'tpu'" probe, matplotlib's font cache)
  and repeats of their warnings; epoch_jax's own log lines and every warning stay.

Library code raises `UserError` (or the specific errors below) and never exits; only the
entry points call `run_cli`. Exceptions of the training layer are recognised by their module
(imported or not, this module imports nothing of epoch_jax), so the boundary adds no imports.
"""

from __future__ import annotations

import errno
import logging
import os
import sys
import sysconfig
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

EXIT_RUNTIME = 1  # the command ran and failed (non-finite loss, full disk)
EXIT_USER = 2  # the input is wrong: fix it and rerun
DEBUG_ENV = "EPOCH_JAX_DEBUG"
FLAGS_HINT = "Pass --helpshort or --helpfull to see help on flags."

_PACKAGE_DIR = Path(__file__).resolve().parent
# Where third-party code lives: site-packages and the standard library.
_LIBRARY_DIRS = tuple(
    {str(Path(p).resolve()) for k, p in sysconfig.get_paths().items() if k.endswith("lib")}
)


class UserError(Exception):
    """A problem the user can fix (missing data or checkpoint, an unavailable option): its
    message is printed without a traceback and the command exits with `exit_code`."""

    def __init__(self, message: str, exit_code: int = EXIT_USER):
        super().__init__(message)
        self.exit_code = exit_code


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
    handlers = list(logging.getLogger().handlers)
    if "absl.logging" in sys.modules:
        handlers.append(sys.modules["absl.logging"].get_absl_handler())
    quiet = next(
        (f for h in handlers for f in h.filters if isinstance(f, QuietThirdPartyInfo)), None
    )
    quiet = quiet or QuietThirdPartyInfo()
    for handler in handlers:
        if quiet not in handler.filters:
            handler.addFilter(quiet)
    return quiet


# ----------------------------------------------------------------------------- errors
def debug_requested(argv: Sequence[str] | None = None) -> bool:
    """`EPOCH_JAX_DEBUG` set (not "" / "0"), or `--verbosity` / `-v` >= 1 (absl's flag, on
    the command line or parsed)."""
    if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
        return True
    absl_flags = sys.modules.get("absl.flags")
    if absl_flags is not None and absl_flags.FLAGS.is_parsed() and "verbosity" in absl_flags.FLAGS:
        if absl_flags.FLAGS["verbosity"].value >= 1:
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


def _is(err: BaseException, module: str, *names: str) -> bool:
    # Classes of modules this one does not import (a class of a module never imported
    # cannot have been raised).
    mod = sys.modules.get(module)
    return mod is not None and isinstance(err, tuple(getattr(mod, n) for n in names))


def _raised_by_us(err: BaseException) -> bool:
    """The innermost frame of `err` is epoch_jax's or a script's (a check of ours), not a
    library's (numpy, JAX: then a ValueError is a bug of ours)."""
    tb = err.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    return not is_third_party(tb.tb_frame.f_code.co_filename)


def classify(err: BaseException) -> int | None:
    """The exit status of an error reported without a traceback, or None (a bug: traceback).

    `EXIT_USER`: `UserError`, flag errors, `DatasetNotFoundError` / `DatasetFormatError`,
    a missing file or directory, `CheckpointError` (nothing restorable, another model's
    checkpoints), a `ValueError` raised by epoch_jax's own checks (a bad config value, the
    workdir of another model). `EXIT_RUNTIME`: `NonFiniteLossError`, `CheckpointWriteError`,
    a full disk. A `ValueError` from inside a library's Python code is a bug (traceback); one
    from a C function (no frame of its own) counts as raised by its caller.
    """
    if isinstance(err, UserError):
        return err.exit_code
    if _is(err, "absl.flags", "Error"):
        return EXIT_USER
    if _is(err, "epoch_jax.training.loop", "NonFiniteLossError"):
        return EXIT_RUNTIME
    if _is(err, "epoch_jax.run_files", "CheckpointWriteError"):
        return EXIT_RUNTIME
    if _is(err, "epoch_jax.run_files", "CheckpointError"):
        return EXIT_USER
    if isinstance(err, FileNotFoundError | NotADirectoryError | IsADirectoryError):
        return EXIT_USER  # DatasetNotFoundError is a FileNotFoundError
    if isinstance(err, PermissionError):
        return EXIT_USER
    if isinstance(err, OSError):
        return EXIT_RUNTIME if err.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) else None
    if _is(err, "epoch_jax.fileio", "DatasetFormatError"):
        return EXIT_USER
    if isinstance(err, ValueError) and _raised_by_us(err):
        return EXIT_USER
    return None


def message(err: BaseException) -> str:
    """The text printed for a classified error (its own message; a flag error adds help)."""
    text = str(err).strip() or type(err).__name__
    if _is(err, "absl.flags", "Error"):
        text += "\n" + FLAGS_HINT
    return text


def report(err: BaseException, prog: str, code: int, *, debug: bool = False) -> None:
    """Write `err` to stderr as `PROG: error: message` (a user error) or `PROG: failed:
    ErrorType: message` (a runtime failure), after its traceback if `debug`."""
    if debug:
        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    if code == EXIT_USER:
        line = f"error: {message(err)}"
    else:  # the type says what failed (NonFiniteLossError, CheckpointWriteError, OSError)
        line = f"failed: {type(err).__name__}: {message(err)}"
    sys.stderr.write(f"{prog}: {line}\n")
    sys.stderr.flush()


def run_cli(fn: Callable[..., Any], *args, prog: str | None = None, **kwargs) -> Any:
    """`fn(*args, **kwargs)` inside the boundary (module docstring); its result on success.

    A classified error (`classify`) is reported (`report`) and becomes `SystemExit` with its
    status; other exceptions propagate with their traceback. `SystemExit` passes through.
    """
    prog = prog or os.path.basename(sys.argv[0]) or "epoch_jax"
    install_quiet_logging()
    try:
        return fn(*args, **kwargs)
    except Exception as err:
        code = classify(err)
        if code is None:
            raise
        report(err, prog, code, debug=debug_requested())
        raise SystemExit(code) from None


def parse_or_exit(parse: Callable[..., Any], argv: list[str], *args, prog: str) -> Any:
    """A custom absl `flags_parser` inside the boundary: `parse(argv, *args)`; a flag error
    exits with `EXIT_USER` (absl reports errors itself only for its default parser)."""
    return run_cli(parse, argv, *args, prog=prog)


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
