"""The ticks under a flood of bad input (issue 14, item 4: "the tick's rate under a flood is a
benchmark figure, not a timed test").

    python -m bench.flood [--quick] [--json FILE]

The three hosts on loopback (bench.system's set-up, the robot at rest), a quiet window, then a
window in which this process sends `RATE_HZ` requests a second, paced, never waiting for an
answer: into IPC-1's `ipc1/cmd` (queries: valid harmless commands, valid ones mutated, random
JSON, JSON cut short, random bytes), the world's `sim/edit` (queries: edits that must be refused)
and the link's `link/faults` (puts of bad profiles). Per host, from its own report, in each
window: tick lateness p50/p99, the overrun rate, IPC-1's servo runs per millisecond of its
clock; and how many queries were answered, and refused with a reason. Measurements, not tests:
tests/integration/test_safety.py holds the flood's correctness (every command answered, the
servo's period kept); tests/test_fuzz_inputs.py that each input is refused with a reason.
"""

from __future__ import annotations

import json
import random
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench import bench_main, machine
from bench.platform import window_lateness
from bench.system import _System, figure
from link.zenoh_wire import query_stats
from omnilab_app.launcher import ProcessGroup

RATE_HZ = 600  # requests a second in all: ipc1/cmd 300, sim/edit 200, link/faults 100
WINDOW_S = 15.0
QUICK_WINDOW_S = 4.0
P99_LIMIT_US = 500.0  # the bound beside one CPU-bound process: a flood is a load too
VALID = ({"cmd": "status"}, {"cmd": "speed", "v": 0.3}, {"cmd": "speed", "v": 0.2})


def ipc1_request(rng: random.Random) -> bytes:
    """One request for `ipc1/cmd`: valid and harmless (the robot stays at rest), mutated, or
    not a request at all."""
    kind = rng.randrange(6)
    base = dict(rng.choice(VALID))
    if kind == 0:
        return json.dumps(base).encode()
    if kind == 1:  # a valid command with a value of the wrong type or out of range
        base["v"] = rng.choice(["fast", -5.0, 1e9, None, [1], {"a": 1}, True])
        return json.dumps(base).encode()
    if kind == 2:  # an unknown key or command
        base[rng.choice(["speed", "x", "cmdd", ""])] = rng.random()
        if rng.random() < 0.5:
            base["cmd"] = rng.choice(["jogg", "", "estop!", "SPEED", "velocity "])
        return json.dumps(base).encode()
    if kind == 3:  # a random JSON value
        return json.dumps(rng.choice([[], 0, "cmd", None, [{"cmd": "status"}], {"": {}}])).encode()
    if kind == 4:  # JSON cut short
        text = json.dumps(base).encode()
        return text[: rng.randrange(1, len(text))]
    return rng.randbytes(rng.randrange(1, 64))


def edit_request(rng: random.Random) -> bytes:
    """An edit `sim/edit` must refuse (a valid one would change the world under the robot)."""
    bad = [
        {"op": "teleport"},
        {"op": "place", "x_m": "here"},
        {"op": "add_box"},
        {"op": "remove", "id": -1},
        {"x_m": 1.0},
        [],
    ]
    if rng.random() < 0.3:
        return rng.randbytes(rng.randrange(1, 48))
    return json.dumps(rng.choice(bad)).encode()


def faults_payload(rng: random.Random) -> bytes:
    """A fault profile both hosts must reject (a valid one would break the line on purpose)."""
    bad = [{"ber": "high"}, {"drop": 2.0}, {"nonsense": 1}, [], "ber=1", {"to_ipc1": {"ber": -1}}]
    if rng.random() < 0.3:
        return rng.randbytes(rng.randrange(1, 48))
    return json.dumps(rng.choice(bad)).encode()


def _schedulers(system: _System) -> dict[str, dict[str, Any]]:
    """Each host's scheduler summary, as its own report has it (IPC-1's executive)."""
    ipc1, ipc2 = system.status(), system.ipc2_status
    out = {"ipc1": {**ipc1.get("executive", {}), "t": ipc1.get("t")}}
    out["ipc2"] = {**ipc2.get("scheduler", {}), "t": ipc2.get("t")}  # each host's own clock
    return {host: d for host, d in out.items() if d.get("t") is not None}


def _window(system: _System, seconds: float) -> dict[str, Any]:
    period_s = system.robot.rates.servo_period_s
    start = _schedulers(system)
    time.sleep(seconds)
    end = _schedulers(system)
    return {
        host: window_lateness(
            start[host], end[host], period_s=period_s, task="servo" if host == "ipc1" else None
        )
        for host in ("ipc1", "ipc2")
        if host in start and host in end
    }


def _flood(system: _System, seconds: float, seed: int = 1) -> dict[str, Any]:
    """Send the flood for `seconds` while a window is measured; the answers counted."""
    rng = random.Random(seed)
    session, keys = system.session, system.keys
    lock = threading.Lock()
    counts = dict.fromkeys(
        [f"{kind}_{what}" for kind in ("cmd", "edit") for what in ("sent", "answered", "ok")]
        + ["cmd_refused_with_reason", "edit_refused", "faults_put"],
        0,
    )

    def on_reply(kind: str) -> Any:
        """Counts `kind`'s answers: ok, or refused (the command's refusals with a reason)."""

        def count(reply: Any) -> None:
            if reply.ok is None:
                return
            answer = json.loads(reply.ok.payload.to_bytes())
            with lock:
                counts[f"{kind}_answered"] += 1
                if answer.get("ok"):
                    counts[f"{kind}_ok"] += 1
                elif kind == "edit":
                    counts["edit_refused"] += 1
                elif answer.get("reason"):
                    counts["cmd_refused_with_reason"] += 1

        return count

    on_cmd, on_edit = on_reply("cmd"), on_reply("edit")

    result: dict[str, Any] = {}
    measuring = threading.Thread(target=lambda: result.update(_window(system, seconds)))
    measuring.start()
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        which = k % 6
        if which < 3:
            session.get(keys.ipc1_cmd, on_cmd, payload=ipc1_request(rng), timeout=10.0)
            counts["cmd_sent"] += 1
        elif which < 5:
            session.get(keys.sim_edit, on_edit, payload=edit_request(rng), timeout=10.0)
            counts["edit_sent"] += 1
        else:
            session.put(keys.link_faults, faults_payload(rng))
            counts["faults_put"] += 1
        k += 1
        ahead = t0 + k / RATE_HZ - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    sent_s = time.monotonic() - t0
    measuring.join()
    time.sleep(3.0)  # late answers
    with lock:
        result["requests"] = dict(counts)
    result["requests"]["sent_per_s"] = k / sent_s
    return result


def run(quick: bool) -> dict[str, Any]:
    seconds = QUICK_WINDOW_S if quick else WINDOW_S
    with tempfile.TemporaryDirectory() as tmp, ProcessGroup(Path(tmp) / "logs") as group:
        system = _System(group)
        try:
            time.sleep(1.0)
            quiet = _window(system, seconds)
            flooded = _flood(system, seconds)
            after = system.status()
            link_stats = query_stats(system.session, system.keys)
            alive = {name: child.alive() for name, child in group.children.items()}
        finally:
            system.close()
    ipc1_q, ipc1_f = quiet.get("ipc1", {}), flooded.get("ipc1", {})
    req = flooded["requests"]
    figures = {
        "ipc1_p99_quiet_us": figure(ipc1_q.get("late_p99_us"), "us", None, ""),
        "ipc1_p99_flood_us": figure(
            ipc1_f.get("late_p99_us"), "us", P99_LIMIT_US, "500 us (one load beside it)"
        ),
        "ipc1_overrun_rate_quiet": figure(ipc1_q.get("overrun_rate"), "", None, ""),
        "ipc1_overrun_rate_flood": figure(ipc1_f.get("overrun_rate"), "", None, ""),
        "ipc1_servo_runs_per_ms_flood": figure(
            ipc1_f.get("servo_runs_per_expected"),
            "",
            0.95,
            "0.95 (the servo keeps its period)",
            at_least=True,
        ),
        "ipc2_p99_flood_us": figure(flooded.get("ipc2", {}).get("late_p99_us"), "us", None, ""),
        "cmd_unanswered": figure(
            float(req["cmd_sent"] - req["cmd_answered"]), "", 0.0, "0 (every command answered)"
        ),
        "edit_unanswered": figure(
            float(req["edit_sent"] - req["edit_answered"]), "", 0.0, "0 (every edit answered)"
        ),
    }
    return {
        "machine": machine(),
        "rate_hz": RATE_HZ,
        "window_s": seconds,
        "figures": figures,
        "quiet": quiet,
        "flood": flooded,
        "estop_after": after.get("mode") == "estop",
        # Each host counts the bad profiles it got and ignored (link/stats/<role>).
        "faults_rejected": {role: st.get("faults_rejected") for role, st in link_stats.items()},
        "hosts_alive": alive,
    }


if __name__ == "__main__":
    bench_main(run, "flood")
