"""GPU figures in one run: the LiftNet step against PyTorch, lift(), EPOCH end to end, bf16.

    bash benchmarks/gpu_suite.sh             # on the GPU machine (BENCHMARKS.md, "GPU suite")
    python benchmarks/gpu_suite.py --smoke   # the CPU smoke run (tiny sizes; CI)

One JSON line per figure (stdout and `OUT/gpu_suite.jsonl`), then a summary table (stdout and
`OUT/gpu_suite_summary.md`); `--out` defaults to `$OUT`, else `gpu_suite_out/`. Each figure
states its compile time apart from its speed. The parts (`--parts`, in this order):

- `step`: `liftnet_task.train_step` at the paper's sizes (`benchmarks/liftnet_step.py`'s
  `build`: LiftNet 52 -> 1024, 3 blocks, a frozen random 8 x 512 Glow, AdamW) at batch 256 and
  2048, epoch_jax float32 and bfloat16, against the PyTorch reference
  (`../shared/benchmarks/torch_liftnet_step.py`, eager and `torch.compile`) on the same device
  in the same run: a worker process (`benchmarks/torch_gpu_step.py`) holds the torch steps, and
  the four are timed in turn, `--rounds` times (jax fp32, torch eager, jax bf16, torch compile,
  ...); each figure is the median over the rounds. samples/s, ms/step, and TFLOP/s: the FLOP
  count is XLA's cost analysis of epoch_jax's float32 step (the torch step has the same layers;
  the reference's docstring says ~21.9 GFLOP at batch 256, given beside it), over the card's
  datasheet peak for the arithmetic each one uses (`PEAK_TFLOPS`: bf16 tensor cores for the
  bf16 step; TF32 for epoch_jax's float32 step, XLA's default for float32 dots on a GPU; plain
  float32 for torch, whose default matmul precision is full float32).
- `lift`: the public `epoch_jax.lift` (jitted, parameters traced, float32) at batch 4096 and
  65,536, and beside it the bf16 view (`benchmarks/inference_dtype.py`): poses/s.
- `e2e`: `epoch_jax.estimate_jit` (the crop, RegNet with ResNet-50 on 224 px crops, LiftNet
  1024 wide; random weights; 1000 px images with a 500 px box, already on the device) at batch
  256 (images/s) and batch 1 (latency p50 / p90), float32 (the library's inference) and bf16
  (the view of `benchmarks/inference_dtype.py`).
- `bf16` (last: its optional third run takes what time is left): 300 steps of the `mocap`
  preset (`configs/liftnet.py:mocap`, the CMU dev npz) with a small stand-in prior (4 x 128,
  300 steps: the check is bf16 against fp32, not accuracy), in float32 and in bfloat16 from one
  seed: the same data, prior, init and batches (as `training.loop.fit` derives them from the
  seed), only the compute dtype differs; the per-step losses compared (`LOSS_TOLERANCES`) and
  val PA-MPJPE within 1 mm. A third run, float32 from seed 1 (another init and batch order),
  gives the seed-to-seed spread of the same numbers for scale (when the budget allows; not
  with `--smoke`).

Targets (on one H100; each figure prints its own and whether it is met): the bf16 step >= 1.5x
torch eager and >= 1.0x torch.compile; lift() >= 1M poses/s; end to end >= 2,000 images/s at
batch 256 and < 10 ms for one image; bf16 against fp32 as above.

Each part, and each figure inside the `step` part, is guarded: an error is recorded in its JSON
line (`status: error`) and the run goes on. `--budget-s` bounds the whole run: a part that would
start with less than its usual time left is skipped (`status: skipped`), the step rounds stop
early, and a SIGTERM (the `timeout` of `gpu_suite.sh`) ends the part in flight and still writes
the summary (also rewritten after every part). The torch rows are skipped (and say so) when
the `--torch-python` interpreter cannot import torch or no reference script is found; the
`bf16` part uses the synthetic data when the mocap npz is missing, and `--smoke` always (the
`tiny` preset).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"
# Where the reference and the data are: beside the checkout (a developer's machine), or in the
# ignored folder `benchmarks/gpu_suite.sh prepare` fills for the GPU machine (../shared does not
# travel there).
SHARED_DIRS = (REPO.parent / "shared", REPO / ".gpu_shared")
REFERENCE = "benchmarks/torch_liftnet_step.py"
MOCAP_NPZ = "data/cmu_mocap17_dev.npz"
REFERENCE_GFLOP_256 = 21.9  # the reference's docstring (../shared/benchmarks/README.md)

# Dense datasheet peaks in TFLOP/s (NVIDIA H100 / H200 datasheets, without sparsity), by the
# device-kind substring JAX and torch report; the first match wins.
PEAK_TFLOPS = (
    ("H100 PCIe", {"bfloat16": 756.0, "tf32": 378.0, "float32": 51.0}),
    ("H100 NVL", {"bfloat16": 835.0, "tf32": 418.0, "float32": 60.0}),
    ("H100", {"bfloat16": 989.4, "tf32": 494.7, "float32": 66.9}),
    ("H200", {"bfloat16": 989.4, "tf32": 494.7, "float32": 66.9}),
)
TARGETS = {
    "step_vs_torch_eager": 1.5,  # bf16 epoch_jax / torch eager samples/s, at least
    "step_vs_torch_compile": 1.0,  # bf16 epoch_jax / torch.compile samples/s, at least
    "lift_poses_per_s": 1e6,  # at least
    "e2e_images_per_s": 2000.0,  # batch 256, at least
    "e2e_latency_ms": 10.0,  # batch 1, p50, below
    "bf16_pa_mpjpe_mm": 1.0,  # |bf16 - fp32| val PA-MPJPE, at most
}
# bf16 against fp32 training (the `bf16` part): the first step's loss (the same parameters,
# batch and angles: rounding alone), and the means over windows of `window` steps (the runs'
# paths part after a few steps; a window's mean follows the curve, not one batch's noise).
# Seen on the CPU (the mocap preset, 50 steps, XLA:CPU's bf16): 0.11% and 0.6%, where fp32
# from another seed differs by 4.6% and 7.4%; so 1% and 3% leave a margin for the GPU's
# rounding and still catch a bf16 path that drifts as far as a change of seed.
LOSS_TOLERANCES = {"first_step_rel": 0.01, "window": 25, "window_rel": 0.03}

SIZES = {
    "full": {
        "step_batches": (256, 2048),
        "dim_l": 1024,
        "flow_steps": 8,
        "flow_hidden": 512,
        "torch_modes": ("eager", "compile"),
        "warmup": 3,
        "rounds": 3,
        "round_s": 1.0,  # timed seconds per figure and round
        "min_steps": 20,
        "lift_batches": (4096, 65536),
        "e2e": {
            "encoder": "resnet50",
            "image_px": 1000,
            "box_px": 500.0,
            "batch": 256,
            "steps": 10,
            "latency_calls": 50,
        },
        "bf16": {
            "preset": "mocap",
            "steps": 300,
            "prior_steps": 300,
            "prior_num_steps": 4,
            "prior_hidden": 128,
            "spread": True,
        },
        "budget_s": 420.0,
        # Seconds a part needs at least on one H100 (compiles included): below, it is skipped.
        "need_s": {"step": 120.0, "lift": 15.0, "e2e": 60.0, "bf16": 60.0},
    },
    "smoke": {
        "step_batches": (8,),
        "dim_l": 16,
        "flow_steps": 2,
        "flow_hidden": 16,
        # torch.compile on a CPU builds C++ kernels for minutes: the smoke run times eager only.
        "torch_modes": ("eager",),
        "warmup": 1,
        "rounds": 2,
        "round_s": 0.0,
        "min_steps": 2,
        "lift_batches": (20,),
        "e2e": {
            "encoder": "tiny",
            "image_px": 96,
            "box_px": 64.0,
            "batch": 2,
            "steps": 1,
            "latency_calls": 2,
        },
        "bf16": {
            "preset": "tiny",
            "steps": 6,
            "prior_steps": 5,
            "prior_num_steps": 2,
            "prior_hidden": 16,
            "spread": False,
        },
        "budget_s": 300.0,
        "need_s": {"step": 0.0, "lift": 0.0, "e2e": 0.0, "bf16": 0.0},
    },
}
PARTS = ("step", "lift", "e2e", "bf16")
# Seconds of the budget the torch worker's set-up (torch.compile) may not eat into: the parts
# after the step part need about this much on one H100.
TORCH_RESERVE_S = 150.0


def _load(name: str):
    """A benchmarks/ script as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"gpu_suite_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _find_shared(relative: str, given: str | None) -> Path | None:
    if given:
        return Path(given)
    for base in SHARED_DIRS:
        if (base / relative).exists():
            return base / relative
    return None


class Budget:
    """The run's time budget."""

    def __init__(self, total_s: float):
        self.total_s, self.t0 = float(total_s), time.perf_counter()

    def used(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        return self.total_s - self.used()


class Report:
    """Collects the figures: each one a JSON line on stdout and in `gpu_suite.jsonl`."""

    def __init__(self, out: Path, device: str):
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / "gpu_suite.jsonl"
        self.path.write_text("")
        self.device = device
        self.rows: list[dict] = []

    def add(self, row: dict) -> dict:
        row = {"figure": row.pop("figure"), "status": row.pop("status", "ok"), **row}
        row.setdefault("device", self.device)
        line = json.dumps(row, default=_json_default)
        print(line, flush=True)
        with self.path.open("a") as fh:
            fh.write(line + "\n")
        self.rows.append(row)
        return row

    def error(self, figure: str, err: BaseException, **fields) -> dict:
        tb = traceback.format_exception(type(err), err, err.__traceback__)
        return self.add(
            {"figure": figure, "status": "error", **fields,
             "error": f"{type(err).__name__}: {err}", "traceback": "".join(tb)[-2000:]}
        )  # fmt: skip


def _json_default(obj):
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def _sig(x: float, digits: int = 4):
    return float(f"{x:.{digits}g}") if x is not None and math.isfinite(x) else None


def _median(values):
    v = sorted(values)
    n = len(v)
    return None if n == 0 else (v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))


def card_peaks(device_kind: str) -> dict | None:
    """The datasheet peaks (`PEAK_TFLOPS`) of a device kind, None when unknown (a CPU)."""
    for name, peaks in PEAK_TFLOPS:
        if name.lower() in device_kind.lower():
            return peaks
    return None


# ----------------------------------------------------------------------------- torch worker
class TorchWorker:
    """`benchmarks/torch_gpu_step.py` in its own process, asked one JSON command at a time."""

    def __init__(self, python: str, reference: Path, threads: int, timeout_s: float):
        worker = _load("torch_gpu_step")
        self.prefix = worker.ANSWER_PREFIX
        cmd = [python, str(BENCH / "torch_gpu_step.py"), f"--reference={reference}"]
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


def start_torch(args, budget: Budget) -> tuple[TorchWorker | None, str | None]:
    """(worker, None), or (None, why the torch rows are skipped)."""
    python = args.torch_python
    if not python or python.lower() == "none":
        return None, "--torch-python is empty"
    reference = _find_shared(REFERENCE, args.reference)
    if reference is None or not reference.exists():
        where = " or ".join(str(d / REFERENCE) for d in SHARED_DIRS)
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


def part_step(report: Report, args, sizes: dict, budget: Budget, peaks: dict | None) -> None:
    """The LiftNet step part (module docstring). The torch worker builds and compiles its steps
    (all batch sizes, queued at once) while epoch_jax compiles its own, so the compile times of
    both are measured while the other framework compiles too; the timed rounds run alone."""
    bench = _load("liftnet_step")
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


def _time_rounds(report: Report, impls: dict, batch: int, sizes: dict, budget: Budget) -> None:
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


def _report_step(report: Report, impls: dict, flops: dict, batch: int, sizes: dict, peaks):
    """One row per impl (medians over the rounds) and the bf16 / torch ratios."""
    base = {"batch": batch, "dim_l": sizes["dim_l"]}
    ref_gflop = REFERENCE_GFLOP_256 * batch / 256.0 if sizes["dim_l"] == 1024 else None
    gflop = flops.get((batch, "float32"), float("nan")) / 1e9
    for name in [n for n in ROUND_ORDER if n in impls and impls[n].get("rounds")]:
        impl = impls[name]
        med = _median(impl["rounds"])
        tflops = gflop * med / batch / 1e3
        kind = {"epoch_jax_bfloat16": "bfloat16", "epoch_jax_float32": "tf32"}.get(name, "float32")
        peak = peaks[kind] if peaks else None
        extra = {}
        if name.startswith("epoch_jax"):
            extra["final_loss"] = round(impl["holder"]["loss"], 5)
            own = flops.get((batch, impl["row"]["dtype"]), float("nan"))
            extra["xla_gflop_own_step"] = _sig(own / 1e9)
        report.add({
            "figure": "liftnet_step", **impl["row"], **base,
            "samples_per_s": round(med, 1), "ms_per_step": round(1000.0 * batch / med, 3),
            "samples_per_s_rounds": [round(v, 1) for v in impl["rounds"]],
            "steps_per_round": impl["steps"],
            "gflop_per_step": _sig(gflop), "gflop_source": "XLA cost analysis, epoch_jax fp32 step",
            "reference_docstring_gflop": _sig(ref_gflop) if ref_gflop else None,
            "tflops": _sig(tflops), "peak_tflops": peak, "peak_kind": kind if peak else None,
            "frac_of_peak": _sig(tflops / peak, 3) if peak else None, **extra,
        })  # fmt: skip
    bf16 = impls.get("epoch_jax_bfloat16", {}).get("rounds")
    for torch_name, target_key in (("torch_eager", "step_vs_torch_eager"),
                                   ("torch_compile", "step_vs_torch_compile")):  # fmt: skip
        torch_rounds = impls.get(torch_name, {}).get("rounds")
        if not bf16 or not torch_rounds:
            continue
        ratios = [a / b for a, b in zip(bf16, torch_rounds)]
        ratio = _median(ratios)
        target = TARGETS[target_key]
        report.add({
            "figure": "liftnet_step_ratio", **base, "numerator": "epoch_jax_bfloat16",
            "denominator": torch_name, "ratio": round(ratio, 3),
            "ratio_rounds": [round(v, 3) for v in ratios],
            "target": f">= {target}x", "met": bool(ratio >= target),
        })  # fmt: skip


def part_lift(report: Report, args, sizes: dict, budget: Budget, peaks) -> None:
    bench = _load("liftnet_step")
    train_step, state, data = bench.build(
        256 if sizes["dim_l"] == 1024 else 8, "float32", sizes["dim_l"],
        flow_steps=sizes["flow_steps"], flow_hidden=sizes["flow_hidden"],
    )  # fmt: skip
    for n in sizes["lift_batches"]:
        for dtype in ("float32", "bfloat16"):
            try:
                res = bench.lift_throughput(train_step, state, data, n, dtype=dtype)
                target = TARGETS["lift_poses_per_s"] if dtype == "float32" else None
                report.add({
                    "figure": "lift", "dim_l": sizes["dim_l"], **res,
                    "api": "epoch_jax.lift" if dtype == "float32" else "bf16 view (benchmarks)",
                    "target": f">= {target:,.0f} poses/s" if target else None,
                    "met": bool(res["poses_per_s"] >= target) if target else None,
                })  # fmt: skip
            except Exception as err:
                report.error("lift", err, batch=n, dtype=dtype)


def _bf16_config(bench, sizes: dict, data_path: Path | None):
    c = sizes["bf16"]
    preset = c["preset"] if (c["preset"] != "mocap" or data_path is not None) else "tiny"
    config = bench.load_config(preset)
    if preset == "mocap":
        config.data.path = str(data_path)
    config.flow.quick_steps = c["prior_steps"]
    config.flow.quick_num_steps = c["prior_num_steps"]
    config.flow.quick_hidden = c["prior_hidden"]
    config.train.steps = c["steps"]
    config.parallel.num_devices = 1
    return preset, config


def _train(config, parts: dict, dtype: str, seed: int) -> dict:
    """`config.train.steps` steps of LiftNet in `dtype` from `seed`, as `training.loop.fit`
    trains (its keys: the init and step keys split from `config.seed`; its batches:
    `EpochIterator(train, batch_size, seed)`; the task's own pure step, jitted), on the
    data, flow prior and bone prior of `parts` (made once, so that only the dtype differs).
    Returns every step's loss, the val metrics (`LiftNetTask.evaluate`: the lifts computed in
    the training dtype, as the training loop's validation does), the wall time, the task and
    the final state."""
    import itertools

    import jax
    import jax.numpy as jnp

    from epoch_jax.data.batching import EpochIterator
    from epoch_jax.training import liftnet_task

    config = config.copy_and_resolve_references()
    config.dtype, config.seed = dtype, seed
    init_key, step_key = jax.random.split(jax.random.key(seed))
    k_init, _ = jax.random.split(init_key)  # LiftNetTask.init_state's split
    task = liftnet_task.LiftNetTask()
    t0 = time.perf_counter()
    # The step donates its state: each run gets its own copy of the shared priors.
    own = lambda tree: jax.tree.map(lambda a: jnp.array(a, copy=True), tree)
    state, train_step = task.make_state(
        config, k_init, own(parts["prior"]), own(parts["bone_prior"])
    )
    step = jax.jit(train_step, donate_argnums=0)  # the step of this dtype's network
    batches = EpochIterator(parts["train"], int(config.train.batch_size), seed=seed)
    losses = []
    for batch in itertools.islice(batches, int(config.train.steps)):
        state, metrics = step(state, jax.device_put(batch), step_key)
        losses.append(metrics["loss"])
    losses = [float(v) for v in jax.device_get(losses)]
    val = task.evaluate(state, parts["val"], config)
    return {"loss": losses, "val": val, "train_s": round(time.perf_counter() - t0, 2),
            "task": task, "state": state, "config": config}  # fmt: skip


def compare_curves(a: list[float], b: list[float], window: int) -> dict:
    """The first step's relative difference and the largest one between `window`-step means."""
    n = min(len(a), len(b))
    if n == 0:
        raise ValueError("no loss records to compare")
    rel = lambda x, y: abs(x - y) / max(abs(y), 1e-12)
    w = max(1, min(window, n))
    means = lambda v: [sum(v[i : i + w]) / w for i in range(0, n - w + 1, w)]
    wa, wb = means(a[:n]), means(b[:n])
    return {
        "first_step_rel_diff": _sig(rel(b[0], a[0]), 3),
        "window_max_rel_diff": _sig(max(rel(y, x) for x, y in zip(wa, wb)), 3),
        "windows": len(wa),
    }


def part_bf16(report: Report, args, sizes: dict, budget: Budget, peaks) -> None:
    import jax

    from epoch_jax.training import liftnet_task

    bench = _load("liftnet_step")
    data_path = None if args.smoke else _find_shared(MOCAP_NPZ, args.data_path)
    if data_path is not None and not data_path.exists():
        data_path = None
    preset, config = _bf16_config(bench, sizes, data_path)
    t0 = time.perf_counter()
    task = liftnet_task.LiftNetTask()
    train, val = task.load_data(config)
    init_key, _ = jax.random.split(jax.random.key(config.seed))
    _, k_flow = jax.random.split(init_key)  # LiftNetTask.init_state's split
    parts = {"train": train, "val": val, "prior": task.flow_prior(config, k_flow, train),
             "bone_prior": task.bone_prior(config, train)}  # fmt: skip
    prepare_s = time.perf_counter() - t0
    runs = {dtype: _train(config, parts, dtype, config.seed) for dtype in ("float32", "bfloat16")}
    # The library lifts in float32 whatever the training dtype (inference.py): the bf16-trained
    # parameters are judged through the float32 model too (the fp32 run's task and compiled
    # predict), beside its own bf16 validation.
    fp32 = runs["float32"]
    bf16_params_fp32_lift = fp32["task"].evaluate(
        runs["bfloat16"]["state"], parts["val"], fp32["config"]
    )
    tol = LOSS_TOLERANCES
    cmp = compare_curves(runs["float32"]["loss"], runs["bfloat16"]["loss"], tol["window"])
    pa = {k: runs[k]["val"]["pa_mpjpe_mm"] for k in runs}
    pa_diff = abs(bf16_params_fp32_lift["pa_mpjpe_mm"] - pa["float32"])
    curves_ok = (
        cmp["first_step_rel_diff"] <= tol["first_step_rel"]
        and cmp["window_max_rel_diff"] <= tol["window_rel"]
    )
    spread = None  # fp32 from another seed (init and batch order): the scale of the above
    if sizes["bf16"]["spread"] and budget.left() > 60.0 + 2 * runs["float32"]["train_s"]:
        try:
            other = _train(config, parts, "float32", config.seed + 1)
            spread = {
                **compare_curves(runs["float32"]["loss"], other["loss"], tol["window"]),
                "pa_mpjpe_mm_diff": round(abs(other["val"]["pa_mpjpe_mm"] - pa["float32"]), 3),
                "seed": config.seed + 1, "val": other["val"],
            }  # fmt: skip
        except Exception as err:
            spread = {"error": f"{type(err).__name__}: {err}"}
    val_keys = ("pa_mpjpe_mm", "n_mpjpe_mm", "mpjpe_mm")
    report.add({
        "figure": "bf16_correctness", "preset": preset,
        "data": str(data_path) if data_path else "synthetic (tiny preset)",
        "steps": int(config.train.steps), "batch": int(config.train.batch_size),
        "dim_l": int(config.model.dim_l), "seed": int(config.seed),
        "stand_in_prior": "{prior_num_steps} x {prior_hidden}, {prior_steps} steps".format(
            **sizes["bf16"]),
        **cmp, "pa_mpjpe_mm_diff": round(pa_diff, 3),
        "pa_mpjpe_mm_diff_source": "bf16-trained params lifted in fp32 (the library's inference) "
                                   "vs the fp32 run",
        "val_float32": {m: round(fp32["val"][m], 3) for m in val_keys},
        "val_bfloat16_fp32_lift": {m: round(bf16_params_fp32_lift[m], 3) for m in val_keys},
        "val_bfloat16_bf16_lift": {m: round(runs["bfloat16"]["val"][m], 3) for m in val_keys},
        "prepare_s": round(prepare_s, 2), "train_s": {k: runs[k]["train_s"] for k in runs},
        "tolerance": {**tol, "pa_mpjpe_mm": TARGETS["bf16_pa_mpjpe_mm"]},
        "curves_agree": bool(curves_ok),
        "seed_spread_fp32": spread,
        "target": f"curves within tolerance, |d PA-MPJPE| <= {TARGETS['bf16_pa_mpjpe_mm']} mm",
        "met": bool(curves_ok and pa_diff <= TARGETS["bf16_pa_mpjpe_mm"]),
        "loss_float32": [_sig(v, 5) for v in runs["float32"]["loss"]],
        "loss_bfloat16": [_sig(v, 5) for v in runs["bfloat16"]["loss"]],
    })  # fmt: skip


def part_e2e(report: Report, args, sizes: dict, budget: Budget, peaks) -> None:
    import numpy as np

    e2e = _load("epoch_e2e")
    dtypes = _load("inference_dtype")
    c = sizes["e2e"]
    dim_l = sizes["dim_l"]
    params = e2e.build_params(c["encoder"], dim_l)
    batched = e2e.inputs(c["batch"], c["image_px"], c["box_px"])
    single = e2e.inputs(1, c["image_px"], c["box_px"], seed=1)
    base = {"encoder": c["encoder"], "crop_px": e2e.ENCODERS[c["encoder"]][2],
            "image_px": c["image_px"], "dim_l": dim_l}  # fmt: skip
    poses = {}
    last_s = 0.0
    for dtype in ("float32", "bfloat16"):
        if budget.left() < 1.2 * last_s + 10.0:
            report.add({"figure": "epoch_e2e", "status": "skipped", **base, "dtype": dtype,
                        "reason": f"budget: {budget.left():.0f} s left, the last pass took "
                                  f"{last_s:.0f} s"})  # fmt: skip
            continue
        t0 = time.perf_counter()
        try:
            m = e2e.measure(
                dtypes.epoch_params(params, dtype), batched, single, c["steps"],
                c["latency_calls"],
            )  # fmt: skip
            poses[dtype] = np.asarray(m.pop("estimate").pose_world)
            extra = {}
            if dtype != "float32" and "float32" in poses:
                d = np.linalg.norm(poses[dtype] - poses["float32"], axis=-1)
                extra = {"pose_diff_vs_fp32_mm": {"median": _sig(float(np.median(d))),
                                                   "max": _sig(float(d.max()))}}  # fmt: skip
            target = TARGETS["e2e_images_per_s"]
            report.add({
                "figure": "epoch_e2e", **base, "dtype": dtype, "batch": c["batch"],
                "images_per_s": m["images_per_s"], "batch_ms": m["batch_ms"],
                "compile_s": m["compile_batch_s"], **extra,
                "target": f">= {target:,.0f} images/s", "met": bool(m["images_per_s"] >= target),
            })  # fmt: skip
            target = TARGETS["e2e_latency_ms"]
            report.add({
                "figure": "epoch_e2e", **base, "dtype": dtype, "batch": 1,
                "latency_ms_p50": m["latency_ms"], "latency_ms_p90": m["latency_p90_ms"],
                "compile_s": m["compile_single_s"], "calls": c["latency_calls"],
                "target": f"< {target} ms", "met": bool(m["latency_ms"] < target),
            })  # fmt: skip
        except Exception as err:
            report.error("epoch_e2e", err, **base, dtype=dtype)
        last_s = time.perf_counter() - t0


PART_FNS = {"step": part_step, "lift": part_lift, "e2e": part_e2e, "bf16": part_bf16}


class Terminated(BaseException):
    """SIGTERM (the suite's `timeout`): the part in flight stops, the summary is written (a
    BaseException, so that the per-figure guards do not catch it)."""


def _on_sigterm(signum, frame):
    raise Terminated(f"signal {signum}")


# ----------------------------------------------------------------------------- summary
def _value(row: dict) -> str:
    fig = row["figure"]
    if row["status"] != "ok":
        return row["status"] + ": " + str(row.get("error") or row.get("reason", ""))[:70]
    if fig == "liftnet_step":
        t = f", {row['tflops']} TFLOP/s" if row.get("tflops") is not None else ""
        p = f" ({100 * row['frac_of_peak']:.1f}% of {row['peak_kind']} peak)" if row.get(
            "frac_of_peak") is not None else ""  # fmt: skip
        return f"{row['samples_per_s']:,.0f} samples/s, {row['ms_per_step']} ms/step{t}{p}"
    if fig == "liftnet_step_ratio":
        return f"{row['ratio']}x {row['denominator']}"
    if fig == "lift":
        return f"{row['poses_per_s']:,.0f} poses/s ({row['ms']} ms)"
    if fig == "epoch_e2e":
        if row["batch"] == 1:
            return f"p50 {row['latency_ms_p50']} ms, p90 {row['latency_ms_p90']} ms"
        return f"{row['images_per_s']:,.1f} images/s ({row['batch_ms']} ms/batch)"
    if fig == "bf16_correctness":
        return (
            f"first-step loss rel diff {row['first_step_rel_diff']}, window max "
            f"{row['window_max_rel_diff']}, |d PA-MPJPE| {row['pa_mpjpe_mm_diff']} mm"
        )
    if fig == "part":
        return f"{row.get('seconds', '')} s"
    return ""


def _what(row: dict) -> str:
    fig = row["figure"]
    bits = [row.get("impl"), row.get("dtype"), f"batch {row['batch']}" if "batch" in row else None]
    if fig == "bf16_correctness":
        bits = [row.get("preset"), f"{row.get('steps')} steps"]
    if fig == "part":
        bits = [row.get("part")]
    return ", ".join(str(b) for b in bits if b)


def summary_table(rows: list[dict], device: str, smoke: bool) -> str:
    lines = [
        f"GPU suite on {device}"
        + (
            " (--smoke: tiny sizes, the torch reference at its own fixed sizes: the ratios mean"
            " nothing; the targets are for one H100)"
            if smoke
            else ""
        ),
        "",
        "| figure | what | value | compile s | target | met |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row["figure"] in ("environment",):
            continue
        met = row.get("met")
        lines.append(
            f"| {row['figure']} | {_what(row)} | {_value(row)} | "
            f"{row.get('compile_s', '') if row.get('compile_s') is not None else ''} | "
            f"{row.get('target') or ''} | {'' if met is None else ('yes' if met else 'NO')} |"
        )
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main
def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (the CPU smoke run, CI)")
    ap.add_argument("--out", default=os.environ.get("OUT") or "gpu_suite_out")
    ap.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    ap.add_argument("--budget-s", type=float, default=None, help="whole-run time budget")
    ap.add_argument("--rounds", type=int, default=None, help="timing rounds of the step part")
    ap.add_argument("--step-batches", type=int, nargs="+", default=None, help="default 256 2048")
    ap.add_argument("--lift-batches", type=int, nargs="+", default=None, help="default 4096 65536")
    ap.add_argument(
        "--torch-python",
        default=sys.executable,
        help="the interpreter with torch for the reference ('none': skip torch)",
    )
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch's CPU threads (default: 2 with --smoke, else every core)",
    )
    ap.add_argument(
        "--torch-modes",
        nargs="+",
        choices=("eager", "compile"),
        default=None,
        help="default: both; eager only with --smoke",
    )
    ap.add_argument("--reference", default=None, help=f"default: {REFERENCE} in a shared dir")
    ap.add_argument("--data-path", default=None, help=f"default: {MOCAP_NPZ} in a shared dir")
    args = ap.parse_args(argv)  # fmt: skip

    sizes = dict(SIZES["smoke" if args.smoke else "full"])
    if args.rounds is not None:
        sizes["rounds"] = args.rounds
    if args.step_batches is not None:
        sizes["step_batches"] = tuple(args.step_batches)
    if args.lift_batches is not None:
        sizes["lift_batches"] = tuple(args.lift_batches)
    if args.torch_modes is not None:
        sizes["torch_modes"] = tuple(args.torch_modes)
    if args.torch_threads is None:
        args.torch_threads = 2 if args.smoke else (os.cpu_count() or 1)
    budget = Budget(args.budget_s if args.budget_s is not None else sizes["budget_s"])

    import jax

    dev = jax.devices()[0]
    device = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
    peaks = card_peaks(getattr(dev, "device_kind", "")) if dev.platform == "gpu" else None
    report = Report(Path(args.out), device)
    report.add({
        "figure": "environment", "jax": jax.__version__, "backend": jax.default_backend(),
        "device_count": jax.device_count(), "smoke": args.smoke, "budget_s": budget.total_s,
        "peak_tflops": peaks, "python": sys.version.split()[0],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "preallocate": os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", ""),
    })  # fmt: skip
    summary = lambda: (
        summary_table(report.rows, device, args.smoke)
        + (f"\nwhole run: {budget.used():.0f} s (budget {budget.total_s:.0f} s)\n")
    )
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main else None
    try:
        for part in [p for p in PARTS if p in args.parts]:
            need = sizes["need_s"][part]
            if budget.left() < need:
                why = f"budget: {budget.left():.0f} s left, needs ~{need:.0f} s"
                report.add({"figure": "part", "part": part, "status": "skipped", "reason": why})
                continue
            t0 = time.perf_counter()
            status, stop = {}, False
            try:
                PART_FNS[part](report, args, sizes, budget, peaks)
            except (Exception, Terminated) as err:
                stop = isinstance(err, Terminated)
                status = {"status": "error", "error": f"{type(err).__name__}: {err}",
                          "traceback": traceback.format_exc()[-2000:]}  # fmt: skip
            report.add({"figure": "part", "part": part, **status,
                        "seconds": round(time.perf_counter() - t0, 1)})  # fmt: skip
            # After each part, so that a run killed later still leaves its table.
            (Path(args.out) / "gpu_suite_summary.md").write_text(summary())
            if stop:
                break
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    table = summary()
    (Path(args.out) / "gpu_suite_summary.md").write_text(table)
    print(table, flush=True)
    return report.rows


if __name__ == "__main__":
    # Before JAX starts: JAX and the torch worker share the GPU, so JAX must not take 75% of
    # its memory up front.
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    sys.path.insert(0, str(REPO))  # epoch_jax from this checkout (not installed there)
    main()
