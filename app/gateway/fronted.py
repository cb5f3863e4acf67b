"""The service's uvicorn server behind a front door (app.gateway).

:class:`FrontedServer` binds the service's port itself (a busy port fails the start before
the control process is started, as uvicorn does), runs the app's lifespan, then starts the
front door with the listening socket and serves only the connections the front door hands
over: each is adopted with ``loop.connect_accepted_socket`` into the same protocol class
uvicorn would have used (the receipt deadline, the connection cap, WebSocket upgrades), fed
the bytes the front door had read, and served. Every HTTP answer says ``Connection: close``
(a keep-alive connection would bypass the front door for its next request, a stop included).

The front door's notices (its stops, its accepted renewals) are settled on the service's
safety threads (``MotionService.settle_stop`` / ``settle_estop``, ``note_renewal``). A stop's
record reaches the audit log a moment after its answer (the front door journals it first,
app.gateway.stop_journal): connections handed over after a stop's notice wait until the
front door reports the record copied (at most :data:`COPY_WAIT_S`), so a client that reads
the log after the answer finds the stop. The
service tells the front door every state it enters and every lease it issues and retires.
A front door that died is restarted at once on the same listening socket
(:meth:`FrontedServer._supervise`), and one that no longer answers the service's pings
(hung) is killed and restarted; every restart is in the audit log.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import sys
from typing import Any

import uvicorn
from fastapi import FastAPI
from uvicorn.server import STARTUP_FAILURE

from app.audit import AuditError
from app.gateway import handoff
from app.gateway.front_app import CloseAfterResponse
from app.gateway.process import READY_TIMEOUT_S, FrontDoorProcess, FrontDoorSpec

log = logging.getLogger(__name__)

COPY_WAIT_S = 1.0
"""Longest a connection handed over after a stop waits for the stop's record in the audit
log [s]; then it is served anyway (the record is durable in the front door's journal)."""
SUPERVISE_EVERY_S = 0.1
"""How often the service checks that its front door runs [s]."""
PING_EVERY_S = 0.5
"""How often the service pings its front door [s]."""
HUNG_AFTER_S = 5.0
"""A front door that answered no ping for this long is killed and restarted [s]: far above
what a loaded machine delays a nice -10 process or this loop, far below an operator's
patience."""


def bind(host: str, port: int, backlog: int) -> socket.socket:
    """A listening TCP socket on ``host``:``port`` (IPv6 when ``host`` is an IPv6 literal)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.create_server((host, port), family=family, backlog=backlog)


class FrontedServer(uvicorn.Server):
    """uvicorn serving ``app`` on connections its front door hands over.

    Args:
        config: uvicorn's config (host, port, protocol classes, limits).
        app: The FastAPI app (create_app()): its state has the settings, token, audit log,
            control client and service once the lifespan ran.
    """

    def __init__(self, config: uvicorn.Config, app: FastAPI) -> None:
        super().__init__(config)
        self._app = app
        self._listen: socket.socket | None = None
        self.front_door: FrontDoorProcess | None = None
        self._ready: asyncio.Event | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._adopting: set[asyncio.Task[None]] = set()  # referenced until done
        # rid -> set when the front door has copied that stop's record into the audit log
        self._uncopied: dict[str, asyncio.Event] = {}
        self._last_pong = 0.0

    # -- life cycle ------------------------------------------------------------------------
    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        config = self.config
        try:
            self._listen = bind(config.host, config.port, config.backlog)
        except OSError as exc:
            log.error("%s", exc)
            sys.exit(STARTUP_FAILURE)
        config.port = self._listen.getsockname()[1]
        config.loaded_app = CloseAfterResponse(config.loaded_app)
        await super().startup(sockets=[])  # the lifespan; no listener of its own
        if self.should_exit:
            return
        self.started = False  # not before the front door serves
        self._ready = asyncio.Event()
        state = self._app.state
        spec = FrontDoorSpec(settings=state.settings, token=state.token,
                             named_tokens=dict(state.named_tokens),
                             audit_path=state.audit.path,
                             log_level=config.log_level if isinstance(config.log_level, str)
                             else "warning")
        self.front_door = FrontDoorProcess(spec, self._listen, state.control.front_door_link)
        state.front_door = self.front_door  # GET /api/control reports it
        self._attach(self.front_door.start())
        state.service.add_state_observer(self._tell_state)
        state.service.add_lease_observer(self._tell_lease)
        try:
            await asyncio.wait_for(self._ready.wait(), READY_TIMEOUT_S)
        except TimeoutError:
            log.error("the front door did not start within %g s", READY_TIMEOUT_S)
            self.should_exit = True
            self.started = True  # so that shutdown() runs the lifespan's end
            return
        self._supervisor = asyncio.get_running_loop().create_task(self._supervise())
        self.started = True

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if self._supervisor is not None:
            self._supervisor.cancel()
        if self.front_door is not None:
            self.front_door.stop()  # stop accepting before the connections are shut down
        if self._listen is not None:
            self._listen.close()
        await super().shutdown(sockets)

    # -- the channel -----------------------------------------------------------------------
    def _attach(self, channel: socket.socket) -> None:
        asyncio.get_running_loop().add_reader(channel.fileno(), self._on_channel, channel)

    def _on_channel(self, channel: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        for _ in range(64):  # then let the loop serve what it adopted
            try:
                got = handoff.receive(channel)
            except EOFError:
                loop.remove_reader(channel.fileno())
                return  # the front door died: _supervise restarts it
            if got is None:
                return
            if got.connection is not None:
                task = loop.create_task(self._adopt(got.connection, got.data))
                self._adopting.add(task)
                task.add_done_callback(self._adopting.discard)
            elif got.notice is not None:
                self._on_notice(got.notice)

    async def _adopt(self, sock: socket.socket, data: bytes) -> None:
        loop = asyncio.get_running_loop()
        if self._uncopied:  # handed over after a stop: served once its record is in the log
            waiting = dict(self._uncopied)
            try:
                await asyncio.wait_for(
                    asyncio.gather(*(e.wait() for e in waiting.values())), COPY_WAIT_S)
            except TimeoutError:
                log.warning("front door: stop record(s) %s not copied into the audit log "
                            "within %g s", sorted(waiting), COPY_WAIT_S)
                for rid in waiting:
                    self._uncopied.pop(rid, None)

        def protocol() -> asyncio.Protocol:
            # uvicorn types the class as any asyncio.Protocol; it is an H11Protocol subclass
            # (app.server), built with the arguments uvicorn's own Server gives it.
            return self.config.http_protocol_class(  # type: ignore[call-arg]
                config=self.config, server_state=self.server_state,
                app_state=self.lifespan.state, _loop=loop)

        try:
            transport, proto = await loop.connect_accepted_socket(protocol, sock=sock)
        except OSError:
            sock.close()
            return
        if data and not transport.is_closing():
            proto.data_received(data)

    def _on_notice(self, notice: dict[str, Any]) -> None:
        kind = notice.get("kind")
        state = self._app.state
        if kind == "pong":
            self._last_pong = asyncio.get_running_loop().time()
            if isinstance(notice.get("gc"), dict):
                state.front_door_gc = notice["gc"]  # GET /api/control reports it
        elif kind == "ready":
            self._last_pong = asyncio.get_running_loop().time()
            log.info("front door serving (pid %s)", notice.get("pid"))
            self._tell_state(state.service.current_state())
            lease = state.service.current_lease()
            if lease is not None:  # a restarted front door serves the running lease too
                self._tell_lease("open", lease)
            if self._ready is not None:
                self._ready.set()
        elif kind == "renewed":
            state.service.note_renewal(str(notice.get("lease_id")))
        elif kind == "journal_copied":
            for rid in notice.get("rids") or ():
                done = self._uncopied.pop(str(rid), None)
                if done is not None:
                    done.set()
        elif kind in ("stop", "estop"):
            if notice.get("rid"):
                self._uncopied.setdefault(str(notice["rid"]), asyncio.Event())
            client = str(notice.get("client", "front door"))
            settle = (state.service.settle_estop if kind == "estop"
                      else state.service.settle_stop)
            future = asyncio.get_running_loop().run_in_executor(state.safety_pool, settle,
                                                                client)
            future.add_done_callback(_log_failure)

    def _tell_lease(self, event: str, lease: Any) -> None:
        door = self.front_door
        if door is None or door.channel is None:
            return
        notice: dict[str, Any] = {"kind": f"lease_{event}", "lease_id": lease.id}
        if event == "open":
            notice.update(execution_id=lease.execution_id, plan_id=lease.plan_id,
                          arm=lease.arm, client=lease.client, owner=lease.owner,
                          timeout=lease.timeout)
        handoff.send_notice(door.channel, notice)

    def _tell_state(self, value: str) -> None:
        door = self.front_door
        if door is not None and door.channel is not None:
            handoff.send_notice(door.channel, {"kind": "state", "state": value})

    async def _supervise(self) -> None:
        door = self.front_door
        assert door is not None
        loop = asyncio.get_running_loop()
        self._last_pong = loop.time()
        next_ping, seq = loop.time(), 0
        while not self.should_exit:
            await asyncio.sleep(SUPERVISE_EVERY_S)
            if self.should_exit:
                break
            now = loop.time()
            if door.alive() and now - self._last_pong > HUNG_AFTER_S:
                log.error("the front door answered no ping for %.1f s; killing it",
                          now - self._last_pong)
                door.kill()
                why = "hung"
            elif door.alive():
                if now >= next_ping and door.channel is not None:
                    seq += 1
                    handoff.send_notice(door.channel, {"kind": "ping", "seq": seq})
                    next_ping = now + PING_EVERY_S
                continue
            else:
                why = "died"
            code = door.exitcode
            log.error("the front door %s (exit code %s); restarting it", why, code)
            self._last_pong = now + READY_TIMEOUT_S  # until the new one says it is ready
            try:
                self._app.state.audit.append("error", client="system", detail={
                    "what": "front_door_restart", "why": why, "exit_code": code,
                    "restarts": door.restarts + 1})
            except AuditError:
                log.exception("could not log the front door's restart")
            door.restarts += 1
            if door.channel is not None:
                asyncio.get_running_loop().remove_reader(door.channel.fileno())
            self._attach(door.start())


def _log_failure(future: asyncio.Future[Any]) -> None:
    exc = future.exception()
    if exc is not None:
        log.error("settling a front door stop failed: %s", exc)
