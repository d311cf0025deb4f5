"""The map: a top view rasterised into Unicode braille cells (2 x 4 dots a character).

Pure: geometry and poses in, rows of (character, style) out; no Textual. A small canvas of our own
because the map needs lines, circles and per-cell colour at terminal resolution and nothing more
(textual-plotext / rich-pixels bring a plotting library or images for what is 150 lines here),
rasterised with numpy: a moving robot redraws it five times a second.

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

import numpy as np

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


_DOT_BITS = np.array(_DOT, dtype=np.uint8)
_STYLE_OF_PRIO = {p: name for p, name in STYLES.values()} | {-1: ""}


class BrailleCanvas:
    """A width x height character canvas addressed in pixels (2 per column, 4 per row).

    Drawing only notes the pixels (lines as their end points); they are rasterised together,
    with numpy, when the canvas is read. A cell's dots and colour do not depend on the order
    things were drawn in (dots are OR-ed, the highest layer's colour wins), so deferring is
    exact: the same dots as one `dot` call per pixel, at a tenth of the time (a moving robot
    re-rasterises the map five times a second)."""

    def __init__(self, cols: int, rows: int):
        self.cols = max(1, cols)
        self.rows = max(1, rows)
        self.w_px = self.cols * 2
        self.h_px = self.rows * 4
        self._segments: list[tuple[float, float, float, float, int, int]] = []  # ..., dash, prio
        self._dots: list[tuple[float, float, int]] = []  # px, py, prio
        self._blocks: list[np.ndarray] = []  # polylines' segments, n x 6 like `_segments`
        self._cells: tuple[np.ndarray, np.ndarray] | None = None  # (mask, prio), rows x cols

    def dot(self, px: float, py: float, layer: str) -> None:
        self._dots.append((px, py, STYLES[layer][0]))
        self._cells = None

    def line(self, x0: float, y0: float, x1: float, y1: float, layer: str, dash: int = 0) -> None:
        """A line between pixel positions; `dash` > 0 draws `dash` dots on, `dash` off."""
        self._segments.append((x0, y0, x1, y1, dash, STYLES[layer][0]))
        self._cells = None

    def polyline(self, px: np.ndarray, py: np.ndarray, layer: str, dash: int = 0) -> None:
        """Lines through successive pixel positions (one call for a trail of a thousand)."""
        n = min(len(px), len(py)) - 1
        if n < 1:
            return
        block = np.empty((n, 6), dtype=np.float64)
        block[:, 0], block[:, 1] = px[:n], py[:n]
        block[:, 2], block[:, 3] = px[1 : n + 1], py[1 : n + 1]
        block[:, 4], block[:, 5] = dash, STYLES[layer][0]
        self._blocks.append(block)
        self._cells = None

    def circle(self, cx: float, cy: float, r_px: float, layer: str) -> None:
        n = max(8, int(2 * math.pi * r_px))
        p = STYLES[layer][0]
        for i in range(n):
            a = 2 * math.pi * i / n
            self._dots.append((round(cx + r_px * math.cos(a)), round(cy + r_px * math.sin(a)), p))
        self._cells = None

    def _pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every drawn pixel: x, y (rounded, half to even like `round`) and its layer's priority."""
        xs, ys, ps = [], [], []
        blocks = [*self._blocks]
        if self._segments:
            blocks.append(np.array(self._segments, dtype=np.float64))
        if blocks:
            seg = np.concatenate(blocks)
            seg = seg[np.isfinite(seg[:, :4]).all(axis=1)]
            x0, y0, x1, y1, dash, prio = seg.T
            steps = np.floor(np.maximum(np.abs(x1 - x0), np.abs(y1 - y0))) + 1
            steps = np.minimum(steps, 4 * (self.w_px + self.h_px))  # clip absurd lines cheaply
            counts = steps.astype(np.int64) + 1  # the points i = 0 ... steps
            which = np.repeat(np.arange(len(seg)), counts)
            i = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
            t = i / steps[which]
            d = dash[which].astype(np.int64)
            keep = (d == 0) | ((i // np.maximum(d, 1)) % 2 == 0)
            xs.append(np.rint(x0[which] + (x1[which] - x0[which]) * t)[keep])
            ys.append(np.rint(y0[which] + (y1[which] - y0[which]) * t)[keep])
            ps.append(prio[which][keep])
        if self._dots:
            dots = np.array(self._dots, dtype=np.float64)
            dots = dots[np.isfinite(dots[:, :2]).all(axis=1)]
            xs.append(np.rint(dots[:, 0]))
            ys.append(np.rint(dots[:, 1]))
            ps.append(dots[:, 2])
        if not xs:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, empty
        # clipped to just outside the canvas before the cast: a far point stays off the canvas
        return (
            np.clip(np.concatenate(xs), -1, self.w_px).astype(np.int64),
            np.clip(np.concatenate(ys), -1, self.h_px).astype(np.int64),
            np.concatenate(ps).astype(np.int64),
        )

    def _rasterise(self) -> tuple[np.ndarray, np.ndarray]:
        if self._cells is None:
            px, py, prio = self._pixels()
            inside = (px >= 0) & (px < self.w_px) & (py >= 0) & (py < self.h_px)
            px, py, prio = px[inside], py[inside], prio[inside]
            cell = (py // 4) * self.cols + px // 2
            mask = np.zeros(self.rows * self.cols, dtype=np.uint8)
            np.bitwise_or.at(mask, cell, _DOT_BITS[py % 4, px % 2])
            top = np.full(self.rows * self.cols, -1, dtype=np.int64)
            np.maximum.at(top, cell, prio)
            self._cells = mask.reshape(self.rows, self.cols), top.reshape(self.rows, self.cols)
        return self._cells

    @property
    def mask(self) -> np.ndarray:
        """The braille dot bits of each cell, rows x cols."""
        return self._rasterise()[0]

    def runs(self) -> list[tuple[tuple[str, str], ...]]:
        """Rows as runs of (text, style), one run per stretch of equal style (an empty cell is a
        space with no style): what a terminal paints, ~10x fewer segments than cells."""
        mask, top = self._rasterise()
        codes = np.where(mask > 0, BRAILLE_BASE + mask.astype(np.uint32), 0x20).astype("<u4")
        text = codes.tobytes().decode("utf-32-le")  # all rows, one after the other
        prio = top.ravel()
        n, cols = prio.size, self.cols
        starts = np.flatnonzero(
            np.concatenate(([True], (prio[1:] != prio[:-1]) | (np.arange(1, n) % cols == 0)))
        ).tolist()
        out: list[tuple[tuple[str, str], ...]] = []
        row: list[tuple[str, str]] = []
        for a, b in zip(starts, [*starts[1:], n], strict=True):
            if a % cols == 0 and a:
                out.append(tuple(row))
                row = []
            row.append((text[a:b], _STYLE_OF_PRIO[int(prio[a])]))
        out.append(tuple(row))
        return out

    def chars(self) -> list[list[tuple[str, str]]]:
        """Rows of (character, style); an empty cell is a space with no style."""
        return [[(ch, style) for text, style in row for ch in text] for row in self.runs()]

    def text_rows(self) -> list[str]:
        return ["".join(text for text, _ in row) for row in self.runs()]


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


def to_px_array(
    view: View, canvas: BrailleCanvas, xy_m: Sequence[tuple[float, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """`to_px` of many points at once (the same arithmetic, so the same pixels)."""
    pts = np.array(xy_m, dtype=np.float64).reshape(-1, 2)
    px = canvas.w_px / 2 + (pts[:, 0] - view.center_x_m) / view.m_per_px
    py = canvas.h_px / 2 - (pts[:, 1] - view.center_y_m) / view.m_per_px
    return px, py


def render(scene: Scene, view: View, cols: int, rows: int) -> BrailleCanvas:
    """Rasterise `scene` as seen through `view` onto a cols x rows character canvas."""
    cv = BrailleCanvas(cols, rows)

    def seg(a: tuple[float, float], b: tuple[float, float], layer: str, dash: int = 0) -> None:
        pa, pb = to_px(view, cv, *a), to_px(view, cv, *b)
        cv.line(*pa, *pb, layer, dash)

    for trail, layer in ((scene.truth_trail, "trail_truth"), (scene.odo_trail, "trail_odo")):
        cv.polyline(*to_px_array(view, cv, list(trail)), layer)
    for a, b in zip(scene.plan_path, scene.plan_path[1:], strict=False):
        seg(a, b, "plan", dash=2)  # each segment dashed from its own start, as planned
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
