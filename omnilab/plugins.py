"""Named factories that a robot description selects: built-ins, ones registered in code, and a
user's package's, found through an entry-point group.

One registry serves every such extension point (servo-control models, sonar filters), so they
are found, listed and reported the same way; the errors are ConfigErrors naming the robot file's
key, raised at start-up (an edge), never inside a loop. Task types have their own registry
(missions.registry): they bring grammar, not a factory.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from typing import Any, Generic, TypeVar

from omnilab.errors import ConfigError, OmnilabError

F = TypeVar("F", bound=Callable[..., object])


class PluginRegistry(Generic[F]):
    """Factories by name for one extension point.

    `group` is the entry-point group a package declares its factories in, `kind` what they make
    (for messages, e.g. "servo controller") and `key` the robot file's key that selects one.
    """

    def __init__(self, group: str, kind: str, key: str, builtin: Mapping[str, F]) -> None:
        self.group = group
        self.kind = kind
        self.key = key
        self._builtin = dict(builtin)
        self._registered: dict[str, F] = {}

    def register(self, name: str, factory: F) -> None:
        """Register a factory in code (tests, notebooks); packages use the entry-point group."""
        self._registered[name] = factory

    def unregister(self, name: str) -> None:
        self._registered.pop(name, None)

    def _entry_points(self) -> dict[str, metadata.EntryPoint]:
        return {ep.name: ep for ep in metadata.entry_points(group=self.group)}

    def available(self) -> list[str]:
        """Every name a robot file may select, sorted."""
        return sorted({*self._builtin, *self._registered, *self._entry_points()})

    def factory(self, name: str, *, source: str | None = None) -> F:
        """The factory called `name`: registered in code, built-in, or an installed entry point."""
        if name in self._registered:
            return self._registered[name]
        if name in self._builtin:
            return self._builtin[name]
        eps = self._entry_points()
        if name not in eps:
            raise ConfigError(
                f"unknown {self.kind} '{name}'; known {self.kind}s: {', '.join(self.available())} "
                f"(packages add theirs in the entry-point group '{self.group}')",
                source=source,
                key=self.key,
            )
        ep = eps[name]
        try:
            factory = ep.load()
        except Exception as exc:  # a user's broken package: say which entry point
            raise ConfigError(
                f"{self.kind} '{name}' (entry point {ep.value}) failed to load: "
                f"{type(exc).__name__}: {exc}",
                source=source,
                key=self.key,
            ) from exc
        if not callable(factory):
            raise ConfigError(
                f"{self.kind} '{name}' (entry point {ep.value}) is not a class or factory",
                source=source,
                key=self.key,
            )
        return factory

    def make(
        self,
        name: str,
        *args: Any,
        source: str | None,
        params_key: str,
        methods: Sequence[str],
        signature: str,
    ) -> Any:
        """`factory(name)(*args)`, checked: a factory that rejects its params (TypeError,
        ValueError, KeyError) names `params_key`; an object without `methods` names `key`, with
        the `signature` it should have."""
        try:
            made = self.factory(name, source=source)(*args)
        except OmnilabError:
            raise
        except (TypeError, ValueError, KeyError) as exc:
            raise ConfigError(
                f"{self.kind} '{name}' rejected its params: {type(exc).__name__}: {exc}",
                source=source,
                key=params_key,
            ) from exc
        if not all(callable(getattr(made, m, None)) for m in methods):
            raise ConfigError(
                f"{self.kind} '{name}' made a {type(made).__name__} without {signature}",
                source=source,
                key=self.key,
            )
        return made
