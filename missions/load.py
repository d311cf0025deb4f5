"""The way in to the task language: a task file or text to a `Mission`, with the default
registry (built-ins and installed plugins) unless one is given."""

from __future__ import annotations

from pathlib import Path

from missions.mission import Mission
from missions.registry import Registry, default_registry
from omnilab.errors import UsageError
from omnilab.robot import Robot, load_robot


def parse_mission(
    text: str,
    source: str = "<string>",
    robot: Robot | None = None,
    *,
    registry: Registry | None = None,
    base_dir: Path | None = None,
) -> Mission:
    """Parse mission text; raise SourceError (`file:line:col: ...`) on the first problem."""
    registry = registry if registry is not None else default_registry()
    robot = robot if robot is not None else load_robot()
    return registry.parser().parse(text, source=source, robot=robot, base_dir=base_dir)


def load_mission(
    path: str | Path, robot: Robot | None = None, *, registry: Registry | None = None
) -> Mission:
    """Read and parse a task file; the file's name is the source in every message."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise UsageError(f"{path}: is a directory, expected a task file") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return parse_mission(text, str(path), robot, registry=registry, base_dir=path.resolve().parent)
