"""The tasks: one module per task, each defining a ``TaskSpec`` (``spec.py``); the registry (``registry.py``)
is where the rest of the project asks for them.

Adding a task: write ``afford_studio/tasks/<task>.py`` with its ``SPEC`` and add the module to ``_MODULES``
below (registration order is the order of every table and listing). The catalog's splits, the simulator's
reset and success test, the expert's motion, the ground-truth affordance, the step limit, the dataset
export's instruction, the paper tables and the CLI's ``--task`` choices all follow from the spec.

Layer: imports only ``afford_studio.errors`` (and numpy), so ``assets`` and ``sim`` can use it.
"""

from __future__ import annotations

from afford_studio.tasks import close_drawer, open_door, pull_drawer
from afford_studio.tasks.registry import get_task, normalize_task, register, task_key, task_names, tasks_of_kind
from afford_studio.tasks.spec import KIND_SI_UNIT, KIND_UNITS, TaskSpec

_MODULES = (open_door, pull_drawer, close_drawer)
for _m in _MODULES:
    register(_m.SPEC)

__all__ = ["KIND_SI_UNIT", "KIND_UNITS", "TaskSpec", "get_task", "normalize_task", "register", "task_key", "task_names",
           "tasks_of_kind"]
