"""TLS between the hosts, through the robot description's `network.zenoh_config` (issue 14,
item 3): certificates made here (the `cryptography` package), mutual TLS on `tls/` endpoints.
Two hosts with certificates of the lab's CA talk; a host whose certificate another CA signed is
refused, whether it connects or is connected to; a peer speaking plain TCP to a TLS endpoint
reaches nothing. The recipe is docs/LINK.md's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from labcerts import make_ca, make_host, tls_fragment

from link.session import open_session
from omnilab.robot import Robot, load_robot
from omnilab_app.launcher import free_port, wait_for

TOPIC = "omnilab/tls-test"


def tls_robot(
    folder: Path, ca_file: Path, host: tuple[Path, Path], endpoints: dict[str, str]
) -> Robot:
    """The default robot with `endpoints` and docs/LINK.md's TLS fragment for one host."""
    conf = tls_fragment(folder, ca_file, host)
    sets = [f'network.{k}="{v}"' for k, v in endpoints.items()]
    sets += ['network.foxglove=""', 'network.ros2=""', f'network.zenoh_config="{conf}"']
    return load_robot(None, sets)


def delivered(
    listener: Robot, listener_role: str, talker: Robot, talker_role: str, within_s: float
) -> bool:
    """Whether a put of `talker` reaches a subscriber of `listener` within `within_s`."""
    got: list[bytes] = []
    with open_session(listener.network, listener_role) as a:
        sub = a.declare_subscriber(TOPIC, lambda s: got.append(s.payload.to_bytes()))
        with open_session(talker.network, talker_role) as b:

            def arrived() -> bool:
                b.put(TOPIC, b"hello")
                return bool(got)

            ok = wait_for(arrived, within_s, interval_s=0.1)
        sub.undeclare()
    return ok


@pytest.fixture
def lab(tmp_path: Path) -> Callable[..., Robot]:
    """Robots of the lab's CA or of another one, on two free TLS endpoints."""
    ports = {"world": free_port(), "ipc1": free_port()}
    endpoints = {
        "world": f"tls/127.0.0.1:{ports['world']}",
        "ipc1": f"tls/127.0.0.1:{ports['ipc1']}",
    }
    endpoints["ipc2"] = ""
    cas = {"lab": make_ca(tmp_path, "lab"), "rogue": make_ca(tmp_path, "rogue")}

    def robot(host: str, ca: str = "lab", clear: bool = False) -> Robot:
        if clear:  # no TLS at all: the same ports over plain TCP
            sets = [f'network.{k}="{v.replace("tls/", "tcp/")}"' for k, v in endpoints.items()]
            return load_robot(None, [*sets, 'network.foxglove=""', 'network.ros2=""'])
        pair = make_host(tmp_path, f"{host}-{ca}", cas[ca])
        # Each trusts the lab's CA; a rogue host has a certificate the lab did not sign.
        return tls_robot(tmp_path, tmp_path / "lab-ca.pem", pair, endpoints)

    return robot


def test_two_hosts_of_the_lab_talk_over_mutual_tls(lab: Callable[..., Robot]) -> None:
    assert delivered(lab("world"), "world", lab("ipc1"), "ipc1", 5.0)


def test_a_host_the_lab_did_not_sign_is_refused_connecting_and_connected_to(
    lab: Callable[..., Robot],
) -> None:
    # The rogue connects to the world's listener (the world checks the client certificate:
    # mTLS) ...
    assert not delivered(lab("world"), "world", lab("ipc1", ca="rogue"), "ipc1", 2.0)
    # ... and the rogue listens where IPC-1 connects (IPC-1 checks the server certificate).
    assert not delivered(lab("world", ca="rogue"), "world", lab("ipc1"), "ipc1", 2.0)


def test_plain_tcp_reaches_nothing_on_a_tls_endpoint(lab: Callable[..., Robot]) -> None:
    # A host configured without TLS, pointed at the same ports, gets no data through.
    assert not delivered(lab("world"), "world", lab("ipc1", clear=True), "ipc1", 2.0)
