"""A user's package adds task types through the `omnilab.tasks` entry points, platform untouched.

Each test lays out a real distribution on sys.path in tmp_path (a package plus a
`*.dist-info/METADATA` and `entry_points.txt`), so importlib.metadata discovers it exactly as it
would discover a pip-installed plugin.
"""

from __future__ import annotations

import importlib
import math
import os
import shutil
import subprocess
import sys
import textwrap
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from missions import load_registry, parse_mission
from missions.preview import preview
from omnilab.errors import ConfigError
from omnilab.robot import Robot

REPO = Path(__file__).resolve().parent.parent
SPIRAL = REPO / "examples" / "plugins" / "omnilab-spiral"

HOP = '''
from dataclasses import dataclass
from missions.planning import plan_line
from missions import MOTION, Task, TaskTypeBase


@dataclass(frozen=True)
class Hop(Task):
    dx_m: float
    times: int


class HopType(TaskTypeBase):
    """hop DX [twice]: jump DX metres along +x, once or twice."""

    name = "hop"
    grammar = 'hop: "hop" NUMBER [HOP_TWICE]\\nHOP_TWICE: "twice"'
    category = MOTION
    usage = "hop DX [twice]"
    terminals = {"HOP_TWICE": "'twice'"}

    def build(self, args):
        dx = args.number(0)
        if dx == 0:
            raise args.error(0, "hop 0 goes nowhere")
        return Hop(dx, 2 if len(args) > 1 else 1)

    def plan(self, task, ctx):
        plans, here = [], ctx.pose
        for _ in range(task.times):
            plan = plan_line(here, (here.x_m + task.dx_m, here.y_m), ctx.limits, ctx.period_s)
            plans.append(plan)
            here = plan.end
        return plans
'''


def make_distribution(root: Path, dist: str, modules: dict[str, str], entry_points: str) -> None:
    """A minimal installed distribution: modules plus dist-info with METADATA and entry points."""
    root.mkdir(parents=True, exist_ok=True)
    for name, source in modules.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(textwrap.dedent(source))
    info = root / f"{dist.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


@pytest.fixture
def on_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """A directory on sys.path for test distributions; their modules are forgotten afterwards."""
    root = tmp_path / "site"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    before = set(sys.modules)
    yield root
    for name in set(sys.modules) - before:
        if name.startswith(("omnilab_hop", "omnilab_spiral", "omnilab_bad")):
            del sys.modules[name]
    importlib.invalidate_caches()


def test_plugin_is_discovered_parsed_and_planned(on_path: Path, robot: Robot) -> None:
    make_distribution(
        on_path,
        "omnilab-hop",
        {"omnilab_hop.py": HOP},
        "[omnilab.tasks]\nhop = omnilab_hop:HopType\n",
    )
    registry = load_registry()
    assert "hop" in registry
    assert registry.origin("hop") == "plugin hop = omnilab_hop:HopType from omnilab-hop"
    text = "speed 0.5\naccel 0.5\nhop 1 twice\nhop -0.5\n"
    mission = parse_mission(text, "hop.task", robot, registry=registry)
    hop2, hop1 = mission.tasks[2], mission.tasks[3]
    assert (type(hop2).__name__, hop2.dx_m, hop2.times, hop2.line) == ("Hop", 1.0, 2, 3)  # type: ignore[attr-defined]
    assert (hop1.dx_m, hop1.times) == (-0.5, 1)  # type: ignore[attr-defined]
    result = preview(mission, robot, registry=registry)
    hop_items = [i for i in result.items if i.task.type_name == "hop"]
    assert [len(i.plans) for i in hop_items] == [2, 1]
    # 1 m at 0.5 m/s, 0.5 m/s^2: ramp 1 s covering 0.25 m, twice; cruise 0.5 m in 1 s: 3 s a hop.
    assert hop_items[0].duration_s == pytest.approx(6.0, abs=1e-9)
    assert result.end.pose.x_m == pytest.approx(1.5)
    # The platform's errors cover the plugin's grammar and its own validation.
    with pytest.raises(
        Exception,
        match=r"^h\.task:1:7: expected 'twice' or the end of the statement after 'hop 1', "
        r"got 'thrice'$",
    ):
        parse_mission("hop 1 thrice", "h.task", robot, registry=registry)
    with pytest.raises(Exception, match=r"^h\.task:1:5: hop 0 goes nowhere$"):
        parse_mission("hop 0", "h.task", robot, registry=registry)
    # And the unknown-statement list now names it.
    with pytest.raises(Exception, match=r"known statements: .*goto, hop, line"):
        parse_mission("hip 1", "h.task", robot, registry=registry)


def _install_spiral(root: Path) -> None:
    """The example plugin as pip would lay it out, entry points read from its pyproject.toml."""
    project = tomllib.loads((SPIRAL / "pyproject.toml").read_text())["project"]
    shutil.copytree(SPIRAL / "src" / "omnilab_spiral", root / "omnilab_spiral")
    eps = project["entry-points"]["omnilab.tasks"]
    lines = "\n".join(f"{k} = {v}" for k, v in eps.items())
    make_distribution(root, project["name"], {}, f"[omnilab.tasks]\n{lines}\n")


def test_example_spiral_plugin(on_path: Path, robot: Robot) -> None:
    _install_spiral(on_path)
    registry = load_registry()
    assert {"spiral", "polygon"} <= set(registry.names())
    text = "pose 0 0 0\nspeed 0.3\nspiral 1 0.2\npolygon 4 0.5\n"
    result = preview(
        parse_mission(text, "s.task", robot, registry=registry), robot, registry=registry
    )
    spiral, polygon = (i for i in result.items if i.plans)
    # Half circles of radius 0.1 and 0.2 m: length pi (0.1 + 0.2); from (0, 0) via (0, 0.2) to
    # (0, -0.2), the second centred on the start.
    assert len(spiral.plans) == 2
    assert spiral.distance_m == pytest.approx(math.pi * 0.3, rel=1e-9)
    assert (spiral.plans[0].end.x_m, spiral.plans[0].end.y_m) == pytest.approx(
        (0.0, 0.2), abs=1e-12
    )
    assert (spiral.end_pose.x_m, spiral.end_pose.y_m) == pytest.approx((0.0, -0.2), abs=1e-12)
    # A closed square of 0.5 m sides: 2 m, back where it started.
    assert len(polygon.plans) == 4 and polygon.distance_m == pytest.approx(2.0)
    assert (polygon.end_pose.x_m, polygon.end_pose.y_m) == pytest.approx((0.0, -0.2), abs=1e-12)
    with pytest.raises(Exception, match=r"^s\.task:1:9: polygon needs at least 3 sides, got 2$"):
        parse_mission("polygon 2 1", "s.task", robot, registry=registry)


def test_plugin_through_the_real_command_line(on_path: Path, tmp_path: Path) -> None:
    _install_spiral(on_path)
    task = tmp_path / "spiral.task"
    task.write_text("speed 0.3\nspiral 1.5 0.1\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(on_path), str(REPO)])}
    done = subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", "check", "-q", str(task)],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "spiral.task: valid, 2 tasks" in done.stdout
    # Three half circles, radii 0.05, 0.1, 0.15 m: pi * 0.3 m = 0.942 m.
    assert "0.942 m" in done.stdout


@pytest.mark.parametrize(
    ("source", "message"),
    [
        (
            "class T:\n    name = 'rotate'\n    grammar = 'rotate: \"spin\"'\n"
            "    category = 'motion'\n    usage = ''\n    def build(self, a): ...\n"
            "    def plan(self, t, c): ...\n"
            "    def apply(self, t, c): return c\n",
            "task type 'rotate' (plugin bad = omnilab_bad:T from omnilab-bad): clashes with the "
            "task type of the same name from built-in",
        ),
        (
            "class T:\n    name = 'zig'\n    grammar = 'zig: \"zig\" ZAG\\nZAG: \"zag\"'\n"
            "    category = 'motion'\n    usage = ''\n    def build(self, a): ...\n"
            "    def plan(self, t, c): ...\n    def apply(self, t, c): return c\n",
            "task type 'zig' (plugin bad = omnilab_bad:T from omnilab-bad): its grammar defines "
            "'ZAG'; other rules and terminals of a task type must start with 'zig_' or 'ZIG_' so "
            "fragments cannot clash",
        ),
        (
            "raise ImportError('needs numpy 3')\n",
            "plugin bad = omnilab_bad:T from omnilab-bad: failed to load: ImportError: "
            "needs numpy 3",
        ),
        (
            "T = 42\n",
            "plugin bad = omnilab_bad:T from omnilab-bad: names int 42; expected a TaskType, a "
            "class, a list or a factory",
        ),
    ],
    ids=["name clash", "unprefixed terminal", "import error", "not a task type"],
)
def test_broken_plugins_are_named(on_path: Path, source: str, message: str) -> None:
    make_distribution(
        on_path, "omnilab-bad", {"omnilab_bad.py": source}, "[omnilab.tasks]\nbad = omnilab_bad:T\n"
    )
    with pytest.raises(ConfigError) as info:
        load_registry()
    assert info.value.format_message() == message


def test_grammar_conflict_names_the_plugin(on_path: Path, robot: Robot) -> None:
    # 'wait' already means "wait SECONDS"; a fragment re-using the keyword with other words is
    # fine for LALR, so the conflict here is a real one: two rules for the same words.
    source = (
        "class T:\n    name = 'linger'\n    grammar = 'linger: \"wait\" NUMBER'\n"
        "    category = 'control'\n    usage = ''\n    def build(self, a): ...\n"
        "    def plan(self, t, c): ...\n    def apply(self, t, c): return c\n"
    )
    make_distribution(
        on_path, "omnilab-bad", {"omnilab_bad.py": source}, "[omnilab.tasks]\nbad = omnilab_bad:T\n"
    )
    registry = load_registry()
    with pytest.raises(
        ConfigError,
        match=r"^task type 'linger' \(plugin bad = omnilab_bad:T from omnilab-bad\): "
        r"its grammar does not fit the language",
    ):
        registry.parser()
