"""Split roles -> the dataset's own split names (`config.data.split`).

A pipeline role ("train", "val", ...) names a split of a dataset through
`config_data.split[role]`; the loaders (h36m, mpi_inf_3dhp, pw3d) and the pipeline that calls
them resolve it the same way. It sits below both so that no loader imports the pipeline.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import ml_collections


def _get(cfg: Any, name: str, default=None):
    if isinstance(cfg, Mapping | ml_collections.ConfigDict):
        return cfg.get(name, default)
    return getattr(cfg, name, default)


def dataset_split(config_data, split: str) -> str:
    """The dataset's split name for a role: `config_data.split[role]`, the role itself when
    unset or empty; a plain string `config_data.split` names one split for every role."""
    names = _get(config_data, "split")
    if isinstance(names, str):
        return names
    mapped = _get(names, split) if names is not None else None
    return split if mapped in (None, "") else mapped
