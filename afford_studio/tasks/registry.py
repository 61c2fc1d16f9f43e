"""The task registry: the one place every other module asks for a task (``get_task``, ``task_names``).

Tasks are registered once, in ``afford_studio.tasks`` (its ``__init__`` lists the task modules in table
order). Names are looked up spelling-free: "pull_drawer", "Pull-Drawer" and "pulldrawer" all find PullDrawer,
as does any of a task's aliases.
"""

from __future__ import annotations

from afford_studio.errors import UnknownName
from afford_studio.tasks.spec import TaskSpec

_TASKS: dict[str, TaskSpec] = {}
_KEYS: dict[str, str] = {}  # task_key(name or alias) -> name


def task_key(name: str) -> str:
    """The spelling-free key of a task name: 'pull_drawer', 'Pull-Drawer', 'pulldrawer' -> 'pulldrawer'."""
    return str(name).replace("_", "").replace("-", "").lower()


def register(spec: TaskSpec) -> TaskSpec:
    """Add ``spec`` (ValueError when its name or an alias is already taken, by any spelling)."""
    keys = [task_key(spec.name), *(task_key(a) for a in spec.aliases)]
    for k in keys:
        if k in _KEYS:
            raise ValueError(f"task {spec.name}: the name {k!r} is already registered for {_KEYS[k]}")
    _TASKS[spec.name] = spec
    for k in keys:
        _KEYS[k] = spec.name
    return spec


def task_names() -> tuple[str, ...]:
    """Every registered task, in registration (= table) order."""
    return tuple(_TASKS)


def normalize_task(task: str) -> str:
    """'pull_drawer', 'pulldrawer', 'PullDrawer' (or an alias) -> 'PullDrawer'; ``UnknownName`` otherwise."""
    name = _KEYS.get(task_key(task))
    if name is None:
        raise UnknownName("--task", f"unknown task {str(task)[:80]!r}; choose one of {task_names()}")
    return name


def get_task(task: str) -> TaskSpec:
    """The ``TaskSpec`` of ``task`` (any spelling or alias); ``UnknownName`` for an unknown one."""
    return _TASKS[normalize_task(task)]


def tasks_of_kind(kind: str) -> tuple[str, ...]:
    """The tasks that manipulate parts of ``kind`` ("door" | "drawer"), in registration order."""
    return tuple(n for n, s in _TASKS.items() if s.kind == kind)
