"""The pieces every task type is made of: the task record, its parsed arguments, the planning
context, and the `TaskType` protocol that built-in and user task types both implement.

Why a protocol and a registry rather than a big `if` in the parser: the paper's platform is open,
a user adds a task "by adding code to task description, motion planning and interpolation only".
Here that is one object with a grammar fragment (task description), `build` (turn the parsed words
into a typed, validated task) and `plan` (motion planning into `Plan`s the interpolator runs).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

from missions.actions import ACTIONS, Action
from omnilab.errors import SourceError
from omnilab.geometry import Pose2D
from omnilab.robot import Robot

if TYPE_CHECKING:
    from missions.planning import MotionLimits, Plan

# What a task is for, so the executor and the preview know what to do with it.
MOTION = "motion"  # planned into Plans and driven
SETTING = "setting"  # updates the planning context (limits, pose, stop distance)
SENSOR = "sensor"  # a sensor-control command for IPC-2
RECORD = "record"  # starts or stops a recording
CONTROL = "control"  # wait, pause, repeat: shapes the mission's flow
CATEGORIES = (MOTION, SETTING, SENSOR, RECORD, CONTROL)


@dataclass(frozen=True, kw_only=True)
class Task:
    """Base of every parsed task: where it came from, so any later error can point at the line.

    Subclasses add their own (positional) fields in SI units and radians. The location fields are
    filled in by the parser after `build`, so a task type's `build` never has to pass them.
    """

    type_name: str = ""  # name of the TaskType that built it
    source: str = "<string>"
    line: int = 0
    column: int = 0
    statement: str = ""  # the statement as written, comment stripped

    @property
    def where(self) -> str:
        return f"{self.source}:{self.line}:{self.column}"

    def error(self, message: str) -> SourceError:
        """A SourceError pointing at this task's statement."""
        return SourceError(message, source=self.source, line=self.line, column=self.column)


@dataclass(frozen=True)
class Arg:
    """One value token of a statement as written: its terminal type, text and position."""

    type: str  # lark terminal name: NUMBER, INT, PATH, or a plugin's own
    text: str
    line: int
    column: int


@dataclass(frozen=True)
class Args:
    """The parsed words of one statement, handed to `TaskType.build`.

    `values` are the value tokens in order (keywords dropped); `flags` the names of the sub-rules
    that matched (for example `arc_rotate` for the trailing `rotate` of an arc). Helpers convert
    and raise errors that point at the exact argument.
    """

    robot: Robot
    source: str
    line: int
    column: int
    statement: str
    values: tuple[Arg, ...]
    flags: frozenset[str] = frozenset()
    base_dir: Path | None = None  # directory of the mission file, for relative paths

    def __len__(self) -> int:
        return len(self.values)

    def number(self, i: int) -> float:
        return float(self.values[i].text)

    def integer(self, i: int) -> int:
        return int(self.values[i].text)

    def text(self, i: int) -> str:
        """A word or path, with surrounding double quotes removed."""
        raw = self.values[i].text
        if len(raw) >= 2 and raw[0] == raw[-1] == '"':
            return raw[1:-1]
        return raw

    def numbers(self) -> tuple[float, ...]:
        return tuple(float(a.text) for a in self.values)

    def integers(self) -> tuple[int, ...]:
        return tuple(int(a.text) for a in self.values)

    def has(self, flag: str) -> bool:
        return flag in self.flags

    def error(self, i: int | None, message: str) -> SourceError:
        """A SourceError at argument `i` (or at the statement when `i` is None)."""
        if i is None or not self.values:
            return SourceError(message, source=self.source, line=self.line, column=self.column)
        arg = self.values[i]
        return SourceError(message, source=self.source, line=arg.line, column=arg.column)


@dataclass(frozen=True, kw_only=True)
class PlanContext:
    """What planning a task depends on besides the task: the pose it starts from, the limits in
    force, the stop distance. Settings tasks return an updated copy; motion tasks move `pose`.
    """

    robot: Robot
    pose: Pose2D
    limits: MotionLimits
    stop_distance_m: float | None = None  # None: braking distance + robot.limits.stop_margin_m
    period_s: float = 0.01  # interpolation period, robot.rates.kinematics_period_s
    base_dir: Path | None = None  # relative file names in tasks resolve here
    extra: dict[str, Any] = field(default_factory=dict, compare=False)  # for plugins' own state

    @classmethod
    def start(
        cls, robot: Robot, pose: Pose2D | None = None, base_dir: Path | None = None
    ) -> PlanContext:
        """The context at the start of a mission: the robot's default limits, pose at the origin."""
        from missions.planning import MotionLimits

        return cls(
            robot=robot,
            pose=pose if pose is not None else Pose2D(0.0, 0.0, 0.0),
            limits=MotionLimits.defaults(robot),
            period_s=robot.rates.kinematics_period_s,
            base_dir=base_dir,
        )

    def replace(self, **changes: Any) -> PlanContext:
        return dataclasses.replace(self, **changes)

    def resolve(self, path: str) -> Path:
        """A path written in a task, relative to the mission file's directory."""
        p = Path(path).expanduser()
        if not p.is_absolute() and self.base_dir is not None:
            p = self.base_dir / p
        return p


@runtime_checkable
class TaskType(Protocol):
    """A kind of task: its grammar, how to build it, how to plan it.

    - `name`: lower-case identifier; the grammar's top rule has this name, and every other rule
      or terminal the fragment defines starts with `name_` (or `NAME_`), so fragments never clash.
    - `grammar`: a lark fragment, e.g. `spiral: "spiral" INT NUMBER`. The shared terminals
      NUMBER (signed real), INT (signed whole number) and PATH (a word or a "quoted string")
      may be used; spaces and `#` comments are ignored.
    - `category`: one of MOTION, SETTING, SENSOR, RECORD, CONTROL.
    - `usage`: how a person writes it, e.g. `spiral TURNS PITCH` (shown in help and errors).
    - `build(args)`: validate and convert (degrees to radians) into a frozen `Task` dataclass;
      raise `args.error(i, ...)` for a bad value.
    - `plan(task, ctx)`: for motion types, one Plan or a sequence of Plans run in order, starting
      at `ctx.pose`; None for the others.
    - `apply(task, ctx)`: the planning context after this task (settings change it).
    - `act(task, ctx)` (optional; `TaskTypeBase` has it): what IPC-1 does when it runs the task,
      one of `missions.actions` (a hold, a sensor control, a recording, a pose set, a motion
      known only at run time), or None to drive what `plan` gives. The mission runner acts on
      that, never on the task's class, so a plugin of any category runs like a built-in.
    """

    name: str
    grammar: str
    category: str
    usage: str

    def build(self, args: Args) -> Task: ...

    def plan(self, task: Any, ctx: PlanContext) -> Plan | Sequence[Plan] | None: ...

    def apply(self, task: Any, ctx: PlanContext) -> PlanContext: ...


class TaskTypes(Protocol):
    """The task types a mission was parsed with, by name (missions.registry.Registry is one)."""

    def __iter__(self) -> Iterator[TaskType]: ...

    def get(self, name: str) -> TaskType: ...

    def origin(self, name: str) -> str: ...


def act(task_type: TaskType | Any, task: Task, ctx: PlanContext) -> Action | None:
    """What `task` wants done when IPC-1 runs it: its type's `act`, or None (drive its plans)
    for a type without one. A type that returns anything else is named, at the task's line."""
    method = getattr(task_type, "act", None)
    action = method(task, ctx) if method is not None else None
    if action is not None and not isinstance(action, ACTIONS):
        raise task.error(
            f"task type '{task.type_name}' asked for {type(action).__name__}, which is not an "
            f"action (expected one of {', '.join(a.__name__ for a in ACTIONS)} or None)"
        )
    return action


class TaskTypeBase:
    """Convenience base for a task type: no plan, context unchanged. Override what you need."""

    name: str = ""
    grammar: str = ""
    category: str = MOTION
    usage: str = ""
    # Friendly names of the fragment's own terminals for messages, e.g. {"SPIRAL_DIR": "cw or ccw"}.
    terminals: ClassVar[dict[str, str]] = {}

    def build(self, args: Args) -> Task:
        raise NotImplementedError

    def plan(self, task: Any, ctx: PlanContext) -> Plan | Sequence[Plan] | None:
        return None

    def apply(self, task: Any, ctx: PlanContext) -> PlanContext:
        return ctx

    def act(self, task: Any, ctx: PlanContext) -> Action | None:
        return None


def fmt(value: float) -> str:
    """A number as a person wrote it: 5 not 5.0, 0.8 not 0.80000001."""
    return f"{value:.6g}"
