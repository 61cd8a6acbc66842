"""Tasks: key frames + stages, the open versioned file format, and the task set.

See `jaxvl.tasks.format` for the on-disk layout (a directory with `task.json` and one
`.npz` per key frame) and its validation rules.
"""

from jaxvl.tasks.format import (
    CATEGORIES,
    FORMAT_VERSION,
    Stage,
    Task,
    TaskFormatError,
    list_tasks,
    load_task,
    save_task,
    sim_dict,
    task_json,
    tasks_equal,
)

__all__ = [
    "CATEGORIES",
    "FORMAT_VERSION",
    "Stage",
    "Task",
    "TaskFormatError",
    "list_tasks",
    "load_task",
    "save_task",
    "sim_dict",
    "task_json",
    "tasks_equal",
]
