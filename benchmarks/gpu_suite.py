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
  datasheet peak for the arithmetic each one uses (`suite.PEAK_TFLOPS`: bf16 tensor cores for
  the bf16 step; TF32 for epoch_jax's float32 step, XLA's default for float32 dots on a GPU;
  plain float32 for torch, whose default matmul precision is full float32).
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
  seed), only the compute dtype differs; the per-step losses compared
  (`suite_parts.LOSS_TOLERANCES`) and val PA-MPJPE within 1 mm. A third run, float32 from
  seed 1 (another init and batch order), gives the seed-to-seed spread of the same numbers for
  scale (when the budget allows; not with `--smoke`).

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

This script holds the sizes and the run; the parts are `benchmarks/suite_step.py` (`step`, with
the torch worker) and `benchmarks/suite_parts.py` (`lift`, `e2e`, `bf16`), and what they share
(budget, report, summary table, targets, where the reference and data are) is
`benchmarks/suite.py`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

# benchmarks/ is not a package: its modules import each other from this folder.
sys.path.insert(0, str(Path(__file__).resolve().parent))

import suite
import suite_parts
import suite_step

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


PART_FNS = {
    "step": suite_step.part_step,
    "lift": suite_parts.part_lift,
    "e2e": suite_parts.part_e2e,
    "bf16": suite_parts.part_bf16,
}


class Terminated(BaseException):
    """SIGTERM (the suite's `timeout`): the part in flight stops, the summary is written (a
    BaseException, so that the per-figure guards do not catch it)."""


def _on_sigterm(signum, frame):
    raise Terminated(f"signal {signum}")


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
    ap.add_argument("--reference", default=None, help=f"default: {suite.REFERENCE} in a shared dir")
    ap.add_argument("--data-path", default=None, help=f"default: {suite.MOCAP_NPZ} in a shared dir")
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
    budget = suite.Budget(args.budget_s if args.budget_s is not None else sizes["budget_s"])

    import jax

    dev = jax.devices()[0]
    device = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
    peaks = suite.card_peaks(getattr(dev, "device_kind", "")) if dev.platform == "gpu" else None
    report = suite.Report(Path(args.out), device)
    report.add({
        "figure": "environment", "jax": jax.__version__, "backend": jax.default_backend(),
        "device_count": jax.device_count(), "smoke": args.smoke, "budget_s": budget.total_s,
        "peak_tflops": peaks, "python": sys.version.split()[0],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "preallocate": os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", ""),
    })  # fmt: skip
    summary = lambda: (
        suite.summary_table(report.rows, device, args.smoke)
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
    sys.path.insert(0, str(suite.REPO))  # epoch_jax from this checkout (not installed there)
    main()
