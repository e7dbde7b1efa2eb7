"""`runtime.worker`: calls run in a second Python process (lift_video's skeleton video), their
values and errors come back as this process's own, and no worker outlives its block. One
worker process for the whole file (each costs an interpreter's start); the calls are the
package's and the standard library's own functions, importable there."""

from __future__ import annotations

import operator
import time

import numpy as np
import pytest

from epoch_jax.data.video_files import VideoInfo
from epoch_jax.drawing import skeleton_video
from epoch_jax.runtime import cli, errors, worker


def test_values_errors_and_a_worker_that_dies(tmp_path, capfd):
    result = {"image_size": np.array((64, 48)), "valid": np.ones(2, bool),
              "x2d": np.full((2, 17, 2), 20.0), "pose_world": np.zeros((2, 17, 3)),
              "filled": np.zeros((2, 17), bool)}  # fmt: skip
    axes = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    with worker.Worker(["epoch_jax.drawing.skeleton_video"], name="test") as w:
        w.submit(operator.add, 2, 3)
        # The video's own failure (ffmpeg cannot write there), raised here: the same type and
        # message, reported by the command's boundary as in one process (exit 1, one line).
        w.submit(
            skeleton_video.render_file, tmp_path / "no_dir" / "x.mp4", result, axes, None, 10.0
        )
        w.submit(VideoInfo, tmp_path / "none.mp4")  # the user's error stays the user's
        w.submit(skeleton_video.render_file, tmp_path / "ok.mp4", result, axes, None, 10.0)
        assert w.result() == 5
        with pytest.raises(errors.RunFailure, match=r"no_dir/x\.mp4: ffmpeg could not write") as e:
            w.result()
        assert isinstance(e.value.__cause__, worker.RemoteTraceback)
        assert "open_writer" in str(e.value.__cause__)  # the worker's traceback
        with pytest.raises(SystemExit) as code:
            cli.run_cli(w.result, prog="lv")
        assert code.value.code == cli.EXIT_USER
        assert capfd.readouterr().err == f"lv: error: {tmp_path / 'none.mp4'}: no such video file\n"
        assert (
            w.result() == skeleton_video.layout((64, 48)) and (tmp_path / "ok.mp4").stat().st_size
        )
        w.submit(operator.truediv, 1, 0)  # a bug: its own type, "internal error" at the boundary
        with pytest.raises(ZeroDivisionError):
            w.result()
        w.submit(worker.os._exit, 3)  # a worker that ends without answering
        with pytest.raises(errors.RunFailure, match="the test process ended with exit status 3"):
            w.result()


def test_a_raising_block_ends_a_busy_worker_at_once():
    """Ctrl-C (or any error) in the caller while the worker runs: SIGTERM, no process left."""
    start = time.perf_counter()
    with pytest.raises(KeyboardInterrupt), worker.Worker() as w:
        w.submit(time.sleep, 60)
        time.sleep(0.2)
        raise KeyboardInterrupt
    assert w._proc.poll() is not None  # ended, and waited for
    assert time.perf_counter() - start < worker.KILL_AFTER_S


def test_at_lower_priority_gives_the_value_or_the_error():
    import os
    import sys
    import threading

    def own_nice():
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    here = own_nice()
    got = worker.at_lower_priority(own_nice, nice=5)
    assert got == (min(here + 5, 19) if sys.platform.startswith("linux") else here)
    assert own_nice() == here  # this thread's priority is untouched

    def fail(text):
        raise errors.RunFailure(text)

    with pytest.raises(errors.RunFailure, match="boom"):
        worker.at_lower_priority(fail, "boom")
