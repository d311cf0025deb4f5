"""The full system's figures, over real processes: world, IPC-2 and IPC-1 on free loopback ports,
with a console-like session refreshing a rich table of their status all the while.

Figures, each next to the limit it chases (`figures` in the result):
- IPC-1 tick lateness p50/p99/max and the overrun rate, against the 1 ms period, from IPC-1's
  own reports (each covers its last 4096 ticks) taken every 4 s while missions run;
- sonar path: echo at the world (ping time + 2 r / c) to the scan arriving on the serial line,
  split into the listening window's remainder (the scan leaves when the window closes) and the
  line part (window close to arrival), the latter against the frame's wire time at the baud;
  arrival is taken at a passive listener on the line, which IPC-1's receive task drains at its
  next 1 ms tick (add up to 1 ms for the sensor base);
- obstacle reaction: a box dropped in front of a cruising robot; from the box's face entering
  the stop zone (ground truth) to IPC-1's stop (its `pause` event), and the stopping distance
  from that moment against v^2 / (2 a_max) + v x (one scan period of that sonar);
- tracking by ground truth: RMS distance to the ideal path and final error of a line, an arc
  without and an arc with rotation; odometer drift (odometer vs truth at the end) per metre;
- link integrity at ber = 1e-3: two real endpoints on an in-memory line (the same framing,
  pacing, and fault injector as over Zenoh), every delivered scan checked against what was sent,
  so "corrupted and accepted" is counted exactly (it must be 0).
"""

from __future__ import annotations

import io
import itertools
import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from link.report import Ipc1Report
from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for


def figure(
    value: float | None,
    unit: str,
    limit: float | None,
    limit_text: str,
    *,
    at_least: bool = False,
) -> dict[str, Any]:
    """One measured figure next to the limit it chases; `ok` when it is on the right side
    (at most the limit, or at least it with `at_least`); None when either is missing."""
    if value is None or limit is None or math.isnan(value):
        ok = None
    else:
        ok = bool(value >= limit) if at_least else bool(value <= limit)
    side = "" if limit is None else ("at least " if at_least else "at most ")
    return {"value": value, "unit": unit, "limit": limit, "limit_text": side + limit_text, "ok": ok}


class _System:
    """The three processes, a console session, and the logs this benchmark reads."""

    def __init__(self, group: ProcessGroup) -> None:
        from link.bus import decode_truth
        from link.client import Ipc1Client
        from link.frames import Deframer, SonarScan
        from link.keys import Keys
        from link.session import open_session
        from omnilab.robot import load_robot

        self.overrides = loopback_overrides("benchsystem")
        self.robot = load_robot(None, self.overrides)
        self.keys = Keys.of(self.robot.network)
        sets = [a for o in self.overrides for a in ("--set", o)]
        self.group = group
        group.start_omnilab("sim", ["sim", "--world", "empty", *sets])  # the shipped 8 m room
        group.start_omnilab("ipc2", ["ipc2", *sets])
        group.start_omnilab("ipc1", ["ipc1", *sets])
        net = self.robot.network
        if not wait_for(lambda: all(_listening(e) for e in (net.world, net.ipc1, net.ipc2)), 40):
            raise RuntimeError(f"processes did not come up:{self.logs()}")
        self.session = open_session(net, "console")
        self.events: list[dict[str, Any]] = []
        self.truth: list[tuple[float, Any]] = []
        self.scans: list[tuple[float, Any]] = []
        self.ipc2_status: dict[str, Any] = {}
        self.lock = threading.Lock()
        self.client = Ipc1Client(self.session, self.keys, on_event=self.events.append)
        deframer = Deframer()

        def on_truth(sample: Any) -> None:
            with self.lock:
                self.truth.append((time.monotonic(), decode_truth(sample.payload.to_bytes())))

        def on_up(sample: Any) -> None:
            now = time.monotonic()
            for frame in deframer.feed(sample.payload.to_bytes()):
                if isinstance(frame.message, SonarScan):
                    self.scans.append((now, frame.message))

        def on_ipc2(sample: Any) -> None:
            self.ipc2_status = json.loads(sample.payload.to_bytes())

        self.subs = [
            self.session.declare_subscriber(self.keys.sim_truth, on_truth),
            self.session.declare_subscriber(self.keys.serial_up, on_up),
            self.session.declare_subscriber(self.keys.ipc2_status, on_ipc2),
        ]
        self.console = _Console(self)
        if not wait_for(self.ready, 40):
            raise RuntimeError(f"the system did not get ready:{self.logs()}")

    def logs(self) -> str:
        return "".join(f"\n--- {n}:\n{c.tail(15)}" for n, c in self.group.children.items())

    def status(self) -> dict[str, Any]:
        return self.client.status() or {}

    def report(self) -> Ipc1Report:
        """IPC-1's latest report, typed (the defaults before the first)."""
        return self.client.report() or Ipc1Report()

    def ready(self) -> bool:
        from link.client import sonar_fresh

        return sonar_fresh(self.client.report()) and bool(self.truth)

    def edit(self, request: dict[str, Any]) -> None:
        replies = list(self.session.get(self.keys.sim_edit, payload=json.dumps(request), timeout=3))
        if not replies or replies[0].ok is None:
            raise RuntimeError(f"sim/edit {request} not answered")

    def place(self, x_m: float, y_m: float, heading_deg: float) -> None:
        self.edit({"op": "place", "x_m": x_m, "y_m": y_m, "heading_deg": heading_deg})
        wait_for(lambda: self.speed_m_s() < 0.005, 5.0)

    def speed_m_s(self) -> float:
        with self.lock:
            if not self.truth:
                return math.inf
            t = self.truth[-1][1]
        return math.hypot(t.vx, t.vy)

    def event_after(self, name: str, t0: float) -> dict[str, Any] | None:
        return next(
            (e for e in list(self.events) if e["event"] == name and e["t"] >= t0),
            None,
        )

    def mission(self, text: str, timeout_s: float) -> tuple[float, float]:
        """Run a mission to its end and rest; (start, end) on the monotonic clock."""
        t0 = time.monotonic()
        reply = self.client.start_text(text)
        if not reply.get("ok"):
            raise RuntimeError(f"mission refused: {reply}")
        if not wait_for(lambda: self.event_after("mission_done", t0) is not None, timeout_s):
            raise RuntimeError(f"mission did not complete: {self.events[-5:]}{self.logs()}")
        wait_for(lambda: self.speed_m_s() < 0.005, 5.0)
        return t0, time.monotonic()

    def truth_between(self, t0: float, t1: float) -> list[Any]:
        with self.lock:
            return [s for m, s in self.truth if t0 <= m <= t1]

    def close(self) -> None:
        self.console.stop()
        for sub in self.subs:
            sub.undeclare()
        self.client.close()
        self.session.close()


class _Console:
    """What the operator console does, in a thread: redraw a status table 10 times a second."""

    def __init__(self, system: _System) -> None:
        self.system = system
        self.frames = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from rich.console import Console
        from rich.table import Table

        out = Console(file=io.StringIO(), width=100)
        while not self._stop.wait(0.1):
            s = self.system.status()
            table = Table("field", "value")
            for key in ("mode", "mode_reason", "pose", "velocity_meas", "link", "sonar"):
                table.add_row(key, json.dumps(s.get(key), default=str)[:80])
            out.print(table)
            out.file = io.StringIO()  # drop what was drawn: only the drawing costs
            self.frames += 1

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)


def _listening(endpoint: str) -> bool:
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0


# -- tracking ------------------------------------------------------------------------------------
# (name, place (x, y, heading_deg), mission, distance of a sample to the ideal path, the end)
TRACKS: list[tuple[str, tuple[float, float, float], str, Any, tuple[float, float]]] = [
    (
        "line",
        (-2.0, 2.0, 0.0),
        "pose -2 2 0\nspeed 0.3\naccel 0.5\nline by 3 0\n",
        lambda x, y: abs(y - 2.0) if -2.0 <= x <= 1.0 else math.hypot(*_outside(x, y)),
        (1.0, 2.0),
    ),
    (
        "arc_translate",
        (0.0, 0.0, 0.0),
        "pose 0 0 0\nspeed 0.3\naccel 0.5\narc center 0 1 angle 90\n",
        lambda x, y: abs(math.hypot(x, y - 1.0) - 1.0),
        (1.0, 1.0),
    ),
    (
        "arc_rotate",
        (0.0, 0.0, 90.0),
        "pose 0 0 90\nspeed 0.3\naccel 0.4\nturnrate 45\nturnaccel 90\n"
        "arc center -0.8 0 angle 180 rotate\n",
        lambda x, y: abs(math.hypot(x + 0.8, y) - 0.8),
        (-1.6, 0.0),
    ),
]


def _outside(x: float, y: float) -> tuple[float, float]:
    """Offset of a point beyond the line segment (-2, 2)..(1, 2) from its nearest end."""
    ex = -2.0 if x < -2.0 else 1.0
    return x - ex, y - 2.0


def _tracking(system: _System) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, place, text, dist, end in TRACKS:
        system.place(*place)
        before = system.report().odometer.distance_m
        t0, t1 = system.mission(text, 60.0)
        samples = system.truth_between(t0, t1)
        errs = np.array([dist(s.x, s.y) for s in samples])
        last = samples[-1]
        report = system.report()
        pose = report.pose
        travelled = report.odometer.distance_m - before
        drift = math.hypot(pose.x - last.x, pose.y - last.y)
        out[name] = {
            "rms_error_m": float(np.sqrt(np.mean(errs**2))) if errs.size else float("nan"),
            "max_error_m": float(errs.max()) if errs.size else float("nan"),
            "final_error_m": math.hypot(last.x - end[0], last.y - end[1]),
            "odometer_m": travelled,
            "odometer_drift_per_m": drift / travelled if travelled > 0 else float("nan"),
            "samples": int(errs.size),
        }
    return out


# -- obstacle reaction ---------------------------------------------------------------------------
def _obstacle(system: _System) -> dict[str, Any]:
    """Cruise at 0.5 m/s with a = a_max; drop a box 1.2 m ahead of the front; see it stop."""
    robot = system.robot
    v, a = 0.5, robot.limits.max_accel_m_s2
    r_body = robot.body.radius_m
    stop_zone_m = v * v / (2 * a) + robot.limits.stop_margin_m  # IPC-1's stop distance
    system.place(-3.0, 0.0, 0.0)
    t0 = time.monotonic()
    reply = system.client.start_text(f"pose -3 0 0\nspeed {v}\naccel {a}\nline by 5 0\n")
    if not reply.get("ok"):
        raise RuntimeError(f"mission refused: {reply}")
    if not wait_for(lambda: system.speed_m_s() > 0.97 * v, 10.0):
        raise RuntimeError("never cruised")
    with system.lock:
        x_now = system.truth[-1][1].x
    face_x = x_now + r_body + 1.2
    size = (0.4, 1.0)
    system.edit(
        {
            "op": "add",
            "id": "bench-box",
            "shape": "box",
            "center_m": [face_x + size[0] / 2, 0.0],
            "size_m": list(size),
        }
    )
    if not wait_for(lambda: system.event_after("pause", t0) is not None, 10.0):
        raise RuntimeError(f"no stop for the box: {system.events[-5:]}")
    pause = system.event_after("pause", t0)
    assert pause is not None
    wait_for(lambda: system.speed_m_s() < 0.005, 5.0)
    with system.lock:
        track = [(m, s) for m, s in system.truth if m >= t0]
    # The zone is entered when the gap from the front transducer (on the chassis edge) to the
    # face drops below the stop distance; linear interpolation between 50 Hz truth samples.
    entry_m: float | None = None
    entry_x = math.nan
    for (m0, s0), (m1, s1) in itertools.pairwise(track):
        g0, g1 = face_x - (s0.x + r_body), face_x - (s1.x + r_body)
        if g0 >= stop_zone_m > g1:
            f = (g0 - stop_zone_m) / (g0 - g1)
            entry_m, entry_x = m0 + f * (m1 - m0), s0.x + f * (s1.x - s0.x)
            break
    rest = track[-1][1]
    system.client.abort()
    system.edit({"op": "remove", "id": "bench-box"})
    scan_period_s = float(system.ipc2_status.get("cycle_s", math.nan))
    limit_m = v * v / (2 * a) + v * scan_period_s
    return {
        "speed_m_s": v,
        "a_max_m_s2": a,
        "stop_zone_m": stop_zone_m,
        "scan_period_s": scan_period_s,
        "reaction_s": None if entry_m is None else pause["t"] - entry_m,
        "stopping_distance_m": rest.x - entry_x,
        "stopping_distance_limit_m": limit_m,
        "gap_at_rest_m": face_x - (rest.x + r_body),
        "pause_cause": pause.get("cause"),
    }


# -- sonar path ----------------------------------------------------------------------------------
def _sonar_path(system: _System, t0: float) -> dict[str, Any]:
    from ipc2_sonar.core import scan_wire_s

    robot = system.robot
    c = robot.sonar.speed_of_sound_m_s
    tick = robot.rates.servo_period_s
    window_s = math.ceil(robot.sonar.listen_window_s / tick - 1e-9) * tick
    line_ms: list[float] = []
    echo_to_rx_ms: list[float] = []
    for arrived, scan in list(system.scans):
        if arrived < t0:
            continue
        closed = scan.t_us * 1e-6  # IPC-2 and this process share CLOCK_MONOTONIC
        line_ms.append((arrived - closed) * 1e3)
        for i in range(len(scan.ranges_mm)):
            if (scan.fired_mask >> i) & 1 and (scan.valid_mask >> i) & 1:
                echo_at = closed - window_s + 2 * scan.ranges_mm[i] * 1e-3 / c
                echo_to_rx_ms.append((arrived - echo_at) * 1e3)
    baud = robot.serial.baud
    return {
        "baud": baud,
        "scans": len(line_ms),
        "echo_to_ipc1_ms": percentiles(echo_to_rx_ms),
        "line_ms": percentiles(line_ms),
        "wire_time_ms": scan_wire_s(baud, len(robot.sonar.transducer)) * 1e3,
        "listen_window_on_tick_ms": window_s * 1e3,
    }


# -- tick ----------------------------------------------------------------------------------------
class _TickSampler:
    """IPC-1's executive figures every 4 s (each report covers its last 4096 ticks)."""

    def __init__(self, system: _System) -> None:
        self.system = system
        self.samples: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            ex = self.system.report().executive
            if ex:
                self.samples.append(ex)
            if self._stop.wait(4.0):
                return

    def stop(self) -> dict[str, Any]:
        self._stop.set()
        self.thread.join(timeout=5.0)
        ex = self.system.report().executive
        if ex:
            self.samples.append(ex)
        s = self.samples
        if len(s) < 2:
            return {"windows": len(s)}
        ticks = s[-1]["ticks"] - s[0]["ticks"]
        overruns = s[-1]["overruns"] - s[0]["overruns"]
        return {
            "windows": len(s),
            "ticks": ticks,
            "late_p50_ms": float(np.median([x["late_p50_s"] for x in s])) * 1e3,
            "late_p99_ms": float(np.max([x["late_p99_s"] for x in s])) * 1e3,
            "late_max_ms": float(np.max([x["late_max_s"] for x in s])) * 1e3,
            "overrun_rate": overruns / ticks if ticks else float("nan"),
            "resyncs": s[-1]["resyncs"] - s[0]["resyncs"],
        }


# -- link integrity ------------------------------------------------------------------------------
def link_integrity(ber: float, duration_s: float, seed: int = 7) -> dict[str, Any]:
    """Scans over a faulty in-memory line on the virtual clock; each delivered one verified."""
    from link.endpoint import SerialEndpoint
    from link.faults import parse_link_faults
    from link.frames import Message, SonarScan
    from link.line import memory_line
    from omnilab.robot import load_robot
    from omnilab.runtime import Scheduler, Tick, VirtualClock

    robot = load_robot()
    clock = VirtualClock()
    sched = Scheduler(clock, robot.rates.servo_period_s)
    a, b = memory_line()
    ipc1 = SerialEndpoint(robot, "ipc1", a, clock, sched, seed=seed, name="l1")
    ipc2 = SerialEndpoint(robot, "ipc2", b, clock, sched, seed=seed + 1, name="l2")
    ipc2.set_faults(parse_link_faults(f"up:ber={ber}"))
    sent: dict[int, SonarScan] = {}
    accepted = corrupted_accepted = 0

    def scan_of(k: int) -> SonarScan:
        ranges = tuple((k * 37 + 101 * i) % 5000 + 150 for i in range(8))
        return SonarScan(k, int(clock.now() * 1e6), ranges, 0xFF, 0xFF)

    count = [0]

    def send(_t: Tick) -> None:
        count[0] += 1
        scan = scan_of(count[0])
        sent[scan.scan_id] = scan
        ipc2.send(scan)

    def got(m: Message) -> None:
        nonlocal accepted, corrupted_accepted
        if isinstance(m, SonarScan):
            accepted += 1
            if sent.get(m.scan_id) != m:
                corrupted_accepted += 1

    ipc1.on_message = got
    sched.add_periodic("scans", 0.030, send, priority=20)  # one per group window
    sched.run(duration_s=duration_s)
    st = ipc1.stats.to_dict()
    return {
        "ber": ber,
        "simulated_s": duration_s,
        "scans_sent": len(sent),
        "frames_sent": ipc2.stats.to_dict()["frames_tx"],
        "frames_received_good": st["frames_good"],
        "scans_accepted": accepted,
        "corrupted_rejected": st["crc_errors"] + st["framing_errors"] + st["payload_errors"],
        "corrupted_accepted": corrupted_accepted,
        "gaps": st["gaps"],
    }


def run(quick: bool) -> dict[str, Any]:
    # The load this ran under: the tick and latency tails are the OS scheduler's on a busy box.
    result: dict[str, Any] = {"load_average_1min_at_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp, ProcessGroup(Path(tmp) / "logs") as group:
        system = _System(group)
        try:
            t0 = time.monotonic()
            ticks = _TickSampler(system)
            result["tracking"] = _tracking(system)
            result["obstacle"] = _obstacle(system)
            if not quick:  # a second lap for more tick windows and sonar samples
                result["tracking_lap2"] = _tracking(system)
            result["sonar_path"] = _sonar_path(system, t0)
            result["mission_period_s"] = system.robot.rates.mission_period_s
            result["tick"] = ticks.stop()
            result["tick"]["console_frames"] = system.console.frames
        finally:
            system.close()
    result["load_average_1min_at_end"] = os.getloadavg()[0]
    result["link_integrity"] = link_integrity(1e-3, 20.0 if quick else 120.0)
    result["figures"] = _figures(result)
    return result


def _figures(r: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The figures the issue names, each next to its limit."""
    f: dict[str, dict[str, Any]] = {}
    tick = r.get("tick", {})
    period_ms = 1.0
    for q in ("p50", "p99", "max"):
        value = tick.get(f"late_{q}_ms")
        f[f"tick lateness {q}"] = figure(value, "ms", period_ms, "the 1 ms period")
    f["tick overrun rate"] = figure(tick.get("overrun_rate"), "", 0.001, "1 tick in 1000")
    sp = r.get("sonar_path", {})
    wire = sp.get("wire_time_ms")
    for q in ("p50", "p99"):
        f[f"sonar line part {q}"] = figure(
            sp.get("line_ms", {}).get(q), "ms", wire, "scan frame wire time at the baud"
        )
        f[f"sonar echo->IPC-1 {q}"] = figure(
            sp.get("echo_to_ipc1_ms", {}).get(q),
            "ms",
            None if wire is None else sp["listen_window_on_tick_ms"] + wire,
            "listening window + wire time",
        )
    ob = r.get("obstacle", {})
    # The reading that shows the face inside the zone is at most one scan period late, and the
    # mission step that acts on it runs every mission period.
    scan_s = ob.get("scan_period_s")
    mission_s = r.get("mission_period_s", 0.01)
    f["obstacle reaction"] = figure(
        ob.get("reaction_s"),
        "s",
        None if scan_s is None else scan_s + mission_s,
        "one scan period + one mission period",
    )
    f["stopping distance"] = figure(
        ob.get("stopping_distance_m"),
        "m",
        ob.get("stopping_distance_limit_m"),
        "v^2/(2 a_max) + v x scan period",
    )
    # Tracking has no limit in the issue: 20 mm is the integration tests' end tolerance for a
    # line, and 1 % drift the order of the wheel slip the plant models.
    for name, t in r.get("tracking", {}).items():
        f[f"tracking {name} RMS"] = figure(t["rms_error_m"], "m", 0.02, "20 mm (test tolerance)")
        f[f"tracking {name} final"] = figure(
            t["final_error_m"], "m", 0.02, "20 mm (test tolerance)"
        )
        f[f"odometer drift {name}"] = figure(t["odometer_drift_per_m"], "m/m", 0.01, "1 % (slip)")
    li = r.get("link_integrity", {})
    f["link corrupted-and-accepted"] = figure(
        li.get("corrupted_accepted"), "frames", 0, f"0 at ber={li.get('ber')}"
    )
    f["link corrupted-and-rejected"] = figure(
        li.get("corrupted_rejected"), "frames", None, "counted, not a limit"
    )
    return f


if __name__ == "__main__":
    bench_main(run, "system")
