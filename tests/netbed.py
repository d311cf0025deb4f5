"""Three machines and an observer on one Linux box (issue 14, item 1): network namespaces.

Each of world, IPC-1, IPC-2, the observer and a Zenoh router (used by the router layout only)
gets its own network namespace with one interface, `eth0`, on 198.18.0.0/24 (the range set
aside for test networks: it exists only inside the namespaces), joined through a bridge that
lives in one more namespace, the switch, so nothing is added to the machine's own network.
Every name starts with a prefix made of this process's pid; `sweep()` removes what an earlier,
killed run left behind.

By hand, as root:

    .venv/bin/python tests/netbed.py up        # prints the prefix and the addresses
    ip netns exec <prefix>-ipc1 ...            # run a host in its namespace
    .venv/bin/python tests/netbed.py down <prefix>
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

HOSTS = ("world", "ipc1", "ipc2", "obs", "router")  # in address order: 198.18.0.1 .. .5
PREFIX = "omnb"  # every name this helper makes starts with it: omnb<pid>-<host>
SUBNET = "198.18.0"


class NetBedUnavailable(RuntimeError):
    """This machine cannot make network namespaces (no root, no `ip`, no veth or bridge)."""


def _sysctl(ns: str, setting: str) -> None:
    argv = ["ip", "netns", "exec", ns, "sysctl", "-qw", setting]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip() or done.returncode}")


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess[str]:
    argv = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=10)
    if check and done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip() or done.returncode}")
    return done


def available() -> str:
    """'' when namespaces can be made here, else why not."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    return ""


def namespaces() -> list[str]:
    out = _ip("netns", "list").stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def sweep() -> list[str]:
    """Remove the namespaces of earlier runs whose process is gone; the names removed."""
    gone = []
    for name in namespaces():
        if not name.startswith(PREFIX):
            continue
        pid = name[len(PREFIX) :].split("-", 1)[0]
        if pid.isdigit() and not os.path.exists(f"/proc/{pid}"):
            _ip("netns", "del", name, check=False)
            gone.append(name)
    return gone


@dataclass
class NetBed:
    """The four hosts' namespaces and the switch; `address(host)` is where a host listens."""

    prefix: str = field(default_factory=lambda: f"{PREFIX}{os.getpid()}")
    made: list[str] = field(default_factory=list)

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{HOSTS.index(host) + 1}"

    def up(self) -> NetBed:
        why = available()
        if why:
            raise NetBedUnavailable(why)
        sweep()
        try:
            switch = self.ns("sw")
            self._add_ns(switch)
            _ip("link", "add", "br0", "type", "bridge", ns=switch)
            _ip("link", "set", "br0", "up", ns=switch)
            for i, host in enumerate(HOSTS):
                ns = self.ns(host)
                self._add_ns(ns)
                # Made in the root namespace (names unique to this run), moved at once.
                a, b = f"{self.prefix[-6:]}{i}a", f"{self.prefix[-6:]}{i}b"
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                _ip("link", "set", a, "netns", switch)
                _ip("link", "set", b, "netns", ns)
                _ip("link", "set", a, "master", "br0", ns=switch)
                _ip("link", "set", a, "up", ns=switch)
                _ip("link", "set", b, "name", "eth0", ns=ns)
                _ip("addr", "add", f"{self.address(host)}/24", "dev", "eth0", ns=ns)
                _ip("link", "set", "eth0", "up", ns=ns)
                # Strict reverse-path filtering: a packet from a peer whose route is a
                # blackhole (`drop`) is dropped on arrival too, not only on the way out.
                for conf in ("all", "eth0"):
                    _sysctl(ns, f"net.ipv4.conf.{conf}.rp_filter=1")
        except Exception:
            self.down()
            raise
        return self

    def _add_ns(self, name: str) -> None:
        _ip("netns", "add", name)
        self.made.append(name)
        _ip("link", "set", "lo", "up", ns=name)

    def down(self) -> None:
        """Remove every namespace of this bed (their interfaces go with them)."""
        for name in reversed(self.made):
            _ip("netns", "del", name, check=False)
        self.made.clear()

    def link(self, host: str, up: bool) -> None:
        """Plug or unplug a host's cable (its eth0)."""
        _ip("link", "set", "eth0", "up" if up else "down", ns=self.ns(host))

    def drop(self, host: str, peers: Sequence[str], dropped: bool) -> None:
        """Drop every packet between `host` and each of `peers`, both ways, or stop dropping;
        the cables stay plugged and the other peers reachable. A blackhole route in `host`'s
        namespace discards what it sends to a peer, and strict reverse-path filtering what
        arrives from one (no iptables or netem needed: neither is on every machine)."""
        for peer in peers:
            _ip(
                "route",
                "add" if dropped else "del",
                "blackhole",
                f"{self.address(peer)}/32",
                ns=self.ns(host),
            )

    def run_in(self, host: str, argv: Sequence[str]) -> list[str]:
        """`argv` to run inside the host's namespace (for a launcher)."""
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def network_overrides(self, robot_id: str, router: bool = False) -> list[str]:
        """`--set` values that put each host on its own address, the drive bus on Zenoh (the
        hosts are different machines: no shared memory between them); with `router`, the hosts
        find each other through a Zenoh router in the router's namespace."""
        where = f'"tcp/{self.address("router")}:7447"' if router else '""'
        return [
            f"network.router={where}",
            f'network.world="tcp/{self.address("world")}:7447"',
            f'network.ipc1="tcp/{self.address("ipc1")}:7448"',
            f'network.ipc2="tcp/{self.address("ipc2")}:7449"',
            'network.foxglove=""',  # no viewers' servers on this bed
            'network.ros2=""',
            'network.drive_bus="zenoh"',
            f'network.robot_id="{robot_id}"',
        ]


def observe(overrides: Sequence[str], mission: str, timeout_s: float) -> int:
    """The observer host (run in its namespace): wait until IPC-1 sees, start `mission`, and
    print one JSON line per IPC-1 event, then the final report and truth, as a console would
    see them. The test reads the lines as they come."""
    import json
    import math
    import threading
    import time

    from link.bus import decode_truth
    from link.client import Ipc1Client, sonar_fresh
    from link.keys import Keys
    from link.session import open_session
    from omnilab.robot import load_robot

    robot = load_robot(None, list(overrides))
    keys = Keys.of(robot.network)
    lock = threading.Lock()
    truth: list[dict[str, float]] = []

    def say(record: dict[str, object]) -> None:
        with lock:
            print(json.dumps(record), flush=True)

    last_speed_line = [0.0]

    def on_truth(sample: object) -> None:
        t = decode_truth(sample.payload.to_bytes())  # type: ignore[attr-defined]
        truth[:] = [{"x": t.x, "y": t.y, "heading": t.heading}]
        now = time.monotonic()  # system-wide: comparable with the test's clock
        if now - last_speed_line[0] >= 0.05:
            last_speed_line[0] = now
            say({"mono": now, "speed": math.hypot(t.vx, t.vy)})

    ipc2_link: list[dict[str, object]] = [{}]

    def on_ipc2(sample: object) -> None:
        try:
            status = json.loads(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except ValueError:
            return
        if isinstance(status, dict) and isinstance(status.get("link"), dict):
            ipc2_link[0] = status["link"]

    with open_session(robot.network, "console") as session:
        sub = session.declare_subscriber(keys.sim_truth, on_truth)
        ipc2_sub = session.declare_subscriber(keys.ipc2_status, on_ipc2)
        client = Ipc1Client(session, keys, on_event=lambda e: say({"event": e}))
        deadline = time.monotonic() + timeout_s
        while not (sonar_fresh(client.report()) and truth):
            if time.monotonic() > deadline:
                say({"failed": "IPC-1 never saw its sonars, or no truth arrived"})
                return 1
            time.sleep(0.1)
        ready = client.report()
        losses = None if ready is None else ready.executive.get("drive_losses")
        say({"ready": True, "truth": truth[0], "drive_losses": losses})
        reply = client.start_text(mission)
        say({"started": reply})
        ended = ("mission_done", "mission_aborted", "task_failed", "estop")
        while time.monotonic() < deadline:
            if any(e.get("event") in ended for e in list(client.events)):
                break
            time.sleep(0.05)
        time.sleep(0.5)  # the robot settles; the next report has the final pose
        report = client.report()
        say(
            {
                "report_pose": None if report is None else vars(report.pose),
                "mode": None if report is None else report.mode,
                "drive_losses": None if report is None else report.executive.get("drive_losses"),
                "truth": truth[0],
                "ipc1_link": None if report is None else report.link.stats,  # IPC-2 -> IPC-1
                "ipc2_link": ipc2_link[0],  # IPC-1 -> IPC-2, from IPC-2's status
            }
        )
        ipc2_sub.undeclare()
        sub.undeclare()
        client.close()
    return 0


def probe(overrides: Sequence[str], listen_s: float, role: str = "console") -> int:
    """An outsider (run in a namespace): open `role`'s session with `overrides` (the console
    only connects; a role the hosts connect to, e.g. foxglove, is connected to) and print
    how many of the world's truth samples (`sim/truth`, 50 Hz) reached it within
    `listen_s`, as one JSON line. A refused session (TLS, password) sees none."""
    import json
    import time

    from link.keys import Keys
    from link.session import open_session
    from omnilab.robot import load_robot

    robot = load_robot(None, list(overrides))
    got = [0]
    with open_session(robot.network, role) as session:
        sub = session.declare_subscriber(
            Keys.of(robot.network).sim_truth, lambda _s: got.__setitem__(0, got[0] + 1)
        )
        time.sleep(listen_s)
        sub.undeclare()
    print(json.dumps({"truth_samples": got[0]}), flush=True)
    return 0


def main(argv: Sequence[str]) -> int:
    if len(argv) >= 1 and argv[0] == "probe":
        import argparse

        parser = argparse.ArgumentParser(prog="netbed.py probe")
        parser.add_argument("--set", dest="overrides", action="append", default=[])
        parser.add_argument("--listen", type=float, default=3.0)
        parser.add_argument("--as", dest="role", default="console")
        args = parser.parse_args(argv[1:])
        return probe(args.overrides, args.listen, args.role)
    if len(argv) >= 1 and argv[0] == "observe":
        import argparse

        parser = argparse.ArgumentParser(prog="netbed.py observe")
        parser.add_argument("--set", dest="overrides", action="append", default=[])
        parser.add_argument("--mission", required=True)
        parser.add_argument("--timeout", type=float, default=90.0)
        args = parser.parse_args(argv[1:])
        return observe(args.overrides, args.mission, args.timeout)
    if len(argv) >= 1 and argv[0] == "up":
        bed = NetBed().up()
        bed.made.clear()  # outlive this command: `down PREFIX` removes them
        print(bed.prefix)
        for host in HOSTS:
            print(f"{host}: {bed.ns(host)} {bed.address(host)}")
        return 0
    if len(argv) == 2 and argv[0] == "down":
        for name in namespaces():
            if name.startswith(argv[1] + "-"):
                _ip("netns", "del", name, check=False)
        return 0
    print("usage: netbed.py up | down PREFIX", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
