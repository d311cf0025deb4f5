"""Benchmark of the drive bus: shared memory against Zenoh, per call and between two processes.

    .venv/bin/python -m bench.drive [--quick] [--json FILE]

1. Per call, in this process: the shm segment's write and read (a new sample, and none), bare
   and through IPC-1's ShmDriveBus (with the link/bus.py encode/decode), in microseconds of CPU.
2. Between two processes at 1 kHz each way, as the platform runs it: a "world" child (the world's
   WorldDriveBus: take the newest command, publish a state) and an "IPC-1" child (IPC-1's drive
   bus: read the newest state, send duties), each on the runtime's Scheduler and wall clock. CPU
   of each child from /proc/<pid>/task/*/stat (utime + stime of ALL its threads, Zenoh's
   included) over a measuring window, in cores, for bus = none (the two loops with the same
   encode/decode but no bus: the floor), shm and zenoh. The bus's own cost is the difference to
   "none". The limit it chases: the whole platform in 0.5 core (issue #11), of which the drive
   bus on Zenoh alone took ~0.55.

The machine is shared: `load_avg` is recorded next to the figures; they are noisy measurements,
never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from omnilab.robot import load_robot
from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for

CLK_TCK = os.sysconf("SC_CLK_TCK")
LIMIT_PLATFORM_CORES = 0.5


def cpu_s(pid: int) -> float:
    """utime + stime of every thread of `pid` [s] (0 once it is gone)."""
    total = 0
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return 0.0
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (stat fields 14, 15)
    return total / CLK_TCK


# -- per call --------------------------------------------------------------------------------------


def _per_call(n: int) -> dict[str, Any]:
    from link.bus import DriveState, encode_drive_state
    from link.shm_bus import ShmDriveOwner, ShmDriveUser

    payload = encode_drive_state(DriveState(1, 1, 0.001, (1, 2, 3), (0.1, 0.2, 0.3)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench-drive"
        owner = ShmDriveOwner(path)
        user = ShmDriveUser(path)
        try:
            write, read = owner.publish_state, user.latest_state

            def timed(fn: Any) -> float:
                t0 = time.process_time()
                fn()
                return (time.process_time() - t0) / n * 1e6

            def writes() -> None:
                for _ in range(n):
                    write(payload)

            def reads_new() -> None:
                for _ in range(n):
                    write(payload)
                    read()

            def reads_none() -> None:
                for _ in range(n):
                    read()

            w = timed(writes)
            wr = timed(reads_new)
            r0 = timed(reads_none)
        finally:
            user.close()
            owner.close()
    return {
        "calls": n,
        "write_us": w,
        "read_new_us": wr - w,  # (write + read) minus write
        "read_nothing_new_us": r0,
        "limit_us": 1000.0,
        "limit": "a small fraction of one 1 ms tick",
    }


def _per_call_codec(n: int) -> dict[str, Any]:
    """IPC-1's ShmDriveBus: send_duties (encode + write), latest_state (read + decode)."""
    from ipc1_control.host import ShmDriveBus
    from link.bus import DriveState, encode_drive_state
    from sim.process import ShmWorldDriveBus

    # A robot id of its own: the segment in /dev/shm is this benchmark's, unlinked at close.
    robot = load_robot(None, [f"network.robot_id=benchcodec{os.getpid()}"])
    payload = encode_drive_state(DriveState(1, 1, 0.001, (1, 2, 3), (0.1, 0.2, 0.3)))
    duties = [0.1, 0.2, 0.3]
    world = ShmWorldDriveBus(robot)
    ipc1 = ShmDriveBus(robot)
    try:
        t0 = time.process_time()
        for k in range(n):
            ipc1.send_duties(duties, k * 1e-3)
        send = (time.process_time() - t0) / n * 1e6
        t0 = time.process_time()
        for _ in range(n):
            world.publish_state(payload)
            ipc1.latest_state()
        both = (time.process_time() - t0) / n * 1e6
        t0 = time.process_time()
        for _ in range(n):
            world.publish_state(payload)
        pub = (time.process_time() - t0) / n * 1e6
    finally:
        ipc1.close()
        world.close()
    return {"send_duties_us": send, "latest_state_new_us": both - pub}


# -- two processes ---------------------------------------------------------------------------------


def _child(role: str, bus: str, overrides: list[str], duration_s: float) -> int:
    """One end of the exchange on the runtime's scheduler: `world` or `ipc1`."""
    from link.bus import DriveCommand, DriveState, encode_drive_command, encode_drive_state
    from link.keys import Keys
    from omnilab.runtime import Scheduler, Tick, WallClock

    robot = load_robot(
        None, [*overrides, f"network.drive_bus={'zenoh' if bus == 'zenoh' else 'shm'}"]
    )
    keys = Keys.of(robot.network)
    sched = Scheduler(WallClock(), robot.rates.servo_period_s)
    signal.signal(signal.SIGTERM, lambda *_: sched.stop())
    session = None
    if bus == "zenoh":
        from link.session import open_session

        session = open_session(robot.network, role)
    got = [0]
    closer: Any = None
    if role == "world":
        seq = [0]

        def make_state() -> bytes:
            seq[0] += 1
            return encode_drive_state(
                DriveState(seq[0], seq[0], seq[0] * 1e-3, (seq[0], 0, -seq[0]), (0.1, 0.0, -0.1))
            )

        if bus == "none":

            def world_tick(_t: Tick) -> None:
                make_state()

        else:
            from sim.process import open_world_drive_bus

            wbus = open_world_drive_bus(robot, session, keys)
            closer = wbus

            def world_tick(_t: Tick) -> None:
                if wbus.latest_command() is not None:
                    got[0] += 1
                wbus.publish_state(make_state())

        sched.add_periodic("world", robot.rates.servo_period_s, world_tick, priority=0)
    else:
        duties = (0.1, 0.2, 0.3)
        if bus == "none":
            n = [0]

            def ipc1_tick(t: Tick) -> None:
                n[0] += 1
                encode_drive_command(DriveCommand(n[0], t.t, duties))

        else:
            from ipc1_control.host import ShmDriveBus, ZenohDriveBus

            ibus: ShmDriveBus | ZenohDriveBus = (
                ZenohDriveBus(session, keys) if session is not None else ShmDriveBus(robot)
            )
            closer = ibus
            last: list[Any] = [None]

            def ipc1_tick(t: Tick) -> None:
                state = ibus.latest_state()
                if state is not None and state is not last[0]:
                    last[0] = state
                    got[0] += 1
                ibus.send_duties(duties, t.t)

        sched.add_periodic("ipc1", robot.rates.servo_period_s, ipc1_tick, priority=0)

    def count(_t: Tick) -> None:
        # For the parent's measuring window: samples received so far, on the shared clock.
        print(f"count {time.monotonic():.6f} {got[0]} {sched.tick}", flush=True)

    sched.add_periodic("count", 0.5, count, priority=9)
    print("ready", flush=True)
    try:
        sched.run(duration_s=duration_s)
    finally:
        if closer is not None:
            closer.close()
        if session is not None:
            session.close()
    s = sched.stats.summary()
    print("stats " + json.dumps({"received": got[0], **s}), flush=True)
    return 0


def _exchange(bus: str, window_s: float, log_dir: Path) -> dict[str, Any]:
    overrides = loopback_overrides(f"benchdrive{bus}")
    sets = [a for o in overrides for a in ("--set", o)]
    run_s = window_s + 4.0
    out: dict[str, Any] = {"bus": bus, "window_s": window_s}
    with ProcessGroup(log_dir) as pg:
        children = {}
        for role in ("world", "ipc1"):  # the world first: it owns the shm segment
            children[role] = pg.start(
                f"{bus}-{role}",
                [
                    sys.executable,
                    "-m",
                    "bench.drive",
                    "--child",
                    role,
                    "--bus",
                    bus,
                    "--duration",
                    str(run_s),
                    *sets,
                ],
            )
        if not wait_for(lambda: all("ready" in c.tail() for c in children.values()), 30.0):
            raise RuntimeError(f"children did not start: {[c.tail() for c in children.values()]}")
        time.sleep(1.5)  # Zenoh's routes and the shm open settle
        c0 = {r: cpu_s(c.pid) for r, c in children.items()}
        t0 = time.monotonic()
        time.sleep(window_s)
        c1 = {r: cpu_s(c.pid) for r, c in children.items()}
        wall = time.monotonic() - t0
        load = os.getloadavg()
        wait_for(lambda: not any(c.alive() for c in children.values()), run_s + 10.0)
        for role, c in children.items():
            cores = (c1[role] - c0[role]) / wall
            out[f"{role}_cores"] = cores
            lines = c.log_path.read_text().splitlines()
            counts = [
                (float(p[1]), int(p[2]), int(p[3]))
                for p in (ln.split() for ln in lines)
                if len(p) == 4 and p[0] == "count" and t0 <= float(p[1]) <= t0 + wall
            ]
            if len(counts) >= 2:
                (ta, na, ka), (tb, nb, kb) = counts[0], counts[-1]
                out[f"{role}_received_per_s"] = (nb - na) / (tb - ta)  # 1000 on an idle machine
                out[f"{role}_ticks_per_s"] = (kb - ka) / (tb - ta)
            stats = [ln for ln in lines if ln.startswith("stats ")]
            if stats:
                s = json.loads(stats[-1][6:])
                out[f"{role}_late_p99_us"] = s.get("late_p99_s", 0.0) * 1e6
        out["both_cores"] = out["world_cores"] + out["ipc1_cores"]
        out["load_avg_1m"] = load[0]
    return out


def run(quick: bool = False) -> dict[str, Any]:
    window_s = 4.0 if quick else 10.0
    n = 20_000 if quick else 200_000
    result: dict[str, Any] = {
        "machine_cpus": os.cpu_count(),
        "load_avg_before": os.getloadavg()[0],
        "per_call": _per_call(n),
        "per_call_codec": _per_call_codec(n // 4),
    }
    with tempfile.TemporaryDirectory() as tmp:
        exchanges = {bus: _exchange(bus, window_s, Path(tmp)) for bus in ("none", "shm", "zenoh")}
    result["exchange"] = exchanges
    floor = exchanges["none"]["both_cores"]
    result["bus_cost_cores"] = {
        bus: exchanges[bus]["both_cores"] - floor for bus in ("shm", "zenoh")
    }
    result["limit_platform_cores"] = LIMIT_PLATFORM_CORES
    result["limit"] = (
        "the whole platform (world, IPC-2, IPC-1, console) within 0.5 core; the drive bus should "
        "be a small part of it"
    )
    result["load_avg_after"] = os.getloadavg()[0]
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.drive", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--child", choices=("world", "ipc1"))
    ap.add_argument("--bus", choices=("none", "shm", "zenoh"), default="shm")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    args = ap.parse_args(argv)
    if args.child:
        return _child(args.child, args.bus, args.sets, args.duration)
    result = run(args.quick)
    text = json.dumps(result, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
