"""The console's only Zenoh side: subscriptions in, commands out, never on the UI thread.

`Bridge` opens the session as "console", subscribes to ipc1/status, ipc1/events, sim/truth,
ipc2/status and the liveliness tokens alive/*, and fetches sim/world. Zenoh callbacks only decode
JSON and put `(kind, payload)` on a thread-safe queue that the app drains from a Textual interval
timer, so no widget is ever touched from a Zenoh thread. Blocking requests (IPC-1 commands, world
edits, fault profiles) are plain methods the app calls from a worker thread; each returns a reply
dict `{"ok": bool, "reason": str, ...}` and never raises for a lost peer (a timeout is a reply).

`Backend` is the protocol the app needs, so snapshot tests run the app on a fixed fake state.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
from typing import Any, Protocol

from omnilab.robot import Robot

COMMAND_TIMEOUT_S = 2.0
WORLD_REFRESH_S = 2.0  # obstacles move (world events, G): the map's geometry is re-fetched


class Backend(Protocol):
    """What the console needs from the platform; all calls may block (call from a worker)."""

    inbox: queue.Queue[tuple[str, Any]]

    def start(self) -> None: ...

    def command(self, request: dict[str, Any]) -> dict[str, Any]: ...

    def edit_world(self, edit: dict[str, Any]) -> dict[str, Any]: ...

    def fetch_world(self) -> None: ...

    def set_faults(self, up: str, down: str) -> dict[str, Any]: ...

    def close(self) -> None: ...


class NullBackend:
    """A backend with nothing behind it: every request is refused (snapshots, tests)."""

    def __init__(self) -> None:
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.sent: list[dict[str, Any]] = []

    def start(self) -> None:
        return None

    def command(self, request: dict[str, Any]) -> dict[str, Any]:
        self.sent.append(request)
        return {"ok": False, "cmd": request.get("cmd", ""), "reason": "not connected"}

    def edit_world(self, edit: dict[str, Any]) -> dict[str, Any]:
        self.sent.append({"edit": edit})
        return {"ok": False, "reason": "not connected"}

    def fetch_world(self) -> None:
        return None

    def set_faults(self, up: str, down: str) -> dict[str, Any]:
        self.sent.append({"faults": {"up": up, "down": down}})
        return {"ok": False, "reason": "not connected"}

    def close(self) -> None:
        return None


class Bridge:
    """Zenoh in and out for the console of one robot."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._session: Any = None
        self._declared: list[Any] = []
        self._client: Any = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._world_thread: threading.Thread | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        import zenoh

        from link.client import Ipc1Client
        from link.keys import Keys
        from link.session import open_session

        keys = Keys.of(self.robot.network)
        self.keys = keys
        session = open_session(self.robot.network, "console")
        self._session = session
        self._client = Ipc1Client(session, keys, timeout_s=COMMAND_TIMEOUT_S)

        def json_sub(kind: str, key: str) -> None:
            def on_sample(sample: zenoh.Sample) -> None:
                try:
                    data = json.loads(sample.payload.to_bytes())
                except ValueError:
                    self.inbox.put(("bad", kind))
                    return
                if isinstance(data, dict):
                    self.inbox.put((kind, data))

            self._declared.append(session.declare_subscriber(key, on_sample))

        json_sub("ipc1", keys.ipc1_status)
        json_sub("event", keys.ipc1_events)
        json_sub("truth", keys.sim_truth)
        json_sub("ipc2", keys.ipc2_status)

        prefix = keys.alive("")

        def on_alive(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)[len(prefix) :]
            self.inbox.put(("alive", (name, sample.kind == zenoh.SampleKind.PUT)))
            if name == "world" and sample.kind == zenoh.SampleKind.PUT:
                self._fetch_world_async()

        self._declared.append(
            session.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True)
        )
        self._world_thread = threading.Thread(
            target=self._world_loop, name="console-world", daemon=True
        )
        self._world_thread.start()

    def close(self) -> None:
        self._closed.set()
        for d in reversed(self._declared):
            with contextlib.suppress(Exception):  # closing anyway
                d.undeclare()
        self._declared.clear()
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None

    # -- the world's geometry -------------------------------------------------------------------
    def _world_loop(self) -> None:
        while not self._closed.is_set():
            self.fetch_world()
            self._closed.wait(WORLD_REFRESH_S)

    def _fetch_world_async(self) -> None:
        threading.Thread(target=self.fetch_world, name="console-world-now", daemon=True).start()

    def fetch_world(self) -> None:
        """Query sim/world once; the geometry goes to the inbox (nothing when the world is away)."""
        session = self._session
        if session is None:
            return
        try:
            for reply in session.get(self.keys.sim_world, timeout=1.0):
                if reply.ok is not None:
                    data = json.loads(reply.ok.payload.to_bytes())
                    if isinstance(data, dict):
                        self.inbox.put(("world", data))
                    return
        except Exception:  # a closing session or a vanished world: the next round retries
            return

    # -- requests -------------------------------------------------------------------------------
    def command(self, request: dict[str, Any]) -> dict[str, Any]:
        if self._client is None:
            return {"ok": False, "cmd": request.get("cmd", ""), "reason": "not connected"}
        args = dict(request)
        name = str(args.pop("cmd", ""))
        reply = self._client.command(name, **args)  # never raises: a timeout is a refusal
        return reply if isinstance(reply, dict) else {"ok": False, "reason": repr(reply)}

    def edit_world(self, edit: dict[str, Any]) -> dict[str, Any]:
        session = self._session
        if session is None:
            return {"ok": False, "reason": "not connected"}
        try:
            for reply in session.get(
                self.keys.sim_edit, payload=json.dumps(edit).encode(), timeout=COMMAND_TIMEOUT_S
            ):
                if reply.ok is not None:
                    data = json.loads(reply.ok.payload.to_bytes())
                    return data if isinstance(data, dict) else {"ok": False, "reason": "bad reply"}
                return {"ok": False, "reason": reply.err.payload.to_string()}
        except Exception as exc:
            return {"ok": False, "reason": str(exc)}
        return {"ok": False, "reason": "the world did not answer (is it running?)"}

    def set_faults(self, up: str, down: str) -> dict[str, Any]:
        from link.faults import LinkFaults, parse_profile
        from link.zenoh_wire import put_faults
        from omnilab.errors import OmnilabError

        session = self._session
        if session is None:
            return {"ok": False, "reason": "not connected"}
        try:
            faults = LinkFaults(
                up=parse_profile(up, source="up"), down=parse_profile(down, source="down")
            )
        except OmnilabError as exc:
            return {"ok": False, "reason": exc.format_message()}
        put_faults(session, self.keys, faults)
        return {"ok": True, "faults": faults.text()}
