"""Paper module b, task description: the task language, its registry of task types, missions.

    from ipc1_control.tasks import load_mission, preview
    mission = load_mission("examples/square.task", robot)
    result = preview(mission, robot)

See docs in `ipc1_control.tasks.base` for the TaskType protocol a plugin implements.
"""

from ipc1_control.tasks.base import (
    CATEGORIES,
    CONTROL,
    MOTION,
    RECORD,
    SENSOR,
    SETTING,
    Arg,
    Args,
    PlanContext,
    Task,
    TaskType,
    TaskTypeBase,
)
from ipc1_control.tasks.mission import Mission, Repeat, Step
from ipc1_control.tasks.parser import load_mission, parse_mission
from ipc1_control.tasks.registry import (
    ENTRY_POINT_GROUP,
    Registry,
    builtin_registry,
    default_registry,
    load_registry,
)

__all__ = [
    "CATEGORIES",
    "CONTROL",
    "ENTRY_POINT_GROUP",
    "MOTION",
    "RECORD",
    "SENSOR",
    "SETTING",
    "Arg",
    "Args",
    "Mission",
    "PlanContext",
    "Registry",
    "Repeat",
    "Step",
    "Task",
    "TaskType",
    "TaskTypeBase",
    "builtin_registry",
    "default_registry",
    "load_mission",
    "load_registry",
    "parse_mission",
]
