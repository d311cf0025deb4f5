"""IPC-1's report as a typed record (link/report.py): what IPC-1 puts on `ipc1/status` reads back
as the same record, a partial one takes defaults, a mistyped key is named."""

from __future__ import annotations

import json
import math
import re

import pytest

from link.client import sonar_fresh
from link.report import REPORT_VERSION, Ipc1Report, ReportError
from omnilab.robot import Robot
from omnilab_app.virtual import VirtualRun
from sim.worldfile import load_world


def test_ipc1s_report_reads_back_as_the_record_it_built(robot: Robot) -> None:
    run = VirtualRun(robot, load_world("lab"), seed=1)
    run.boot()
    x0 = run.controller.system.pose.x_m
    run.command("jog", dir="forward")
    for _ in range(300):
        run.step()
    built = run.controller.snapshot(run.t)
    wire = json.loads(json.dumps(built.to_dict()))  # what a subscriber gets
    assert wire["version"] == REPORT_VERSION
    assert Ipc1Report.from_dict(wire) == built
    # The fields a reader uses, with their units: the odometer pose [m] after 0.3 s of jogging
    # forward (+x at the lab's start heading 0), a reading per transducer, a name per wheel.
    assert built.mode == "jog"
    assert built.pose.x - x0 > 0.001
    assert len(built.sonar) == len(robot.sonar.transducer)
    assert built.wheels.names == tuple(w.name for w in robot.wheels.wheel)
    assert sonar_fresh(built) == sonar_fresh(wire)


def test_the_wire_dict_is_asdict_with_tuples_as_lists(robot: Robot) -> None:
    # to_dict's documented meaning, taken literally as the reference: dataclasses.asdict, then
    # every tuple a list; checked on a report with every part filled in (a jog, the scheduler's
    # statistics, wheels, sonar, the link), keys in the same order.
    import dataclasses

    def reference(value: object) -> object:
        if isinstance(value, dict):
            return {k: reference(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [reference(v) for v in value]
        return value

    run = VirtualRun(robot, load_world("lab"), seed=1)
    run.boot()
    run.command("jog", dir="left")
    for _ in range(300):
        run.step()
    built = run.controller.snapshot(run.t)
    assert built.executive["tasks"] and built.link.stats and built.sonar  # all there
    expected = reference(dataclasses.asdict(built))
    assert built.to_dict() == expected
    assert json.dumps(built.to_dict()) == json.dumps(expected)  # the same bytes on the wire


def test_a_partial_report_takes_defaults_and_unknown_keys_are_left() -> None:
    r = Ipc1Report.from_dict({"t": 1.5, "pose": {"x": 1.0}, "from_a_newer_ipc1": {"a": 1}})
    assert r.t == 1.5 and r.pose.x == 1.0 and math.isnan(r.pose.y)
    assert r.mission.state == "idle" and r.sonar == () and not r.link.up


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"pose": {"x": "1.0"}}, "pose.x"),
        ({"sonar": [{"range_m": 1.0}, {"valid": "yes"}]}, "sonar[1].valid"),
        ({"mission": []}, "mission"),
    ],
)
def test_a_mistyped_key_is_named(data: dict, key: str) -> None:
    with pytest.raises(ReportError, match=re.escape(f"ipc1/status: key '{key}'")):
        Ipc1Report.from_dict(data)
