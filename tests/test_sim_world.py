"""World files: every error names the file, key and problem; the shipped worlds; timed events."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pymunk
import pytest

from omnilab.errors import ConfigError
from omnilab.robot import Robot
from sim.plant import ROBOT_CATEGORY, Plant
from sim.worldfile import Box, load_world, world_path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "worlds"

BASE = 'name = "t"\n'


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "w.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "key", "problem"),
    [
        ("", "name", "missing"),
        (BASE + "colour = 1\n", "colour", "unknown key"),
        (BASE + "[start]\nx_m = 'a'\n", "start.x_m", "expected a number"),
        (BASE + "[start]\nheading_deg = 400.0\n", "start.heading_deg", "at most 360"),
        (BASE + "[[wall]]\nid = 'a'\na_m = [0.0, 0.0]\n", "wall[0].b_m", "missing"),
        (
            BASE + "[[wall]]\nid = 'a'\na_m = [0.0, 0.0]\nb_m = [0.0, 0.0]\n",
            "wall[0].b_m",
            "distinct",
        ),
        (BASE + "[[wall]]\nid = 'a'\na_m = [0.0]\nb_m = [1.0, 0.0]\n", "wall[0].a_m", "2 values"),
        (
            BASE + "[[box]]\nid = 'b'\ncenter_m = [0.0, 0.0]\nsize_m = [1.0, -1.0]\n",
            "box[0].size_m",
            "positive",
        ),
        (
            BASE + "[[circle]]\nid = 'c'\ncenter_m = [0.0, 0.0]\nradius_m = 0.0\n",
            "circle[0].radius_m",
            "at least",
        ),
        (
            BASE + "[[circle]]\nid = ''\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n",
            "circle[0].id",
            "non-empty",
        ),
        (
            BASE + "[[box]]\nid = 'x'\ncenter_m = [0.0, 0.0]\nsize_m = [1.0, 1.0]\n"
            "[[circle]]\nid = 'x'\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n",
            "circle[0].id",
            "duplicate id 'x' (also box[0].id)",
        ),
        (
            BASE + "[[event]]\nat = 1.0\naction = 'explode'\nid = 'x'\n",
            "event[0].action",
            "one of 'add', 'remove', 'move'",
        ),
        (BASE + "[[event]]\nat = -1.0\naction = 'remove'\nid = 'x'\n", "event[0].at", "at least 0"),
        (
            BASE + "[[event]]\nat = 1.0\naction = 'add'\n",
            "event[0].action",
            "exactly one of wall, box, circle",
        ),
        (
            BASE + "[[event]]\nat = 1.0\naction = 'add'\nid = 'q'\n"
            "circle = { id = 'q', center_m = [0.0, 0.0], radius_m = 1.0 }\n",
            "event[0].id",
            "not used by 'add'",
        ),
        (BASE + "[[event]]\nat = 1.0\naction = 'remove'\n", "event[0].id", "needs the id"),
        (
            BASE + "[[event]]\nat = 1.0\naction = 'remove'\nid = 'ghost'\n",
            "event[0].id",
            "no obstacle 'ghost' exists at t = 1.0 s",
        ),
        (
            BASE + "[[circle]]\nid = 'c'\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n"
            "[[event]]\nat = 1.0\naction = 'move'\nid = 'c'\n",
            "event[0].to_m",
            "needs to_m",
        ),
        (
            BASE + "[[circle]]\nid = 'c'\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n"
            "[[event]]\nat = 1.0\naction = 'remove'\nid = 'c'\nto_m = [1.0, 1.0]\n",
            "event[0].to_m",
            "not used by 'remove'",
        ),
        (
            BASE + "[[circle]]\nid = 'c'\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n"
            "[[event]]\nat = 1.0\naction = 'add'\ncircle = { id = 'c', center_m = [0.0, 0.0], "
            "radius_m = 1.0 }\n",
            "event[0].circle.id",
            "'c' already exists at t = 1.0 s",
        ),
        # time order, not file order: the move at 5 s comes after the remove at 2 s
        (
            BASE + "[[circle]]\nid = 'c'\ncenter_m = [0.0, 0.0]\nradius_m = 1.0\n"
            "[[event]]\nat = 5.0\naction = 'move'\nid = 'c'\nto_m = [1.0, 1.0]\n"
            "[[event]]\nat = 2.0\naction = 'remove'\nid = 'c'\n",
            "event[0].id",
            "no obstacle 'c' exists at t = 5.0 s",
        ),
        (
            BASE
            + "[[event]]\nat = 1.0\naction = 'add'\nbox = { id = 'b', center_m = [0.0, 0.0] }\n",
            "event[0].box.size_m",
            "missing",
        ),
        (BASE + "[physics]\nsubsteps = 0\n", "physics.substeps", "at least 1"),
        (BASE + "[sonar]\ncrosstalk = 1\n", "sonar.crosstalk", "true or false"),
    ],
)
def test_every_error_names_file_key_and_problem(
    tmp_path: Path, text: str, key: str, problem: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_world(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert f"key '{key}'" in message, message
    assert problem in message, message


def test_missing_file_and_bad_toml_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_world(tmp_path / "nope.toml")
    path = write(tmp_path, "name = \n")
    with pytest.raises(ConfigError, match=r"w\.toml: not valid TOML"):
        load_world(path)


def test_default_world_is_an_8_m_empty_room_robot_at_centre_facing_x(robot: Robot) -> None:
    world = load_world()
    assert world.start.x_m == 0.0 and world.start.y_m == 0.0 and world.start.heading_deg == 0.0
    assert not world.box and not world.circle and not world.event
    # inner faces of the walls: at least 8 m x 8 m, the robot at the centre
    plant = Plant(robot, world)
    xmin, ymin, xmax, ymax = plant.geometry()["bounds_m"]
    faces = [w for w in world.wall]
    assert len(faces) == 4
    inner_x = min(abs(w.a_m[0]) for w in faces if w.a_m[0] == w.b_m[0]) - 0.05
    inner_y = min(abs(w.a_m[1]) for w in faces if w.a_m[1] == w.b_m[1]) - 0.05
    assert 2 * inner_x >= 8.0 and 2 * inner_y >= 8.0
    assert xmin < -4 < 4 < xmax and ymin < -4 < 4 < ymax
    # shipped as package data; identical to the example copy
    assert (EXAMPLES / "empty.toml").read_text() == world_path(None).read_text()


@pytest.mark.parametrize("name", ["empty", "lab", "corridor", "obstacle_pause"])
def test_example_worlds_load_and_the_robot_starts_free(robot: Robot, name: str) -> None:
    world = load_world(EXAMPLES / f"{name}.toml")
    plant = Plant(robot, world)
    # the robot's circle overlaps nothing at its start pose
    hits = plant.space.shape_query(plant.robot_shape)
    assert hits == []


def test_events_happen_at_their_time(robot: Robot) -> None:
    # obstacle_pause: box 'intruder' added at 3.0 s, removed at 8.0 s
    world = load_world(EXAMPLES / "obstacle_pause.toml")
    plant = Plant(robot, world)
    dt = robot.rates.physics_period_s
    seen: list[tuple[float, bool]] = []
    while plant.t < 9.0 - 1e-9:
        plant.step(dt)
        seen.append((plant.t, "intruder" in plant.obstacles))
    # the obstacle is present exactly for the steps that started at t in [3, 8)
    for t_end, present in seen:
        t_start = t_end - dt
        assert present == (3.0 - 1e-6 <= t_start < 8.0 - 1e-6), t_start
    assert [(round(t, 6), e.action) for t, e in plant.events_applied] == [
        (3.0, "add"),
        (8.0, "remove"),
    ]


def test_restarted_events_count_from_the_restart_and_the_room_is_the_files_again(
    robot: Robot,
) -> None:
    # obstacle_pause: 'intruder' added at 3.0 s and removed at 8.0 s of the file's script.
    world = load_world(EXAMPLES / "obstacle_pause.toml")
    plant = Plant(robot, world)
    dt = robot.rates.physics_period_s
    while plant.t < 5.0 - 1e-9:  # the script has run: the intruder is there
        plant.step(dt)
    assert "intruder" in plant.obstacles
    plant.add(Box(id="operator-box", center_m=(2.0, 2.0), size_m=(0.3, 0.3)))  # an edit
    plant.restart_events()
    # Back to the file's room: the four walls only; the script starts again from t = 5 s.
    assert sorted(plant.obstacles) == sorted(s.id for s in world.shapes)
    applied_before = len(plant.events_applied)
    while plant.t < 14.0 - 1e-9:
        plant.step(dt)
    assert [(round(t, 6), e.action) for t, e in plant.events_applied[applied_before:]] == [
        (8.0, "add"),  # 5 + 3
        (13.0, "remove"),  # 5 + 8
    ]
    assert plant.edit_errors == 0


def test_move_event_moves_the_obstacle(robot: Robot, tmp_path: Path) -> None:
    path = write(
        tmp_path,
        BASE + "[[box]]\nid = 'b'\ncenter_m = [2.0, 0.0]\nsize_m = [0.4, 0.4]\n"
        "[[event]]\nat = 0.5\naction = 'move'\nid = 'b'\nto_m = [-2.0, 1.0]\nangle_deg = 30.0\n",
    )
    plant = Plant(robot, load_world(path))
    for _ in range(600):
        plant.step(0.001)
    box = next(s for s in plant.geometry()["shapes"] if s["id"] == "b")
    assert box["center_m"] == [-2.0, 1.0] and box["angle_deg"] == 30.0
    # and pymunk agrees: a point query at the new centre finds it, the old one does not
    others = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ ROBOT_CATEGORY)
    assert plant.space.point_query_nearest((-2.0, 1.0), 0.0, others) is not None
    assert plant.space.point_query_nearest((2.0, 0.0), 0.0, others) is None


def test_omnilab_sim_check_validates_a_world() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "omnilab_app.cli",
            "sim",
            "--check",
            "--world",
            str(EXAMPLES / "obstacle_pause.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert "t = 3.0 s: add intruder" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", "sim", "--check", "--world", "/nonexistent.toml"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2
    assert "/nonexistent.toml: file not found" in bad.stderr


def test_worlds_by_name_shipped_first_then_examples(monkeypatch: pytest.MonkeyPatch) -> None:
    from sim.worldfile import list_worlds

    monkeypatch.chdir(EXAMPLES.parent.parent)
    assert load_world("lab").name == "lab"  # examples/worlds/lab.toml
    assert world_path("empty").parent.name == "worlds" and "omnilab" in str(world_path("empty"))
    names = [name for name, _ in list_worlds()]
    assert names[0] == "empty" and {"lab", "corridor", "obstacle_pause"} <= set(names)
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_world("nope")
