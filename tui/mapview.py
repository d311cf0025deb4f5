"""The map: a top view rasterised into Unicode braille cells (2 x 4 dots a character).

Pure: geometry and poses in, rows of (character, style) out; no Textual. A small canvas of our own
because the map needs lines, circles and per-cell colour at terminal resolution and nothing more
(textual-plotext / rich-pixels bring a plotting library or images for what is 150 lines here).

Frames: the world is x right, y up [m]; pixels are (column, row) with row 0 at the top. One braille
character covers 2 pixel columns and 4 pixel rows; its dots are the bits of U+2800 + mask:

    col 0   col 1
    0x01    0x08     row 0
    0x02    0x10     row 1
    0x04    0x20     row 2
    0x40    0x80     row 3

Each cell keeps the style of the highest-priority layer that drew into it (robot over sonar over
walls over trails), since a terminal cell has one foreground colour.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

BRAILLE_BASE = 0x2800
_DOT = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))  # [row % 4][col % 2]

# Layer priorities (higher wins the cell's colour) and their styles.
STYLES: dict[str, tuple[int, str]] = {
    "grid": (0, "grey23"),
    "trail_truth": (1, "grey50"),
    "trail_odo": (2, "cyan"),
    "plan": (3, "yellow"),
    "wall": (4, "white"),
    "obstacle": (5, "bright_magenta"),
    "sonar_invalid": (6, "red"),
    "sonar_valid": (7, "green"),
    "teach": (8, "bright_yellow"),
    "truth": (9, "grey70"),
    "robot": (10, "bright_cyan"),
}


@dataclass
class View:
    """Which part of the world is shown: centre [m] and scale [m per pixel column/row]."""

    center_x_m: float = 0.0
    center_y_m: float = 0.0
    m_per_px: float = 0.05


class BrailleCanvas:
    """A width x height character canvas addressed in pixels (2 per column, 4 per row)."""

    def __init__(self, cols: int, rows: int):
        self.cols = max(1, cols)
        self.rows = max(1, rows)
        self.w_px = self.cols * 2
        self.h_px = self.rows * 4
        self.mask = [[0] * self.cols for _ in range(self.rows)]
        self.prio = [[-1] * self.cols for _ in range(self.rows)]
        self.style = [[""] * self.cols for _ in range(self.rows)]

    def dot(self, px: int, py: int, layer: str) -> None:
        if not (0 <= px < self.w_px and 0 <= py < self.h_px):
            return
        r, c = py // 4, px // 2
        self.mask[r][c] |= _DOT[py % 4][px % 2]
        p, s = STYLES[layer]
        if p >= self.prio[r][c]:
            self.prio[r][c] = p
            self.style[r][c] = s

    def line(self, x0: float, y0: float, x1: float, y1: float, layer: str, dash: int = 0) -> None:
        """A line between pixel positions; `dash` > 0 draws `dash` dots on, `dash` off."""
        steps = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        if steps > 4 * (self.w_px + self.h_px):  # clip absurd lines cheaply: sample sparsely
            steps = 4 * (self.w_px + self.h_px)
        for i in range(steps + 1):
            if dash and (i // dash) % 2:
                continue
            t = i / steps
            self.dot(round(x0 + (x1 - x0) * t), round(y0 + (y1 - y0) * t), layer)

    def circle(self, cx: float, cy: float, r_px: float, layer: str) -> None:
        n = max(8, int(2 * math.pi * r_px))
        for i in range(n):
            a = 2 * math.pi * i / n
            self.dot(round(cx + r_px * math.cos(a)), round(cy + r_px * math.sin(a)), layer)

    def chars(self) -> list[list[tuple[str, str]]]:
        """Rows of (character, style); an empty cell is a space with no style."""
        out: list[list[tuple[str, str]]] = []
        for r in range(self.rows):
            row = []
            for c in range(self.cols):
                m = self.mask[r][c]
                row.append((chr(BRAILLE_BASE + m), self.style[r][c]) if m else (" ", ""))
            out.append(row)
        return out

    def text_rows(self) -> list[str]:
        return ["".join(ch for ch, _ in row) for row in self.chars()]


@dataclass
class Scene:
    """What the map shows, all in world metres/radians. Sonar: per transducer (x, y, angle) in
    the body frame and the reading (range [m] or None for no echo, valid)."""

    shapes: Sequence[dict[str, Any]] = ()
    robot_radius_m: float = 0.2
    odo_pose: tuple[float, float, float] | None = None
    true_pose: tuple[float, float, float] | None = None
    transducers: Sequence[tuple[float, float, float]] = ()
    sonar: Sequence[tuple[float | None, bool]] = ()
    max_range_m: float = 5.0
    plan_path: Sequence[tuple[float, float]] = ()
    odo_trail: Iterable[tuple[float, float]] = ()
    truth_trail: Iterable[tuple[float, float]] = ()
    teach_points: Sequence[tuple[float, float]] = ()
    extra: dict[str, Any] = field(default_factory=dict)


def to_px(view: View, canvas: BrailleCanvas, x_m: float, y_m: float) -> tuple[float, float]:
    """World metres to pixel coordinates (row grows downwards); a pixel row is as tall as two
    columns are wide on a typical terminal cell (1:2), so one scale fits both axes."""
    px = canvas.w_px / 2 + (x_m - view.center_x_m) / view.m_per_px
    py = canvas.h_px / 2 - (y_m - view.center_y_m) / view.m_per_px
    return px, py


def render(scene: Scene, view: View, cols: int, rows: int) -> BrailleCanvas:
    """Rasterise `scene` as seen through `view` onto a cols x rows character canvas."""
    cv = BrailleCanvas(cols, rows)

    def seg(a: tuple[float, float], b: tuple[float, float], layer: str, dash: int = 0) -> None:
        pa, pb = to_px(view, cv, *a), to_px(view, cv, *b)
        cv.line(*pa, *pb, layer, dash)

    for trail, layer in ((scene.truth_trail, "trail_truth"), (scene.odo_trail, "trail_odo")):
        prev = None
        for p in trail:
            if prev is not None:
                seg(prev, p, layer)
            prev = p
    for a, b in zip(scene.plan_path, scene.plan_path[1:], strict=False):
        seg(a, b, "plan", dash=2)
    for shape in scene.shapes:
        _draw_shape(cv, view, shape)
    for tx, ty in scene.teach_points:
        cx, cy = to_px(view, cv, tx, ty)
        cv.line(cx - 2, cy - 2, cx + 2, cy + 2, "teach")
        cv.line(cx - 2, cy + 2, cx + 2, cy - 2, "teach")
    pose = scene.true_pose or scene.odo_pose
    if pose is not None:
        _draw_sonar(cv, view, scene, pose)
    if scene.true_pose is not None and scene.odo_pose is not None:
        _draw_robot(cv, view, scene.true_pose, scene.robot_radius_m, "truth")
    if scene.odo_pose is not None or scene.true_pose is not None:
        _draw_robot(cv, view, scene.odo_pose or scene.true_pose, scene.robot_radius_m, "robot")  # type: ignore[arg-type]
    return cv


def _draw_shape(cv: BrailleCanvas, view: View, shape: dict[str, Any]) -> None:
    kind = shape.get("kind")
    try:
        if kind == "wall":
            a, b = shape["a_m"], shape["b_m"]
            pa, pb = to_px(view, cv, a[0], a[1]), to_px(view, cv, b[0], b[1])
            cv.line(*pa, *pb, "wall")
        elif kind == "box":
            cx, cy = shape["center_m"]
            w, d = shape["size_m"]
            ang = math.radians(float(shape.get("angle_deg", 0.0)))
            c, s = math.cos(ang), math.sin(ang)
            corners = [
                (cx + c * dx - s * dy, cy + s * dx + c * dy)
                for dx, dy in ((-w / 2, -d / 2), (w / 2, -d / 2), (w / 2, d / 2), (-w / 2, d / 2))
            ]
            for i in range(4):
                pa = to_px(view, cv, *corners[i])
                pb = to_px(view, cv, *corners[(i + 1) % 4])
                cv.line(*pa, *pb, "obstacle")
        elif kind == "circle":
            cx, cy = shape["center_m"]
            px, py = to_px(view, cv, cx, cy)
            cv.circle(px, py, max(1.0, float(shape["radius_m"]) / view.m_per_px), "obstacle")
    except (KeyError, TypeError, ValueError, IndexError):
        return  # a malformed shape is not drawn rather than breaking the whole map


def _draw_robot(
    cv: BrailleCanvas, view: View, pose: tuple[float, float, float], radius_m: float, layer: str
) -> None:
    x, y, h = pose
    cx, cy = to_px(view, cv, x, y)
    r_px = max(1.5, radius_m / view.m_per_px)
    cv.circle(cx, cy, r_px, layer)
    hx, hy = to_px(view, cv, x + radius_m * 1.4 * math.cos(h), y + radius_m * 1.4 * math.sin(h))
    cv.line(cx, cy, hx, hy, layer)


def _draw_sonar(
    cv: BrailleCanvas, view: View, scene: Scene, pose: tuple[float, float, float]
) -> None:
    """Each beam from its transducer along its axis: solid green to the echo when valid, a dashed
    red line to max range when there is no valid reading."""
    x, y, h = pose
    c, s = math.cos(h), math.sin(h)
    for i, (tx, ty, ta) in enumerate(scene.transducers):
        rng, valid = scene.sonar[i] if i < len(scene.sonar) else (None, False)
        ox, oy = x + c * tx - s * ty, y + s * tx + c * ty
        a = h + ta
        length = rng if (valid and rng is not None) else scene.max_range_m
        ex, ey = ox + length * math.cos(a), oy + length * math.sin(a)
        pa, pb = to_px(view, cv, ox, oy), to_px(view, cv, ex, ey)
        if valid and rng is not None:
            cv.line(*pa, *pb, "sonar_valid")
        else:
            cv.line(*pa, *pb, "sonar_invalid", dash=1)


def fit_view(bounds_m: Sequence[float], cols: int, rows: int, margin: float = 1.05) -> View:
    """The view that shows the whole world box [xmin, ymin, xmax, ymax] in cols x rows cells."""
    xmin, ymin, xmax, ymax = (float(v) for v in bounds_m)
    w_px, h_px = max(1, cols * 2), max(1, rows * 4)
    scale = max((xmax - xmin) / w_px, (ymax - ymin) / h_px, 1e-3) * margin
    return View((xmin + xmax) / 2, (ymin + ymax) / 2, scale)
