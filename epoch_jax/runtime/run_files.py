"""A training run's files: `WORKDIR/config.json` and the step checkpoints in `WORKDIR/checkpoints/`.

One module for both sides: the training loop writes a run (`write_run_config`, a
`Checkpointer` that saves and moves corrupt steps aside) and readers of a run
(`lifter.load_liftnet`, `end_to_end.load_regnet`, the commands) restore it (`restore_run`:
checksums verified, the run's files left alone), so the format is defined once and a reader
never imports training. It imports no network, loader or training code.

`config.json` is `{"model": name, "config": the resolved config}`, written by process 0 with
an atomic rename.

Checkpoints: step checkpoints of a train state (orbax `CheckpointManager`), verified on
restore. Layout: `DIRECTORY/<step>/{state, meta}`; `meta` is JSON holding the step, a checksum
of every state leaf and the caller's metadata. Restoring always goes through an abstract target
(shapes, dtypes and shardings of a freshly built state), so arrays come back where the live
state puts them and the result is the caller's own pytree type (e.g. a `TrainState` with its
`apply_fn` and `tx`). A checkpoint that fails to load or whose checksums differ (a truncated or
deleted file, a crash while a disk was failing) is reported with a `CorruptCheckpointWarning`,
the previous one is used, and the bad step directory is moved to `DIRECTORY_corrupt/` so the
run can save that step again.

A process killed while orbax writes a step leaves `<step>.orbax-checkpoint-tmp` (never a
half-written `<step>`: the directory is renamed into place once complete), which the step
listing ignores and the next save of that step replaces; `cleanup_tmp=True` also removes
leftovers of steps that are never saved again. A write that fails (a full disk, a lost mount)
raises `CheckpointWriteError` naming the directory, from `save` (orbax finishes one save
before it starts the next), `wait` or `close`; the steps saved before it stay usable
(RELIABILITY.md, benchmarks/kill_resume.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from absl import logging
from jax.experimental import multihost_utils

from epoch_jax.runtime import errors, fileio
from epoch_jax.runtime.errors import ConfigError, MissingFileError


def _orbax():
    """orbax.checkpoint, imported on first use: ~0.4 s of every command's start, which the
    readers of the bundled model and of run metadata never need."""
    import orbax.checkpoint as ocp

    return ocp


CONFIG_FILE = "config.json"  # WORKDIR/config.json
CHECKPOINT_DIR = "checkpoints"  # WORKDIR/checkpoints
DEFAULT_MAX_TO_KEEP = 3


class CorruptCheckpointWarning(UserWarning):
    """A checkpoint could not be restored and an older one was used instead."""


class CheckpointError(errors.UserError, RuntimeError):
    """No checkpoint in the directory could be restored."""


class CheckpointWriteError(errors.RunFailure, CheckpointError):
    """Writing a checkpoint failed (e.g. no space left); earlier checkpoints are intact."""


class Restored(NamedTuple):
    step: int
    state: Any
    metadata: dict


def abstract_like(state: Any) -> Any:
    """The restore target for `state`: `jax.ShapeDtypeStruct`s keeping shapes, dtypes and
    shardings, and the pytree's own node types."""
    return jax.tree.map(_orbax().utils.to_shape_dtype_struct, state)


def _leaf_checksum(x: Any) -> int:
    """A uint32 checksum of the bits of one array."""
    if jax.dtypes.issubdtype(getattr(x, "dtype", None), jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    a = np.ascontiguousarray(np.asarray(x)).reshape(-1)
    if a.dtype == np.bool_:
        words = a.astype(np.uint32)
    else:
        if np.iscomplexobj(a):
            a = np.concatenate([a.real, a.imag])
        unsigned = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint32}[a.dtype.itemsize]
        words = a.view(unsigned).astype(np.uint32)  # 8-byte items become two words
    # Weighting each word by an odd, position-dependent factor makes any single changed word
    # change the sum (odd numbers are invertible mod 2**32) and swapped words almost always;
    # the arithmetic wraps mod 2**32 on purpose.
    weights = 2 * np.arange(words.size, dtype=np.uint32) + 1
    return int(np.sum(words * weights, dtype=np.uint32))


def state_checksums(state: Any) -> list[int]:
    """One uint32 checksum per array leaf of `state` (stored with each checkpoint).

    Computed on the host (no compilation per state structure); a save already copies the
    state to the host, so this adds one more device-to-host copy per checkpoint.
    """
    return [_leaf_checksum(x) for x in jax.tree.leaves(state)]


class Checkpointer:
    """Saves and restores one run's step checkpoints; keeps the newest `max_to_keep`.

    Saves are asynchronous: `save` returns once the arrays are copied to the host (so the
    caller may donate or overwrite them right away) and the files are written in the
    background. Use it as a context manager (or call `close`) so pending writes finish.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        *,
        max_to_keep: int = DEFAULT_MAX_TO_KEEP,
        async_save: bool = True,
        cleanup_tmp: bool = False,
    ):
        """`cleanup_tmp`: delete unfinished step directories (`*.orbax-checkpoint-tmp`, left
        by a killed writer) on opening. Only for the one process that writes this directory
        (the training run): another's in-flight save would be deleted."""
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, received {max_to_keep}")
        self.directory = Path(directory).resolve()
        ocp = _orbax()
        policies = ocp.checkpoint_managers
        options = ocp.CheckpointManagerOptions(
            preservation_policy=policies.LatestN(max_to_keep),
            enable_async_checkpointing=async_save,
            create=True,
            cleanup_tmp_directories=cleanup_tmp,
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "meta")
        )

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def all_steps(self) -> list[int]:
        """Every saved step, ascending (including one still being written)."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        """The newest saved step, or None when there is none."""
        return self._manager.latest_step()

    def save(self, step: int, state: Any, *, metadata: dict | None = None) -> None:
        """Checkpoint `state` as `step` (asynchronously). `metadata` must be JSON-able."""
        latest = self.latest_step()
        if latest is not None and step <= latest:
            raise ValueError(
                f"cannot save step {step}: {self.directory} already holds step {latest} "
                "(steps must increase)"
            )
        meta = {
            "step": int(step),
            "checksums": state_checksums(state),
            "metadata": dict(metadata or {}),
        }
        ocp = _orbax()
        with self._write_errors(f"saving step {step}"):
            saved = self._manager.save(
                int(step),
                args=ocp.args.Composite(
                    state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)
                ),
            )
        if not saved:
            raise RuntimeError(f"orbax declined to save step {step} in {self.directory}")

    def restore(self, abstract_state: Any, step: int | None = None) -> Restored:
        """Restore onto `abstract_state` (a live state or `abstract_like(state)`).

        With `step=None`, the newest checkpoint that loads and verifies; newer ones that do
        not are reported (one `CorruptCheckpointWarning` naming their steps and directories)
        and moved to `DIRECTORY_corrupt/`.
        With an explicit `step`, that checkpoint or an error.

        Raises:
          FileNotFoundError: the directory holds no checkpoint (or not `step`).
          CheckpointError: no checkpoint could be restored; nothing is moved.
        """
        abstract_state = abstract_like(abstract_state)
        return self._restore_newest(lambda s: self._restore_step(abstract_state, s), step, True)

    def restore_untyped(self, step: int | None = None, *, move_aside: bool = True) -> Restored:
        """Restore without a target: the saved tree as nested dicts / lists of host arrays.

        For readers that need a part of the state (inference reads `params`) and cannot
        rebuild the whole of it (the optimizer and the priors depend on the run). The checksums
        are verified as a multiset: a target-less tree orders its leaves by key, not as the
        saved pytree did, but any changed leaf still changes its checksum. Fallback and errors
        as `restore`; `move_aside=False` leaves a corrupt step in place (for readers of a
        directory that a training run owns).
        """
        return self._restore_newest(self._restore_step_untyped, step, move_aside)

    def _restore_newest(self, load, step: int | None, move_aside: bool = True) -> Restored:
        """`load(step)` for `step`, or for the newest step that loads (see `restore`)."""
        self.wait()
        steps = self.all_steps()
        if step is not None:
            if step not in steps:
                raise MissingFileError(
                    f"no checkpoint for step {step} in {self.directory} (it holds {steps})"
                )
            return load(step)
        if not steps:
            raise MissingFileError(f"no checkpoint in {self.directory}")
        failures: list[tuple[int, Exception]] = []
        for candidate in reversed(steps):
            try:
                restored = load(candidate)
            except Exception as err:  # any read, decode or checksum error means "corrupt"
                failures.append((candidate, err))
                continue
            if failures:
                if move_aside:
                    self._move_aside([s for s, _ in failures])
                where = (
                    f"moved the bad one(s) to {self._corrupt_dir()}"
                    if move_aside
                    else ("left the bad one(s) in place")
                )
                warnings.warn(
                    "; ".join(
                        f"checkpoint for step {s} ({self.directory / str(s)}) cannot be restored "
                        f"({type(e).__name__}: {_first_line(e)})"
                        for s, e in failures
                    )
                    + f". Using step {candidate}, the newest intact checkpoint; {where}.",
                    CorruptCheckpointWarning,
                    stacklevel=3,
                )
            return restored
        # Every checkpoint failing usually means the state's structure changed (another
        # model config), not that all files rotted: keep them in place.
        step0, err0 = failures[0]
        raise CheckpointError(
            f"none of the checkpoints {steps} in {self.directory} can be restored onto this "
            f"state; the newest (step {step0}) failed with {type(err0).__name__}: "
            f"{_first_line(err0)}. If the model config changed, train in a new workdir."
        ) from err0

    def _restore_step_untyped(self, step: int) -> Restored:
        ocp = _orbax()
        out = self._manager.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore()),
        )
        meta = self._check_meta(out.meta, step)
        if sorted(state_checksums(out.state)) != sorted(meta.get("checksums") or []):
            raise CheckpointError(f"the state of step {step} does not match its checksums")
        return Restored(step=step, state=out.state, metadata=meta.get("metadata", {}))

    @staticmethod
    def _check_meta(meta: Any, step: int) -> dict:
        if not isinstance(meta, dict) or meta.get("step") != step:
            raise CheckpointError(f"metadata of step {step} is missing or names another step")
        return meta

    def _restore_step(self, abstract_state: Any, step: int) -> Restored:
        ocp = _orbax()
        out = self._manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore()
            ),
        )
        meta = self._check_meta(out.meta, step)
        if state_checksums(out.state) != meta.get("checksums"):
            raise CheckpointError(f"the state of step {step} does not match its checksums")
        return Restored(step=step, state=out.state, metadata=meta.get("metadata", {}))

    def _corrupt_dir(self) -> Path:
        return self.directory.with_name(self.directory.name + "_corrupt")

    def _move_aside(self, steps: list[int]) -> None:
        self.wait()
        if jax.process_index() == 0:
            for step in steps:
                src = self.directory / str(step)
                if not src.exists():
                    continue
                dest = self._corrupt_dir() / str(step)
                n = 1
                while dest.exists():
                    dest = self._corrupt_dir() / f"{step}.{n}"
                    n += 1
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(src, dest)
        # The other processes must list the steps only once process 0 has moved them; else
        # they keep the bad step and disagree with process 0 on the next save.
        _sync_processes(f"epoch_jax checkpoints move_aside {steps}")
        self._manager.reload()

    def wait(self) -> None:
        """Block until pending asynchronous saves are on disk (`CheckpointWriteError` if one
        failed)."""
        with self._write_errors("finishing a save"):
            self._manager.wait_until_finished()

    def close(self) -> None:
        """Finish pending saves and release the manager."""
        try:
            self.wait()
        except BaseException:
            with contextlib.suppress(Exception):  # keep the write error, not a close error
                self._manager.close()
            raise
        self._manager.close()

    @contextlib.contextmanager
    def _write_errors(self, what: str):
        """Re-raise a failed (possibly earlier, asynchronous) write as `CheckpointWriteError`
        in this module's words; orbax's own report is chained."""
        try:
            yield
        except CheckpointError:
            raise
        except Exception as err:
            # The step directories on disk: the manager may be in no state to answer.
            complete = _step_dirs(self.directory)
            resume = (
                f"the complete checkpoints are {complete}; once there is room, rerunning the "
                f"same command resumes from step {complete[-1]}"
                if complete
                else "no checkpoint is complete; once there is room, a rerun starts over"
            )
            raise CheckpointWriteError(
                f"writing a checkpoint in {self.directory} failed while {what} "
                f"({type(err).__name__}: {_first_line(err)}). Is the disk full? {resume}."
            ) from err


# ----------------------------------------------------------------------------- config.json
def read_run_config(workdir: str | os.PathLike) -> dict | None:
    """`{"model": name, "config": {...}}` from `WORKDIR/config.json`, or None if absent."""
    path = Path(workdir) / CONFIG_FILE
    if not path.exists():
        return None
    # Invalid JSON (a torn write, a bad edit): a DatasetFormatError (a ValueError) naming it.
    run = fileio.read_json(path, hint="fix or delete it")
    if not isinstance(run, dict):
        raise fileio.DatasetFormatError(
            path, "<file>", f'expected a JSON object {{"model", "config"}}, got {run!r:.80}'
        )
    return run


def write_run_config(workdir: str | os.PathLike, model: str, config, *, write: bool = True) -> None:
    """Write the resolved config; refuse a workdir that holds a run of another model.

    `write=False` only checks (processes other than 0)."""
    workdir = Path(workdir)
    new = json.loads(config.to_json_best_effort())
    old = read_run_config(workdir)
    if old is not None:
        if old.get("model") != model:
            raise ConfigError(
                f"{workdir} holds a run of model {old.get('model')!r} ({workdir / CONFIG_FILE}), "
                f"not {model!r}: refusing to resume it. Pass another --workdir (or delete that "
                "directory to start over)."
            )
        changed = _changed_fields(old.get("config", {}), new)
        if changed and write:
            logging.warning("config changed since the last run in %s: %s", workdir, changed)
    if not write:
        return
    tmp = workdir / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps({"model": model, "config": new}, indent=2, sort_keys=True) + "\n")
    tmp.replace(workdir / CONFIG_FILE)


def _changed_fields(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _changed_fields(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


# ----------------------------------------------------------------------------- readers
def checkpoint_steps(workdir: str | os.PathLike) -> list[int]:
    """The steps of `workdir`'s complete checkpoint directories (`checkpoints/<step>/`),
    ascending, without opening them; [] when there is none (an unfinished
    `<step>.orbax-checkpoint-tmp` does not count)."""
    directory = Path(workdir) / CHECKPOINT_DIR
    return _step_dirs(directory) if directory.is_dir() else []


def _step_dirs(directory: Path) -> list[int]:
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit())


def restore_run(
    workdir: str | os.PathLike, model: str, step: int | None = None
) -> tuple[dict, Restored]:
    """A reader's restore of a training run (`load_liftnet`, `load_regnet`).

    `workdir/config.json` must name `model`; the newest (or `step`) checkpoint of
    `workdir/checkpoints/` is restored without a target (`Checkpointer.restore_untyped`:
    checksums verified, a corrupt newest step skipped with a warning, the run's files left
    alone) and its metadata must not name another model.

    Returns:
      (the run's config.json as a dict, `Restored` with the state as nested dicts).
    Raises:
      FileNotFoundError: no config.json, no checkpoints (or not `step`).
      ValueError: the run or its checkpoints are of another model.
      CheckpointError: no checkpoint could be restored.
    """
    workdir = Path(workdir)
    run = read_run_config(workdir)
    if run is None:
        raise MissingFileError(f"{workdir / CONFIG_FILE}: no run config in this workdir")
    if run.get("model") != model:
        raise ConfigError(f"{workdir} holds a run of model {run.get('model')!r}, not {model!r}")
    ckpt_dir = (workdir / CHECKPOINT_DIR).resolve()
    if not ckpt_dir.is_dir():  # Checkpointer would create it
        raise MissingFileError(f"{ckpt_dir}: no checkpoints in this workdir")
    with Checkpointer(ckpt_dir, async_save=False) as ckpt:
        restored = ckpt.restore_untyped(step, move_aside=False)  # the run owns the directory
    saved = restored.metadata.get("model", model)
    if saved != model:
        raise ValueError(f"{ckpt_dir} holds checkpoints of model {saved!r}, not {model!r}")
    return run, restored


def _sync_processes(name: str) -> None:
    """A barrier of every process of the job (nothing to wait for with one process)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def _first_line(err: Exception, limit: int = 300) -> str:
    """The first line of an error, its middle elided past `limit` characters (tensorstore
    puts the OS error, e.g. "File too large", at the end of a long line)."""
    text = str(err).strip()
    if not text:
        return repr(err)
    line = text.splitlines()[0]
    if len(line) <= limit:
        return line
    return line[: limit // 2] + " ... " + line[-(limit // 2) :]
