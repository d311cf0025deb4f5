"""The one registry of task types: built-ins and users' plugins, registered the same way.

A user's package adds a task type through the entry-point group `omnilab.tasks`, e.g. in its
pyproject.toml:

    [project.entry-points."omnilab.tasks"]
    spiral = "omnilab_spiral:SpiralType"

The object named may be a TaskType instance, a TaskType class (instantiated with no arguments),
a sequence of either, or a function returning one of those. Nothing in the platform is edited.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from functools import lru_cache
from importlib.metadata import entry_points
from typing import Any

from missions.base import CATEGORIES, TaskType
from missions.builtin import builtin_types
from missions.parser import MissionParser
from omnilab.errors import ConfigError

ENTRY_POINT_GROUP = "omnilab.tasks"
RESERVED = frozenset({"start", "repeat", "end", "statement"})
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
# A definition in a lark fragment: `name:`, `?name:`, `!name:`, `NAME:`, `NAME.2:` at a line start.
_DEFINITION = re.compile(r"^\s*[?!]?([A-Za-z_][A-Za-z0-9_]*)(?:\.-?\d+)?\s*:", re.MULTILINE)


class Registry:
    """Task types by name, and the parser composed from their grammar fragments."""

    def __init__(self, types: Iterable[TaskType] = (), *, origin: str = "built-in") -> None:
        self._types: dict[str, TaskType] = {}
        self._origins: dict[str, str] = {}
        self._parser: MissionParser | None = None
        for t in types:
            self.register(t, origin=origin)

    def register(self, task_type: TaskType, *, origin: str = "code") -> None:
        """Add a task type; its grammar is checked here so a bad plugin is named at once."""
        where = f"task type {getattr(task_type, 'name', task_type)!r} ({origin})"
        if not isinstance(task_type, TaskType):
            raise ConfigError(
                "is not a TaskType: it needs name, grammar, category, usage, build, plan, apply",
                source=where,
            )
        name = task_type.name
        if not isinstance(name, str) or not _NAME.match(name):
            raise ConfigError(
                "name must be lower-case letters, digits and '_', starting with a letter",
                source=where,
            )
        if name in RESERVED:
            raise ConfigError(f"the name '{name}' is reserved by the language", source=where)
        if name in self._types:
            raise ConfigError(
                f"clashes with the task type of the same name from {self._origins[name]}",
                source=where,
            )
        if task_type.category not in CATEGORIES:
            raise ConfigError(
                f"category {task_type.category!r} is not one of {', '.join(CATEGORIES)}",
                source=where,
            )
        defined = _DEFINITION.findall(task_type.grammar)
        if name not in defined:
            raise ConfigError(
                f"its grammar must define a rule named '{name}', e.g. {name}: \"{name}\" NUMBER",
                source=where,
            )
        for d in defined:
            if d != name and not d.startswith(f"{name}_") and not d.startswith(f"{name.upper()}_"):
                raise ConfigError(
                    f"its grammar defines '{d}'; other rules and terminals of a task type must "
                    f"start with '{name}_' or '{name.upper()}_' so fragments cannot clash",
                    source=where,
                )
        self._types[name] = task_type
        self._origins[name] = origin
        self._parser = None

    def get(self, name: str) -> TaskType:
        return self._types[name]

    def origin(self, name: str) -> str:
        return self._origins[name]

    def __contains__(self, name: object) -> bool:
        return name in self._types

    def __iter__(self) -> Iterator[TaskType]:
        return iter(self._types.values())

    def __len__(self) -> int:
        return len(self._types)

    def names(self) -> list[str]:
        return list(self._types)

    def parser(self) -> MissionParser:
        """The parser for the current set of types (built once, rebuilt after a registration)."""
        if self._parser is None:
            self._parser = MissionParser(self)
        return self._parser

    def load_entry_points(self, group: str = ENTRY_POINT_GROUP) -> list[str]:
        """Register every task type that installed distributions declare; returns their names."""
        added: list[str] = []
        for ep in sorted(entry_points(group=group), key=lambda e: e.name):
            dist = ep.dist.name if ep.dist is not None else "?"
            origin = f"plugin {ep.name} = {ep.value} from {dist}"
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin is named, not a traceback deep in importlib
                raise ConfigError(
                    f"failed to load: {type(exc).__name__}: {exc}", source=origin
                ) from exc
            for task_type in _instances(obj, origin):
                self.register(task_type, origin=origin)
                added.append(task_type.name)
        return added


def _instances(obj: Any, origin: str) -> list[TaskType]:
    """Normalise what an entry point names into TaskType instances."""
    if isinstance(obj, type):
        return [obj()]
    if isinstance(obj, TaskType):
        return [obj]
    if isinstance(obj, list | tuple):
        return [t for item in obj for t in _instances(item, origin)]
    if callable(obj):
        return _instances(obj(), origin)
    raise ConfigError(
        f"names {type(obj).__name__} {obj!r}; expected a TaskType, a class, a list or a factory",
        source=origin,
    )


def builtin_registry() -> Registry:
    """A fresh registry with only the built-in task types."""
    return Registry(builtin_types())


def load_registry(*, plugins: bool = True) -> Registry:
    """A fresh registry: built-ins plus (by default) every installed plugin."""
    registry = builtin_registry()
    if plugins:
        registry.load_entry_points()
    return registry


@lru_cache(maxsize=1)
def default_registry() -> Registry:
    """The registry the command line uses, discovered once per process."""
    return load_registry()
