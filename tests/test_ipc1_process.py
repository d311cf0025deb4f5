"""`omnilab sim` + `omnilab ipc1` as real processes over real Zenoh, on free loopback ports."""

from __future__ import annotations

import json
import socket
import threading
import time
from typing import Any

import zenoh

from ipc1_control.client import Ipc1Client
from link.bus import decode_truth
from link.keys import Keys
from link.session import open_session
from omnilab.launcher import ProcessGroup, wait_for
from omnilab.robot import Robot


def listening(endpoint: str) -> bool:
    """Whether a process listens on `tcp/HOST:PORT` yet."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0


class Truth:
    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.latest: Any = None
        self._lock = threading.Lock()

        def on_truth(sample: zenoh.Sample) -> None:
            with self._lock:
                self.latest = decode_truth(sample.payload.to_bytes())

        self.sub = session.declare_subscriber(keys.sim_truth, on_truth)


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
        truth = Truth(session, keys)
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
            x0 = truth.latest.x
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
            moved = truth.latest.x - x0
            assert moved > 0.2, f"moved only {moved:.3f} m\n{ipc1.tail()}"
            assert abs(truth.latest.y) < 0.05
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
