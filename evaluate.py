"""Evaluate a trained model: `python evaluate.py --dataset=D [--workdir=DIR] [--model=M] ...`.

A thin wrapper of `epoch-jax evaluate` (`epoch_jax.commands.evaluate`, which documents the
flags); `--config.data.<field>=v` overrides a field of the data config.
"""

from epoch_jax.commands import evaluate

if __name__ == "__main__":
    evaluate.main(prog="evaluate.py")
