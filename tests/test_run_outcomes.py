"""The headless run (three processes over Zenoh) and the virtual run end the same mission the same
way: the same result line's event and reason, the same exit code (omnilab_app/summary.py).

Measured values (poses, times) may differ between the two clocks; what a user reads as the
outcome may not. Both runs are the real command line, `omnilab run` with and without
`--virtual`, on the same task and world files.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from test_run_headless import omnilab_run

from ipc1_control.flight import FLIGHT_S
from omnilab.robot import load_robot

REPO = Path(__file__).resolve().parent.parent
WHEELS = [w.name for w in load_robot().wheels.wheel]
# "estop: overload on wheel w1: stalled: load current ..." -> event, wheel, the reason's words
# before the first number ("stalled: load current"): what was wrong, without measured values.
RESULT = re.compile(r"^(?P<event>\w+): overload on wheel (?P<wheel>\w+): (?P<why>[^0-9]*)")


def both_runs(tmp_path: Path, *args: str) -> tuple[tuple[int, dict], tuple[int, dict]]:
    """(exit code, summary.json) of the headless and of the virtual run of the same inputs."""
    real, real_summary, _ = omnilab_run(tmp_path / "real", *args, "--timeout", "60")
    virt, virt_summary, _ = omnilab_run(tmp_path / "virtual", *args, "--virtual", "--seed", "3")
    assert real_summary and virt_summary, (real.stderr, virt.stderr)
    return (real.returncode, real_summary), (virt.returncode, virt_summary)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_wall_estop_ends_both_runs_with_the_estop_and_its_reason(tmp_path: Path) -> None:
    # Sonars off and a wall 0.8 m ahead of a 2 m line: the chassis (radius 0.25 m) meets the
    # wall, the wheels stop turning while the servo pushes, and the overload check trips. The
    # e-stop aborts the mission first and announces itself after: both runs must name the
    # e-stop (the cause), not the mission_aborted it brought, with the same reason.
    (tmp_path / "real").mkdir()
    (tmp_path / "virtual").mkdir()
    world = tmp_path / "wall.toml"
    world.write_text(
        'name = "wall ahead"\n[[wall]]\nid = "w"\na_m = [0.8, -2.0]\nb_m = [0.8, 2.0]\n'
    )
    task = tmp_path / "wall.task"
    task.write_text("sonar off all\nspeed 0.3\naccel 0.5\nline by 2 0\n")
    (real_rc, real), (virt_rc, virt) = both_runs(tmp_path, str(task), "--world", str(world))
    assert real_rc == virt_rc == 1
    assert not real["completed"] and not virt["completed"]
    assert real["estops"] == virt["estops"] == 1
    got = [RESULT.match(s["result"]) for s in (real, virt)]
    assert all(got), (real["result"], virt["result"])
    r, v = (m.groupdict() for m in got if m)
    assert r["event"] == v["event"] == "estop", (real["result"], virt["result"])
    assert r["wheel"] in WHEELS and v["wheel"] in WHEELS
    assert r["why"] == v["why"], (real["result"], virt["result"])
    # Each run left the e-stop's flight record in its run folder: the servo's last FLIGHT_S
    # up to the trip, whose message is the e-stop's (the result is "estop: <message>").
    for s, where in ((real, "real"), (virt, "virtual")):
        box = Path(s["blackbox"])
        assert box.parent == tmp_path / where / "run", box
        assert box.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
        record = json.loads(box.read_text())
        assert s["result"] == f"estop: {record['message']}"
        assert record["ticks"] == round(FLIGHT_S / load_robot().rates.servo_period_s)
        assert record["columns"]["t_s"][-1] == record["t"]


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_an_obstacle_pause_completes_both_runs_after_pausing_and_replanning(
    tmp_path: Path,
) -> None:
    # examples/worlds/obstacle_pause.toml: a box appears on the 4 m line at 3 s and goes at
    # 8 s. Each run pauses for it (at least one pause), replans the rest once it is gone, and
    # completes: the same result line, exit 0.
    (tmp_path / "real").mkdir()
    (tmp_path / "virtual").mkdir()
    task = tmp_path / "line.task"
    task.write_text("speed 0.3\naccel 0.5\nline to 2 0\n")
    world = REPO / "examples" / "worlds" / "obstacle_pause.toml"
    (real_rc, real), (virt_rc, virt) = both_runs(tmp_path, str(task), "--world", str(world))
    assert real_rc == virt_rc == 0, (real["result"], virt["result"])
    assert real["result"] == virt["result"] == "mission completed"
    for s in (real, virt):
        assert s["pauses"] >= 1 and s["replans"] >= 1, s
        assert s["estops"] == 0
