"""Zenoh sessions: config from the robot description, user/password auth from a JSON5 file."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from link.session import open_session, zenoh_config
from omnilab.robot import Robot, load_robot
from omnilab_app.launcher import free_port, wait_for


def test_peer_mode_loopback_endpoints_no_multicast(net_overrides: list[str]) -> None:
    robot = load_robot(None, [*net_overrides, "network.lease_s=1.0"])
    conf = zenoh_config(robot.network, "ipc1")
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == [robot.network.ipc1]
    assert set(json.loads(conf.get_json("connect/endpoints"))) == {
        robot.network.world,
        robot.network.ipc2,
        robot.network.foxglove,  # the viewers' servers listen too (their tokens are seen)
        robot.network.ros2,
    }
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1000  # a hung peer: ~1 s


def test_hosts_meet_at_the_router_then_talk_directly(net_overrides: list[str]) -> None:
    # The router layout (docs/LABNET.md): each host is told only the router's address, learns
    # the other's from it and connects to it directly; so with the router closed the data
    # still flows, and each host has the other among its peers (a router is not a peer).
    from link.session import open_router

    robot = load_robot(None, [*net_overrides, f'network.router="tcp/127.0.0.1:{free_port()}"'])
    conf = zenoh_config(robot.network, "ipc1")
    assert json.loads(conf.get_json("connect/endpoints")) == [robot.network.router]
    assert json.loads(conf.get_json("listen/endpoints")) == [robot.network.ipc1]
    got: list[bytes] = []
    router = open_router(robot.network)
    with open_session(robot.network, "ipc1") as a, open_session(robot.network, "ipc2") as b:
        sub = a.declare_subscriber(
            "omnilab/router-test", lambda s: got.append(s.payload.to_bytes())
        )
        assert wait_for(lambda: str(b.info.zid()) in map(str, a.info.peers_zid()), 5.0)
        router.close()
        assert wait_for(lambda: not list(a.info.routers_zid()), 5.0)  # the router is gone

        def delivered() -> bool:
            b.put("omnilab/router-test", b"direct")
            return bool(got)

        assert wait_for(delivered, 3.0, interval_s=0.1)
        sub.undeclare()


def test_a_router_needs_its_address() -> None:
    from link.session import router_config
    from omnilab.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        router_config(load_robot().network)
    assert "network.router" in str(err.value)


def _auth_robot(tmp_path: Path, ports: tuple[int, int], name: str, password: str) -> Robot:
    users = tmp_path / "users.txt"
    users.write_text("ipc1:secret\nipc2:secret\n")
    conf = tmp_path / f"{name}.json5"
    usrpwd = {"user": name, "password": password, "dictionary_file": str(users)}
    conf.write_text(json.dumps({"transport": {"auth": {"usrpwd": usrpwd}}}))  # JSON is JSON5
    return load_robot(
        None,
        [
            f'network.ipc1="tcp/127.0.0.1:{ports[0]}"',
            f'network.ipc2="tcp/127.0.0.1:{ports[1]}"',
            'network.world=""',
            f'network.zenoh_config="{conf}"',
        ],
    )


@pytest.mark.parametrize(("password", "connects"), [("secret", True), ("wrong", False)])
def test_user_password_auth_refuses_a_wrong_password(
    tmp_path: Path, password: str, connects: bool
) -> None:
    ports = (free_port(), free_port())
    a_robot = _auth_robot(tmp_path, ports, "ipc1", "secret")
    b_robot = _auth_robot(tmp_path, ports, "ipc2", password)
    got: list[bytes] = []
    with open_session(a_robot.network, "ipc1") as a, open_session(b_robot.network, "ipc2") as b:
        sub = a.declare_subscriber("omnilab/auth-test", lambda s: got.append(s.payload.to_bytes()))

        def delivered() -> bool:
            b.put("omnilab/auth-test", b"hello")
            return bool(got)

        assert wait_for(delivered, 3.0 if connects else 2.0, interval_s=0.1) is connects
        assert bool(list(a.info.peers_zid())) is connects
        sub.undeclare()


def test_an_unreadable_zenoh_config_is_a_clear_error(tmp_path: Path) -> None:
    from omnilab.errors import ConfigError

    bad = tmp_path / "bad.json5"
    bad.write_text("{ transport: ")
    robot = load_robot(None, [f'network.zenoh_config="{bad}"'])
    with pytest.raises(ConfigError) as err:
        zenoh_config(robot.network, "ipc1")
    assert "bad.json5" in str(err.value)


def test_demanded_subscriptions_receive_only_while_wanted(net_robot: Robot) -> None:
    # Two sessions on loopback: a source's samples arrive while it is wanted, and not after.
    import zenoh

    from link.session import DemandedSubscriptions

    got: list[bytes] = []
    with (
        open_session(net_robot.network, "world") as pub_side,
        open_session(net_robot.network, "console") as sub_side,
    ):
        demand = DemandedSubscriptions(
            sub_side, {"a": ("demo/a", lambda s: got.append(s.payload.to_bytes()))}
        )
        demand.want({"a", "unknown"})  # a name without a source is ignored
        assert demand.active == {"a"}
        pub = pub_side.declare_publisher("demo/a", reliability=zenoh.Reliability.RELIABLE)
        assert wait_for(lambda: (pub.put(b"x"), bool(got))[1], 10.0)
        demand.want(())
        assert demand.active == frozenset()
        got.clear()
        for _ in range(5):
            pub.put(b"y")
        time.sleep(0.3)  # a sample in flight would have landed by now
        assert got == []
        pub.undeclare()
        demand.close()
