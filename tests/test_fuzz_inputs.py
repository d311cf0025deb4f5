"""Inputs nobody planned for (issue 14, item 4): random and mutated JSON into IPC-1's commands,
the world's edits and the fault profiles, random text into the task language, and mutated robot
and world files. Each either works or is refused with the platform's typed error (a reason, a
file:line:col or a file and key): never another exception, never a traceback.

Bounded example counts keep `make test` short; `OMNILAB_FUZZ_EXAMPLES=5000` runs longer.
"""

from __future__ import annotations

import json
import os
import string
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ipc1_control.commands import CommandError, parse_command
from link.bus import decode_edit_reply
from link.commands import COMMANDS
from link.faults import parse_link_faults
from missions import parse_mission
from omnilab.errors import OmnilabError
from omnilab.robot import Robot, load_robot
from sim.process import WorldCore
from sim.worldfile import World, load_world

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = int(os.environ.get("OMNILAB_FUZZ_EXAMPLES", "150"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)
field_names = st.sampled_from(
    ["dir", "v", "x", "y", "heading", "action", "path", "file", "text", "version", "cmd", "z"]
)
# Requests that look like the real ones: a known or near-known command, plausible field names.
requests = st.fixed_dictionaries(
    {"cmd": st.sampled_from([*COMMANDS, "Jog", "", "fly"]) | json_values},
    optional={"version": json_values},
).flatmap(
    lambda base: st.dictionaries(field_names, json_values, max_size=4).map(
        lambda extra: {**extra, **base}
    )
)


@FUZZ
@given(st.one_of(requests, json_values, st.binary(max_size=200)))
def test_a_command_request_is_valid_or_refused_with_a_reason(request: Any) -> None:
    robot = _robot()
    payload = request if isinstance(request, bytes) else json.dumps(request, allow_nan=True)
    try:
        command = parse_command(payload, robot)
    except CommandError as exc:
        assert exc.reason and isinstance(exc.reason, str)
    else:
        assert command.name in COMMANDS


edit_requests = st.fixed_dictionaries(
    {"op": st.sampled_from(["add", "move", "remove", "push", "place", "restart_events"])},
).flatmap(
    lambda base: st.dictionaries(
        st.sampled_from(["id", "box", "circle", "wall", "center_m", "x_m", "y_m", "heading_deg",
                         "force_n", "op", "size_m", "radius_m"]),
        json_values,
        max_size=4,
    ).map(lambda extra: {**extra, **base})
)  # fmt: skip


@FUZZ
@given(st.one_of(edit_requests, json_values, st.binary(max_size=200)))
def test_a_world_edit_is_applied_or_refused_with_a_reason(request: Any) -> None:
    core = _world()
    payload = request if isinstance(request, bytes) else json.dumps(request).encode()
    ok, error = decode_edit_reply(core.handle_edit(payload))
    assert ok or error


profile_text = st.text(
    alphabet=string.ascii_lowercase + string.digits + "=.,;:- e", max_size=60
) | st.lists(
    st.sampled_from(["up:", "down:", "ber=", "drop=", "dup=", "reorder=", "delay=", "jitter=",
                     "cut=", "seed=", "1e-4", "0.5", "10ms", "3s", "-1", "nan", "inf", ",", " ",
                     "garbage="]),
    max_size=12,
).map("".join)  # fmt: skip


@FUZZ
@given(profile_text)
def test_a_fault_profile_is_parsed_or_refused_with_a_reason(text: str) -> None:
    try:
        parse_link_faults(text, source="--faults")
    except OmnilabError as exc:
        assert exc.format_message()


task_words = st.sampled_from(
    ["line", "to", "by", "move", "rotate", "arc", "goto", "speed", "accel", "turnrate", "wait",
     "pause", "repeat", "end", "sonar", "on", "off", "all", "period", "record", "start", "stop",
     "teach", "replay", "pose", "stopdist", "1", "0", "-2.5", "1e9", "nan", "inf", "90", "#",
     "\n", " ", '"', "x.task", "deg", "2.5x"]
)  # fmt: skip
task_text = st.lists(task_words, max_size=30).map(" ".join) | st.text(max_size=80)


@FUZZ
@given(task_text)
def test_task_text_parses_or_is_refused_at_its_line_and_column(text: str) -> None:
    try:
        parse_mission(text, "fuzz.task", _robot())
    except OmnilabError as exc:
        message = exc.format_message()
        assert message.startswith("fuzz.task"), message


DEFAULT_ROBOT = (REPO / "omnilab" / "robots" / "default.toml").read_text().splitlines()
toml_scalars = st.sampled_from(
    ["0", "-1", "1e9", '"text"', "true", "[]", "[1, 2]", "{}", "nan", "inf", '""', "0.0"]
)


@FUZZ
@given(data=st.data())
def test_a_mutated_robot_file_loads_or_names_the_file(
    data: st.DataObject, tmp_path_factory: Any
) -> None:
    lines = list(DEFAULT_ROBOT)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        kind = data.draw(st.sampled_from(["drop", "value", "garble", "duplicate"]))
        if kind == "drop":
            del lines[i]
        elif kind == "value" and "=" in lines[i]:
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {data.draw(toml_scalars)}"
        elif kind == "garble":
            lines[i] = data.draw(st.text(max_size=20))
        else:
            lines.insert(i, lines[i])
    path = tmp_path_factory.mktemp("robot") / "robot.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        load_robot(path)
    except OmnilabError as exc:
        assert str(path) in exc.format_message()


WORLD = (REPO / "examples" / "worlds" / "obstacle_pause.toml").read_text().splitlines()


@FUZZ
@given(data=st.data())
def test_a_mutated_world_file_loads_or_names_the_file(
    data: st.DataObject, tmp_path_factory: Any
) -> None:
    lines = list(WORLD)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        if "=" in lines[i] and data.draw(st.booleans()):
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {data.draw(toml_scalars)}"
        else:
            lines[i] = data.draw(st.text(max_size=20))
    path = tmp_path_factory.mktemp("world") / "world.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        WorldCore(_robot(), load_world(path))
    except OmnilabError as exc:
        assert str(path) in exc.format_message()


_ROBOT: list[Robot] = []


def _robot() -> Robot:
    if not _ROBOT:
        _ROBOT.append(load_robot())
    return _ROBOT[0]


def _world() -> WorldCore:
    return WorldCore(_robot(), World(name="fuzz"))


@pytest.mark.parametrize(
    "payload",
    [b'{"cmd": "jog", "dir": "forward", "version": 1e400}', b"[" * 10_000, b'{"cmd": null}'],
)
def test_edge_payloads_are_refused_with_a_reason(payload: bytes) -> None:
    with pytest.raises(CommandError):
        parse_command(payload, _robot())
