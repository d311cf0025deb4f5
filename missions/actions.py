"""What a task wants done when IPC-1 runs it, so the mission runner acts on that and never on the
task's class: a built-in task and a user's plugin of the same kind are run the same way.

A task type says it with `act(task, ctx)` (optional; `TaskTypeBase` has it; the runner asks
through `missions.base.act`): one of the actions below, or None for "drive what `plan` gives".
`plan` stays what the preview (`omnilab check`, `omnilab plan`) folds through; `act` may use
what only the run knows (a teach file read at run time, the session's taught points).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from omnilab.geometry import Pose2D

if TYPE_CHECKING:
    from missions.planning import Plan


@dataclass(frozen=True)
class Motion:
    """Drive these plans in order (they start at the context's pose)."""

    plans: Sequence[Plan]


@dataclass(frozen=True)
class ReplayTaught:
    """Drive goto-style through the poses taught in this session (IPC-1 knows them, the
    preview does not)."""


@dataclass(frozen=True)
class Hold:
    """Stop and wait for the operator's resume (the paper's pause task)."""

    reason: str = "pause task"


@dataclass(frozen=True)
class SensorControl:
    """Switch transducers on or off (indices from 0) and/or set the firing period, sent to
    IPC-2 as one SENSOR_CTRL; the mission waits for its acknowledgement."""

    on: tuple[int, ...] = ()
    off: tuple[int, ...] = ()
    period_s: float | None = None  # None: IPC-2's own period is kept


@dataclass(frozen=True)
class StartRecording:
    """Start recording IPC-1's channels into this MCAP file."""

    path: Path


@dataclass(frozen=True)
class StopRecording:
    """Stop the recording that is running (none running: nothing happens)."""


@dataclass(frozen=True)
class SetOdometer:
    """Set the odometer's pose (the robot was placed there)."""

    pose: Pose2D


Action = Motion | ReplayTaught | Hold | SensorControl | StartRecording | StopRecording | SetOdometer
ACTIONS = (Motion, ReplayTaught, Hold, SensorControl, StartRecording, StopRecording, SetOdometer)
