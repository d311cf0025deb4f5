"""`omnilab foxglove`: a Foxglove WebSocket server (foxglove-sdk) fed from the platform's Zenoh.

Every topic of a recording is advertised at start with its schema (foxglove_live/view.py); the
Zenoh subscriptions behind them are declared when a client subscribes and undeclared when the
last one leaves. Records are turned into messages on Zenoh's threads (this process has no
real-time loop) and logged at their own time, as in a recording. The world's geometry is fetched
(a `sim/world` query) when a client wants /scene or /world and again every `WORLD_REFRESH_S`
while one does, so an obstacle added or hidden by `omnilab fault` shows up.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import IO, Any

import foxglove
import zenoh
from foxglove.websocket import ChannelView, Client, ServerListener

from foxglove_live.view import Demand, LiveView, topics
from link.keys import Keys
from link.live import SOURCES, decode_record, source_key
from link.session import DemandedSubscriptions, open_session
from omnilab.robot import Robot
from omnilab.runtime import wait_for_stop

DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection
WORLD_REFRESH_S = 2.0


class _Listener(ServerListener):
    """The SDK's ServerListener: subscriptions into `Demand`."""

    def __init__(self, demand: Demand):
        self.demand = demand

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.demand.subscribe(client.id, channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.demand.unsubscribe(client.id, channel.topic)


class FoxgloveLive:
    """The server, its channels, and the Zenoh subscriptions that the demand asks for."""

    def __init__(self, robot: Robot, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT):
        self.robot = robot
        self.keys = Keys.of(robot.network)
        self.context = foxglove.Context()
        self.channels = {
            topic: foxglove.Channel(topic, schema=schema, context=self.context)
            for topic, schema in topics().items()
        }
        self.view = LiveView(robot, self._log)
        # Its own endpoint (network.foxglove): the console and `omnilab up` see its token.
        self.session = open_session(robot.network, "foxglove")
        self.sources = DemandedSubscriptions(self.session, self._handlers())
        self.demand = Demand(self.sources.want)
        self.server = foxglove.start_server(
            name=f"omnilab {robot.name} ({robot.network.robot_id})",
            host=host,
            port=port,
            context=self.context,
            server_listener=_Listener(self.demand),
        )
        self._stop = threading.Event()
        self._world_thread = threading.Thread(target=self._world_loop, daemon=True)
        self._world_thread.start()
        # Declared once the server listens: `omnilab up` and its console see this one come up.
        self.token = self.session.liveliness().declare_token(self.keys.alive("foxglove"))

    @property
    def port(self) -> int:
        return int(self.server.port)

    # -- Zenoh side -----------------------------------------------------------------------------
    def _log(self, topic: str, message: Mapping[str, Any], log_time_ns: int) -> None:
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(dict(message), log_time=log_time_ns)

    def _handlers(self) -> dict[str, tuple[str, Callable[[zenoh.Sample], None]]]:
        return {name: (source_key(self.keys, name), self._source(name)) for name in SOURCES}

    def _source(self, name: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            record = decode_record(name, sample.payload.to_bytes())
            if record is not None:
                self.view.record(name, float(record.get("t", time.monotonic())), record)

        return on_sample

    def _world_loop(self) -> None:
        while not self._stop.wait(0.2):
            if "world" not in self.demand.sources:
                continue
            self.fetch_world()
            self._stop.wait(WORLD_REFRESH_S)

    def fetch_world(self) -> bool:
        """Query the world's geometry once and log it; False if no world answered."""
        for reply in self.session.get(self.keys.sim_world, timeout=1.0):
            if reply.ok is None:
                continue
            try:
                world = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(world, dict):
                self.view.record("world", time.monotonic(), world)
                return True
        return False

    def close(self) -> None:
        self._stop.set()
        self._world_thread.join(timeout=2.0)
        self.sources.close()
        self.token.undeclare()
        self.server.stop()
        self.session.close()


def run_foxglove(
    robot: Robot,
    *,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    duration_s: float | None = None,
    out: IO[str] | None = None,
) -> int:
    """Serve until SIGINT/SIGTERM (or `duration_s`)."""
    live = FoxgloveLive(robot, host=host, port=port)
    try:
        print(
            f"[foxglove] serving robot '{robot.name}' on ws://{host}:{live.port} "
            f"({len(live.channels)} topics); open it in the Foxglove app: "
            "Open connection > Foxglove WebSocket",
            file=out or sys.stdout,
            flush=True,
        )
        wait_for_stop(duration_s)
    finally:
        live.close()
    return 0
