"""The task kinds, each a record (sim.kinds.record.TaskKind) in a module of its own: how the
expert moves and what counts as success. A task (sim.tasks) names its kind; the env and the
expert ask the kind's record, so a new kind is one module and one entry below."""

from sim.kinds.pick_place import PICK_PLACE
from sim.kinds.push import PUSH
from sim.kinds.record import TaskKind

TASK_KINDS: dict[str, TaskKind] = {k.name: k for k in (PICK_PLACE, PUSH)}


def task_kind(name: str) -> TaskKind:
    """The record of task kind `name`."""
    if name not in TASK_KINDS:
        raise ValueError(f"kind: unknown task kind {name!r}; use one of {', '.join(TASK_KINDS)}")
    return TASK_KINDS[name]
