"""The repo's scripts as modules for tests: `benchmarks/<name>.py` and `configs/<model>.py`
are files, not packages of the library, so tests load them by path (one loader for all)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def load_script(relative: str) -> ModuleType:
    """The module of `REPO / relative` (e.g. "benchmarks/bodies.py"), executed once per call."""
    path = REPO / relative
    name = "script_" + relative.removesuffix(".py").replace("/", "_")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def benchmark(name: str) -> ModuleType:
    """`benchmarks/<name>.py`."""
    return load_script(f"benchmarks/{name}.py")


def config(model: str, preset: str | None = None):
    """`configs/<model>.py`'s `get_config(preset)`."""
    return load_script(f"configs/{model}.py").get_config(preset)
