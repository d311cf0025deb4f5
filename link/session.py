"""The one way every omnilab process opens Zenoh.

Peer mode, multicast scouting off, each process listening on its own loopback endpoint from the
robot description and connecting to the others, so any two processes talk without the third and a
restarted process rejoins by itself. With `network.router` set, each connects to the router alone
and learns the others' endpoints from it (Zenoh's gossip), then connects to them directly: the
router serves discovery, the data stays peer to peer. A short lease makes a hung peer visible in
about a second. TLS and user/password authentication come from an optional JSON5 file named in
the robot description (`network.zenoh_config`), merged on top.
"""

from __future__ import annotations

import contextlib
import json
import re
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from omnilab.errors import ConfigError
from omnilab.robot import Network

PROCESSES = ("world", "ipc1", "ipc2", "foxglove", "ros2", "console")
RECONNECT_MAX_S = 1.0  # the longest wait between attempts to reach a peer that went away [s]


def key_prefix(network: Network) -> str:
    """All keys of one robot live under `omnilab/<robot-id>/`."""
    return f"omnilab/{network.robot_id}"


def zenoh_config(
    network: Network, process: str, *, connect_to: Iterable[str] | None = None
) -> zenoh.Config:
    """The Zenoh configuration for `process` (world, ipc1, ipc2 or console)."""
    if process not in PROCESSES:
        raise ValueError(f"unknown process {process!r}; expected one of {PROCESSES}")
    endpoints = network.endpoints
    listen = [endpoints[process]] if endpoints.get(process) else []
    peers = [p for p in (connect_to or PROCESSES) if p != process and endpoints.get(p)]
    connect = [network.router] if network.router else [endpoints[p] for p in peers]
    conf = _common_config(network, "peer", listen, connect)
    # Peers that are not up yet are retried instead of failing the open. A process without a
    # listener (the console, by default) can only be reached by its own connects, so it keeps
    # retrying them in the background (-1); with 0 ("no retry") it would never see a peer that
    # starts after it or restarts. Listening processes are reached by whoever starts later,
    # except by the router, which connects to nobody: its peers keep trying it.
    peer_timeout_ms = 0 if listen and not network.router else -1
    conf.insert_json5("connect/exit_on_failure", json.dumps({"peer": False, "client": False}))
    conf.insert_json5("connect/timeout_ms", json.dumps({"peer": peer_timeout_ms, "client": 0}))
    conf.insert_json5(
        "connect/retry",
        json.dumps(
            {
                "period_init_ms": 200,
                "period_max_ms": round(RECONNECT_MAX_S * 1000),
                "period_increase_factor": 2,
            }
        ),
    )
    if network.zenoh_config:
        _merge_file(conf, Path(network.zenoh_config))
    return conf


def router_config(network: Network) -> zenoh.Config:
    """A router-mode session on `network.router` (`omnilab router`): it tells each peer that
    connects where the others listen; the same lease and TLS/auth file as every host."""
    if not network.router:
        raise ConfigError(
            "no router in the robot description: set one, e.g. "
            "--set 'network.router=\"tcp/10.0.0.1:7449\"'",
            source="network.router",
        )
    conf = _common_config(network, "router", [network.router], [])
    if network.zenoh_config:
        _merge_file(conf, Path(network.zenoh_config))
    return conf


def _common_config(
    network: Network, mode: str, listen: list[str], connect: list[str]
) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Zenoh's own shared-memory transport is unused (the drive bus has its own segment) and
    # starts two watchdog threads at SCHED_FIFO beside the host's tick thread: off.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", json.dumps(int(network.lease_s * 1000)))
    conf.insert_json5("transport/link/tx/keep_alive", json.dumps(4))
    return conf


def _merge_file(conf: zenoh.Config, path: Path) -> None:
    """Merge a user's JSON5 fragment (e.g. TLS, auth) into `conf`, only the keys it writes.

    Zenoh fills every key it does not find with its default, so a plain copy of whole sections
    would undo our lease and endpoints; instead only the keys whose names appear in the file are
    copied, leaf by leaf (`transport/auth/usrpwd/user`, `transport/link/tls/...`).
    """
    try:
        extra = zenoh.Config.from_file(str(path))
        text = path.read_text()
        data: dict[str, Any] = json.loads(str(extra))
    except Exception as exc:
        raise ConfigError(f"cannot read Zenoh config: {exc}", source=path) from None
    try:
        _merge_written(conf, data, "", text)
    except zenoh.ZError as exc:
        raise ConfigError(f"cannot apply Zenoh config: {exc}", source=path) from None


def _merge_written(conf: zenoh.Config, data: dict[str, Any], path: str, text: str) -> None:
    for key, value in data.items():
        if not re.search(rf"(?<![\w-]){re.escape(key)}(?![\w-])", text):
            continue  # not written by the user: keep ours
        sub = f"{path}/{key}" if path else key
        if isinstance(value, dict) and value:
            _merge_written(conf, value, sub, text)
        else:
            conf.insert_json5(sub, json.dumps(value))


_open_lock = threading.Lock()


def open_session(
    network: Network, process: str, *, connect_to: Iterable[str] | None = None
) -> zenoh.Session:
    """Open the Zenoh session of `process`. Close it with `session.close()` (or `with`)."""
    conf = zenoh_config(network, process, connect_to=connect_to)
    return _open(
        conf, f"Zenoh session for {process} on {network.endpoints.get(process)!r}", "network"
    )


def open_router(network: Network) -> zenoh.Session:
    """Open the router-mode session of `omnilab router` on `network.router`."""
    return _open(router_config(network), f"Zenoh router on {network.router!r}", "network.router")


def _open(conf: zenoh.Config, what: str, source: str) -> zenoh.Session:
    with _open_lock:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConfigError(f"cannot open {what}: {exc}", source=source) from None


def close_all(declared: list[Any], session: zenoh.Session | None) -> None:
    """Undeclare (or close) what a process declared, newest first, then close its session.

    Each step is attempted whatever the others did: at shutdown a peer may already be gone, and
    an unclosed session hangs Python at exit.
    """
    for thing in reversed(declared):
        try:
            if hasattr(thing, "undeclare"):
                thing.undeclare()
            else:
                thing.close()
        except Exception:  # closing anyway
            pass
    if session is not None:
        with contextlib.suppress(Exception):
            session.close()


class DemandedSubscriptions:
    """Zenoh subscriptions held only while wanted: `want(names)` declares the subscriptions
    of the names newly wanted and undeclares the others (the viewers' servers subscribe to a
    platform source only while a viewer asks for something it feeds). Thread-safe: demand
    changes come from other libraries' threads."""

    def __init__(
        self, session: zenoh.Session, sources: dict[str, tuple[str, Callable[[zenoh.Sample], None]]]
    ):
        self.session = session
        self.sources = sources  # name -> (key expression, callback)
        self._subs: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def active(self) -> frozenset[str]:
        with self._lock:
            return frozenset(self._subs)

    def want(self, names: Iterable[str]) -> None:
        wanted = {n for n in names if n in self.sources}
        with self._lock:
            for name in list(self._subs):
                if name not in wanted:
                    self._subs.pop(name).undeclare()
            for name in wanted - set(self._subs):
                key, callback = self.sources[name]
                self._subs[name] = self.session.declare_subscriber(key, callback)

    def close(self) -> None:
        self.want(())
