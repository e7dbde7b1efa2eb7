"""What the GPU suite's parts share (`benchmarks/gpu_suite.py`): where the PyTorch reference and
the data are, the targets and the cards' datasheet peaks, the run's time budget, the report
(one JSON line per figure) and its summary table, and `load` for the suite's sibling modules.
"""

from __future__ import annotations

import importlib.util
import json
import math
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


def load(name: str):
    """A benchmarks/ script as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"gpu_suite_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def find_shared(relative: str, given: str | None) -> Path | None:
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


def sig(x: float, digits: int = 4):
    return float(f"{x:.{digits}g}") if x is not None and math.isfinite(x) else None


def median(values):
    v = sorted(values)
    n = len(v)
    return None if n == 0 else (v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))


def card_peaks(device_kind: str) -> dict | None:
    """The datasheet peaks (`PEAK_TFLOPS`) of a device kind, None when unknown (a CPU)."""
    for name, peaks in PEAK_TFLOPS:
        if name.lower() in device_kind.lower():
            return peaks
    return None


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
