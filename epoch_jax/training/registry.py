"""Model name -> `Task`, importing the task module only when it is asked for.

Importing a task pulls in its networks (RegNet's ResNet-50, ...), so `train.py --model=flow`
must not import the others. Besides the built-in names, `get_task` accepts a
`package.module:TaskClass` spec, so a user (or a test) can train a task that is not listed.
"""

from __future__ import annotations

import importlib

from epoch_jax.training.task import Task

# name -> "module:class". The class is constructed with no arguments and holds no state;
# configs reach the task through its methods (training/task.py).
_BUILTIN_TASKS = {
    "flow": "epoch_jax.training.flow_task:FlowTask",
    "liftnet": "epoch_jax.training.liftnet_task:LiftNetTask",
    "regnet": "epoch_jax.training.regnet_task:RegNetTask",
}
_TASK_METHODS = ("load_data", "init_state", "evaluate", "finalize")


def available_models() -> tuple[str, ...]:
    """The built-in model names, in a stable order."""
    return tuple(_BUILTIN_TASKS)


def is_builtin(model_name: str) -> bool:
    """Whether `model_name` is one of `available_models()` (not a module:class spec)."""
    return model_name in _BUILTIN_TASKS


def get_task(model_name: str) -> Task:
    """A fresh `Task` for a built-in model name or a `package.module:TaskClass` spec."""
    if model_name in _BUILTIN_TASKS:
        spec = _BUILTIN_TASKS[model_name]
    elif ":" in model_name:
        spec = model_name
    else:
        raise ValueError(
            f"unknown model {model_name!r}: choose one of {', '.join(available_models())} "
            "(or give a task class as 'package.module:TaskClass')"
        )
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ValueError(f"model spec must read 'package.module:TaskClass', received {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name is not None and (module_name + ".").startswith(err.name + "."):
            raise ValueError(
                f"model {model_name!r}: its task module {module_name!r} cannot be imported ({err})"
            ) from err
        raise  # a dependency of the task module is missing: show the real error
    try:
        task_class = getattr(module, class_name)
    except AttributeError as err:
        raise ValueError(
            f"model {model_name!r}: module {module_name!r} has no class {class_name!r}"
        ) from err
    task = task_class()
    missing = [m for m in (*_TASK_METHODS, "name") if not hasattr(task, m)]
    if missing:
        raise TypeError(
            f"{spec} does not implement the Task protocol (epoch_jax/training/task.py): "
            f"missing {missing}"
        )
    if model_name in _BUILTIN_TASKS and task.name != model_name:
        raise ValueError(f"{spec}.name must be {model_name!r}, received {task.name!r}")
    return task
