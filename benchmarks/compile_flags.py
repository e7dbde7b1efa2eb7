"""XLA:CPU compile time under the test suite's flags (tests/suite_flags.py) and others.

    .venv/bin/python benchmarks/compile_flags.py [--rounds=2]

Each flag set runs in a fresh process (XLA reads its flags once), the sets alternating over
`--rounds`, so a busy machine slows them alike. Each process times: `lower_s` and `compile_s`
of LiftNet's train step at the smoke sizes of benchmarks/liftnet_step.py (batch 8, width 16,
a 2 x 16 flow; what the suite compiles dozens of times, at its own sizes), `ms_per_step` (the
compiled step's run time: what the flags cost a long CPU run), and `eager_s`: 40
eager jnp expressions on small arrays of new shapes (each op a compilation of its own, as in
the tests that call the library outside jit). Prints one JSON line per process, then one with
the median of each figure per flag set.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
FLAG_SETS = {
    "default": "",
    "opt0": "--xla_backend_optimization_level=0",
    "suite": "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false",
}
STEPS = 50  # timed runs of the compiled step (after one untimed)


def _child() -> dict:
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(HERE))
    import liftnet_step

    jax.config.update("jax_default_matmul_precision", "highest")  # as tests/conftest.py
    step, state, data = liftnet_step.build(8, "float32", 16, flow_steps=2, flow_hidden=16)
    t0 = time.perf_counter()
    lowered = jax.jit(step).lower(state, data, jax.random.key(0))
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    state, metrics = compiled(state, data, jax.random.key(0))
    jax.block_until_ready(metrics)
    t_run = time.perf_counter()
    for _ in range(STEPS):
        state, metrics = compiled(state, data, jax.random.key(0))
    jax.block_until_ready(metrics)
    ms_per_step = 1e3 * (time.perf_counter() - t_run) / STEPS
    t2b = time.perf_counter()
    x = jnp.ones((17, 3))
    for i in range(1, 41):  # a new slice shape every few ops: new programs to compile
        y = (x * i + 1.0) / (i + 2.0) - jnp.sqrt(x[: (i % 17) + 1])[..., :1].sum()
        y.block_until_ready()
    t3 = time.perf_counter()
    return {
        "lower_s": round(t1 - t0, 3),
        "compile_s": round(t2 - t1, 3),
        "ms_per_step": round(ms_per_step, 3),
        "eager_s": round(t3 - t2b, 3),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child()))
        return {}
    runs: dict[str, list[dict]] = {name: [] for name in FLAG_SETS}
    for r in range(args.rounds):
        for name, flags in FLAG_SETS.items():
            env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
            proc = subprocess.run(
                [sys.executable, __file__, "--child"], env=env, capture_output=True, text=True
            )
            if proc.returncode != 0:
                raise RuntimeError(f"{name}: {proc.stderr[-2000:]}")
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            runs[name].append(row)
            print(json.dumps({"flags": name, "xla_flags": flags, "round": r, **row}), flush=True)
    import jax

    summary = {
        "figure": "compile_flags_median",
        "jax": jax.__version__,
        "rounds": args.rounds,
        **{
            name: {k: statistics.median(row[k] for row in rows) for k in rows[0]}
            for name, rows in runs.items()
        },
    }
    print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()
