"""`runtime.cli`, the error boundary of every command: which errors are the user's (exit 2,
one message: only the `runtime.errors.UserError` family), which are runtime failures (exit 1,
one message), which are bugs (exit 1, "internal error" and how to get the traceback); the
debug switch; the quiet logging. Then the bad inputs through the real command lines (a few
subprocesses: each costs a JAX import)."""

import errno
import logging
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import epoch_jax
from epoch_jax import evaluation
from epoch_jax.data import mocap
from epoch_jax.data.errors import DatasetFormatError, DatasetNotFoundError
from epoch_jax.objectives import flows
from epoch_jax.runtime import cli, errors, run_files
from epoch_jax.training import loop

REPO = Path(__file__).resolve().parents[1]


def _raise(exc: BaseException):
    raise exc


def _caught(fn, *args) -> BaseException:
    try:
        fn(*args)
    except Exception as err:  # the error under test, with its traceback
        return err
    raise AssertionError("no error raised")


# ----------------------------------------------------------------------------- classify
CASES = [
    # (name, raise it, exit status, a bug?)
    ("UserError", lambda: _raise(cli.UserError("no checkpoint")), cli.EXIT_USER, False),
    ("UserError exit 1", lambda: _raise(cli.UserError("x", exit_code=1)), 1, False),
    ("usage error", lambda: _raise(errors.UsageError("--model is required")), 2, False),
    ("config error", lambda: _raise(errors.ConfigError("config.x: bad")), 2, False),
    ("input error", lambda: _raise(errors.InputError("x2d: bad shape")), 2, False),
    ("dataset format", lambda: _raise(DatasetFormatError("a.npz", "poses", "bad")), 2, False),
    ("dataset missing", lambda: _raise(DatasetNotFoundError("x", "/none", "a", "b")), 2, False),
    ("no restorable checkpoint", lambda: _raise(run_files.CheckpointError("none")), 2, False),
    ("disk full", lambda: _raise(run_files.CheckpointWriteError("EFBIG")), 1, False),
    ("non-finite loss", lambda: _raise(loop.NonFiniteLossError("loss=nan")), 1, False),
    ("ENOSPC", lambda: _raise(OSError(errno.ENOSPC, "No space left")), 1, False),
    # A config check of ours is typed as the user's ...
    ("our config check", lambda: evaluation.get_protocol("h37m"), cli.EXIT_USER, False),
    # ... an untyped error is a bug wherever it was raised: ours, numpy's or the stdlib's.
    ("our untyped ValueError", lambda: _raise(ValueError("x must be 3")), 1, True),
    ("a missing file nobody checked", lambda: open("/nonexistent/file.txt"), 1, True),
    ("numpy's ValueError", lambda: np.linalg.inv(np.ones((2, 3))), 1, True),
    ("KeyError", lambda: {}["x"], 1, True),
    ("TypeError", lambda: len(3), 1, True),
]


@pytest.mark.parametrize(("fn", "code", "bug"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_classify(fn, code, bug):
    err = _caught(fn)
    assert cli.classify(err) == code
    assert cli.is_bug(err) == bug


def test_run_cli_prints_one_message_and_exits_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.run_cli(mocap.load_npz, "/nowhere/poses.npz", prog="prog.py")
    assert info.value.code == cli.EXIT_USER
    err = capsys.readouterr().err
    assert err.startswith("prog.py: error: mocap npz: dataset not found at '/nowhere/poses.npz'")
    assert "Traceback" not in err


def test_runtime_failures_exit_1_with_one_message(capsys):
    with pytest.raises(SystemExit) as info:
        cli.run_cli(_raise, loop.NonFiniteLossError("loss=nan at step 2"), prog="train.py")
    assert info.value.code == cli.EXIT_RUNTIME
    assert capsys.readouterr().err == "train.py: failed: NonFiniteLossError: loss=nan at step 2\n"
    assert cli.run_cli(lambda a, b=0: a + b, 1, b=2) == 3


def test_a_bug_exits_1_as_an_internal_error(monkeypatch, capsys):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    with pytest.raises(SystemExit) as info:
        cli.run_cli(lambda: {}["x"], prog="train.py")
    assert info.value.code == 1
    assert capsys.readouterr().err == (
        "train.py: internal error: KeyError: 'x' (a bug in epoch_jax; rerun with "
        "EPOCH_JAX_DEBUG=1 for the traceback)\n"
    )
    # A ValueError of our own that is not typed as the user's is a bug too.
    with pytest.raises(SystemExit) as info:
        cli.run_cli(_raise, ValueError("x2d: expected (..., 17, 2)"), prog="train.py")
    assert info.value.code == 1
    assert "internal error: ValueError: x2d" in capsys.readouterr().err
    monkeypatch.setenv(cli.DEBUG_ENV, "1")  # the traceback, then the same line
    with pytest.raises(SystemExit):
        cli.run_cli(lambda: {}["x"], prog="train.py")
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and err.endswith("train.py: internal error: KeyError: 'x'\n")


def test_debug_shows_the_traceback(monkeypatch, capsys):
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    with pytest.raises(SystemExit) as info:
        cli.run_cli(evaluation.get_protocol, "h37m", prog="evaluate.py")
    assert info.value.code == cli.EXIT_USER  # the same status
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and "in get_protocol" in err
    assert err.rstrip().endswith(
        "evaluate.py: error: dataset: expected one of "
        + str(sorted(evaluation.PROTOCOLS))
        + ", got 'h37m'"
    )


def test_debug_requested(monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    assert not cli.debug_requested(["--model=flow"])
    assert not cli.debug_requested(["--verbosity=0", "-v", "x"])
    assert cli.debug_requested(["--verbosity=1"])
    assert cli.debug_requested(["--model=flow", "-v", "2"])
    monkeypatch.setenv(cli.DEBUG_ENV, "0")
    assert not cli.debug_requested([])
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    assert cli.debug_requested([])


def test_quiet_logging_drops_third_party_info_and_repeated_warnings(monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    quiet = cli.QuietThirdPartyInfo()
    jax_file = jax._src.xla_bridge.__file__  # where "Unable to initialize backend" comes from
    ours = cli.__file__

    def record(path, level, msg):
        return logging.LogRecord("absl", level, path, 1, msg, None, None)

    assert cli.is_third_party(jax_file) and not cli.is_third_party(ours)
    # Every folder of the package is ours, also where an installed wheel puts it among the
    # libraries (cli.py lives in runtime/, one level below the package).
    monkeypatch.setattr(cli, "_LIBRARY_DIRS", (str(Path(epoch_jax.__file__).parents[1]),))
    assert not cli.is_third_party(str(Path(epoch_jax.__file__).parent / "models" / "liftnet.py"))
    assert not quiet.filter(record(jax_file, logging.INFO, "Unable to initialize backend 'tpu'"))
    assert quiet.filter(record(jax_file, logging.WARNING, "a warning"))
    assert not quiet.filter(record(jax_file, logging.WARNING, "a warning"))  # once
    assert quiet.filter(record(jax_file, logging.WARNING, "another warning"))
    assert quiet.filter(record(ours, logging.INFO, "resuming from step 8"))
    assert quiet.filter(record(ours, logging.INFO, "resuming from step 8"))  # ours: always
    # Installed once on absl's handler, however often the boundary runs.
    from absl import logging as absl_logging

    first = cli.install_quiet_logging()
    assert cli.install_quiet_logging() is first
    assert absl_logging.get_absl_handler().filters.count(first) == 1


# ----------------------------------------------------------------------------- commands
def _command(*argv, cwd=REPO) -> subprocess.CompletedProcess:
    # PYTHONPATH: a benchmark script's own folder is first on its path, not the repository.
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)}
    env.pop(cli.DEBUG_ENV, None)
    return subprocess.run(
        [sys.executable, *map(str, argv)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
    )


def _user_error(proc, *texts) -> str:
    assert proc.returncode == cli.EXIT_USER, (proc.returncode, proc.stderr[-3000:])
    err = proc.stderr
    assert "Traceback" not in err and "Unable to initialize backend" not in err, err[-3000:]
    for text in texts:
        assert text in err, (text, err[-3000:])
    return err


@pytest.fixture(scope="module")
def truncated_npz(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bad")
    path = d / "poses.npz"
    poses = np.full((8, 17, 3), 900.0, np.float32)
    mocap.save_npz(path, [poses], seq_name=["walk"], subject=["s"], split=["train"])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def test_train_on_a_truncated_npz(truncated_npz, tmp_path):
    proc = _command(
        REPO / "train.py",
        "--model=flow",
        "--config=configs/flow.py:tiny",
        "--config.data.name=mocap",
        f"--config.data.path={truncated_npz}",
        f"--workdir={tmp_path / 'run'}",
    )
    err = _user_error(proc, f"train.py: error: {truncated_npz}: not a readable npz file")
    assert len(err.strip().splitlines()) <= 3, err  # one message, not a log


def test_evaluate_on_a_garbage_3dhp_annotation_and_a_bad_flag(tmp_path):
    import fixtures_datasets

    fixtures_datasets.write_3dhp_test_fixture(tmp_path, fmt="v5", n_frames=6)
    seq = tmp_path / "mpi_inf_3dhp_test_set" / "TS1"
    (seq / "annot_data.mat").write_bytes(b"MATLAB 5.0 MAT-file" + os.urandom(200))
    proc = _command(
        REPO / "evaluate.py",
        "--dataset=mpi_inf_3dhp",
        "--model=oracle",
        f"--workdir={tmp_path / 'run'}",
        f"--config.data.path={tmp_path}",
        "--noprogress",
    )
    _user_error(proc, "annot_data.mat: not a readable MATLAB file", "evaluate.py: error:")
    # Only LiftNet has a bundled model: the image models need their run.
    proc = _command(REPO / "evaluate.py", "--dataset=h36m", "--model=epoch")
    _user_error(proc, "evaluate.py: error: --workdir is required", cli.FLAGS_HINT)


def test_benchmark_cli_on_a_damaged_flow_prior(tmp_path):
    run = tmp_path / "flow_run"
    params = flows.init(jax.random.key(0), dim=34, num_steps=1, hidden=8)
    flows.save_prior(run / flows.PRIOR_FILENAME, flows.make_prior(params, -2.0, 4.0))
    data = bytearray((run / flows.PRIOR_FILENAME).read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside an array: zip's CRC-32 catches it
    (run / flows.PRIOR_FILENAME).write_bytes(bytes(data))
    proc = _command(
        REPO / "benchmarks" / "prior_views.py",
        f"--flow={run}",
        "--data-name=synthetic",
        "--num-poses=16",
        "--angles=0:360:180",
    )
    _user_error(proc, "benchmarks/prior_views.py: error:", "flow_prior.npz: not a readable npz")


def test_demo_on_a_truncated_image(tmp_path, capsys):
    import cv2

    from epoch_jax.apps import demo

    path = tmp_path / "photo.jpg"
    noise = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    cv2.imwrite(str(path), noise)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 3 // 4])  # OpenCV alone decodes this (rows grey)
    with pytest.raises(SystemExit) as info:
        demo.main([str(path), f"--workdir={tmp_path / 'out'}"])
    assert info.value.code == cli.EXIT_USER
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "without its end-of-image marker" in err, err
    assert not (tmp_path / "out").exists()


def test_the_console_script_ends_lift_video_at_once_and_no_other(monkeypatch):
    """`commands.console` (the installed `epoch-jax`): `cli.exit_now` after a lift-video that
    returned, as its `python -m` does; not after another command, nor after a failure."""
    from epoch_jax import commands

    ran, ended = [], []
    monkeypatch.setattr(commands, "main", lambda argv: ran.append(argv[0]))
    monkeypatch.setattr(cli, "exit_now", lambda code=0: ended.append(code))
    commands.console(["lift-video", "kp.json"])
    commands.console(["train", "--model=liftnet"])
    assert ran == ["lift-video", "train"] and ended == [0]

    def fails(argv):
        raise SystemExit(2)

    monkeypatch.setattr(commands, "main", fails)
    with pytest.raises(SystemExit):
        commands.console(["lift-video", "missing.json"])
    assert ended == [0]
