"""Load generators for ``bench/bench_safety.py``, each run in its own process.

A worker process (:func:`worker_main`) runs one asyncio loop and, on command from the
measuring process over a :func:`multiprocessing.Pipe`, starts and stops any mix of:

* **plan loops**: ``POST /api/plans`` back to back (bearer token), cycling through short joint
  goals of the middle arm. They make plans that supersede the measuring client's, and they are
  refused while the robot moves or is e-stopped; both are expected (they are load). Before each
  request a loop checks the shared ``hold`` event (the measuring client sets it while it plans
  and approves its own motion) and counts itself in the shared ``inflight`` value while its
  request is out, so the measuring client can wait until no load plan is being computed.
* **GET loops**: ``GET /api/state`` and ``GET /api/log`` alternately, back to back.
* **telemetry clients**: WebSocket clients of ``/api/telemetry``, each recording the arrival
  time (:func:`time.monotonic`) of every ``joints`` message it receives.
* **slowloris connections**: raw TCP sockets that send the start of a request and then trickle
  one header byte every :data:`TRICKLE_S` seconds, never finishing it; a connection the server
  closes is counted and opened again.

Every loop is bounded by the deadline given with the start command and by a request count, and
the worker exits on its own when the measuring process goes away or its run deadline passes.
All traffic goes to 127.0.0.1. Times are :func:`time.monotonic` seconds, which on Linux is one
clock for all processes, so the measuring process can ask for counts inside its own windows.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import itertools
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.sharedctypes import Synchronized
from multiprocessing.synchronize import Event as MpEvent
from typing import Any

import httpx
from websockets.asyncio.client import connect as ws_connect

TRICKLE_S = 1.0  # [s] between two header bytes of a slowloris connection
MAX_REQUESTS_PER_LOOP = 200_000  # hard bound on any one HTTP loop
PLAN_GOALS_DEG: tuple[tuple[float, float], ...] = (
    (-6.0, 6.0), (-10.0, 10.0), (-32.13, 130.18), (-8.0, 14.0), (-18.0, 18.0))
JOINTS_PREFIX = b'{"type":"joints"'  # how the service serialises a joint-state message


@dataclass(frozen=True)
class Endpoint:
    """Where the service listens and the token of its command endpoints.

    Attributes:
        host: Always 127.0.0.1 here.
        port: TCP port of the service.
        token: Bearer token (the load's plan loops use the same token as the measuring client).
    """

    host: str
    port: int
    token: str

    @property
    def base_url(self) -> str:
        """``http://host:port``."""
        return f"http://{self.host}:{self.port}"

    @property
    def ws_url(self) -> str:
        """The telemetry WebSocket URL."""
        return f"ws://{self.host}:{self.port}/api/telemetry"


@dataclass(frozen=True)
class LoadSpec:
    """The load one worker generates.

    Attributes:
        plan_loops: Number of ``POST /api/plans`` loops.
        get_loops: Number of ``GET /api/state`` / ``GET /api/log`` loops.
        ws_clients: Number of telemetry WebSocket clients.
        slowloris: Number of slowloris connections.
        seconds: Every loop stops by itself after this long [s].
    """

    plan_loops: int = 0
    get_loops: int = 0
    ws_clients: int = 0
    slowloris: int = 0
    seconds: float = 120.0


@dataclass
class _WsClient:
    arrivals: list[float] = field(default_factory=list)  # monotonic [s] of joints messages
    connects: int = 0
    errors: int = 0
    connected: bool = False


@dataclass
class _HttpStats:
    codes: Counter[str] = field(default_factory=Counter)
    latencies_ms: list[float] = field(default_factory=list)

    def record(self, code: str, ms: float) -> None:
        self.codes[code] += 1
        if len(self.latencies_ms) < MAX_REQUESTS_PER_LOOP:
            self.latencies_ms.append(ms)


@dataclass
class _SlowStats:
    open_now: int = 0
    opened: int = 0
    closed_by_server: int = 0
    answered: int = 0  # the server sent a response (e.g. 408/400) before closing
    bytes_sent: int = 0
    errors: int = 0


def window_counts(arrivals: list[float], t0: float, t1: float) -> dict[str, float]:
    """Messages of one client inside [t0, t1]: count, rate [Hz], fewest in any whole 1 s bin,
    longest gap [ms] (the window edges count as arrivals, so a silent client shows the whole
    window as its gap)."""
    i0, i1 = bisect.bisect_left(arrivals, t0), bisect.bisect_right(arrivals, t1)
    inside = arrivals[i0:i1]
    span = t1 - t0
    n_bins = int(span)
    if n_bins >= 1:
        bins = [0] * n_bins
        for t in inside:
            k = int(t - t0)
            if k < n_bins:
                bins[k] += 1
        min_bin = float(min(bins))
    else:
        min_bin = float("nan")
    edges = [t0, *inside, t1]
    gap = max(b - a for a, b in itertools.pairwise(edges)) if span > 0 else 0.0
    return {"count": float(len(inside)), "rate_hz": len(inside) / span if span > 0 else 0.0,
            "min_1s": min_bin, "max_gap_ms": gap * 1e3}


class _Worker:
    """One load process: an asyncio loop driven by commands from the measuring process."""

    def __init__(self, conn: Connection, endpoint: Endpoint, name: str, hold: MpEvent,
                 inflight: Synchronized, run_deadline: float) -> None:
        self.conn, self.ep, self.name = conn, endpoint, name
        self.hold, self.inflight, self.run_deadline = hold, inflight, run_deadline
        self.tasks: list[asyncio.Task[None]] = []
        self.ws: list[_WsClient] = []
        self.plans = _HttpStats()
        self.gets = _HttpStats()
        self.slow = _SlowStats()
        self.quit = asyncio.Event()
        self.parent = os.getppid()

    # -- commands ------------------------------------------------------------------------------
    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        commands: asyncio.Queue[Any] = asyncio.Queue()

        def readable() -> None:
            try:
                commands.put_nowait(self.conn.recv())
            except (EOFError, OSError):
                commands.put_nowait(("quit",))
                loop.remove_reader(self.conn.fileno())

        loop.add_reader(self.conn.fileno(), readable)
        watchdog = asyncio.create_task(self._watch_parent())
        try:
            while not self.quit.is_set():
                try:
                    cmd = await asyncio.wait_for(commands.get(), timeout=0.5)
                except TimeoutError:
                    continue
                await self._handle(cmd)
        finally:
            watchdog.cancel()
            await self._stop_tasks()

    async def _watch_parent(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            if os.getppid() != self.parent or time.monotonic() > self.run_deadline:
                self.quit.set()
                return

    def _reply(self, *msg: Any) -> None:
        with contextlib.suppress(OSError, EOFError):
            self.conn.send(msg)

    async def _handle(self, cmd: tuple[Any, ...]) -> None:
        kind = cmd[0]
        if kind == "start":
            spec = LoadSpec(**cmd[1])
            await self._start(spec)
        elif kind == "stats":
            self._reply("stats", self._stats(cmd[1], cmd[2]))
        elif kind == "stop":
            await self._stop_tasks()
            self._reply("stopped", {})
        elif kind == "quit":
            self.quit.set()
            self._reply("bye", {})
        else:
            self._reply("error", {"detail": f"unknown command {kind!r}"})

    async def _start(self, spec: LoadSpec) -> None:
        await self._stop_tasks()
        deadline = min(time.monotonic() + spec.seconds, self.run_deadline)
        self.ws = [_WsClient() for _ in range(spec.ws_clients)]
        self.plans, self.gets, self.slow = _HttpStats(), _HttpStats(), _SlowStats()
        for k in range(spec.plan_loops):
            self.tasks.append(asyncio.create_task(self._plan_loop(k, deadline)))
        for k in range(spec.get_loops):
            self.tasks.append(asyncio.create_task(self._get_loop(k, deadline)))
        for k in range(spec.ws_clients):
            self.tasks.append(asyncio.create_task(self._ws_client(k, deadline)))
            if k % 10 == 9:
                await asyncio.sleep(0.01)  # do not open hundreds of handshakes in one burst
        for k in range(spec.slowloris):
            self.tasks.append(asyncio.create_task(self._slowloris(k, deadline)))
        until = time.monotonic() + 30.0  # wait until every client is connected (bounded)
        while time.monotonic() < until and (
                sum(c.connected for c in self.ws) < spec.ws_clients
                or self.slow.open_now < spec.slowloris):
            await asyncio.sleep(0.05)
        self._reply("started", {"ws_connected": sum(c.connected for c in self.ws),
                                "slowloris_open": self.slow.open_now})

    async def _stop_tasks(self) -> None:
        for t in self.tasks:
            t.cancel()
        for t in self.tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self.tasks = []

    def _stats(self, t0: float, t1: float) -> dict[str, Any]:
        return {
            "ws": [{**window_counts(c.arrivals, t0, t1), "connects": c.connects,
                    "errors": c.errors, "connected": c.connected} for c in self.ws],
            "plans": {"codes": dict(self.plans.codes), "latencies_ms": self.plans.latencies_ms},
            "gets": {"codes": dict(self.gets.codes), "latencies_ms": self.gets.latencies_ms},
            "slowloris": asdict(self.slow),
        }

    # -- load ----------------------------------------------------------------------------------
    def _client(self, label: str) -> httpx.AsyncClient:
        return httpx.AsyncClient(
            base_url=self.ep.base_url, timeout=30.0, trust_env=False,
            limits=httpx.Limits(max_connections=1, max_keepalive_connections=1),
            headers={"Authorization": f"Bearer {self.ep.token}", "X-Client": label})

    def _count_inflight(self, delta: int) -> None:
        with self.inflight.get_lock():
            self.inflight.value += delta

    async def _plan_loop(self, k: int, deadline: float) -> None:
        async with self._client(f"load-plan-{self.name}-{k}") as c:
            n = 0
            while n < MAX_REQUESTS_PER_LOOP and time.monotonic() < deadline:
                self._count_inflight(+1)  # count first, then look at the hold (no lost race)
                if self.hold.is_set():
                    self._count_inflight(-1)
                    await asyncio.sleep(0.01)
                    continue
                q = PLAN_GOALS_DEG[(n + k) % len(PLAN_GOALS_DEG)]
                body = {"arm": "middle", "velocity_scale": 0.25,
                        "goal": {"kind": "joints", "j2_deg": q[0], "j3_deg": q[1]}}
                t0 = time.monotonic()
                try:
                    r = await c.post("/api/plans", json=body)
                    code = str(r.status_code)
                except httpx.HTTPError as exc:
                    code = type(exc).__name__
                finally:
                    self._count_inflight(-1)
                self.plans.record(code, (time.monotonic() - t0) * 1e3)
                n += 1
                if not code.isdigit():
                    await asyncio.sleep(0.05)

    async def _get_loop(self, k: int, deadline: float) -> None:
        paths = ("/api/state", "/api/log")
        async with self._client(f"load-get-{self.name}-{k}") as c:
            n = 0
            while n < MAX_REQUESTS_PER_LOOP and time.monotonic() < deadline:
                t0 = time.monotonic()
                try:
                    r = await c.get(paths[(n + k) % 2])
                    code = str(r.status_code)
                except httpx.HTTPError as exc:
                    code = type(exc).__name__
                self.gets.record(code, (time.monotonic() - t0) * 1e3)
                n += 1
                if not code.isdigit():
                    await asyncio.sleep(0.05)

    async def _ws_client(self, k: int, deadline: float) -> None:
        me = self.ws[k]
        while time.monotonic() < deadline - 0.5:
            try:
                async with asyncio.timeout(deadline - time.monotonic()):
                    async with ws_connect(self.ep.ws_url, proxy=None, open_timeout=20,
                                          additional_headers={
                                              "X-Client": f"load-ws-{self.name}-{k}"}) as ws:
                        me.connects += 1
                        me.connected = True
                        while True:
                            data = await ws.recv(decode=False)
                            if isinstance(data, bytes) and data.startswith(JOINTS_PREFIX):
                                me.arrivals.append(time.monotonic())
            except asyncio.CancelledError:
                raise
            except TimeoutError:
                if time.monotonic() < deadline:  # the handshake timed out (not our deadline)
                    me.errors += 1
            except Exception:  # closed or refused: count it and connect again
                me.errors += 1
            finally:
                me.connected = False
            await asyncio.sleep(0.1)

    async def _slowloris(self, k: int, deadline: float) -> None:
        s = self.slow
        head = (f"GET /api/state HTTP/1.1\r\nHost: {self.ep.host}:{self.ep.port}\r\n"
                f"X-Client: load-slowloris-{self.name}-{k}\r\nX-Slow: ").encode()
        while time.monotonic() < deadline - 0.5:
            writer = None
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.ep.host, self.ep.port), timeout=10)
                writer.write(head)
                await writer.drain()
                s.opened += 1
                s.open_now += 1
                s.bytes_sent += len(head)
                try:
                    while time.monotonic() < deadline:
                        try:
                            data = await asyncio.wait_for(reader.read(4096), timeout=TRICKLE_S)
                        except TimeoutError:
                            writer.write(b"a")
                            await writer.drain()
                            s.bytes_sent += 1
                            continue
                        if data:
                            s.answered += 1
                        s.closed_by_server += 1
                        break
                finally:
                    s.open_now -= 1
            except asyncio.CancelledError:
                raise
            except Exception:
                s.errors += 1
            finally:
                if writer is not None:
                    writer.close()
            await asyncio.sleep(0.1)


def worker_main(conn: Connection, endpoint: Endpoint, name: str, hold: MpEvent,
                inflight: Synchronized, run_seconds: float) -> None:
    """Entry point of a load process: serve commands until told to quit, the parent goes away
    or ``run_seconds`` pass."""
    worker = _Worker(conn, endpoint, name, hold, inflight, time.monotonic() + run_seconds)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(worker.run())
