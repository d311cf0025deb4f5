"""A parsed mission: the tasks in file order, with `repeat` blocks kept as a structure.

Kept as a structure (not unrolled at parse time) so the console can show "repeat 4, pass 2" and a
`repeat 1000` does not become 1000 copies in memory; `expand()` unrolls when a flat list is wanted.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from missions.base import Task, TaskTypes


@dataclass(frozen=True)
class Repeat(Task):
    """`repeat N` ... `end`: the body runs `count` times."""

    count: int
    body: tuple[Task, ...] = ()
    end_line: int = 0  # line of the matching `end`


@dataclass(frozen=True)
class Step:
    """One task of the unrolled mission with the pass of each enclosing repeat (1-based)."""

    task: Task
    passes: tuple[tuple[int, int], ...] = ()  # (pass, count) from the outermost repeat inwards

    @property
    def label(self) -> str:
        """'2/4' for the second pass of a `repeat 4`, '2/4 1/3' when nested, '' outside."""
        return " ".join(f"{k}/{n}" for k, n in self.passes)


@dataclass(frozen=True)
class Mission:
    source: str
    tasks: tuple[Task, ...]  # top level, Repeat blocks nested
    registry: TaskTypes | None = field(default=None, compare=False, repr=False)

    def __len__(self) -> int:
        return len(self.tasks)

    def __iter__(self) -> Iterator[Task]:
        return iter(self.tasks)

    def steps(self) -> Iterator[Step]:
        """Every task in execution order, repeats unrolled, with their pass numbers."""
        yield from _unroll(self.tasks, ())

    def expand(self) -> list[Task]:
        """The flat list of tasks in execution order."""
        return [s.task for s in self.steps()]

    def walk(self) -> Iterator[Task]:
        """Every task as written, once each, Repeat blocks included (depth first)."""
        yield from _walk(self.tasks)


def _unroll(tasks: tuple[Task, ...], passes: tuple[tuple[int, int], ...]) -> Iterator[Step]:
    for task in tasks:
        if isinstance(task, Repeat):
            for k in range(1, task.count + 1):
                yield from _unroll(task.body, (*passes, (k, task.count)))
        else:
            yield Step(task, passes)


def _walk(tasks: tuple[Task, ...]) -> Iterator[Task]:
    for task in tasks:
        yield task
        if isinstance(task, Repeat):
            yield from _walk(task.body)
