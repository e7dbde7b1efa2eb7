"""Train one model: `python train.py --model=flow|liftnet|regnet [--workdir=...] [--config=...]`.

A thin wrapper of `epoch-jax train` (`epoch_jax.commands.train`, which documents the flags);
`--config.train.steps=100` overrides a field of the config.
"""

from epoch_jax.commands import train

if __name__ == "__main__":
    train.main(prog="train.py")
