"""Calls run in a second Python process beside this one: `lift_video` draws its skeleton video
there while it writes its other files (a thread would share this process's GIL; BENCHMARKS.md,
"lift_video's speed").

`Worker(preload)` starts a fresh interpreter at once (`python -c`, this module's `main` from
this very package; never a fork of this multithreaded process: JAX warns that a fork can
deadlock), which imports the modules named in `preload` while the caller goes on.
`submit(fn, *args, **kwargs)` sends one call through a pipe (`fn` a module-level function; it
and the arguments are pickled, so the worker imports only their modules); the worker runs the
calls one after another.
`result()` waits for the oldest call and returns its value, or raises its exception here: the
same type and message (a `UserError` stays the user's, a `RunFailure` a failure, anything else
a bug, as `runtime.cli` reports them), with the worker's traceback as its cause. A worker that
ends without answering is a `RunFailure` with its exit status.

`with Worker(...) as w:` closes it at the block's end (the worker exits after its calls) and,
when the block raises (Ctrl-C included), ends it at once: SIGTERM, which runs its cleanups
(an ffmpeg it feeds gets the end of its input), then SIGKILL after `KILL_AFTER_S`. The worker
ignores SIGINT (the caller decides), and on Linux it gets SIGTERM when its parent dies.

`at_lower_priority(fn, ...)` runs `fn` in a thread of this process at a lower priority (the
caller's files beside the worker's video).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from epoch_jax.runtime import errors

KILL_AFTER_S = 5.0  # a worker that has not ended this long after SIGTERM is killed
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])  # the folder holding epoch_jax/
_PR_SET_PDEATHSIG = 1  # prctl(2)


class RemoteTraceback(Exception):
    """The worker's traceback of an exception raised here (its `__cause__`)."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


class Worker:
    """A second Python process running submitted calls in order (module docstring)."""

    def __init__(self, preload: Sequence[str] = (), name: str = "worker"):
        self.name = name
        read_fd, write_fd = os.pipe()
        # -c rather than -m: the worker imports this very package, wherever it was imported from.
        boot = (
            f"import sys; root = {_PACKAGE_ROOT!r}; "
            "sys.path.insert(0, root) if root not in sys.path else None; "
            "from epoch_jax.runtime.worker import main; main(sys.argv[1:])"
        )
        argv = [sys.executable, "-c", boot, str(write_fd), str(os.getpid()), *preload]
        try:
            self._proc = subprocess.Popen(argv, stdin=subprocess.PIPE, pass_fds=(write_fd,))
        finally:
            os.close(write_fd)
        self._answers = os.fdopen(read_fd, "rb")
        self._pending = 0

    def submit(self, fn: Callable, *args, **kwargs) -> None:
        """Send one call `fn(*args, **kwargs)` (picklable); its answer comes from `result`."""
        try:
            pickle.dump((fn, args, kwargs), self._proc.stdin, pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.flush()
        except BrokenPipeError:  # it ended: result() says how
            pass
        self._pending += 1

    def result(self):
        """The oldest pending call's value, or its exception raised here (module docstring)."""
        if self._pending <= 0:
            raise RuntimeError("Worker.result: no call is pending")
        self._pending -= 1
        try:
            kind, value, remote = pickle.load(self._answers)
        except EOFError:
            code = self._proc.wait()
            raise errors.RunFailure(
                f"the {self.name} process ended with exit status {code} before it finished"
            ) from None
        if kind == "ok":
            return value
        raise value from RemoteTraceback(remote)

    def close(self) -> int:
        """No more calls: the worker exits after the pending ones. Returns its exit status."""
        with contextlib.suppress(BrokenPipeError):
            self._proc.stdin.close()
        code = self._proc.wait()
        self._answers.close()
        return code

    def kill(self) -> None:
        """End the worker now (SIGTERM, then SIGKILL after `KILL_AFTER_S`)."""
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(KILL_AFTER_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        self._proc.wait()
        with contextlib.suppress(BrokenPipeError):
            self._proc.stdin.close()
        self._answers.close()

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is None:
            self.close()
        else:
            self.kill()


# ----------------------------------------------------------------------------- the worker side
def _picklable(err: BaseException) -> BaseException:
    """`err` if it survives pickling, else an exception of its family with its message."""
    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:
        text = f"{type(err).__name__}: {err}"
        if isinstance(err, errors.UserError):
            return errors.UserError(text, err.exit_code)
        if isinstance(err, errors.RunFailure):
            return errors.RunFailure(text)
        return RuntimeError(text)


def _read_calls(stream, calls: queue.Queue) -> None:
    """Unpickle calls from `stream` into `calls` as they come (so the caller's writes never wait
    on a running call); None at the end of the input. A call that does not unpickle (a module
    missing here) goes in as its exception."""
    while True:
        try:
            calls.put(pickle.load(stream))
        except EOFError:
            break
        except Exception as err:
            calls.put(err)
    calls.put(None)


def _die_with_parent(parent: int) -> None:
    """SIGTERM when the parent process ends (Linux); exit now if it already has."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes  # on use: Linux only

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() != parent:
        sys.exit(0)


def main(argv: list[str]) -> None:
    """The worker (module docstring): argv = [answer fd, parent pid, *modules to preload].
    Ends with `os._exit` once its cleanups have run: the thread reading the calls may hold
    stdin's lock, which the interpreter's own shutdown would wait for (a fatal error)."""
    code = 0
    try:
        _serve(argv)
    except SystemExit as stop:  # SIGTERM (the caller's kill) or a call's sys.exit
        code = stop.code if isinstance(stop.code, int) else 1
    except BaseException:  # a bug here: the caller sees the exit status
        traceback.print_exc()
        code = 1
    sys.stderr.flush()
    os._exit(code)


def _serve(argv: list[str]) -> None:
    answers = os.fdopen(int(argv[0]), "wb")
    signal.signal(signal.SIGINT, lambda *_: None)  # not SIG_IGN: an exec'd child gets it again
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))  # run the cleanups
    _die_with_parent(int(argv[1]))
    calls: queue.Queue = queue.Queue()
    reader = threading.Thread(target=_read_calls, args=(sys.stdin.buffer, calls), daemon=True)
    reader.start()
    for module in argv[2:]:
        with contextlib.suppress(ImportError):  # the call that needs it reports it
            importlib.import_module(module)
    while (call := calls.get()) is not None:
        try:
            if isinstance(call, BaseException):
                raise call
            fn, args, kwargs = call
            data = pickle.dumps(("ok", fn(*args, **kwargs), None), pickle.HIGHEST_PROTOCOL)
        except Exception as err:
            answer = ("error", _picklable(err), "".join(traceback.format_exception(err)))
            data = pickle.dumps(answer, pickle.HIGHEST_PROTOCOL)
        try:
            answers.write(data)
            answers.flush()
        except BrokenPipeError:  # the parent is gone
            return


# ----------------------------------------------------------------------------- a thread below
def at_lower_priority(fn: Callable, *args, nice: int = 10, **kwargs):
    """`fn(*args, **kwargs)` in a thread whose nice value is `nice` above this thread's (Linux,
    where a thread has its own; elsewhere at the same priority), waited for here: its value, or
    its exception raised here. The priority ends with the thread (an unprivileged process cannot
    raise its own again). `lift_video` writes its files so beside its video's ffmpeg, the run's
    critical path, which then keeps its core (BENCHMARKS.md, "lift_video's speed")."""
    outcome: list = []

    def target() -> None:
        if sys.platform.startswith("linux"):
            tid = threading.get_native_id()
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
        try:
            outcome.append((True, fn(*args, **kwargs)))
        except BaseException as err:  # handed to the caller
            outcome.append((False, err))

    thread = threading.Thread(target=target, name="at_lower_priority", daemon=True)
    thread.start()
    thread.join()
    ok, value = outcome[0]
    if ok:
        return value
    raise value
