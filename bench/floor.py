"""The machine's floor under every host's tick figures: how late an empty tick wakes, and what a
sleep costs the work after it.

- **Empty tick** (`lateness`): the runtime's own `Scheduler` on the `WallClock`, its thread at
  SCHED_FIFO as the hosts ask for, one task that only notes the time, 1 kHz, quiet and beside
  one CPU-bound process. No host's tick starts earlier than this, so a host's p99 is judged
  next to this p99, and the issue's 100 us target next to it too.
- **Sparse wake** (`sparse_wake`): the same scheduler built sparse, as IPC-2's, its one task due
  every 4 ms, at IPC-2's priority, with the wall clock's pre-wake off and at
  `SPARSE_PREWAKE_S` (alternated). A vCPU that sleeps for milliseconds wakes later than one
  woken every millisecond; ending the long wait 200 us early and sleeping the rest is the cure.
- **Cold work** (`cold`): one piece of a host's real work, IPC-1's 5 Hz report (snapshot,
  `to_dict`, JSON) of a warmed-up virtual run, timed in CPU time (`time.thread_time`) back to
  back and after sleeping 1, 5, 30 and 200 ms. A sleeping vCPU of a VM halts (with the
  guest's halt polling off, `guest_halt_poll_ns=0` here, it halts at once), and what ran on the
  core meanwhile evicts the thread's caches: rare work costs a multiple of its warm price, so
  warm benchmark loops (bench.ipc1_tick) underrate what a 5 Hz task costs in its tick.

- **CPU wake latency** (`wake_latency`): the empty tick with the kernel asked to keep idle CPUs
  within 0 us of waking, as a real-time host asks while it runs (`hold_cpu_wake_latency`), and
  with `OMNILAB_CPU_WAKE_LATENCY_US=off`, alternated. With nothing held a halted vCPU waits for
  the hypervisor to wake it; held, the idle CPU polls. `others_hold_us` says what the machine
  kept meanwhile from other holders (a platform running beside: then "off" is not off).

- **A GIL holder beside the tick** (`gil_holder`): the empty tick again, while a normal thread of
  its process holds the GIL for about a millisecond in one C call (JSON of a large dict) every
  5 ms, beside two CPU-bound processes, with that thread at nice 0 and at the nice the
  runtime gives a real-time host's other threads (`OTHER_THREADS_NICE`). A holder preempted by
  a neighbour keeps the tick waiting for the neighbour's time slice; the figure is the share of
  ticks more than 2 ms late.

The machine's cpuidle driver and halt-polling settings are reported beside the figures. The
machine's noise comes in bursts of seconds: a floor measured in another window says little
about this one, so `FloorProbe` runs the empty tick in a process of its own beside whatever a
benchmark measures (bench.platform does, in every window), and `python -m bench.floor --probe
SECONDS` prints that process's figures.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import bench_main, busy_processes, percentiles
from bench.system import figure
from omnilab.runtime import (
    CPU_WAKE_LATENCY_ENV,
    CPU_WAKE_LATENCY_US,
    OTHER_THREADS_NICE,
    PM_QOS_DEVICE,
    SPARSE_PREWAKE_S,
    Scheduler,
    Tick,
    WallClock,
    enter_realtime,
)

TICK_S = 0.001
PRIORITY = 50  # the servo's and the world's (ipc1_control.host, sim.process)
# Beside the hosts, above them: the floor is what the machine gives its most urgent thread, not
# what is left when three hosts' ticks of equal priority (FIFO: none preempts another) and their
# catch-ups hold both cores. It takes ~10 us a tick from whichever host it lands beside.
PROBE_PRIORITY = 60
IPC2_PRIORITY = 40  # ipc2_sonar.host's tick thread, a sparse schedule
SPARSE_EVERY = 4  # [ticks] about how often IPC-2 has work (some 250 ticks a second)
COLD_GAPS_S = (0.0, 0.001, 0.005, 0.03, 0.2)


class LatenessNotes:
    """A task that notes how late each tick it runs in started, for the first `n` ticks."""

    def __init__(self, n: int):
        self._late_s = np.zeros(n)
        self._ran = 0

    def __call__(self, tick: Tick) -> None:
        i = self._ran
        if i < self._late_s.size:
            self._late_s[i] = time.monotonic() - tick.t
            self._ran = i + 1

    def late_us(self) -> np.ndarray:
        return self._late_s[: self._ran] * 1e6


def empty_tick(duration_s: float, priority: int = PRIORITY) -> dict[str, Any]:
    """Lateness of a 1 kHz scheduler whose one task does nothing but note when it ran [us]."""
    sched = Scheduler(WallClock(), TICK_S)
    notes = LatenessNotes(round(duration_s / TICK_S))
    sched.add_periodic("note", TICK_S, notes, priority=0)
    sched.run(duration_s=duration_s, realtime_priority=priority)
    a = notes.late_us()
    s = sched.stats
    return {
        "realtime": s.realtime,
        "ticks": s.ticks,
        "late_us": percentiles(a, (50, 99, 99.9)),
        "skipped_ticks": s.skipped_ticks,
        "overruns": s.overruns,
        "overrun_rate": s.overruns / max(1, s.ticks + s.skipped_ticks),
        "over_2ms_rate": float(np.mean(a > 2000.0)) if len(a) else 0.0,
    }


def sparse_wake(
    duration_s: float, every_ticks: int, prewake_s: float, priority: int = IPC2_PRIORITY
) -> dict[str, Any]:
    """Lateness of a sparse scheduler, as IPC-2 runs, whose one task is due every `every_ticks`
    ticks and only notes when it ran [us], with the wall clock's pre-wake set to `prewake_s`;
    and the tick thread's CPU [core]."""
    sched = Scheduler(WallClock(prewake_s=prewake_s), TICK_S, sparse=True)
    notes = LatenessNotes(round(duration_s / TICK_S / every_ticks) + 1)
    due = [0.0]

    def note(tick: Tick) -> None:
        notes(tick)
        due[0] = tick.t + every_ticks * TICK_S

    sched.add_periodic("note", TICK_S, note, priority=0, next_due=lambda: due[0])
    cpu0 = time.thread_time()
    sched.run(duration_s=duration_s, realtime_priority=priority)
    cpu = time.thread_time() - cpu0
    a = notes.late_us()
    return {
        "every_ticks": every_ticks,
        "prewake_us": prewake_s * 1e6,
        "ticks": sched.stats.ticks,
        "late_us": percentiles(a, (50, 99, 99.9)),
        "thread_cores": cpu / duration_s,
    }


def machine_wake_latency_us() -> int | None:
    """The CPU wake latency the kernel keeps now, the least of every holder's request (PM QoS;
    2e9 when nobody holds one), or None where the device cannot be read (not root)."""
    import struct

    try:
        fd = os.open(PM_QOS_DEVICE, os.O_RDONLY)
    except OSError:
        return None
    try:
        (value,) = struct.unpack("=i", os.read(fd, 4))
    except (OSError, struct.error):
        return None
    finally:
        os.close(fd)
    return int(value)


@contextlib.contextmanager
def _env(name: str, value: str) -> Any:
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def wake_latency(window_s: float, rounds: int) -> dict[str, list[dict[str, Any]]]:
    """The empty tick with the hosts' CPU wake latency held and with none, alternated."""
    out: dict[str, list[dict[str, Any]]] = {"off": [], "held": []}
    for _round in range(rounds):
        for key, value in (("off", "off"), ("held", str(CPU_WAKE_LATENCY_US))):
            others = machine_wake_latency_us()
            with _env(CPU_WAKE_LATENCY_ENV, value):
                result = empty_tick(window_s)
            result["others_hold_us"] = others
            out[key].append(result)
    return out


class FloorProbe:
    """The empty tick in a process of its own for `duration_s`, started now; `result()` waits
    for its figures (a dict with "error" if it failed), and the process is always reaped."""

    def __init__(self, duration_s: float):
        self.duration_s = duration_s
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "bench.floor", "--probe", str(duration_s)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )

    def result(self, timeout_s: float = 5.0) -> dict[str, Any]:
        try:
            out, err = self._proc.communicate(timeout=self.duration_s + timeout_s)
        except subprocess.TimeoutExpired:
            self.close()
            return {
                "error": f"the floor probe did not finish within {self.duration_s + timeout_s:g} s"
            }
        if self._proc.returncode != 0:
            tail = err.decode(errors="replace").strip().splitlines()[-1:] or [""]
            return {"error": f"the floor probe exited {self._proc.returncode}: {tail[0]}"}
        data: dict[str, Any] = json.loads(out)
        return data

    def close(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self._proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.communicate(timeout=5.0)


def cold_work(repeats: int) -> dict[str, Any]:
    """CPU time of IPC-1's report after each gap of sleep, next to back to back [us]."""
    from omnilab.robot import load_robot
    from omnilab_app.virtual import VirtualRun
    from sim.worldfile import load_world

    run = VirtualRun(load_robot(None, []), load_world(None), seed=1)
    for _ in range(2000):
        run.step()
    controller, t_s = run.controller, run.clock.now()

    def report() -> None:
        json.dumps(controller.snapshot(t_s).to_dict())

    restore, realtime = enter_realtime(PRIORITY)  # no preemption inside a timed report
    try:
        out: dict[str, Any] = {
            "realtime": realtime,
            "work": "IPC-1 report: snapshot, to_dict, JSON",
        }
        for gap_s in COLD_GAPS_S:
            report()
            cpu = []
            for _ in range(repeats):
                if gap_s:
                    time.sleep(gap_s)
                c0 = time.thread_time()
                report()
                cpu.append(time.thread_time() - c0)
            out[f"after_{gap_s * 1e3:g}_ms_us"] = percentiles(np.array(cpu) * 1e6)
    finally:
        restore()
    warm = out["after_0_ms_us"]["p50"]
    out["cold_factor_200ms"] = out["after_200_ms_us"]["p50"] / warm if warm else None
    return out


def gil_holder(duration_s: float, nice: int) -> dict[str, Any]:
    """The empty tick while a thread at `nice` holds the GIL ~1 ms in every ~6 (see above)."""
    import threading

    blob = {f"k{i}": [float(j) for j in range(30)] for i in range(300)}  # ~1 ms of json.dumps
    stop = threading.Event()
    held: list[float] = []

    def hold() -> None:
        me = threading.get_native_id()
        while not stop.is_set():
            # Its own nice each time: the tick's enter_realtime raises every other thread.
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, me, nice)
            t0 = time.perf_counter()
            json.dumps(blob)
            held.append(time.perf_counter() - t0)
            stop.wait(0.005)

    thread = threading.Thread(target=hold, name="gil-holder", daemon=True)
    thread.start()
    try:
        out = empty_tick(duration_s)
    finally:
        stop.set()
        thread.join(5.0)
    out["nice"] = nice
    out["held_ms"] = percentiles(np.array(held) * 1e3) if held else None
    return out


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def idle_settings() -> dict[str, Any]:
    """What decides how a sleeping vCPU wakes: the cpuidle driver and guest halt polling."""
    cmdline = _read("/proc/cmdline") or ""
    return {
        "cpuidle_driver": _read("/sys/devices/system/cpu/cpuidle/current_driver"),
        "cpuidle_governor": _read("/sys/devices/system/cpu/cpuidle/current_governor_ro"),
        "guest_halt_poll_ns": _read("/sys/module/haltpoll/parameters/guest_halt_poll_ns"),
        "kernel_cmdline_idle": [w for w in cmdline.split() if "halt" in w or "idle" in w],
        "cpu_wake_latency_us": machine_wake_latency_us(),  # what other holders keep meanwhile
    }


def run(quick: bool = False) -> dict[str, Any]:
    window_s = 3.0 if quick else 20.0
    quiet = empty_tick(window_s)
    with busy_processes(1):
        time.sleep(0.5)  # the neighbour at full speed first
        busy = empty_tick(window_s)
    sparse: dict[str, list[dict[str, Any]]] = {}
    for _round in range(2 if quick else 3):  # alternated, as above
        for prewake_s in (0.0, SPARSE_PREWAKE_S):
            key = f"prewake_{prewake_s * 1e6:.0f}us"
            sparse.setdefault(key, []).append(sparse_wake(window_s / 2, SPARSE_EVERY, prewake_s))
    wake = wake_latency(window_s / 2, 2 if quick else 3)
    cold = cold_work(20 if quick else 100)
    holder: dict[str, Any] = {}
    with busy_processes(2):
        time.sleep(0.5)
        for _round in range(1 if quick else 3):  # alternated: the machine's noise comes in bursts
            for nice in (0, OTHER_THREADS_NICE):
                holder.setdefault(f"nice_{nice}", []).append(gil_holder(window_s / 4, nice))
    figures = {
        "empty tick p99, quiet": figure(quiet["late_us"]["p99"], "us", 100.0, "the hosts' 100 us"),
        "empty tick overruns, quiet": figure(
            quiet["overrun_rate"], "", 0.001, "the hosts' 1 tick in 1000"
        ),
        "empty tick p99, one busy": figure(
            busy["late_us"]["p99"], "us", 500.0, "the hosts' 500 us"
        ),
        "GIL holder at nice 0, ticks > 2 ms late": figure(
            max(r["over_2ms_rate"] for r in holder["nice_0"]), "", None, "two busy beside"
        ),
        f"GIL holder at nice {OTHER_THREADS_NICE}, ticks > 2 ms late": figure(
            max(r["over_2ms_rate"] for r in holder[f"nice_{OTHER_THREADS_NICE}"]),
            "",
            0.001,
            "the hosts' 1 tick in 1000",
        ),
        **{
            f"sparse wake every {SPARSE_EVERY} ms, {key.replace('_', ' ')}, p99": figure(
                max(r["late_us"]["p99"] for r in runs), "us", 100.0, "worst round; hosts' 100 us"
            )
            for key, runs in sparse.items()
        },
        **{
            f"empty tick p99, CPU wake latency {key}": figure(
                max(r["late_us"]["p99"] for r in runs), "us", 100.0, "worst round; hosts' 100 us"
            )
            for key, runs in wake.items()
        },
        "report cold/warm (200 ms)": figure(
            cold["cold_factor_200ms"], "x", None, "warm loops underrate rare work by this"
        ),
    }
    return {
        "cpus": os.cpu_count(),
        "idle": idle_settings(),
        "quiet": quiet,
        "one_busy": busy,
        "sparse_wake": sparse,
        "wake_latency": wake,
        "cold": cold,
        "gil_holder": holder,
        "figures": figures,
    }


if __name__ == "__main__":
    if sys.argv[1:2] == ["--probe"]:
        print(json.dumps(empty_tick(float(sys.argv[2]), PROBE_PRIORITY)))
    else:
        bench_main(run, "floor")
