"""Parse task files: a grammar composed from the registered fragments, friendly errors.

Each line is one statement, so each line is parsed on its own with an LALR parser (fast, and an
error can never run on into the next line). `repeat` / `end` nesting is matched here in Python,
where the error can name the unmatched statement. Lark's UnexpectedToken / UnexpectedCharacters
are turned into `file:line:col: expected a number after 'line by'`; a task type's `build` turns
bad values into `file:line:col: speed 5 m/s exceeds the robot's limit 0.8 m/s (...)`.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import re
from pathlib import Path

from lark import Lark, Token, Tree
from lark.exceptions import (
    GrammarError,
    LarkError,
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
)
from lark.lexer import PatternStr

from missions.base import Arg, Args, Task, TaskTypes
from missions.mission import Mission, Repeat
from omnilab.errors import ConfigError, SourceError
from omnilab.robot import Robot

MAX_REPEAT = 1_000_000

# Shared by every fragment. NUMBER and INT refuse to match a prefix of "2.5x" so that a bad number
# is reported whole; PATH is any word without spaces or '#', or a "quoted string".
BASE_GRAMMAR = r"""
start: _statement?
repeat: "repeat" INT
end: "end"
NUMBER: /[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?(?![\w.])/
INT: /[+-]?\d+(?![\w.])/
PATH: /"[^"\n]*"|[^\s#"]+/
COMMENT: /#[^\n]*/
%ignore COMMENT
%ignore /[ \t\f\r]+/
"""

TERMINAL_NAMES = {
    "NUMBER": "a number",
    "INT": "a whole number",
    "PATH": "a file name",
    "$END": "the end of the statement",
    "<END-OF-FILE>": "the end of the statement",
}

# The code part of a line: everything before a '#' that is not inside double quotes.
_CODE = re.compile(r'^((?:[^"#\n]|"[^"\n]*"?)*)')


def _is_word(char: str) -> bool:
    return len(char) == 1 and (char.isalnum() or char in "_.")


def code_of(line: str) -> str:
    m = _CODE.match(line)
    return (m.group(1) if m else line).rstrip()


class MissionParser:
    """The lark parser for one registry's task types, plus the error translation."""

    def __init__(self, registry: TaskTypes) -> None:
        self.registry = registry
        self._descriptions = dict(TERMINAL_NAMES)
        for t in registry:
            self._descriptions.update(getattr(t, "terminals", {}) or {})
        self.lark = self._build([t.name for t in registry])
        self.keywords = self._start_keywords()

    def _grammar(self, names: list[str]) -> str:
        alternatives = " | ".join(["repeat", "end", *names])
        fragments = "\n".join(self.registry.get(n).grammar for n in names)
        return f"{BASE_GRAMMAR}\n_statement: {alternatives}\n{fragments}\n"

    def _build(self, names: list[str]) -> Lark:
        try:
            return Lark(self._grammar(names), parser="lalr", maybe_placeholders=True)
        except (GrammarError, LarkError) as exc:
            # Find the first type whose fragment breaks the grammar, to name its origin.
            for k in range(1, len(names) + 1):
                try:
                    Lark(self._grammar(names[:k]), parser="lalr", maybe_placeholders=True)
                except (GrammarError, LarkError):
                    culprit = names[k - 1]
                    raise ConfigError(
                        f"its grammar does not fit the language: {exc}",
                        source=f"task type {culprit!r} ({self.registry.origin(culprit)})",
                    ) from exc
            raise ConfigError(f"the task grammar does not build: {exc}") from exc

    def _start_keywords(self) -> list[str]:
        """The words a statement can start with (for 'unknown statement' messages)."""
        try:
            self.lark.parse("\x00")
        except UnexpectedCharacters as exc:
            expected = exc.allowed
        except UnexpectedInput as exc:
            expected = getattr(exc, "expected", set())
        else:  # pragma: no cover - NUL is never a statement
            expected = set()
        words = {self._keyword(n) for n in expected}
        return sorted(w for w in words if w is not None)

    def _keyword(self, terminal: str) -> str | None:
        try:
            pattern = self.lark.get_terminal(terminal).pattern
        except KeyError:
            return None
        return pattern.value if isinstance(pattern, PatternStr) else None

    def describe(self, terminal: str) -> str:
        word = self._keyword(terminal)
        if word is not None:
            return f"'{word}'"
        return self._descriptions.get(terminal, terminal.lower())

    def describe_all(self, terminals: set[str] | frozenset[str]) -> str:
        end = TERMINAL_NAMES["$END"]
        items = sorted(
            {self.describe(t) for t in terminals},
            key=lambda s: (s == end, not s.startswith("'"), s),  # keywords, values, end
        )
        if len(items) == 1:
            return items[0]
        if len(items) == 2:
            return f"{items[0]} or {items[1]}"
        return "one of " + ", ".join(items)

    # --- parsing --------------------------------------------------------------------------------

    def parse_line(self, line: str, *, source: str, lineno: int) -> Tree[Token] | None:
        """The statement tree of one line, or None for a blank or comment-only line."""
        try:
            interactive = self.lark.parse_interactive(line)
            tokens = list(interactive.iter_parse())
            tree = interactive.feed_eof()
        except UnexpectedInput as exc:
            raise self._syntax_error(exc, line, source=source, lineno=lineno) from None
        self._check_spacing(tokens, line, source=source, lineno=lineno)
        if not tree.children:
            return None
        child = tree.children[0]
        assert isinstance(child, Tree)
        return child

    def _check_spacing(self, tokens: list[Token], line: str, *, source: str, lineno: int) -> None:
        """Words must be separated: `rotateto 90` is not `rotate to 90`, `speed0.5` no statement.

        The lexer ignores spaces, so it would happily split a glued word into keywords.
        """
        for before, after in itertools.pairwise(tokens):
            end, begin = before.end_pos or 0, after.start_pos or 0
            if end != begin or end == 0:
                continue
            if not (_is_word(line[end - 1]) and _is_word(line[begin])):
                continue
            start = before.start_pos or 0
            while start > 0 and _is_word(line[start - 1]):
                start -= 1
            m = re.match(r"[^\s#]+", line[start:])
            glued = m.group(0) if m else str(before) + str(after)
            if not line[:start].strip():
                raise SourceError(
                    self.unknown_statement(glued), source=source, line=lineno, column=start + 1
                )
            raise SourceError(
                f"expected a space between '{before}' and '{after}'",
                source=source,
                line=lineno,
                column=(after.column or 1),
            )

    def _syntax_error(
        self, exc: UnexpectedInput, line: str, *, source: str, lineno: int
    ) -> SourceError:
        code = code_of(line)
        at_end = isinstance(exc, UnexpectedEOF) or (
            isinstance(exc, UnexpectedToken) and exc.token.type == "$END"
        )
        if isinstance(exc, UnexpectedCharacters):
            expected = set(exc.allowed)
        else:
            expected = set(getattr(exc, "expected", set()))
        column = getattr(exc, "column", None)
        if not isinstance(column, int) or column < 1:
            column = len(code) + 1
        if not at_end:
            # An error inside a word (`rotatex`, `line tox`) is about the whole word.
            moved = column
            while column > 1 and _is_word(line[column - 2]) and _is_word(line[column - 1 : column]):
                column -= 1
            # The parser state after the words before the error knows everything that may come
            # next, the end of the statement included (the lexer's view of it does not).
            if column != moved or line[: column - 1].strip():
                expected = self._accepts(line[: column - 1]) or expected
        if at_end:
            # Point at the last word written: the one the missing word should follow.
            words = list(re.finditer(r'"[^"\n]*"?|[^\s"]+', code))
            column = words[-1].start() + 1 if words else len(code) + 1
            prefix, got = code.strip(), None
        else:
            prefix = line[: column - 1].strip()
            m = re.match(r'"[^"\n]*"?|[^\s#]+', line[column - 1 :])
            got = m.group(0) if m else line[column - 1 : column]
        if not prefix:
            return SourceError(
                self.unknown_statement(got or ""), source=source, line=lineno, column=column
            )
        message = f"expected {self.describe_all(expected)} after '{prefix}'"
        if got is not None:
            message += f", got '{got}'"
        return SourceError(message, source=source, line=lineno, column=column)

    def _accepts(self, prefix: str) -> set[str]:
        """The terminals the parser accepts after `prefix` (empty if the prefix itself fails)."""
        try:
            interactive = self.lark.parse_interactive(prefix)
            for _ in interactive.iter_parse():
                pass
            return set(interactive.accepts())
        except UnexpectedInput:
            return set()

    def unknown_statement(self, word: str) -> str:
        known = [*self.keywords]
        close = difflib.get_close_matches(word, known, n=1, cutoff=0.75)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        return f"unknown statement '{word}'{hint}; known statements: {', '.join(known)}"

    def parse(
        self,
        text: str,
        *,
        source: str = "<string>",
        robot: Robot,
        base_dir: Path | None = None,
    ) -> Mission:
        """The whole file: statements in order, repeat blocks matched."""
        stack: list[tuple[Repeat, list[Task]]] = []
        top: list[Task] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            tree = self.parse_line(line, source=source, lineno=lineno)
            if tree is None:
                continue
            statement = code_of(line).strip()
            column = len(line) - len(line.lstrip()) + 1
            args = _args(tree, robot, source, lineno, column, statement, base_dir)
            body = stack[-1][1] if stack else top
            kind = str(tree.data)
            if kind == "repeat":
                count = args.integer(0)
                if count < 1:
                    raise args.error(0, f"repeat {count}: the count must be at least 1")
                if count > MAX_REPEAT:
                    raise args.error(0, f"repeat {count}: the count must be at most {MAX_REPEAT}")
                block = Repeat(
                    count,
                    type_name="repeat",
                    source=source,
                    line=lineno,
                    column=column,
                    statement=statement,
                )
                stack.append((block, []))
                continue
            if kind == "end":
                if not stack:
                    raise SourceError(
                        "'end' without a matching 'repeat'",
                        source=source,
                        line=lineno,
                        column=column,
                    )
                block, inner = stack.pop()
                done = dataclasses.replace(block, body=tuple(inner), end_line=lineno)
                (stack[-1][1] if stack else top).append(done)
                continue
            task_type = self.registry.get(kind)
            task = task_type.build(args)
            if not isinstance(task, Task) or not dataclasses.is_dataclass(task):
                raise TypeError(
                    f"task type {kind!r} ({self.registry.origin(kind)}) built "
                    f"{type(task).__name__}; build() must return a frozen dataclass "
                    "subclassing missions.Task"
                )
            task = dataclasses.replace(
                task,
                type_name=kind,
                source=source,
                line=lineno,
                column=column,
                statement=statement,
            )
            body.append(task)
        if stack:
            block = stack[-1][0]
            raise SourceError(
                f"'{block.statement}' has no matching 'end'",
                source=source,
                line=block.line,
                column=block.column,
            )
        return Mission(source, tuple(top), self.registry)


def _args(
    tree: Tree[Token],
    robot: Robot,
    source: str,
    lineno: int,
    column: int,
    statement: str,
    base_dir: Path | None,
) -> Args:
    values: list[Arg] = []
    flags: set[str] = set()

    def visit(node: Tree[Token]) -> None:
        for child in node.children:
            if isinstance(child, Tree):
                flags.add(str(child.data))
                visit(child)
            elif isinstance(child, Token):
                values.append(Arg(child.type, str(child), lineno, child.column or column))

    visit(tree)
    return Args(
        robot=robot,
        source=source,
        line=lineno,
        column=column,
        statement=statement,
        values=tuple(values),
        flags=frozenset(flags),
        base_dir=base_dir,
    )
