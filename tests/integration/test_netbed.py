"""The three hosts on three "machines" (network namespaces joined by a bridge, tests/netbed.py),
the drive bus on Zenoh, the observer on a fourth: a mission runs across them, and unplugging
IPC-2's cable for 3 s pauses the motion ("cannot see") until it is back, unplugging IPC-1's
or the world's stops the robot and holds IPC-1 without an e-stop (issue 14, items 1-2).

Bounds (default robot): IPC-1 declares the line down `serial.down_timeout_s` after the last
frame, and frames (scans, heartbeats) come every `serial.heartbeat_period_s` at the latest; the
obstacle check treats a down line as "cannot see"; after the line is back the mission waits its
hold (1 s, mission.HOLD_S) and replans the rest.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from link.session import RECONNECT_MAX_S
from omnilab.robot import load_robot
from omnilab_app.launcher import ProcessGroup

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import netbed
from labcerts import make_ca, make_host, tls_fragment

REPO = Path(__file__).resolve().parents[2]
MISSION = "speed 0.3\naccel 0.5\nline by 2 0\n"  # omnilab check: 2 m in 7.27 s
CUT_AFTER_S, CUT_FOR_S = 1.5, 3.0


def _need_netns() -> None:
    why = netbed.available()
    if why and os.environ.get("CI") == "true":
        pytest.fail(f"CI must run the multi-host tests: {why}")
    if why:
        pytest.skip(why)


Cut = Callable[[netbed.NetBed, bool], None]  # (the bed, cut or not)


def unplug(host: str) -> Cut:
    """The host's cable out (its interface down), and back."""
    return lambda bed, cut: bed.link(host, up=not cut)


def drop(host: str, *peers: str) -> Cut:
    """Every packet between `host` and `peers` dropped, the cables plugged in."""
    return lambda bed, cut: bed.drop(host, peers, cut)


def run_with_cut(
    tmp_path: Path,
    cut_by: Cut,
    mission: str = MISSION,
    cable: tuple[tuple[float, float], ...] = ((CUT_AFTER_S, CUT_FOR_S),),
    *,
    router: bool = False,
    host_sets: dict[str, list[str]] | None = None,
    during: Callable[[netbed.NetBed, list[str]], None] | None = None,
) -> tuple[list[dict[str, Any]], float, float]:
    """The mission across the namespaces, cut as `cut_by` does and for as long as `cable` says
    (each (after the previous re-plug [s], for [s]); by default once, CUT_AFTER_S into the
    mission, for CUT_FOR_S); with `router`, the hosts find each other through a Zenoh router
    in its own namespace (the second layout); `host_sets` adds `--set` values for one host
    (world, ipc1, ipc2, obs); `during(bed, args)` runs once the mission has started, before
    the cuts. The observer's lines and the monotonic times of the first cut and the last
    re-plug."""
    _need_netns()
    bed = netbed.NetBed().up()
    group = ProcessGroup(tmp_path / "logs", die_with_parent=True)
    observer: subprocess.Popen[str] | None = None
    lines: list[dict[str, Any]] = []
    try:
        sets = bed.network_overrides(f"netbed-{os.getpid()}", router=router)
        args = [a for s in sets for a in ("--set", s)]

        def of(host: str) -> list[str]:
            return [*args, *(a for s in (host_sets or {}).get(host, []) for a in ("--set", s))]

        cli = [sys.executable, "-m", "omnilab_app.cli"]
        if router:
            group.start("router", bed.run_in("router", [*cli, "router", *args]))
        group.start("world", bed.run_in("world", [*cli, "sim", *of("world")]))
        ipc2 = [*cli, "ipc2", *of("ipc2"), "--world-timeout", "40"]
        group.start("ipc2", bed.run_in("ipc2", ipc2))
        group.start("ipc1", bed.run_in("ipc1", [*cli, "ipc1", *of("ipc1")]))
        observe = [sys.executable, str(REPO / "tests" / "netbed.py"), "observe"]
        observer = subprocess.Popen(
            bed.run_in("obs", [*observe, "--mission", mission, *of("obs"), "--timeout", "75"]),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO,
        )
        started = threading.Event()

        def read() -> None:
            assert observer is not None and observer.stdout is not None
            for line in observer.stdout:
                try:
                    record = json.loads(line)
                except ValueError:
                    record = {"text": line.rstrip()}
                lines.append(record)
                if record.get("event", {}).get("event") == "mission_start":
                    started.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert started.wait(80.0), _logs(group, lines)
        if during is not None:
            during(bed, args)
        cut = back = math.nan
        for after_s, for_s in cable:
            time.sleep(after_s)
            cut = time.monotonic() if math.isnan(cut) else cut
            cut_by(bed, True)
            time.sleep(for_s)
            cut_by(bed, False)
            back = time.monotonic()
        # The observer gives up 75 s after it began (and still prints the final report), so
        # a mission that never ends fails on what the observer saw, with the hosts' logs.
        try:
            observer.wait(timeout=90)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the observer hung: {_logs(group, lines)}")
        reader.join(timeout=5)
        alive = {name: child.alive() for name, child in group.children.items()}
        tails = {name: child.tail(40) for name, child in group.children.items()}
    finally:
        if observer is not None and observer.poll() is None:
            observer.kill()
            observer.wait()
        group.close(timeout_s=5.0)
        bed.down()
    assert bed.ns("ipc1") not in netbed.namespaces()  # nothing left behind
    # For a failure's post-mortem: the observer's lines, the cut and the re-plug (the hosts'
    # logs are in logs/).
    record = tmp_path / "observer.jsonl"
    record.write_text("".join(json.dumps(r) + "\n" for r in [{"cut": cut, "back": back}, *lines]))
    lines.append({"hosts_alive_at_the_end": alive})
    lines.append({"host_logs": tails})
    return lines, cut, back


def first(
    events: list[dict[str, Any]], kind: str, after: float = -math.inf, **match: Any
) -> dict[str, Any]:
    found = [
        e
        for e in events
        if e["event"] == kind and e["t"] >= after and all(e.get(k) == v for k, v in match.items())
    ]
    assert found, (kind, match, [e["event"] for e in events])
    return found[0]


def travelled_2_m(lines: list[dict[str, Any]]) -> None:
    """The whole 2 m along +x, by the world's own truth, within 2 cm after a stop and a replan."""
    final = next(r for r in reversed(lines) if "report_pose" in r)
    begin = next(r for r in lines if r.get("ready"))
    dx = final["truth"]["x"] - begin["truth"]["x"]
    dy = final["truth"]["y"] - begin["truth"]["y"]
    assert math.hypot(dx - 2.0, dy) < 0.02, (dx, dy, final, _events(lines))


def held_on_the_drive_bus(lines: list[dict[str, Any]], cut: float, back: float) -> list[str]:
    """IPC-1 held on a lost drive bus and the mission went on: no e-stop, the hold ("no state")
    drive_timeout_s after the last state (the cut, or a state in flight; 0.5 s for a loaded
    machine; no earlier than the cut) and its end, the pause's cause the drive bus, no lurch
    above the plan's 0.3 m/s once back (20 %: the servo's ripple reached 9 % in free motion),
    the whole 2 m. The events' kinds."""
    robot = load_robot()
    events = [r["event"] for r in lines if "event" in r]
    kinds = [e["event"] for e in events]
    assert "mission_done" in kinds and "estop" not in kinds, _events(lines)
    # (A loaded machine may hold for a moment on its own, "world behind" or "ipc1 late", before
    # or after the cut: the cut's hold is the one without states.)
    lost = first(events, "drive_lost", cut - 0.1, why="no state")
    assert cut - 0.1 <= lost["t"] <= cut + robot.amplifier.drive_timeout_s + 0.5, (lost, cut)
    first(events, "drive_back", lost["t"])
    pauses = [e for e in events if e["event"] in ("pause", "pause_cause") and e["t"] >= cut - 0.1]
    assert pauses and pauses[0]["cause"] == "drive bus lost", _events(lines)
    speeds = [(r["mono"], r["speed"]) for r in lines if "speed" in r]
    after = [(v, t - back) for t, v in speeds if t > back]
    assert after and max(after)[0] <= 0.3 * 1.2, (max(after), _events(lines))
    travelled_2_m(lines)
    return kinds


def _events(lines: list[dict[str, Any]]) -> list[str]:
    """Every event, short, then the hosts' last log lines, for a failure's message."""
    events = [
        f"{e['t']:.3f} {e['event']} "
        + " ".join(f"{k}={v}" for k, v in e.items() if k not in ("event", "t"))
        for e in (r["event"] for r in lines if "event" in r)
    ]
    logs = next((r["host_logs"] for r in reversed(lines) if "host_logs" in r), {})
    return events + [f"--- {name}:\n{tail}" for name, tail in logs.items()]


@pytest.mark.timeout(150)
@pytest.mark.parametrize(
    "cut_by", [unplug("ipc2"), drop("ipc2", "world", "ipc1", "obs")], ids=["unplugged", "dropped"]
)
def test_a_mission_across_three_machines_pauses_while_ipc2_is_cut_off(
    tmp_path: Path, cut_by: Cut
) -> None:
    # Unplugged: IPC-2's interface down. Dropped: its packets to and from everyone discarded
    # while the cable stays in (no link state anyone could see, as a failed switch port or a
    # firewall does it): TCP only finds out by its lease and retransmissions.
    robot = load_robot()
    lines, _cut, _back = run_with_cut(tmp_path, cut_by)
    events = [r["event"] for r in lines if "event" in r]
    start = first(events, "mission_start")
    down = first(events, "link_down", start["t"])
    # Paused for "cannot see": at once, or (a drive hold of a loaded machine first) by a
    # change of the pause's cause.
    pauses = [e for e in events if e["event"] in ("pause", "pause_cause") and e["t"] >= start["t"]]
    pause = next((e for e in pauses if e.get("cause") == "cannot see"), None)
    assert pause is not None, _events(lines)
    up = first(events, "link_up", down["t"])
    resume = first(events, "resume", up["t"])
    first(events, "mission_done", resume["t"])
    # The line is declared down within down_timeout_s + a heartbeat of the last frame, so the
    # outage IPC-1 sees lasts the cut minus at most that. It is back once Zenoh has reached the
    # peer again (its lease ran out during the cut: one attempt every RECONNECT_MAX_S at most)
    # and the next frame came (a heartbeat period), with 0.5 s for a loaded machine.
    hb = robot.serial.heartbeat_period_s
    late = robot.serial.down_timeout_s + hb
    back = CUT_FOR_S + RECONNECT_MAX_S + hb + 0.5
    assert CUT_FOR_S - late <= up["t"] - down["t"] <= back, (down, up)
    assert down["t"] <= pause["t"] < up["t"]
    travelled_2_m(lines)


@pytest.mark.timeout(150)
def test_ipc1_unplugged_stops_the_robot_holds_and_resumes_without_a_lurch(tmp_path: Path) -> None:
    # IPC-1 loses the world (drive bus) and IPC-2 (serial line) at once. The world's amplifiers
    # zero the duties watchdog_s after the last command; with V = 0 the motors brake through the
    # amplifier and the robot stops (measured in well under 0.3 s): a robot driving on blind at
    # 0.3 m/s would still move at 0.3 m/s a second later. IPC-1 holds (no drive state for
    # drive_timeout_s) instead of integrating stale encoders, so no following error builds up
    # and nothing e-stops: the mission completes once the cable is back, never faster than its
    # plan (0.3 m/s; 20 %: the servo's ripple reached 9 % in free motion, a lurch is more), and
    # the hold is counted in the report (one more than when the run was ready).
    lines, cut, back = run_with_cut(tmp_path, unplug("ipc1"))
    events = [r["event"] for r in lines if "event" in r]
    kinds = [e["event"] for e in events]
    assert "mission_done" in kinds and "estop" not in kinds, _events(lines)
    speeds = [(r["mono"], r["speed"]) for r in lines if "speed" in r]
    stopped = [v for t, v in speeds if cut + 1.0 <= t <= back]
    assert stopped and max(stopped) < 0.01, stopped
    after = [(v, t - back) for t, v in speeds if t > back]
    assert after and max(after)[0] <= 0.3 * 1.2, (max(after), after, _events(lines))
    final = next(r for r in reversed(lines) if "report_pose" in r)
    ready = next(r for r in lines if r.get("ready"))
    assert final["mode"] == "idle" and final["drive_losses"] > ready["drive_losses"], final
    travelled_2_m(lines)


@pytest.mark.timeout(150)
def test_the_world_unplugged_from_both_hosts_stops_the_robot_and_both_hold(tmp_path: Path) -> None:
    # The world (the robot's hardware) loses both hosts and the observer at once. Its amplifiers
    # zero the duties watchdog_s after IPC-1's last command, so the robot stops by itself; IPC-1
    # sees no drive state for drive_timeout_s and holds (its cause named, since when); IPC-2's
    # pings go unanswered, so IPC-1 cannot see either. Once the cable is back the mission goes
    # on from where the robot stopped and completes, no e-stop, no lurch above the plan's speed
    # (20 %, as for IPC-1's cable). The robot coasts for at most watchdog_s at 0.3 m/s, then
    # brakes through the shorted motors: a few cm, which the replan from the measured pose
    # absorbs (the 2 m end within 2 cm).
    lines, cut, back = run_with_cut(tmp_path, unplug("world"))
    held_on_the_drive_bus(lines, cut, back)


@pytest.mark.timeout(150)
def test_ipc1_cut_from_the_world_alone_holds_on_the_drive_bus_and_keeps_its_line(
    tmp_path: Path,
) -> None:
    # The case: IPC-1 cut off from the world for 2 s while driving at 0.3 m/s, IPC-2
    # still reachable from both. The world's watchdog stops the robot; IPC-1 notices the drive
    # states stop (drive_timeout_s) and holds, naming the drive bus, instead of latching an
    # overload on a following error that a lost network built; the serial line to IPC-2 never
    # goes down (it was never cut); the mission completes, no lurch (20 %, as above).
    lines, cut, back = run_with_cut(tmp_path, drop("ipc1", "world"), cable=((CUT_AFTER_S, 2.0),))
    kinds = held_on_the_drive_bus(lines, cut, back)
    assert "link_down" not in kinds, _events(lines)
    speeds = [(r["mono"], r["speed"]) for r in lines if "speed" in r]
    stopped = [v for t, v in speeds if cut + 1.0 <= t <= back]
    assert stopped and max(stopped) < 0.01, stopped


@pytest.mark.timeout(150)
def test_hosts_that_met_through_a_router_drive_on_when_it_goes(tmp_path: Path) -> None:
    # The second layout: each host knows only the router's address (network.router), learns
    # the others' from it and connects to them directly. The router's cable out for 3 s
    # mid-mission then cuts no data path: the line never goes down, and the mission takes its
    # planned 7.27 s (omnilab check) with at most 2 s to spare (a loaded machine's drive holds,
    # each a pause and a replan), where a path through the router would have stopped it for
    # the whole cut and Zenoh's reconnect (3 s + up to RECONNECT_MAX_S) and then the line's
    # hold (1 s). A stalled world's drive hold lasts tens of ms (under 0.5 s: not a cut).
    # Had the hosts not met, nothing would run: the mission starts once IPC-1 sees its sonars.
    lines, _cut, _back = run_with_cut(tmp_path, unplug("router"), router=True)
    events = [r["event"] for r in lines if "event" in r]
    kinds = [e["event"] for e in events]
    assert "link_down" not in kinds and "estop" not in kinds, _events(lines)
    start, done = first(events, "mission_start"), first(events, "mission_done")
    assert done["t"] - start["t"] < 7.27 + 2.0, _events(lines)
    holds = [e["quiet_s"] for e in events if e["event"] == "drive_back"]
    assert all(quiet < 0.5 for quiet in holds), _events(lines)
    travelled_2_m(lines)


@pytest.mark.timeout(150)
def test_the_platform_over_mutual_tls_and_passwords_refuses_every_outsider(
    tmp_path: Path,
) -> None:
    # Every host on tls/ endpoints with a certificate of the lab's CA for its own address and
    # a user and password (docs/LINK.md): the mission runs across the namespaces. Meanwhile
    # outsiders on the observer's machine try to hear the world's truth (50 Hz): connecting,
    # with a certificate another CA signed, with the lab's certificate and a wrong password,
    # or in plain TCP to the same ports; and listening where the hosts connect (the endpoints
    # of the viewers' servers), with another CA's certificate or a wrong password. None hears
    # a sample, while one more with the lab's certificate and the right password does (so the
    # probe could hear).
    certs = tmp_path / "certs"
    certs.mkdir()
    cas = {"lab": make_ca(certs, "lab"), "rogue": make_ca(certs, "rogue")}
    users = certs / "users.txt"
    users.write_text("".join(f"{h}:{h}-secret\n" for h in ("world", "ipc1", "ipc2", "obs")))
    where = netbed.NetBed()  # the addresses only (the bed itself is made by run_with_cut)
    tls = [
        f'network.world="tls/{where.address("world")}:7447"',
        f'network.ipc1="tls/{where.address("ipc1")}:7448"',
        f'network.ipc2="tls/{where.address("ipc2")}:7449"',
    ]
    # The hosts also connect where two viewers' servers would listen: there, two outsiders.
    to_outsiders = [
        f'network.foxglove="tls/{where.address("obs")}:7453"',
        f'network.ros2="tls/{where.address("obs")}:7454"',
    ]

    def sets(host: str, ca: str = "lab", password: str = "") -> list[str]:
        pair = make_host(certs, f"{host}-{ca}-{password}", cas[ca], where.address(host))
        login = {"user": host, "password": password or f"{host}-secret"}
        conf = tls_fragment(
            certs, certs / "lab-ca.pem", pair, {**login, "dictionary_file": str(users)}
        )
        return [*tls, f'network.zenoh_config="{conf}"']

    host_sets = {h: [*sets(h), *to_outsiders] for h in ("world", "ipc1", "ipc2")}
    host_sets["obs"] = sets("obs")
    outsiders = {
        "rogue connecting": ("console", sets("obs", ca="rogue")),
        "wrong password connecting": ("console", sets("obs", password="wrong")),
        "plain TCP": ("console", [s.replace("tls/", "tcp/") for s in tls]),
        "rogue listening": ("foxglove", [*sets("obs", ca="rogue"), *to_outsiders]),
        "wrong password listening": ("ros2", [*sets("obs", password="wrong"), *to_outsiders]),
        "the lab's own": ("console", sets("obs")),
    }
    heard: dict[str, int] = {}

    def listen(bed: netbed.NetBed, args: list[str]) -> None:
        probe = [sys.executable, str(REPO / "tests" / "netbed.py"), "probe", "--listen", "4"]
        running = {
            name: subprocess.Popen(
                bed.run_in(
                    "obs", [*probe, "--as", role, *args, *(a for s in extra for a in ("--set", s))]
                ),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                cwd=REPO,
            )
            for name, (role, extra) in outsiders.items()
        }
        for name, proc in running.items():
            out, _ = proc.communicate(timeout=40)
            last = out.strip().splitlines()[-1] if out.strip() else ""
            heard[name] = json.loads(last)["truth_samples"] if last.startswith("{") else -1
            assert heard[name] >= 0, (name, out)

    lines, _cut, _back = run_with_cut(
        tmp_path, unplug("obs"), cable=(), host_sets=host_sets, during=listen
    )
    kinds = [r["event"]["event"] for r in lines if "event" in r]
    assert "mission_done" in kinds, _events(lines)
    travelled_2_m(lines)
    assert heard.pop("the lab's own") > 50, heard  # 4 s at 50 Hz, less the connect time
    assert heard == dict.fromkeys(heard, 0), heard


FLAPS = 15  # down 200 ms every 2 s for 30 s


@pytest.mark.timeout(200)
def test_a_flapping_cable_crashes_nothing_and_every_frame_is_accounted_for(
    tmp_path: Path,
) -> None:
    # IPC-2's cable down 200 ms every 2 s for 30 s while the robot drives back and forth.
    # 200 ms is under serial.down_timeout_s (0.3 s) and under the Zenoh lease (1 s): the line
    # may go degraded, and mostly the TCP connection holds and delivers late; on a loaded
    # machine a session may still be dropped and reopened, losing the chunks in flight, so a
    # frame cut short is rejected by its CRC (counted, as it should be). No host crashes,
    # nothing is e-stopped, the mission completes; no corrupted frame is taken for a good one
    # (it would fail the message's checks after a CRC that matched by chance: no payload
    # error, no invalid scan); per direction, the frames the sender says it sent (its last
    # heartbeat) are all received or counted lost (frames_unaccounted).
    legs = "speed 0.2\naccel 0.5\n" + "line by 1 0\nline by -1 0\n" * 3
    flaps = ((1.8, 0.2),) * FLAPS
    lines, _cut, _back = run_with_cut(tmp_path, unplug("ipc2"), mission=legs, cable=flaps)
    alive = next(r for r in lines if "hosts_alive_at_the_end" in r)
    assert all(alive["hosts_alive_at_the_end"].values()), alive
    events = [r["event"] for r in lines if "event" in r]
    kinds = [e["event"] for e in events]
    assert "mission_done" in kinds and "estop" not in kinds, _events(lines)
    final = next(r for r in reversed(lines) if "report_pose" in r)
    for end in ("ipc1_link", "ipc2_link"):
        stats = final[end]
        assert stats, (end, final)
        bad = {k: stats[k] for k in ("payload_errors", "invalid")}
        assert not any(bad.values()), (end, bad)
        assert stats["frames_unaccounted"] == 0, (end, stats)
        assert stats["heartbeats_rx"] > FLAPS * 10, (end, stats)  # it ran all along


def _logs(group: ProcessGroup, lines: list[dict[str, Any]]) -> str:
    tails = "".join(f"\n--- {n}:\n{c.tail(12)}" for n, c in group.children.items())
    return f"observer: {lines[-10:]}{tails}"
