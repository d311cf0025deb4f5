"""The one exception hierarchy of omnilab.

Inside the loops nothing raises: a stale command becomes zero velocity, a bad frame is counted
and dropped. At the edges (loading a file, parsing a mission, a command-line argument) a
problem raises one of these, and the command line maps it to an exit code, the way click maps
ClickException and UsageError.
"""

from __future__ import annotations

from pathlib import Path


class OmnilabError(Exception):
    """Base of every error the command line turns into a message and an exit code."""

    exit_code: int = 1

    def format_message(self) -> str:
        return str(self)


class UsageError(OmnilabError):
    """Bad input from the user: a file, a value, an argument. Exit code 2."""

    exit_code = 2


class ConfigError(UsageError):
    """A configuration file (robot description, world file, fault profile) is invalid.

    Names the file, the dotted key and what was expected, so the user can fix it in one go.
    """

    def __init__(self, message: str, *, source: str | Path | None = None, key: str | None = None):
        self.message = message
        self.source = str(source) if source is not None else None
        self.key = key
        super().__init__(self.format_message())

    def format_message(self) -> str:
        where = []
        if self.source:
            where.append(self.source)
        if self.key:
            where.append(f"key '{self.key}'")
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class SourceError(UsageError):
    """An error at a position in a text file: `file:line:col: message` (task files)."""

    def __init__(self, message: str, *, source: str | Path, line: int, column: int):
        self.message = message
        self.source = str(source)
        self.line = line
        self.column = column
        super().__init__(self.format_message())

    def format_message(self) -> str:
        return f"{self.source}:{self.line}:{self.column}: {self.message}"


class RunFailed(OmnilabError):
    """A run or mission did not complete (e-stop, failed task, timeout). Exit code 1."""

    exit_code = 1
