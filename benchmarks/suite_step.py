"""The GPU suite's `step` part (`benchmarks/gpu_suite.py`): epoch_jax's LiftNet training step
against the PyTorch reference on the same device, the torch steps held by a worker process
(`benchmarks/torch_gpu_step.py`), the timings alternated round by round.
"""

from __future__ import annotations

import importlib.util
import json
import math
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

# benchmarks/ is not a package: its modules import each other from this folder.
sys.path.insert(0, str(Path(__file__).resolve().parent))

import suite

REFERENCE_GFLOP_256 = 21.9  # the reference's docstring (../shared/benchmarks/README.md)
# Seconds of the budget the torch worker's set-up (torch.compile) may not eat into: the parts
# after the step part need about this much on one H100.
TORCH_RESERVE_S = 150.0


# ----------------------------------------------------------------------------- torch worker
class TorchWorker:
    """`benchmarks/torch_gpu_step.py` in its own process, asked one JSON command at a time."""

    def __init__(self, python: str, reference: Path, threads: int, timeout_s: float):
        worker = suite.load("torch_gpu_step")
        self.prefix = worker.ANSWER_PREFIX
        cmd = [python, str(suite.BENCH / "torch_gpu_step.py"), f"--reference={reference}"]
        cmd.append(f"--threads={threads}")
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        self.answers: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.info = self._answer(timeout_s)

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith(self.prefix):
                self.answers.put(json.loads(line[len(self.prefix) :]))
        self.answers.put(None)  # the worker exited

    def _answer(self, timeout_s: float) -> dict:
        try:
            answer = self.answers.get(timeout=max(1.0, timeout_s))
        except queue.Empty:
            self.close()
            raise TimeoutError(f"the torch worker gave no answer in {timeout_s:.0f} s") from None
        if answer is None:
            code = self.proc.wait()
            raise RuntimeError(f"the torch worker exited (code {code}; its stderr is above)")
        if "error" in answer:
            raise RuntimeError(f"torch worker: {answer['error']}")
        return answer

    def send(self, **cmd) -> None:
        """Queue a command (the worker answers each in turn; `receive` the answers in order)."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"the torch worker is not running (code {self.proc.returncode})")
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()

    def receive(self, timeout_s: float) -> dict:
        return self._answer(timeout_s)

    def ask(self, timeout_s: float, **cmd) -> dict:
        self.send(**cmd)
        return self._answer(timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write('{"cmd": "quit"}\n')
                self.proc.stdin.flush()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def start_torch(args, budget: suite.Budget) -> tuple[TorchWorker | None, str | None]:
    """(worker, None), or (None, why the torch rows are skipped)."""
    python = args.torch_python
    if not python or python.lower() == "none":
        return None, "--torch-python is empty"
    reference = suite.find_shared(suite.REFERENCE, args.reference)
    if reference is None or not reference.exists():
        where = " or ".join(str(d / suite.REFERENCE) for d in suite.SHARED_DIRS)
        return None, f"the PyTorch reference is not at {args.reference or where}"
    if python == sys.executable and importlib.util.find_spec("torch") is None:
        return None, f"torch is not importable by {python}"
    try:
        return TorchWorker(python, reference, args.torch_threads, min(300.0, budget.left())), None
    except (OSError, RuntimeError, TimeoutError) as err:
        return None, f"the torch worker did not start with {python}: {err}"


# ----------------------------------------------------------------------------- parts
def _steps_for(step_s: float, sizes: dict) -> int:
    return max(sizes["min_steps"], math.ceil(sizes["round_s"] / max(step_s, 1e-6)))


def part_step(
    report: suite.Report, args, sizes: dict, budget: suite.Budget, peaks: dict | None
) -> None:
    """The LiftNet step part (gpu_suite.py's docstring). The torch worker builds and compiles
    its steps (all batch sizes, queued at once) while epoch_jax compiles its own, so the compile
    times of both are measured while the other framework compiles too; the timed rounds run
    alone."""
    bench = suite.load("liftnet_step")
    worker, why_not = start_torch(args, budget)
    try:
        queued = []
        if worker is not None:
            for batch in sizes["step_batches"]:
                for mode in sizes["torch_modes"]:
                    worker.send(cmd="setup", batch=batch, mode=mode, warmup=sizes["warmup"])
                    queued.append((batch, mode))
        impls = {batch: {} for batch in sizes["step_batches"]}
        flops = {}
        for batch in sizes["step_batches"]:
            for dtype in ("float32", "bfloat16"):
                try:
                    impls[batch][f"epoch_jax_{dtype}"], flops[batch, dtype] = _jax_impl(
                        bench, batch, dtype, sizes
                    )
                except Exception as err:
                    report.error("liftnet_step", err, impl="epoch_jax", dtype=dtype, batch=batch)
        setups = {}
        for batch, mode in queued:  # the answers come in order; then the worker is idle
            try:  # leave the later parts their time if torch.compile hangs
                setups[batch, mode] = worker.receive(max(30.0, budget.left() - TORCH_RESERVE_S))
            except Exception as err:
                report.error("liftnet_step", err, impl=f"torch_{mode}", batch=batch)
        for (batch, mode), setup in setups.items():
            try:
                impls[batch][f"torch_{mode}"] = _torch_impl(worker, batch, mode, setup, sizes)
            except Exception as err:
                report.error("liftnet_step", err, impl=f"torch_{mode}", batch=batch)
        for batch in sizes["step_batches"]:
            for mode in ("eager", "compile"):
                if (batch, mode) not in queued:
                    why = why_not or f"torch mode {mode!r} not in this run (--torch-modes)"
                    skipped = {"impl": f"torch_{mode}", "batch": batch, "reason": why}
                    report.add({"figure": "liftnet_step", "status": "skipped", **skipped})
            _time_rounds(report, impls[batch], batch, sizes, budget)
            _report_step(report, impls[batch], flops, batch, sizes, peaks)
    finally:
        if worker is not None:
            worker.close()


def _jax_impl(bench, batch: int, dtype: str, sizes: dict) -> tuple[dict, float]:
    """epoch_jax's step at `batch` in `dtype`, compiled and probed: (impl, XLA's FLOPs)."""
    import jax
    import numpy as np

    train_step, state, data = bench.build(
        batch, dtype, sizes["dim_l"], flow_steps=sizes["flow_steps"],
        flow_hidden=sizes["flow_hidden"],
    )  # fmt: skip
    key = jax.random.key(1)
    t0 = time.perf_counter()
    step = jax.jit(train_step, donate_argnums=0).lower(state, data, key).compile()
    compile_s = time.perf_counter() - t0
    holder = {"state": state}

    def run(steps, warmup=0):
        holder["state"], loss, timing = bench.timed_steps(
            step, holder["state"], data, key, warmup, steps
        )
        if not np.isfinite(loss):
            raise FloatingPointError(f"non-finite loss {loss}")
        holder["loss"] = loss
        return steps * batch / timing["seconds"]

    t0 = time.perf_counter()
    probe = run(sizes["min_steps"], warmup=sizes["warmup"])
    impl = {
        "time": run,
        "steps": _steps_for(batch / probe, sizes),
        "holder": holder,
        "row": {
            "impl": "epoch_jax",
            "dtype": dtype,
            "compile_s": round(compile_s, 3),
            "warmup_s": round(time.perf_counter() - t0, 3),
        },
    }
    return impl, bench._cost_flops(step)


def _torch_impl(worker: TorchWorker, batch: int, mode: str, setup: dict, sizes: dict) -> dict:
    """The torch worker's step at `batch` (built by its answered `setup`), probed."""

    def run(steps):
        answer = worker.ask(120.0, cmd="time", batch=batch, mode=mode, steps=steps)
        return answer["samples_per_s"]

    probe = run(sizes["min_steps"])
    return {
        "time": run,
        "steps": _steps_for(batch / probe, sizes),
        "row": {"impl": f"torch_{mode}", "dtype": "float32", "compile_s": setup["compile_s"],
                "warmup_step_s": setup["warmup_step_s"], "torch": setup["torch"],
                "torch_device": setup["device"],
                "float32_matmul_precision": setup["float32_matmul_precision"]},
    }  # fmt: skip


ROUND_ORDER = ("epoch_jax_float32", "torch_eager", "epoch_jax_bfloat16", "torch_compile")


def _time_rounds(
    report: suite.Report, impls: dict, batch: int, sizes: dict, budget: suite.Budget
) -> None:
    """`sizes["rounds"]` rounds, each timing every impl once in `ROUND_ORDER` (alternated);
    fewer rounds when the budget runs low. A failing impl is reported and dropped."""
    for r in range(sizes["rounds"]):
        if r > 0 and budget.left() < 60.0:
            break
        for name in [n for n in ROUND_ORDER if n in impls]:
            try:
                impls[name].setdefault("rounds", []).append(
                    impls[name]["time"](impls[name]["steps"])
                )
            except Exception as err:
                report.error("liftnet_step", err, impl=name, batch=batch, phase="timing")
                del impls[name]


def _report_step(report: suite.Report, impls: dict, flops: dict, batch: int, sizes: dict, peaks):
    """One row per impl (medians over the rounds) and the bf16 / torch ratios."""
    base = {"batch": batch, "dim_l": sizes["dim_l"]}
    ref_gflop = REFERENCE_GFLOP_256 * batch / 256.0 if sizes["dim_l"] == 1024 else None
    gflop = flops.get((batch, "float32"), float("nan")) / 1e9
    for name in [n for n in ROUND_ORDER if n in impls and impls[n].get("rounds")]:
        impl = impls[name]
        med = suite.median(impl["rounds"])
        tflops = gflop * med / batch / 1e3
        kind = {"epoch_jax_bfloat16": "bfloat16", "epoch_jax_float32": "tf32"}.get(name, "float32")
        peak = peaks[kind] if peaks else None
        extra = {}
        if name.startswith("epoch_jax"):
            extra["final_loss"] = round(impl["holder"]["loss"], 5)
            own = flops.get((batch, impl["row"]["dtype"]), float("nan"))
            extra["xla_gflop_own_step"] = suite.sig(own / 1e9)
        report.add({
            "figure": "liftnet_step", **impl["row"], **base,
            "samples_per_s": round(med, 1), "ms_per_step": round(1000.0 * batch / med, 3),
            "samples_per_s_rounds": [round(v, 1) for v in impl["rounds"]],
            "steps_per_round": impl["steps"],
            "gflop_per_step": suite.sig(gflop),
            "gflop_source": "XLA cost analysis, epoch_jax fp32 step",
            "reference_docstring_gflop": suite.sig(ref_gflop) if ref_gflop else None,
            "tflops": suite.sig(tflops), "peak_tflops": peak, "peak_kind": kind if peak else None,
            "frac_of_peak": suite.sig(tflops / peak, 3) if peak else None, **extra,
        })  # fmt: skip
    bf16 = impls.get("epoch_jax_bfloat16", {}).get("rounds")
    for torch_name, target_key in (("torch_eager", "step_vs_torch_eager"),
                                   ("torch_compile", "step_vs_torch_compile")):  # fmt: skip
        torch_rounds = impls.get(torch_name, {}).get("rounds")
        if not bf16 or not torch_rounds:
            continue
        ratios = [a / b for a, b in zip(bf16, torch_rounds)]
        ratio = suite.median(ratios)
        target = suite.TARGETS[target_key]
        report.add({
            "figure": "liftnet_step_ratio", **base, "numerator": "epoch_jax_bfloat16",
            "denominator": torch_name, "ratio": round(ratio, 3),
            "ratio_rounds": [round(v, 3) for v in ratios],
            "target": f">= {target}x", "met": bool(ratio >= target),
        })  # fmt: skip
