"""Teach files: the poses an operator taught during jog (paper module c), for `teach replay`.

Format: JSON lines, one pose per line, `{"x": 1.0, "y": 0.5, "heading": 1.5708}` with x, y in m
and heading in rad (the platform's JSON convention), so any script can write or read one. Blank
lines and lines starting with `#` are skipped. Extra keys (e.g. "t", "name") are kept out of the
pose but allowed, so a console can note when a point was taught.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

from omnilab.errors import SourceError, UsageError
from omnilab.geometry import Pose2D


def load_teach_points(path: str | Path) -> list[Pose2D]:
    """Every taught pose in file order; a bad line raises SourceError naming file:line:col."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: teach file not found") from None
    points: list[Pose2D] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        column = len(line) - len(line.lstrip()) + 1
        try:
            obj = json.loads(stripped)
        except json.JSONDecodeError as exc:
            raise SourceError(
                f"not a JSON object: {exc.msg}", source=path, line=lineno, column=column + exc.pos
            ) from None
        if not isinstance(obj, dict):
            raise SourceError(
                'expected an object like {"x": 0.0, "y": 0.0, "heading": 0.0}',
                source=path,
                line=lineno,
                column=column,
            )
        values: list[float] = []
        for key in ("x", "y", "heading"):
            value = obj.get(key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise SourceError(
                    f"key '{key}' must be a number ({'rad' if key == 'heading' else 'm'}), "
                    f"got {json.dumps(value)}",
                    source=path,
                    line=lineno,
                    column=column,
                )
            if not math.isfinite(value):
                raise SourceError(
                    f"key '{key}' must be finite", source=path, line=lineno, column=column
                )
            values.append(float(value))
        points.append(Pose2D(*values))
    return points


def save_teach_points(path: str | Path, points: Iterable[Pose2D]) -> Path:
    """Write poses as JSON lines (atomically: a reader never sees half a file)."""
    path = Path(path)
    lines = [json.dumps({"x": p.x_m, "y": p.y_m, "heading": p.heading_rad}) + "\n" for p in points]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(lines), encoding="utf-8")
    tmp.replace(path)
    return path
