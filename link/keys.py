"""Every Zenoh key of one robot, in one place (DESIGN.md section 2).

All keys live under `omnilab/<robot-id>/` so several robots share one Zenoh network.
"""

from __future__ import annotations

from dataclasses import dataclass

from omnilab.robot import Network


@dataclass(frozen=True)
class Keys:
    prefix: str

    @classmethod
    def of(cls, network: Network) -> Keys:
        return cls(prefix=f"omnilab/{network.robot_id}")

    def _k(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    # the emulated UART, raw bytes in chunks
    @property
    def serial_up(self) -> str:
        """IPC-2 -> IPC-1."""
        return self._k("serial/ipc2-ipc1")

    @property
    def serial_down(self) -> str:
        """IPC-1 -> IPC-2."""
        return self._k("serial/ipc1-ipc2")

    # the drive bus (binary, 1 kHz) and the sonar bus
    @property
    def drive_cmd(self) -> str:
        return self._k("drive/cmd")

    @property
    def drive_state(self) -> str:
        return self._k("drive/state")

    @property
    def sonar_ping(self) -> str:
        return self._k("sonar/ping")

    # the world
    @property
    def sim_truth(self) -> str:
        return self._k("sim/truth")

    @property
    def sim_world(self) -> str:
        return self._k("sim/world")

    @property
    def sim_edit(self) -> str:
        return self._k("sim/edit")

    @property
    def sim_status(self) -> str:
        """The world's 1 Hz status: tick lateness, counters, which drive bus."""
        return self._k("sim/status")

    # IPC-1
    @property
    def ipc1_status(self) -> str:
        return self._k("ipc1/status")

    @property
    def ipc1_events(self) -> str:
        return self._k("ipc1/events")

    @property
    def ipc1_cmd(self) -> str:
        return self._k("ipc1/cmd")

    def ipc1_live(self, channel: str) -> str:
        """IPC-1's live stream of one recording channel (odometry, plan, wheels, sonar), JSON
        records as in the recording, while a viewer subscribes (docs/ECOSYSTEM.md)."""
        return self._k(f"ipc1/live/{channel}")

    # IPC-2
    @property
    def ipc2_status(self) -> str:
        return self._k("ipc2/status")

    # the link's fault profile (both hosts apply it), and its statistics
    @property
    def link_faults(self) -> str:
        return self._k("link/faults")

    @property
    def link_stats(self) -> str:
        return self._k("link/stats")

    def alive(self, process: str) -> str:
        """Liveliness token of `process` (world, ipc1, ipc2, foxglove, ros2)."""
        return self._k(f"alive/{process}")

    @property
    def alive_all(self) -> str:
        return self._k("alive/*")
