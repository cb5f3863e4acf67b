"""The front door process: its entry point, and the service's handle that starts and restarts it.

The service binds the port, then starts the front door with the listening socket, one end of
the hand-off channel (app.gateway.handoff) and its pipe end to the control process; the front
door serves until that channel closes (the service ended or died), then exits, and the port
closes with it. The service restarts a front door that died (:meth:`FrontDoorProcess.check`).

Priority: nice ``-10`` where the OS allows it, ahead of the service (-5), the planners (+5)
and every ordinary process: the front door does little per connection, and what it does is
on the stop path. Not SCHED_FIFO: the amount of its work is set by whoever connects.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import uvicorn

from app.audit import AuditLog
from app.core.config import Settings
from app.core.gc_pauses import freeze_startup_heap, watch_gc_pauses
from app.core.logs import configure_logging
from app.gateway import handoff
from app.gateway.desk import FrontDoorDesk
from app.gateway.front_app import create_front_door_app
from app.gateway.protocol import front_door_protocol
from app.gateway.stop_journal import journal_path

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 60.0
"""Longest wait for a front door to serve after its start [s]."""


@dataclass(frozen=True)
class FrontDoorSpec:
    """What a front door process needs (picklable).

    Attributes:
        settings: The service's settings (limits, Host policy, title).
        token: The service's bearer token, as resolved at its start.
        named_tokens: Named tokens (token -> name).
        audit_path: The audit log's file.
        nice: The process's nice value (best effort).
        log_level: uvicorn's log level.
    """

    settings: Settings
    token: str
    named_tokens: dict[str, str] = field(default_factory=dict)
    audit_path: Path = Path("audit.sqlite3")
    nice: int = -10
    log_level: str = "warning"


class _FrontDoorServer(uvicorn.Server):
    """uvicorn for the front door: also watches the hand-off channel for notices and EOF."""

    def __init__(self, config: uvicorn.Config, channel: socket.socket,
                 desk: FrontDoorDesk) -> None:
        super().__init__(config)
        self._channel = channel
        self._desk = desk

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self.should_exit:
            return
        asyncio.get_running_loop().add_reader(self._channel.fileno(), self._on_channel)
        handoff.send_notice(self._channel, {"kind": "ready", "pid": os.getpid()})

    def _on_channel(self) -> None:
        for _ in range(64):
            try:
                got = handoff.receive(self._channel)
            except EOFError:  # the service ended or died: so does its front door
                asyncio.get_running_loop().remove_reader(self._channel.fileno())
                log.warning("front door: the service closed the channel; exiting")
                self.should_exit = True
                return
            if got is None:
                return
            if got.connection is not None:
                got.connection.close()
            elif got.notice is not None and got.notice.get("kind") == "state":
                self._desk.note_state(str(got.notice.get("state")))
            elif got.notice is not None and got.notice.get("kind") in ("lease_open",
                                                                      "lease_close"):
                self._desk.note_lease(got.notice)
            elif got.notice is not None and got.notice.get("kind") == "ping":
                handoff.send_notice(self._channel, {
                    "kind": "pong", "seq": got.notice.get("seq"),
                    "gc": watch_gc_pauses().report().as_dict()})


def front_door_main(spec: FrontDoorSpec, listen: socket.socket, channel: socket.socket,
                    link: Connection) -> None:
    """Serve the listening socket until the hand-off channel closes."""
    configure_logging("front-door")
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, spec.nice)
    channel.setblocking(False)
    audit = AuditLog(spec.audit_path, checkpoints=False)  # the service's connection does them
    desk = FrontDoorDesk(link, audit, lambda notice: handoff.send_notice(channel, notice),
                         journal_path(spec.audit_path.parent))
    app = create_front_door_app(spec.settings, spec.token, spec.named_tokens, desk)
    limits = spec.settings.limits()
    config = uvicorn.Config(
        app, log_level=spec.log_level, access_log=False, lifespan="on",
        http=front_door_protocol(limits, channel, desk.knows_lease),
        # uvicorn annotates an int but only hands it to loop.call_later: float seconds work.
        timeout_keep_alive=limits.keep_alive_timeout_s,  # type: ignore[arg-type]
        backlog=limits.max_connections, limit_concurrency=None, ws="none")
    freeze_startup_heap()  # a collector pass would hold every e-stop answer
    _FrontDoorServer(config, channel, desk).run(sockets=[listen])


class FrontDoorProcess:
    """The service's handle on its front door: start, notices, restart, stop.

    Args:
        spec: What the front door needs.
        listen: The bound, listening socket of the service's port.
        link: The control process's front-door pipe end (ControlClient.front_door_link).
    """

    def __init__(self, spec: FrontDoorSpec, listen: socket.socket, link: Connection) -> None:
        self.spec = spec
        self.listen = listen
        self.link = link
        self.channel: socket.socket | None = None
        self.restarts = 0
        self._proc: Any = None

    def start(self) -> socket.socket:
        """Start a front door; the service's end of its hand-off channel (non-blocking)."""
        from app.core.processes import PROCESS_CONTEXT

        ours, theirs = handoff.channel_pair()
        self._proc = PROCESS_CONTEXT.Process(
            target=front_door_main, name="mandible-front-door",
            args=(self.spec, self.listen, theirs, self.link), daemon=True)
        self._proc.start()
        theirs.close()
        if self.channel is not None:
            self.channel.close()
        self.channel = ours
        return ours

    @property
    def pid(self) -> int | None:
        """The running front door's pid."""
        return self._proc.pid if self._proc is not None else None

    @property
    def exitcode(self) -> int | None:
        """The exit code of a front door that ended (None while it runs)."""
        return self._proc.exitcode if self._proc is not None else None

    def kill(self) -> None:
        """SIGKILL a front door that stopped answering (check() then restarts it)."""
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)

    def alive(self) -> bool:
        """Whether the front door process runs."""
        return self._proc is not None and self._proc.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the front door (its channel closes; it exits), waiting up to ``timeout_s``."""
        if self.channel is not None:
            self.channel.close()
            self.channel = None
        if self._proc is None:
            return
        deadline = time.monotonic() + timeout_s
        self._proc.join(timeout=max(0.0, deadline - time.monotonic()))
        if self._proc.is_alive():
            log.error("front door did not exit; terminating it")
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._proc = None
