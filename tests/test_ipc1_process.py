"""`omnilab sim` + `omnilab ipc1` as real processes over real Zenoh, on free loopback ports."""

from __future__ import annotations

import json
import time
from typing import Any

import zenoh
from integration.harness import TruthLog, listening

from link.client import Ipc1Client, sonar_fresh
from link.keys import Keys
from link.session import open_session
from omnilab.robot import Robot
from omnilab_app.launcher import ProcessGroup, wait_for


def test_jog_over_ipc1_cmd_moves_the_robot_in_the_world(
    processes: ProcessGroup, net_overrides: list[str], net_robot: Robot
) -> None:
    sets = [a for o in net_overrides for a in ("--set", o)]
    sim = processes.start_omnilab("sim", ["sim", *sets])
    ipc1 = processes.start_omnilab("ipc1", ["ipc1", *sets])
    keys = Keys.of(net_robot.network)
    # The console only connects (it listens nowhere): open it once both peers listen, so its
    # first connection attempt finds them.
    net = net_robot.network
    assert wait_for(lambda: listening(net.world) and listening(net.ipc1), timeout_s=20.0), (
        f"sim:\n{sim.tail()}\nipc1:\n{ipc1.tail()}"
    )
    with open_session(net_robot.network, "console") as session:
        client = Ipc1Client(session, keys)
        truth = TruthLog(session, keys)
        try:
            # IPC-1 reports every 200 ms once it runs, and sees the world's drive states.
            assert wait_for(
                lambda: (
                    client.reports_received > 0
                    and (client.status() or {}).get("executive", {}).get("drive_states", 0) > 0
                    and truth.latest is not None
                ),
                timeout_s=30.0,
            ), f"{client.status()}\nsim:\n{sim.tail()}\nipc1:\n{ipc1.tail()}"
            x0 = truth.now.x
            refused = client.command("fly")
            assert refused["ok"] is False and "unknown command 'fly'" in refused["reason"]
            assert client.speed(0.3)["ok"]
            # Hold the key: repeats faster than the deadman (0.6 s) keep it moving.
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                reply = client.jog("forward")
                assert reply["ok"], reply
                time.sleep(0.1)
            moving = client.status()
            assert moving is not None and moving["mode"] == "jog"
            # Released: the deadman stops it; then it must have moved forward by ground truth.
            assert wait_for(lambda: (client.status() or {}).get("mode") == "idle", timeout_s=5.0)
            moved = truth.now.x - x0
            assert moved > 0.2, f"moved only {moved:.3f} m\n{ipc1.tail()}"
            assert abs(truth.now.y) < 0.05
            # The odometer saw the same motion (within slip and one report period of lag).
            pose = (client.status() or {})["pose"]
            assert abs(pose["x"] - moved) < 0.05, json.dumps(pose)
            assert client.estop()["ok"]
            assert any(e["event"] == "estop" for e in client.events) or wait_for(
                lambda: any(e["event"] == "estop" for e in client.events), timeout_s=2.0
            )
            assert client.jog("forward")["ok"] is False
            assert client.reset()["ok"]
        finally:
            truth.sub.undeclare()
            client.close()
    assert sim.alive() and ipc1.alive(), ipc1.tail()


def edit(session: zenoh.Session, keys: Keys, request: dict[str, Any]) -> None:
    replies = list(session.get(keys.sim_edit, payload=json.dumps(request), timeout=2.0))
    assert replies and replies[0].ok is not None
    assert json.loads(replies[0].ok.payload.to_bytes())["ok"], replies[0].ok.payload.to_bytes()


def test_mission_with_ipc2_and_the_serial_line_pauses_for_a_box_and_completes(
    processes: ProcessGroup, net_overrides: list[str], net_robot: Robot
) -> None:
    sets = [a for o in net_overrides for a in ("--set", o)]
    sim = processes.start_omnilab("sim", ["sim", *sets])
    ipc2 = processes.start_omnilab("ipc2", ["ipc2", *sets])
    ipc1 = processes.start_omnilab("ipc1", ["ipc1", *sets])
    keys = Keys.of(net_robot.network)
    net = net_robot.network

    def logs() -> str:
        return f"sim:\n{sim.tail()}\nipc2:\n{ipc2.tail()}\nipc1:\n{ipc1.tail()}"

    assert wait_for(
        lambda: listening(net.world) and listening(net.ipc1) and listening(net.ipc2), 20.0
    ), logs()
    with open_session(net, "console") as session:
        client = Ipc1Client(session, keys)
        truth = TruthLog(session, keys)
        try:
            # The line is up and IPC-2's scans reach IPC-1's sensor base (fresh readings).
            assert wait_for(lambda: sonar_fresh(client.status()), 30.0), (
                f"{client.status()}\n{logs()}"
            )
            # A box 1.05 m ahead (near face), in the way of a 1.5 m line.
            edit(
                session,
                keys,
                {
                    "op": "add",
                    "id": "b",
                    "shape": "box",
                    "center_m": [1.2, 0.0],
                    "size_m": [0.3, 0.6],
                },
            )
            reply = client.start_text("sonar off 2 6\nspeed 0.3\nline by 1.5 0\n")
            assert reply["ok"], reply

            def event(name: str, **match: Any) -> bool:
                return any(
                    e["event"] == name and all(e.get(k) == v for k, v in match.items())
                    for e in client.events
                )

            # The sensor-control task went to IPC-2 and was acknowledged.
            assert wait_for(lambda: event("task_done", task="sonar off 2 6"), 5.0), logs()
            assert wait_for(lambda: event("pause", cause="obstacle"), 15.0), (
                f"{list(client.events)}\n{logs()}"
            )
            time.sleep(0.5)
            x_stop = truth.now.x
            # Stopped short of the box: chassis front (x + 0.25 m) before the face at 1.05 m.
            assert x_stop + net_robot.body.radius_m < 1.05 - 0.03
            edit(session, keys, {"op": "remove", "id": "b"})
            assert wait_for(lambda: event("mission_done"), 20.0), f"{list(client.events)}"
            assert event("replan")
            time.sleep(0.5)
            assert abs(truth.now.x - 1.5) < 0.02 and abs(truth.now.y) < 0.02
        finally:
            truth.sub.undeclare()
            client.close()
    assert sim.alive() and ipc2.alive() and ipc1.alive(), logs()
