"""Paper module b, task description: the task language, its registry of task types, missions.

    from missions import load_mission, preview
    mission = load_mission("examples/square.task", robot)
    result = preview(mission, robot)

See docs in `missions.base` for the TaskType protocol a plugin implements.
"""

from missions.base import (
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
from missions.load import load_mission, parse_mission
from missions.mission import Mission, Repeat, Step
from missions.registry import (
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
