"""Kill -9 and corrupt-file campaign against real `train.py` processes; prints one JSON object.

    .venv/bin/python benchmarks/kill_resume.py --cache         # the full campaign
    .venv/bin/python benchmarks/kill_resume.py --quick         # 3 kills, 2 corruptions

`--cache` shares one persistent compilation cache between the ~55 training processes (the
reference compiles and fills it; ~4x less CPU); without it every process compiles.

Every trial trains the flow prior (`train.py --model=flow`, the `tiny` preset of
`configs/flow.py` on a small synthetic set, `CAMPAIGN_OVERRIDES`) in a subprocess, breaks it,
reruns the same command, and compares the result with one uninterrupted run bit for bit:
the metrics.jsonl records (minus their timing fields), the checksums of every retained
checkpoint, every array of the final checkpoint (restored by `run_files`), the
frozen prior `flow_prior.npz` and its summary. "Nothing lost" means all of them are equal and
no temporary checkpoint directory is left behind.

Ways to break a run:
- `KILL_POINTS`: the run sends itself SIGKILL at a chosen step and place (after a metrics
  record, inside the evaluation, just before a checkpoint save, while orbax writes the step
  directory: after it is created / before `commit_success.txt` / before or after its rename,
  right after a resume truncated metrics.jsonl, inside `task.finalize`). `install_fault` patches
  those places from the outside (a bootstrap runs `train.py` with `runpy`); nothing in the
  library has a test hook. A SIGKILL is a SIGKILL: no handler, atexit or flush runs.
- `external`: a plain `python train.py` killed with SIGKILL by this script as soon as
  metrics.jsonl has a random number of lines, or a temporary checkpoint directory appears
  (wherever the process happens to be).
- a chained trial: one workdir killed at four points in turn (one kill right after a
  resume), then finished.
- a full disk: a run whose files may not grow past 64 KiB (RLIMIT_FSIZE, writes fail with
  EFBIG; a checkpoint's array file is bigger) must stop with `CheckpointWriteError`, and the
  rerun with room must resume to the same bits.
- `CORRUPTIONS`: a finished run's newest checkpoint damaged on disk (truncated / emptied /
  bit-flipped array data, deleted or garbled metadata, ...), then rerun: the damage must be
  reported (`CorruptCheckpointWarning` on stderr), the bad step moved to
  `checkpoints_corrupt/`, and the run must retrain from the previous one to the same bits.
- `WORKDIR_CORRUPTIONS`: a finished run's workdir damaged elsewhere (a torn last line of
  metrics.jsonl, a garbled or deleted config.json, the checkpoints deleted, a stale temporary
  step directory, every checkpoint bad): the rerun must recover to the same bits or refuse
  with a clear error that deletes nothing, as listed there.

Output keys: `kill_points` (distinct (place, step) pairs survived), `kills`, `kills_survived`,
`corruptions`, `corruptions_survived` (`corruptions_reported` for the all-bad case),
`trials` (one record per trial), `failures` (the trials that lost something), timings.

`tests/test_fault_injection.py` uses this module's helpers for its CI-sized version.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRAIN_PY = REPO / "train.py"
FAULT_ENV = "EPOCH_JAX_FAULT"  # "<place>@<step>", read by `install_fault` in the child
FAULT_LOG_ENV = "EPOCH_JAX_FAULT_LOG"  # file where the child notes where it killed itself
FSIZE_ENV = "EPOCH_JAX_FSIZE_LIMIT"  # bytes no file of the child may grow past ("disk full")
TMP_MARK = ".orbax-checkpoint-tmp"  # orbax's suffix of a step directory being written
TIMING_KEYS = ("wall_time", "steps_per_s", "samples_per_s")  # differ run to run by nature

# place -> what the run is doing when it sends itself SIGKILL.
KILL_POINTS = {
    "after_record": "right after metrics.jsonl received the train record of the step",
    "in_eval": "inside task.evaluate at the step (its train record written, val not)",
    "before_save": "at Checkpointer.save of the step (eval record written, nothing saved)",
    "ckpt_tmp_created": "orbax created the step's temporary directory, no data in it",
    "ckpt_before_commit": "all files of the step written, before commit_success.txt + rename",
    "ckpt_before_rename": "commit_success.txt written, before the rename to the step name",
    "ckpt_after_rename": "the step directory renamed into place, before anything else",
    "after_resume": "a resumed run, right after it truncated metrics.jsonl",
    "in_finalize": "at task.finalize, after the last checkpoint (no flow_prior.npz yet)",
}
# Places that happen only at checkpoint steps.
CKPT_POINTS = (
    "before_save",
    "ckpt_tmp_created",
    "ckpt_before_commit",
    "ckpt_before_rename",
    "ckpt_after_rename",
)
EVAL_POINTS = ("in_eval",)

# The flow's tiny preset on 256 synthetic poses (8 steps per epoch: the runs cross epochs),
# a checkpoint every 4 steps, 2 kept, so saves also delete old steps.
CAMPAIGN_OVERRIDES = {
    "train.steps": 24,
    "train.log_every": 1,
    "train.eval_every": 8,
    "train.ckpt_every": 4,
    "train.keep_checkpoints": 2,
}
NUM_TRAIN, NUM_VAL = 256, 64

_CONFIG_FILE = '''"""configs/flow.py:tiny on a small synthetic set (benchmarks/kill_resume.py)."""

import importlib.util

_SPEC = importlib.util.spec_from_file_location("flow_config", {flow_config!r})


def get_config(arg=None):
    module = importlib.util.module_from_spec(_SPEC)
    _SPEC.loader.exec_module(module)
    config = module.get_config("tiny")
    config.data.num_train = {num_train}
    config.data.num_val = {num_val}
    config.train.keep_checkpoints = 3  # a field, so --config.train.keep_checkpoints=N works
    return config
'''

# Runs train.py as `python train.py` would (sys.argv, sys.path[0]) after `install_fault`.
_BOOTSTRAP = """
import importlib.util, runpy, sys
spec = importlib.util.spec_from_file_location("kill_resume_hook", sys.argv[1])
hook = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hook)
sys.argv = sys.argv[2:]
sys.path[0] = hook.os.path.dirname(hook.os.path.abspath(sys.argv[0]))
hook.install_fault()
runpy.run_path(sys.argv[0], run_name="__main__")
"""


# ----------------------------------------------------------------------------- the child side
def install_fault(spec: str | None = None) -> None:
    """Patch the library so this process SIGKILLs itself at `spec` = "<place>@<step>"
    (default: the `EPOCH_JAX_FAULT` variable). Runs in the training process, before train.py."""
    limit = os.environ.get(FSIZE_ENV)
    if limit:
        import resource

        # Writes past the limit fail with EFBIG (Python ignores SIGXFSZ), as on a full disk.
        resource.setrlimit(resource.RLIMIT_FSIZE, (int(limit), int(limit)))
    spec = os.environ.get(FAULT_ENV, "") if spec is None else spec
    if not spec:
        return
    place, _, step_text = spec.partition("@")
    if place not in KILL_POINTS:
        raise ValueError(
            f"{FAULT_ENV}: unknown place {place!r}; expected one of {list(KILL_POINTS)}"
        )
    step = int(step_text)

    def die(note: str) -> None:
        log = os.environ.get(FAULT_LOG_ENV)
        if log:
            with open(log, "a") as f:
                f.write(json.dumps({"fault": spec, "note": note}) + "\n")
                f.flush()
                os.fsync(f.fileno())
        os.kill(os.getpid(), signal.SIGKILL)

    from orbax.checkpoint._src.path import async_path, atomicity

    from epoch_jax import run_files
    from epoch_jax.training import metrics_log, registry

    def is_step_tmp(path) -> bool:
        return str(getattr(path, "name", path)).startswith(f"{step}{TMP_MARK}")

    if place == "after_record":
        write = metrics_log.MetricsWriter.write

        def patched_write(self, record):
            write(self, record)
            if record.get("split") == "train" and record.get("step") == step:
                die(f"train record of step {step} written")

        metrics_log.MetricsWriter.write = patched_write
    elif place == "after_resume":
        truncate = metrics_log.MetricsWriter.truncate_after

        def patched_truncate(self, start):
            dropped = truncate(self, start)
            if start == step:
                die(f"resumed at step {start}, dropped {dropped} records")
            return dropped

        metrics_log.MetricsWriter.truncate_after = patched_truncate
    elif place == "before_save":
        save = run_files.Checkpointer.save

        def patched_save(self, at, state, **kwargs):
            if at == step:
                die(f"Checkpointer.save({at}) called")
            return save(self, at, state, **kwargs)

        run_files.Checkpointer.save = patched_save
    elif place in ("in_eval", "in_finalize"):
        get_task = registry.get_task

        def patched_get_task(name):
            task = get_task(name)
            if place == "in_eval":
                evaluate = task.evaluate

                def patched_evaluate(state, data, config):
                    if int(state.step) == step:
                        die(f"evaluate at step {step}")
                    return evaluate(state, data, config)

                task.evaluate = patched_evaluate
            else:
                finalize = task.finalize

                def patched_finalize(state, *args):
                    if int(state.step) == step:
                        die(f"finalize at step {step}")
                    return finalize(state, *args)

                task.finalize = patched_finalize
            return task

        registry.get_task = patched_get_task
    elif place == "ckpt_tmp_created":
        cls = atomicity.AtomicRenameTemporaryPath
        create = cls.create

        async def patched_create(self):
            path = await create(self)
            if is_step_tmp(self.get()):
                die(f"created {self.get()}")
            return path

        cls.create = patched_create
    elif place == "ckpt_before_commit":
        cls = atomicity.AtomicRenameTemporaryPath
        finalize = cls.finalize

        async def patched_finalize(self):
            if is_step_tmp(self.get()):
                count = sum(len(files) for _, _, files in os.walk(str(self.get())))
                die(f"before commit of {self.get()} holding {count} files")
            return await finalize(self)

        cls.finalize = patched_finalize
    else:  # ckpt_before_rename, ckpt_after_rename
        rename = async_path.rename

        async def patched_rename(src, dst):
            if is_step_tmp(src) and place == "ckpt_before_rename":
                die(f"before rename {src} -> {dst}")
            out = await rename(src, dst)
            if is_step_tmp(src):
                die(f"after rename {src} -> {dst}")
            return out

        async_path.rename = patched_rename


# ----------------------------------------------------------------------------- the parent side
def write_config(directory: Path, *, num_train: int = NUM_TRAIN, num_val: int = NUM_VAL) -> Path:
    """A config file: configs/flow.py's `tiny` preset with a small synthetic set."""
    path = Path(directory) / "flow_small.py"
    path.write_text(
        _CONFIG_FILE.format(
            flow_config=str(REPO / "configs" / "flow.py"), num_train=num_train, num_val=num_val
        )
    )
    return path


def child_env(cache_dir: str | os.PathLike | None = None, hash_seed: int = 0) -> dict[str, str]:
    """The environment of a training process: CPU, one device, no inherited XLA flags (the
    test suite's fake devices), Python hash seed `hash_seed` (the campaign gives every process
    another one: results must not depend on it); optionally a compilation cache."""
    drop = ("XLA_FLAGS", FAULT_ENV, FAULT_LOG_ENV, FSIZE_ENV)
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(JAX_PLATFORMS="cpu", PYTHONHASHSEED=str(hash_seed))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir is not None:
        env.update(
            JAX_COMPILATION_CACHE_DIR=str(cache_dir),
            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
            JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1",
        )
    return env


def train_args(workdir, config_path, overrides: dict | None = None) -> list[str]:
    """train.py's arguments for the flow with `config_path` and `--config.<k>=<v>` overrides."""
    args = ["--model=flow", f"--config={config_path}", f"--workdir={workdir}"]
    args += [f"--config.{k}={v}" for k, v in (overrides or {}).items()]
    return args


def run_train(
    args: list[str],
    env: dict[str, str],
    *,
    fault: str | None = None,
    fault_log: str | os.PathLike | None = None,
    fsize_limit: int | None = None,
    timeout: float = 300.0,
) -> subprocess.CompletedProcess:
    """Run train.py with `args`; with `fault` ("<place>@<step>") or `fsize_limit` (bytes)
    through the bootstrap that installs them. Returns the CompletedProcess (returncode -9:
    it killed itself)."""
    env = dict(env)
    if fsize_limit:
        env[FSIZE_ENV] = str(int(fsize_limit))
    if fault or fsize_limit:
        env[FAULT_ENV] = fault or ""
        if fault_log:
            env[FAULT_LOG_ENV] = str(fault_log)
        cmd = [sys.executable, "-c", _BOOTSTRAP, str(Path(__file__).resolve()), str(TRAIN_PY)]
    else:
        cmd = [sys.executable, str(TRAIN_PY)]
    return subprocess.run(
        cmd + args, env=env, capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


def run_and_kill_when(
    args: list[str], env: dict[str, str], ready, *, poll_s: float = 0.0005, timeout: float = 300.0
) -> tuple[int, bool]:
    """Run a plain train.py and SIGKILL it as soon as `ready()` is true (polled). Returns
    (returncode, killed): killed is False when the run ended first."""
    proc = subprocess.Popen(
        [sys.executable, str(TRAIN_PY), *args],
        env=env,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout
    killed = False
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if ready():
                proc.send_signal(signal.SIGKILL)
                killed = True
                break
            time.sleep(poll_s)
    finally:
        if proc.poll() is None and not killed:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    return proc.returncode, killed


def metric_lines(workdir: Path) -> int:
    path = Path(workdir) / "metrics.jsonl"
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def tmp_dirs(workdir: Path) -> list[str]:
    """Step directories orbax has not finished (left behind by a kill)."""
    ckpt = Path(workdir) / "checkpoints"
    return sorted(p.name for p in ckpt.glob(f"*{TMP_MARK}*")) if ckpt.is_dir() else []


def workdir_state(workdir: Path) -> dict:
    """What a workdir holds: finished checkpoint steps, temporary and corrupt step dirs, the
    steps of its metrics records."""
    workdir = Path(workdir)
    ckpt = workdir / "checkpoints"
    steps = sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit()) if ckpt.is_dir() else []
    corrupt = workdir / "checkpoints_corrupt"
    return {
        "checkpoints": steps,
        "tmp": tmp_dirs(workdir),
        "corrupt": sorted(p.name for p in corrupt.iterdir()) if corrupt.is_dir() else [],
        "records": [r["step"] for r in read_records(workdir)],
    }


def read_records(workdir: Path) -> list[dict]:
    """metrics.jsonl's records; a line that is not JSON becomes {"step": None, "bad": line}."""
    path = Path(workdir) / "metrics.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                out.append({"step": None, "bad": line})
    return out


def _meta(step_dir: Path) -> dict:
    return json.loads((step_dir / "meta" / "metadata").read_text())


def abstract_state(config_path: str | os.PathLike):
    """The restore target of the flow's train state for `config_path`, as
    `jax.ShapeDtypeStruct`s (built for real, once per file: `init_state` needs data)."""
    return _abstract_state(str(config_path))


@functools.cache
def _abstract_state(config_path: str):
    import jax

    from epoch_jax import run_files
    from epoch_jax.training import flow_task

    spec = importlib.util.spec_from_file_location("campaign_config", config_path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config = module.get_config()
    task = flow_task.FlowTask()
    train, _ = task.load_data(config)
    init_key, _ = jax.random.split(jax.random.key(config.seed))
    state, _ = task.init_state(config, init_key, train)
    return run_files.abstract_like(state)


def compare_runs(reference: Path, workdir: Path, config_path: str | os.PathLike) -> list[str]:
    """Differences between a finished run and the uninterrupted reference (empty: equal).

    Compares the metrics records without `TIMING_KEYS`, the retained checkpoint steps (extra
    steps older than the reference's are allowed, see the code) and their checksums, every
    array of the final checkpoint (both restored and verified by
    `run_files.Checkpointer` onto the flow state of `config_path`),
    `flow_prior.npz` / `flow_prior.json` / `config.json`, and that no temporary step directory
    is left."""
    import jax
    import numpy as np

    from epoch_jax import run_files

    reference, workdir = Path(reference), Path(workdir)
    diffs = []

    def strip(records):
        return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in records]

    ref_records, records = strip(read_records(reference)), strip(read_records(workdir))
    if records != ref_records:
        first = next(
            (i for i, (a, b) in enumerate(zip(records, ref_records)) if a != b),
            min(len(records), len(ref_records)),
        )
        diffs.append(
            f"metrics.jsonl: {len(records)} records vs {len(ref_records)}, first difference "
            f"at record {first}: {records[first : first + 1]} vs {ref_records[first : first + 1]}"
        )
    ref_state, state = workdir_state(reference), workdir_state(workdir)
    missing = sorted(set(ref_state["checkpoints"]) - set(state["checkpoints"]))
    extra = sorted(set(state["checkpoints"]) - set(ref_state["checkpoints"]))
    # Older extra steps are allowed: a kill between a save's rename and orbax's deletion of
    # the oldest step keeps one more than keep_checkpoints until the next save (none, when
    # that save was the last); nothing is lost.
    if missing or any(e > min(ref_state["checkpoints"], default=0) for e in extra):
        diffs.append(f"checkpoint steps {state['checkpoints']} vs {ref_state['checkpoints']}")
    if state["tmp"]:
        diffs.append(f"temporary checkpoint directories left: {state['tmp']}")
    for step in sorted(set(state["checkpoints"]) & set(ref_state["checkpoints"])):
        a = _meta(workdir / "checkpoints" / str(step))["checksums"]
        b = _meta(reference / "checkpoints" / str(step))["checksums"]
        if a != b:
            diffs.append(f"checkpoint {step}: state checksums differ")
    if ref_state["checkpoints"] and state["checkpoints"]:
        last = ref_state["checkpoints"][-1]
        target = abstract_state(config_path)
        try:
            restored = []
            for run in (reference, workdir):
                with run_files.Checkpointer(run / "checkpoints") as ckpt:
                    restored.append(ckpt.restore(target, step=last).state)
        except Exception as err:  # reported as a difference, not a crash of the campaign
            diffs.append(f"checkpoint {last} does not restore: {type(err).__name__}: {err}")
        else:
            flat_ref = jax.tree_util.tree_flatten_with_path(restored[0])[0]
            flat = jax.tree_util.tree_flatten_with_path(restored[1])[0]
            if [p for p, _ in flat] != [p for p, _ in flat_ref]:
                diffs.append(f"checkpoint {last}: another pytree structure")
            for (path, x), (_, y) in zip(flat, flat_ref):
                x, y = np.asarray(x), np.asarray(y)
                if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                    diffs.append(f"checkpoint {last}{jax.tree_util.keystr(path)} differs")
    for name in ("flow_prior.npz",):
        a_path, b_path = workdir / name, reference / name
        if not a_path.exists():
            diffs.append(f"{name} missing")
            continue
        with np.load(a_path) as a, np.load(b_path) as b:
            if sorted(a.files) != sorted(b.files):
                diffs.append(f"{name}: entries {sorted(a.files)} vs {sorted(b.files)}")
            for key in set(a.files) & set(b.files):
                if a[key].dtype != b[key].dtype or a[key].tobytes() != b[key].tobytes():
                    diffs.append(f"{name}[{key}] differs")
    for name in ("flow_prior.json", "config.json"):
        a_path, b_path = workdir / name, reference / name
        if not a_path.exists() or a_path.read_text() != b_path.read_text():
            diffs.append(f"{name} differs or is missing")
    return diffs


# ----------------------------------------------------------------------------- corruptions
def _state_files(step_dir: Path) -> list[Path]:
    return sorted(p for p in (step_dir / "state").rglob("*") if p.is_file())


def _biggest(step_dir: Path) -> Path:
    return max(_state_files(step_dir), key=lambda p: p.stat().st_size)


def _truncate_half(step_dir: Path) -> None:
    f = _biggest(step_dir)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _empty_data(step_dir: Path) -> None:
    _biggest(step_dir).write_bytes(b"")


def _flip_byte(step_dir: Path) -> None:
    f = _biggest(step_dir)
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x40
    f.write_bytes(bytes(data))


def _delete_state_metadata(step_dir: Path) -> None:
    (step_dir / "state" / "_METADATA").unlink()


def _empty_state_metadata(step_dir: Path) -> None:
    (step_dir / "state" / "_METADATA").write_text("")


def _garble_meta(step_dir: Path) -> None:
    (step_dir / "meta" / "metadata").write_text('{"step": 1, "checks')


def _forge_checksum(step_dir: Path) -> None:
    path = step_dir / "meta" / "metadata"
    meta = json.loads(path.read_text())
    meta["checksums"][-1] ^= 1
    path.write_text(json.dumps(meta))


def _delete_meta(step_dir: Path) -> None:
    shutil.rmtree(step_dir / "meta")


def _delete_state(step_dir: Path) -> None:
    shutil.rmtree(step_dir / "state")


def _empty_step_dir(step_dir: Path) -> None:
    for child in step_dir.iterdir():
        shutil.rmtree(child) if child.is_dir() else child.unlink()


def _delete_manifest(step_dir: Path) -> None:
    manifests = [p for p in _state_files(step_dir) if p.name == "manifest.ocdbt"]
    for p in manifests or [_biggest(step_dir)]:
        p.unlink()


def _delete_checkpoint_metadata(step_dir: Path) -> None:
    (step_dir / "_CHECKPOINT_METADATA").unlink()


# name -> damage done to the newest checkpoint's step directory. Expected: reported
# (CorruptCheckpointWarning), moved to checkpoints_corrupt/, the previous step retrained;
# except for `HARMLESS` damage, which leaves the state intact (its checksums verify), so the
# damaged step itself must be used.
CORRUPTIONS = {
    "truncate_array_data_half": _truncate_half,
    "empty_array_data": _empty_data,
    "flip_one_byte_of_array_data": _flip_byte,
    "delete_state_METADATA": _delete_state_metadata,
    "empty_state_METADATA": _empty_state_metadata,
    "garble_meta_json": _garble_meta,
    "forge_a_checksum": _forge_checksum,
    "delete_meta_item": _delete_meta,
    "delete_state_item": _delete_state,
    "empty_step_directory": _empty_step_dir,
    "delete_ocdbt_manifest": _delete_manifest,
    "delete_CHECKPOINT_METADATA": _delete_checkpoint_metadata,
}
HARMLESS = ("delete_CHECKPOINT_METADATA",)  # orbax's step metadata: not needed to restore
# Trials that fail for a reason outside this benchmark's files, with the test that says so.
KNOWN_ISSUES: dict[str, str] = {}


def _torn_metrics_line(workdir: Path) -> None:
    # What a full disk leaves: the last append cut short, no newline.
    path = workdir / "metrics.jsonl"
    data = path.read_bytes()
    last = data.rstrip(b"\n").rfind(b"\n") + 1
    path.write_bytes(data[: last + (len(data) - last) // 2])


def _garble_config_json(workdir: Path) -> None:
    (workdir / "config.json").write_text('{"model": "flow", "conf')


def _delete_config_json(workdir: Path) -> None:
    (workdir / "config.json").unlink()


def _delete_checkpoints_dir(workdir: Path) -> None:
    shutil.rmtree(workdir / "checkpoints")


def _stale_tmp_dir(workdir: Path) -> None:
    # A step directory orbax never finished, of a step this config never saves again.
    stale = workdir / "checkpoints" / f"99{TMP_MARK}" / "state"
    stale.mkdir(parents=True)
    (stale / "_METADATA").write_text("{")


def _all_checkpoints_bad(workdir: Path) -> None:
    for step_dir in (workdir / "checkpoints").iterdir():
        if step_dir.name.isdigit():
            _delete_state_metadata(step_dir)


# name -> (damage to a finished run's workdir, expected outcome of the rerun):
# "recover": the same bits as the reference; "refuse": a clear error and nothing deleted.
WORKDIR_CORRUPTIONS = {
    "torn_last_metrics_line": (_torn_metrics_line, "recover"),
    "garble_config_json": (_garble_config_json, "refuse"),
    "delete_config_json": (_delete_config_json, "recover"),
    "delete_checkpoints_dir": (_delete_checkpoints_dir, "recover"),
    "stale_tmp_dir": (_stale_tmp_dir, "recover"),
    "every_checkpoint_bad": (_all_checkpoints_bad, "refuse"),
}
REFUSALS = {  # what the refusing rerun must say
    "garble_config_json": "is not valid JSON",
    "every_checkpoint_bad": "none of the checkpoints",
}


# ----------------------------------------------------------------------------- the campaign
class Campaign:
    """Trials against one uninterrupted reference run (all in `root`)."""

    def __init__(self, root: Path, overrides: dict, *, cache_dir=None, log=print):
        self.root = Path(root)
        self.config = write_config(self.root)
        self.overrides = dict(overrides)
        self.cache_dir = cache_dir
        self.processes = 0  # training processes started (each gets its own hash seed)
        self.log = log
        self.reference = self.root / "reference"
        self.trials: list[dict] = []
        steps, every = int(overrides["train.steps"]), int(overrides["train.ckpt_every"])
        self.steps = steps
        self.ckpt_steps = sorted({*range(every, steps + 1, every), steps})
        eval_every = int(overrides.get("train.eval_every", 0))
        self.eval_steps = sorted({*range(eval_every, steps + 1, eval_every or steps), steps})

    def args(self, workdir: Path) -> list[str]:
        return train_args(workdir, self.config, self.overrides)

    @property
    def env(self) -> dict[str, str]:
        """A fresh process's environment (another Python hash seed each time)."""
        self.processes += 1
        return child_env(self.cache_dir, hash_seed=self.processes)

    def run_reference(self) -> float:
        t0 = time.perf_counter()
        proc = run_train(self.args(self.reference), self.env)
        if proc.returncode != 0:
            raise RuntimeError(f"the reference run failed:\n{proc.stderr[-4000:]}")
        return time.perf_counter() - t0

    def _finish(self, trial: dict, workdir: Path) -> dict:
        """Rerun to the end without faults and compare with the reference."""
        before = workdir_state(workdir)
        proc = run_train(self.args(workdir), self.env)
        trial["after_kill"] = before
        trial["resume_rc"] = proc.returncode
        trial["resume_reported"] = _reported_lines(proc.stderr)
        trial["diffs"] = trial.pop("pre_diffs", []) + (
            compare_runs(self.reference, workdir, self.config)
            if proc.returncode == 0
            else [f"resume failed: {proc.stderr[-2000:]}"]
        )
        expected = before["checkpoints"][-1] if before["checkpoints"] else None
        trial["resumed_from"] = resumed_from(proc.stderr)
        if trial["resumed_from"] != expected:
            trial["diffs"].append(
                f"resumed from step {trial['resumed_from']}, not from the newest complete "
                f"checkpoint {expected}"
            )
        trial["nothing_lost"] = not trial["diffs"]
        self.trials.append(trial)
        self.log(json.dumps({k: trial[k] for k in trial if k != "after_kill"})[:400])
        return trial

    def kill_trial(self, place: str, step: int) -> dict:
        workdir = self.root / f"kill_{place}_{step}"
        fault_log = self.root / f"kill_{place}_{step}.log"
        args = self.args(workdir)
        if place == "after_resume":
            # A first run killed as orbax starts the next checkpoint (so `step` is complete:
            # orbax finishes one save before it starts another); the killed run is then a
            # resume from `step`.
            every = int(self.overrides["train.ckpt_every"])
            run_train(args, self.env, fault=f"ckpt_tmp_created@{step + every}")
        proc = run_train(args, self.env, fault=f"{place}@{step}", fault_log=fault_log)
        notes = fault_log.read_text().splitlines() if fault_log.exists() else []
        trial = {
            "kind": "kill",
            "place": place,
            "step": step,
            "killed": proc.returncode == -signal.SIGKILL,
            "fault_note": json.loads(notes[-1])["note"] if notes else None,
        }
        if not trial["killed"]:
            trial.update(diffs=[f"not killed (rc {proc.returncode}): {proc.stderr[-1500:]}"])
            trial["nothing_lost"] = False
            self.trials.append(trial)
            return trial
        return self._finish(trial, workdir)

    def external_trial(self, name: str, ready_factory) -> dict:
        workdir = self.root / f"external_{name}"
        rc, killed = run_and_kill_when(self.args(workdir), self.env, ready_factory(workdir))
        trial = {"kind": "external", "place": name, "killed": killed, "rc": rc}
        trial["at_kill"] = workdir_state(workdir)
        return self._finish(trial, workdir)

    def chained_trial(self, faults: list[str]) -> dict:
        workdir = self.root / "chained"
        killed = []
        for fault in faults:
            proc = run_train(self.args(workdir), self.env, fault=fault)
            killed.append(proc.returncode == -signal.SIGKILL)
        trial = {"kind": "chained", "place": "+".join(faults), "killed": all(killed)}
        return self._finish(trial, workdir)

    def corruption_trial(self, name: str, damage) -> dict:
        """Damage the newest checkpoint of a copy of the reference, rerun: reported, moved
        aside, retrained from the previous one to the same bits."""
        workdir = self.root / f"corrupt_{name}"
        shutil.copytree(self.reference, workdir)
        newest = workdir_state(workdir)["checkpoints"][-1]
        damage(workdir / "checkpoints" / str(newest))
        proc = run_train(self.args(workdir), self.env)
        after = workdir_state(workdir)
        diffs = (
            compare_runs(self.reference, workdir, self.config)
            if proc.returncode == 0
            else [f"rerun failed: {proc.stderr[-2000:]}"]
        )
        if name in HARMLESS:
            if resumed_from(proc.stderr) != newest or after["corrupt"]:
                diffs.append(f"the intact step {newest} was not used: {after}")
        else:
            if "CorruptCheckpointWarning" not in proc.stderr:
                diffs.append("no CorruptCheckpointWarning on stderr")
            if after["corrupt"] != [str(newest)]:
                diffs.append(f"checkpoints_corrupt/ holds {after['corrupt']}, not [{newest}]")
        trial = {
            "kind": "corrupt",
            "place": name,
            "damaged_step": newest,
            "resume_rc": proc.returncode,
            "resumed_from": resumed_from(proc.stderr),
            "resume_reported": _reported_lines(proc.stderr),
            "diffs": diffs,
            "nothing_lost": not diffs,
        }
        self.trials.append(trial)
        self.log(json.dumps(trial)[:400])
        return trial

    def workdir_corruption_trial(self, name: str) -> dict:
        """Damage a copy of the finished reference (`WORKDIR_CORRUPTIONS`), rerun."""
        damage, expected = WORKDIR_CORRUPTIONS[name]
        workdir = self.root / f"corrupt_{name}"
        shutil.copytree(self.reference, workdir)
        damage(workdir)
        before = workdir_state(workdir)
        proc = run_train(self.args(workdir), self.env)
        after = workdir_state(workdir)
        if expected == "refuse":
            diffs = []
            if proc.returncode == 0 or REFUSALS[name] not in proc.stderr:
                diffs.append(f"expected a refusal saying {REFUSALS[name]!r}: {proc.stderr[-1500:]}")
            if after["checkpoints"] != before["checkpoints"] or after["corrupt"]:
                diffs.append(f"checkpoints changed: {before} -> {after}")
        else:
            diffs = (
                compare_runs(self.reference, workdir, self.config)
                if proc.returncode == 0
                else [f"rerun failed: {_last_error(proc.stderr)}"]
            )
        trial = {
            "kind": "corrupt",
            "place": name,
            "expected": expected,
            "resume_rc": proc.returncode,
            "resume_reported": _reported_lines(proc.stderr),
            "diffs": diffs,
            "nothing_lost": not diffs,
        }
        self.trials.append(trial)
        self.log(json.dumps(trial)[:400])
        return trial

    def disk_full_trial(self, limit_bytes: int) -> dict:
        """A run whose files may not grow past `limit_bytes` (RLIMIT_FSIZE: writes fail with
        EFBIG, as on a full disk; the first checkpoint's array file is bigger), then a rerun
        with room: the failed run must stop with an error and the rerun resume to the same
        bits."""
        workdir = self.root / f"disk_full_{limit_bytes}"
        env = self.env
        env.pop("JAX_COMPILATION_CACHE_DIR", None)  # its files would hit the limit too
        proc = run_train(self.args(workdir), env, fsize_limit=limit_bytes)
        trial = {
            "kind": "disk_full",
            "place": f"file size limit {limit_bytes} B",
            "killed": proc.returncode != 0,
            "failed_with": _last_error(proc.stderr),
        }
        if "CheckpointWriteError" not in trial["failed_with"]:
            trial["pre_diffs"] = ["the full disk did not end in a CheckpointWriteError"]
        return self._finish(trial, workdir)


def _last_error(stderr: str) -> str:
    """The exception the run ended with: epoch_jax's own when there is one (orbax's threads
    log more tracebacks around it and at shutdown)."""
    lines = stderr.splitlines()
    ours = [line for line in lines if line.startswith("epoch_jax.") and "Error" in line]
    other = [line for line in lines if "Error" in line]
    chosen = ours or other
    return chosen[-1][:600] if chosen else stderr[-400:]


def resumed_from(stderr: str) -> int | None:
    """The step a run's log says it resumed from (`loop.fit`: "resuming from step N"), or
    None for a fresh start."""
    match = re.search(r"resuming from step (\d+)", stderr)
    return int(match.group(1)) if match else None


def _reported_lines(stderr: str) -> list[str]:
    keep = ("CorruptCheckpointWarning", "resuming from", "dropped", "Error", "already at step")
    return [line[-300:] for line in stderr.splitlines() if any(k in line for k in keep)][:6]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0, help="picks the kill steps")
    parser.add_argument("--quick", action="store_true", help="3 kills and 2 corruptions")
    parser.add_argument("--external", type=int, default=3, help="external random kills")
    parser.add_argument("--workroot", default=None, help="keep the workdirs here")
    parser.add_argument("--cache", action="store_true", help="persistent compilation cache")
    args = parser.parse_args()

    rng = random.Random(args.seed)
    root = Path(args.workroot or tempfile.mkdtemp(prefix="kill_resume_"))
    root.mkdir(parents=True, exist_ok=True)
    campaign = Campaign(
        root,
        CAMPAIGN_OVERRIDES,
        cache_dir=(root / "jax_cache") if args.cache else None,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    t0 = time.perf_counter()
    ref_s = campaign.run_reference()
    last_ckpt, steps = campaign.ckpt_steps, campaign.steps

    plan: list[tuple[str, int]] = []
    for place in KILL_POINTS:
        if place in CKPT_POINTS:
            choices = last_ckpt
        elif place in EVAL_POINTS:
            choices = campaign.eval_steps
        elif place == "after_resume":
            choices = last_ckpt[:-1]
        elif place == "in_finalize":
            choices = [steps]
        else:
            choices = list(range(1, steps + 1))
        plan.append((place, rng.choice(choices)))
    # Mid-write kills at a second, different step each.
    for place in ("ckpt_before_commit", "ckpt_tmp_created"):
        used = {s for p, s in plan if p == place}
        plan.append((place, rng.choice([s for s in last_ckpt if s not in used])))
    if args.quick:
        plan = [("after_record", 6), ("ckpt_before_commit", 8), ("ckpt_before_rename", 24)]
    for place, step in plan:
        campaign.kill_trial(place, step)

    if not args.quick:
        for _ in range(args.external):
            lines = rng.randint(2, steps)
            campaign.external_trial(
                f"after_{lines}_metric_lines", lambda w, n=lines: lambda: metric_lines(w) >= n
            )
        campaign.external_trial("tmp_dir_seen", lambda w: lambda: bool(tmp_dirs(w)))
        # One workdir killed four times: mid-write of checkpoint k0, right after the resume
        # from k0 - every, after the record of k1 + 1 (k1 > k0), after the last rename.
        every = int(CAMPAIGN_OVERRIDES["train.ckpt_every"])
        k0 = rng.choice(last_ckpt[1:-2])
        k1 = rng.choice([k for k in last_ckpt[:-1] if k > k0])
        campaign.chained_trial(
            [
                f"ckpt_before_commit@{k0}",
                f"after_resume@{k0 - every}",
                f"after_record@{k1 + 1}",
                f"ckpt_after_rename@{steps}",
            ]
        )
        campaign.disk_full_trial(64 * 1024)

    corruption_names = list(CORRUPTIONS)
    if args.quick:
        corruption_names = ["truncate_array_data_half", "forge_a_checksum"]
    for name in corruption_names:
        campaign.corruption_trial(name, CORRUPTIONS[name])
    if not args.quick:
        for name in WORKDIR_CORRUPTIONS:
            campaign.workdir_corruption_trial(name)

    trials = campaign.trials
    kills = [t for t in trials if t["kind"] in ("kill", "external", "chained", "disk_full")]
    corrupt = [t for t in trials if t["kind"] == "corrupt"]
    survived = [t for t in kills if t["killed"] and t["nothing_lost"]]
    points = {(t["place"], t.get("step")) for t in survived if t["kind"] == "kill"}
    result = {
        "benchmark": "kill_resume",
        "config": f"configs/flow.py:tiny, {NUM_TRAIN} synthetic poses, {CAMPAIGN_OVERRIDES}",
        "kill_points": len(points),
        "kill_steps": sorted({t.get("step") for t in survived if t.get("step")}),
        "kills": len(kills),
        "kills_survived": len(survived),
        "corruptions": len(corrupt),
        "corruptions_survived": sum(t["nothing_lost"] for t in corrupt),
        "failures": [
            {**t, "known_issue": KNOWN_ISSUES.get(t["place"])}
            for t in trials
            if not t["nothing_lost"]
        ],
        "unexplained_failures": sum(
            not t["nothing_lost"] and t["place"] not in KNOWN_ISSUES for t in trials
        ),
        "reference_run_s": round(ref_s, 1),
        "total_s": round(time.perf_counter() - t0, 1),
        "workroot": str(root),
        "trials": trials,
        "python": sys.version.split()[0],
    }
    print(json.dumps(result, indent=1, default=str))
    if not args.workroot:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    from epoch_jax import cli  # one error boundary for every command (exit 2: bad input)

    cli.run_cli(main, prog="benchmarks/kill_resume.py")
