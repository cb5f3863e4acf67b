"""Benchmark the motion service's safety figures idle and under load, in one run.

Usage::

    python bench/bench_safety.py [--quick] [--trials N] [--budget-s S] [--repo PATH]
                                 [--b-with-loops] [--save out.json]

The run starts the service as a subprocess (``python3 -m app --no-console --port <free>
--data-dir <tmp>``, token in ``MANDIBLE_TOKEN``, from the tree ``--repo``, default this one)
and measures it black-box over HTTP and the telemetry WebSocket, so it works on any version
of the service that keeps the API. Conditions, visited in turn in every round (interleaved,
the order rotating from round to round, so that a drift of the machine hits all of them):

* **idle**: only the measuring client.
* **A**: 20 plan-request loops (``POST /api/plans``, bearer token), 10 GET loops
  (``/api/state``, ``/api/log``), 50 telemetry WebSocket clients.
* **B**: 200 telemetry clients (alone; with ``--b-with-loops`` plus A's plan and GET loops).
* **C**: 20 slowloris connections (raw sockets trickling header bytes) plus A's plan and GET
  loops.

The load runs in separate processes (``bench/safety_load.py``, multiprocessing), so the
measuring client is not starved by the load generator's own GIL (it still shares the CPUs).

An **e-stop trial**: reset the e-stop if latched, plan the middle arm to whichever of two
joint goals is farther (a real motion of about 4 s at 25 % speed), approve with the hash,
execute, renew the lease every 0.15 s from a thread, and 0.5 s into the motion send
``POST /api/estop``. Measured: the HTTP acknowledgement latency, and the time from the request
to the first telemetry sample (received by the measuring client's own WebSocket) that shows
the arm at rest (``moving`` false, or every velocity below 1e-3). The load's plan loops hold
while the measuring client plans and approves (otherwise a load plan supersedes it nearly
every time) and resume just before the execute request, so ~20 load plans are being computed
when the motion starts and the later ones are refused while the robot moves.

A **lease trial** (one per visit): the same set-up, then the lease is renewed every 0.15 s over
HTTP for the whole motion; reported: whether the lease expired on its own (a ``lease_expired``
telemetry event, the state's reason "operator lease expired", or an audit ``stop`` record with
cause ``lease_expired`` for the plan) and the renewal round-trip latencies.

After a loaded visit the run waits until the service's CPU use is back near its idle figure
(requests whose clients went away may still be computed), so that work does not spill into
the next visit.

Also per condition: the telemetry rate each load client received (messages in the visit
window / its length; the minimum across clients is the figure), and the control-loop period
p99 against nominal from ``GET /api/control`` when the service has that endpoint.

Times are :func:`time.monotonic` (one clock for all processes on Linux), reported in ms. The
exit code is 0 whatever the figures are (this is a measurement, not a test); it is non-zero
only when the benchmark itself broke (the service did not start, a worker died, ...).
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import math
import multiprocessing as mp
import os
import platform
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from websockets.sync.client import connect as ws_connect  # noqa: E402

from bench.machine import load_average  # noqa: E402
from bench.safety_load import Endpoint, LoadSpec, window_counts, worker_main  # noqa: E402
from bench.tables import print_table  # noqa: E402

HOST = "127.0.0.1"
ARM = "middle"
GOAL_A_DEG = (-4.0, 4.0)  # two feasible configurations of the middle arm; each trial moves
GOAL_B_DEG = (-30.0, 30.0)  # to the one farther from where the arm is (about 4 s at 25 %)
VELOCITY_SCALE = 0.25
ESTOP_AFTER_S = 0.5  # e-stop this long after the execute request was sent
RENEW_EVERY_S = 0.15
REST_SPEED = 1e-3  # [rad/s, m/s] every velocity below this counts as at rest
REST_CAP_S = 20.0  # give up waiting for the rest sample / the e-stop answer after this
SETUP_ATTEMPTS = 6
N_WS_WORKERS = 4
LEASE_EXPIRED = "operator lease expired"

TARGET_ESTOP_P99_MS = 20.0
TARGET_ESTOP_MAX_MS = 50.0
TARGET_REST_MS = 100.0
TARGET_RATE_HZ = 50.0
TARGET_LOOP_RATIO = 1.2


class BenchBroke(RuntimeError):
    """The benchmark itself could not go on (not a bad figure of the service)."""


@dataclass(frozen=True)
class Condition:
    """One load condition: what the load processes generate during its visits."""

    key: str
    label: str
    plan_loops: int = 0
    get_loops: int = 0
    ws_clients: int = 0
    slowloris: int = 0

    @property
    def loaded(self) -> bool:
        """True unless this is the idle condition."""
        return bool(self.plan_loops or self.get_loops or self.ws_clients or self.slowloris)


def conditions(b_with_loops: bool) -> tuple[Condition, ...]:
    """The four conditions (idle, A, B, C)."""
    loops = {"plan_loops": 20, "get_loops": 10}
    b_loops = loops if b_with_loops else {}
    b_what = "plus A's plan and GET loops" if b_with_loops else "alone"
    return (
        Condition("idle", "idle (the measuring client only)"),
        Condition("A", "A: 20 plan loops + 10 GET loops + 50 telemetry clients",
                  ws_clients=50, **loops),
        Condition("B", f"B: 200 telemetry clients, {b_what}", ws_clients=200, **b_loops),
        Condition("C", "C: 20 slowloris connections + A's 20 plan and 10 GET loops",
                  slowloris=20, **loops),
    )


# --------------------------------------------------------------------------- statistics


def pct(values: Sequence[float], q: float) -> float:
    """The q-th percentile (nan for an empty sequence)."""
    return float(np.percentile(values, q)) if len(values) else math.nan


def fmt(x: float | None, digits: int = 1) -> str:
    """A number for a table cell ('-' for None or nan, 'inf' for infinity)."""
    if x is None or math.isnan(x):
        return "-"
    return "inf" if math.isinf(x) else f"{x:.{digits}f}"


def ratio(a: float, b: float) -> str:
    """a / b as '12.3x' ('-' when undefined)."""
    if any(math.isnan(v) or math.isinf(v) for v in (a, b)) or b <= 0:
        return "-"
    return f"{a / b:.1f}x"


def verdict(ok: bool | None) -> str:
    """PASS / FAIL / n/a."""
    return "n/a" if ok is None else ("PASS" if ok else "FAIL")


# --------------------------------------------------------------------------- the service


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class ServiceProcess:
    """``python3 -m app --no-console`` as a subprocess of this run, from the tree ``repo``."""

    def __init__(self, repo: Path, data_dir: Path, token: str, port: int) -> None:
        self.repo, self.port, self.log_path = repo, port, data_dir / "service.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("MANDIBLE_")}
        env["MANDIBLE_TOKEN"] = token  # works whether or not the service has a --token flag
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(repo), env.get("PYTHONPATH")]))
        self.cmd = [sys.executable, "-m", "app", "--no-console", "--port", str(port),
                    "--data-dir", str(data_dir)]
        self._log = self.log_path.open("wb")
        self.proc = subprocess.Popen(self.cmd, cwd=repo, env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def wait_ready(self, timeout: float = 90.0) -> None:
        """Poll ``GET /api/state`` until it answers 200."""
        deadline = time.monotonic() + timeout
        with httpx.Client(base_url=f"http://{HOST}:{self.port}", timeout=2.0,
                          trust_env=False) as c:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    raise BenchBroke(f"the service exited with {self.proc.returncode}:\n"
                                     + self.log_tail())
                with contextlib.suppress(httpx.HTTPError):
                    if c.get("/api/state").status_code == 200:
                        return
                time.sleep(0.2)
        raise BenchBroke(f"the service did not answer within {timeout:g} s:\n" + self.log_tail())

    def log_tail(self, n: int = 30) -> str:
        """The last lines of the service's output."""
        with contextlib.suppress(OSError):
            lines = self.log_path.read_text(errors="replace").splitlines()
            return "\n".join(lines[-n:])
        return ""

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after 20 s (this run's own child only); its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()
        return self.proc.returncode


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far [s] (Linux /proc; nan elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def tree_version(repo: Path) -> str:
    """``branch@commit`` of the service tree (or '?')."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "log", "-1", "--format=%h %s"],
                             capture_output=True, text=True, timeout=10, check=True)
        br = subprocess.run(["git", "-C", str(repo), "rev-parse", "--abbrev-ref", "HEAD"],
                            capture_output=True, text=True, timeout=10, check=True)
        return f"{br.stdout.strip()}@{out.stdout.strip()[:70]}"
    except (OSError, subprocess.SubprocessError):
        return "?"


# --------------------------------------------------------------------------- load processes


class LoadPool:
    """The load processes: one for the HTTP loops and slowloris, N for telemetry clients."""

    def __init__(self, endpoint: Endpoint, run_seconds: float) -> None:
        ctx = mp.get_context("spawn")
        self.hold = ctx.Event()
        self.inflight = ctx.Value("i", 0)
        self.workers: list[tuple[str, Any, Connection]] = []
        for name in ["http", *(f"ws{k}" for k in range(N_WS_WORKERS))]:
            ours, theirs = ctx.Pipe()
            p = ctx.Process(target=worker_main, name=f"bench-load-{name}", daemon=True,
                            args=(theirs, endpoint, name, self.hold, self.inflight,
                                  run_seconds))
            p.start()
            theirs.close()
            self.workers.append((name, p, ours))
        self.stop()  # answered once every worker has imported and runs its loop

    def _ask(self, conn: Connection, name: str, msg: tuple[Any, ...],
             timeout: float) -> dict[str, Any]:
        conn.send(msg)
        if not conn.poll(timeout):
            raise BenchBroke(f"load worker {name} did not answer {msg[0]!r} in {timeout:g} s")
        return conn.recv()[1]

    def _all(self, msgs: dict[str, tuple[Any, ...]], timeout: float) -> dict[str, Any]:
        for name, _, conn in self.workers:
            conn.send(msgs[name])
        out = {}
        deadline = time.monotonic() + timeout
        for name, proc, conn in self.workers:
            if not conn.poll(max(deadline - time.monotonic(), 0.0)):
                alive = "alive" if proc.is_alive() else f"exited {proc.exitcode}"
                raise BenchBroke(f"load worker {name} ({alive}) did not answer "
                                 f"{msgs[name][0]!r} in {timeout:g} s")
            out[name] = conn.recv()[1]
        return out

    def start(self, cond: Condition, seconds: float) -> dict[str, Any]:
        """Start ``cond``'s load and wait until every client is connected (bounded)."""
        specs = {"http": LoadSpec(plan_loops=cond.plan_loops, get_loops=cond.get_loops,
                                  slowloris=cond.slowloris, seconds=seconds)}
        for k in range(N_WS_WORKERS):
            n = cond.ws_clients // N_WS_WORKERS + (k < cond.ws_clients % N_WS_WORKERS)
            specs[f"ws{k}"] = LoadSpec(ws_clients=n, seconds=seconds)
        replies = self._all({n: ("start", asdict(s)) for n, s in specs.items()}, 60.0)
        return {"ws_connected": sum(r["ws_connected"] for r in replies.values()),
                "slowloris_open": sum(r["slowloris_open"] for r in replies.values())}

    def stats(self, t0: float, t1: float) -> dict[str, Any]:
        """Every worker's figures for the window [t0, t1], merged."""
        replies = self._all({n: ("stats", t0, t1) for n, _, _ in self.workers}, 60.0)
        ws = [c for r in replies.values() for c in r["ws"]]
        return {"ws": ws, "plans": replies["http"]["plans"], "gets": replies["http"]["gets"],
                "slowloris": replies["http"]["slowloris"]}

    def stop(self) -> None:
        """Stop every loop and client."""
        self._all({n: ("stop",) for n, _, _ in self.workers}, 60.0)

    @contextlib.contextmanager
    def plans_held(self, drain_timeout: float = 30.0) -> Iterator[Callable[[], None]]:
        """Hold the load's plan loops (and wait until none of their requests is out); yields
        the release function, which the block may call early; released at the end anyway."""
        self.hold.set()
        deadline = time.monotonic() + drain_timeout
        while self.inflight.value > 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        try:
            yield self.hold.clear
        finally:
            self.hold.clear()

    def close(self) -> None:
        """Ask every worker to quit; terminate those that do not (this run's own only)."""
        for name, proc, conn in self.workers:
            with contextlib.suppress(OSError, EOFError, BrokenPipeError):
                if proc.is_alive():
                    self._ask(conn, name, ("quit",), 10.0)
        for _, proc, conn in self.workers:
            proc.join(10.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
            conn.close()

    def pids(self) -> list[int]:
        """Process ids of the workers."""
        return [p.pid for _, p, _ in self.workers if p.pid is not None]

    def dead(self) -> list[str]:
        """Names of workers that have exited."""
        return [n for n, p, _ in self.workers if not p.is_alive()]


# --------------------------------------------------------------------------- measuring side


@dataclass(frozen=True)
class Sample:
    """One ``joints`` message as the measuring client received it."""

    t: float  # monotonic arrival [s]
    seq: int
    state: str
    moving: bool
    vmax: float  # largest |velocity| of any joint [rad/s or m/s]
    q_deg: tuple[float, float]  # the middle arm's (J2, J3) [deg]
    bridge_t: float = math.nan  # the sample's bridge time, time.monotonic() [s] (same clock)

    @property
    def at_rest(self) -> bool:
        """``moving`` false or every velocity ~0."""
        return (not self.moving) or self.vmax < REST_SPEED


class TelemetryRecorder(threading.Thread):
    """The measuring client's own telemetry WebSocket, recording every message it receives."""

    def __init__(self, url: str) -> None:
        super().__init__(name="bench-telemetry", daemon=True)
        self.url = url
        self.samples: list[Sample] = []
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.connects = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._quit = threading.Event()
        self._new = threading.Condition(self._lock)

    def run(self) -> None:
        """Receive until told to quit; reconnect on errors."""
        while not self._quit.is_set():
            try:
                with ws_connect(self.url, additional_headers={"X-Client": "bench-safety-ws"},
                                open_timeout=30, proxy=None) as ws:
                    self.connects += 1
                    while not self._quit.is_set():
                        try:
                            text = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        self._take(time.monotonic(), text)
            except Exception:
                self.errors += 1
                self._quit.wait(0.2)

    def _take(self, t: float, text: str | bytes) -> None:
        msg = json.loads(text)
        kind = msg.get("type")
        with self._new:
            if kind == "joints":
                pos = msg.get("positions", {})
                q = (math.degrees(pos.get(f"{ARM}_j2_shoulder", math.nan)),
                     math.degrees(pos.get(f"{ARM}_j3_elbow", math.nan)))
                vel = msg.get("velocities", {}).values()
                self.samples.append(Sample(t, int(msg.get("seq", -1)), str(msg.get("state")),
                                           bool(msg.get("moving")),
                                           max((abs(v) for v in vel), default=0.0), q,
                                           float(msg.get("time", math.nan))))
            elif kind == "event":
                self.events.append((t, msg))
            self._new.notify_all()

    def stop(self) -> None:
        """Close the connection and end the thread."""
        self._quit.set()
        self.join(5.0)

    def wait_for(self, pred: Callable[[Sample], bool], after: float,
                 timeout: float) -> Sample | None:
        """The first sample received after ``after`` for which ``pred`` holds (waits up to
        ``timeout`` s for it)."""
        deadline = time.monotonic() + timeout
        with self._new:
            i = bisect.bisect_right(self.samples, after, key=lambda s: s.t)
            while True:
                while i < len(self.samples):
                    s = self.samples[i]
                    i += 1
                    if s.t > after and pred(s):
                        return s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new.wait(min(left, 0.1))

    def between(self, t0: float, t1: float) -> list[Sample]:
        """Samples received in [t0, t1]."""
        with self._lock:
            i0 = bisect.bisect_left(self.samples, t0, key=lambda s: s.t)
            i1 = bisect.bisect_right(self.samples, t1, key=lambda s: s.t)
            return self.samples[i0:i1]

    def events_between(self, t0: float, t1: float) -> list[dict[str, Any]]:
        """Events received in [t0, t1]."""
        with self._lock:
            return [e for t, e in self.events if t0 <= t <= t1]

    def latest(self) -> Sample | None:
        """The newest sample."""
        with self._lock:
            return self.samples[-1] if self.samples else None


class Renewer(threading.Thread):
    """Renews a lease every :data:`RENEW_EVERY_S` over HTTP until told to stop, the lease is
    refused (404/409: ended or expired) or ``max_seconds`` pass."""

    def __init__(self, base_url: str, token: str, lease_id: str, max_seconds: float) -> None:
        super().__init__(name="bench-renewer", daemon=True)
        self.client = httpx.Client(base_url=base_url, timeout=30.0, trust_env=False, headers={
            "Authorization": f"Bearer {token}", "X-Client": "bench-safety-renew"})
        self.lease_id, self.max_seconds = lease_id, max_seconds
        self.records: list[tuple[float, float, str]] = []  # (sent, rtt ms, status)
        self.refused: dict[str, Any] | None = None
        self._quit = threading.Event()

    def run(self) -> None:
        """Renew on a fixed 0.15 s schedule (a late answer sends the next one at once)."""
        start = time.monotonic()
        nxt = start
        try:
            while not self._quit.is_set() and time.monotonic() - start < self.max_seconds:
                t0 = time.monotonic()
                try:
                    r = self.client.post(f"/api/lease/{self.lease_id}/renew")
                    status = str(r.status_code)
                except httpx.HTTPError as exc:
                    r, status = None, type(exc).__name__
                self.records.append((t0, (time.monotonic() - t0) * 1e3, status))
                if r is not None and r.status_code in (404, 409):
                    with contextlib.suppress(ValueError):
                        self.refused = r.json()
                    return
                nxt += RENEW_EVERY_S
                self._quit.wait(max(nxt - time.monotonic(), 0.0))
        finally:
            self.client.close()

    def stop(self) -> None:
        """Stop renewing."""
        self._quit.set()
        self.join(35.0)


@dataclass
class Setup:
    """A motion the measuring client started."""

    plan: dict[str, Any]
    execute: dict[str, Any]
    t_exec_sent: float
    t_exec_ack: float
    attempts: int
    released_before_execute: bool
    seconds: float  # from the start of the set-up to the execute answer
    refusals: list[str] = field(default_factory=list)


class Bench:
    """The measuring client: trials over HTTP and its own telemetry WebSocket."""

    def __init__(self, ep: Endpoint, recorder: TelemetryRecorder, pool: LoadPool,
                 service_pid: int) -> None:
        self.ep, self.rec, self.pool, self.service_pid = ep, recorder, pool, service_pid
        headers = {"Authorization": f"Bearer {ep.token}", "X-Client": "bench-safety"}
        self.http = httpx.Client(base_url=ep.base_url, timeout=30.0, trust_env=False,
                                 headers=headers)
        self.estop_http = httpx.Client(base_url=ep.base_url, timeout=REST_CAP_S,
                                       trust_env=False, headers=headers)
        self.control_present: bool | None = None
        self.control_note = ""
        self.gc_last: dict[str, Any] | None = None  # GET /api/control's collector figures
        self.lease_timeout: float | None = None  # [s] as the last execute answer gave it
        self.quiet_cpu = math.nan  # [% of one core] the service's CPU use with nothing to do

    def close(self) -> None:
        """Close the HTTP clients."""
        self.http.close()
        self.estop_http.close()

    # -- helpers -------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """``GET /api/state``."""
        r = self.http.get("/api/state")
        r.raise_for_status()
        return r.json()

    def ensure_plannable(self) -> None:
        """Release a latched e-stop or fault and wait for rest (bounded)."""
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            st = self.state()
            if st["state"] == "ESTOP":
                self.http.post("/api/estop/reset")
            elif st["state"] == "FAULT":
                self.http.post("/api/fault/reset")
            elif st["moving"] or st["state"] in ("EXECUTING", "STOPPING"):
                time.sleep(0.05)
            else:
                return
        raise BenchBroke(f"the service did not become plannable in 30 s: {self.state()}")

    def next_goal(self) -> tuple[float, float]:
        """GOAL_A_DEG or GOAL_B_DEG, whichever is farther from the middle arm now."""
        s = self.rec.latest()
        if s is None or any(math.isnan(v) for v in s.q_deg):
            pos = self.state()["positions"]
            q = (math.degrees(pos[f"{ARM}_j2_shoulder"]), math.degrees(pos[f"{ARM}_j3_elbow"]))
        else:
            q = s.q_deg
        return max((GOAL_A_DEG, GOAL_B_DEG), key=lambda g: math.dist(q, g))

    def setup_motion(self) -> Setup:
        """Plan, approve and execute a motion of the middle arm, robust to the load's plans.

        The load's plan loops are held while this client plans and approves; on the first
        attempt they are released just before the execute request (so load plans are being
        computed when the motion starts), on later attempts only after execute answered.

        Raises:
            BenchBroke: no motion could be started in :data:`SETUP_ATTEMPTS` attempts.
        """
        refusals: list[str] = []
        t_begin = time.monotonic()
        for attempt in range(1, SETUP_ATTEMPTS + 1):
            with self.pool.plans_held() as release:
                self.ensure_plannable()
                goal = self.next_goal()
                r = self.http.post("/api/plans", json={
                    "arm": ARM, "velocity_scale": VELOCITY_SCALE,
                    "goal": {"kind": "joints", "j2_deg": goal[0], "j3_deg": goal[1]}})
                if r.status_code != 201:
                    refusals.append(f"plan {r.status_code} {_error(r)}")
                    time.sleep(0.1)
                    continue
                plan = r.json()
                r = self.http.post(f"/api/plans/{plan['id']}/approve",
                                   json={"hash": plan["hash"]})
                if r.status_code != 200:
                    refusals.append(f"approve {r.status_code} {_error(r)}")
                    continue
                early = attempt == 1
                if early:
                    release()
                t_sent = time.monotonic()
                r = self.http.post(f"/api/plans/{plan['id']}/execute")
                t_ack = time.monotonic()
            if r.status_code == 202:
                with contextlib.suppress(KeyError, TypeError, ValueError):
                    self.lease_timeout = float(r.json()["lease_timeout_s"])
                return Setup(plan, r.json(), t_sent, t_ack, attempt, early, t_ack - t_begin,
                             refusals)
            refusals.append(f"execute {r.status_code} {_error(r)}")
        raise BenchBroke("could not start a motion: " + "; ".join(refusals))

    def control(self) -> dict[str, Any] | None:
        """``GET /api/control``'s loop figures, or None (endpoint missing or unreadable)."""
        if self.control_present is False:
            return None
        try:
            r = self.http.get("/api/control")
        except httpx.HTTPError as exc:
            self.control_note = f"n/a ({type(exc).__name__})"
            return None
        if r.status_code == 404:
            self.control_present = False
            self.control_note = "n/a (endpoint missing)"
            return None
        try:
            loop = r.json()["loop"]
            out = {k: float(loop[k]) for k in ("median_period_s", "p99_period_s",
                                                "max_period_s", "nominal_period_s")}
            out["samples"] = float(loop.get("samples", math.nan))
            self.gc_last = r.json().get("gc")  # collector figures since start (or None)
        except (ValueError, KeyError, TypeError) as exc:
            self.control_note = f"n/a (unexpected answer {r.status_code}: {exc!r})"
            return None
        self.control_present = True
        return out

    def service_cpu(self, seconds: float) -> float:
        """The service's CPU use over the next ``seconds`` [% of one core]."""
        c0, t0 = cpu_seconds(self.service_pid), time.monotonic()
        time.sleep(seconds)
        return (cpu_seconds(self.service_pid) - c0) / (time.monotonic() - t0) * 100

    def settle(self, timeout: float = 15.0) -> float:
        """Wait until the service is quiet again after a load stopped: requests whose clients
        went away may still be computed, and a plan finished then would supersede the next
        set-up's and load the next visit. Quiet: CPU use over 0.25 s at most twice the
        figure measured at start-up (and at least 10 % of a core), twice in a row. Returns
        the seconds waited (bounded by ``timeout``)."""
        t0 = time.monotonic()
        limit = max(2 * self.quiet_cpu, 10.0) if not math.isnan(self.quiet_cpu) else 25.0
        calm = 0
        while calm < 2 and time.monotonic() - t0 < timeout:
            calm = calm + 1 if self.service_cpu(0.25) <= limit else 0
        return time.monotonic() - t0

    # -- trials --------------------------------------------------------------------------------
    def estop_trial(self) -> dict[str, Any]:
        """One e-stop during a motion: acknowledgement and rest latencies [ms]."""
        su = self.setup_motion()
        duration = float(su.execute.get("duration_s", su.plan["trajectory"]["duration_s"]))
        renewer = Renewer(self.ep.base_url, self.ep.token, su.execute["lease_id"],
                          duration + REST_CAP_S)
        renewer.start()
        try:
            fire = max(su.t_exec_sent + ESTOP_AFTER_S, su.t_exec_ack)
            time.sleep(max(fire - time.monotonic(), 0.0))
            t0 = time.monotonic()
            stages: dict[str, float] = {}
            try:
                r = self.estop_http.post("/api/estop")
                status = str(r.status_code)
                stages = server_timing(r.headers.get("server-timing"))
            except httpx.HTTPError as exc:
                status = type(exc).__name__
            t1 = time.monotonic()
            ack_ms = (t1 - t0) * 1e3 if status == "200" else math.inf
            rest = self.rec.wait_for(lambda s: s.at_rest, t0, max(REST_CAP_S - (t1 - t0), 1.0))
        finally:
            renewer.stop()
        # Valid for the rest figure when telemetry showed the motion and did not show it
        # ending before the e-stop (e.g. a lease that expired first).
        seen = self.rec.between(su.t_exec_sent, rest.t if rest else math.inf)
        first = next((x for x in seen if not x.at_rest), None)
        valid = first is not None and not any(x.at_rest for x in seen if first.t < x.t < t0)
        lease_first = any(e.get("kind") == "lease_expired"
                          for e in self.rec.events_between(su.t_exec_sent, t0))
        rest_ms = (rest.t - t0) * 1e3 if rest is not None else math.inf
        # The rest figure in two parts: the bridge at rest (its sample's time) and the sample's
        # way to the client (control process -> service hub -> WebSocket), on one clock.
        rest_bridge_ms = (rest.bridge_t - t0) * 1e3 if rest is not None else math.nan
        rest_delivery_ms = (rest.t - rest.bridge_t) * 1e3 if rest is not None else math.nan
        return {"ack_ms": ack_ms, "status": status, "rest_ms": rest_ms,
                "rest_bridge_ms": rest_bridge_ms, "rest_delivery_ms": rest_delivery_ms,
                "server_ms": stages.get("app", math.nan) + stages.get("wait", 0.0),
                "ctl_ms": stages.get("ctl", math.nan), "rec_ms": stages.get("rec", math.nan),
                "wait_ms": stages.get("wait", math.nan),
                "moving_seen": valid, "lease_expired_first": lease_first,
                "rest_state": rest.state if rest else None,
                "exec_ack_ms": (su.t_exec_ack - su.t_exec_sent) * 1e3,
                "estop_after_exec_ms": (t0 - su.t_exec_sent) * 1e3,
                "attempts": su.attempts, "released_before_execute": su.released_before_execute,
                "setup_s": su.seconds,
                "refusals": su.refusals, "control": self.control(),
                "renew_rtts_ms": [x[1] for x in renewer.records]}

    def lease_trial(self) -> dict[str, Any]:
        """A whole motion with its lease renewed every 0.15 s: did the lease expire?"""
        su = self.setup_motion()
        plan_id, lease_id = su.plan["id"], su.execute["lease_id"]
        duration = float(su.execute.get("duration_s", su.plan["trajectory"]["duration_s"]))
        renewer = Renewer(self.ep.base_url, self.ep.token, lease_id, duration + REST_CAP_S)
        renewer.start()
        try:
            # The end: the renewal is refused (execution ended / lease expired), or telemetry
            # shows the arm at rest in a final state after having moved.
            started = self.rec.wait_for(lambda s: not s.at_rest, su.t_exec_sent, 10.0)
            end = None
            deadline = time.monotonic() + duration + REST_CAP_S
            while time.monotonic() < deadline and renewer.is_alive():
                end = self.rec.wait_for(
                    lambda s: s.at_rest and s.state not in ("EXECUTING", "STOPPING"),
                    started.t if started else su.t_exec_ack, 0.1)
                if end is not None:
                    break
        finally:
            renewer.stop()
        t_end = time.monotonic()
        self.rec.wait_for(lambda s: s.at_rest, t_end - 0.001, 10.0)
        with self.pool.plans_held():  # keep load plans from overwriting the state's reason
            st = self.state()
            audit = self._audit_lease_stop(plan_id)
        events = self.rec.events_between(su.t_exec_sent, time.monotonic())
        ws_expired = any(e.get("kind") == "lease_expired" and e.get("lease_id") == lease_id
                         for e in events)
        reason_expired = st.get("reason") == LEASE_EXPIRED
        # Longest time without a successful renewal answer, from the execute answer to the
        # last answer: the lease's clock restarts when the service has sent that answer (the
        # client cannot renew a lease it has not heard of yet).
        acks = [t + ms / 1e3 for t, ms, code in renewer.records if code == "200"]
        last = [t + ms / 1e3 for t, ms, _ in renewer.records[-1:]]
        gaps = np.diff([su.t_exec_ack, *acks, *last]) * 1e3
        return {"expired": ws_expired or reason_expired or audit["expired"],
                "signals": {"telemetry_event": ws_expired, "state_reason": reason_expired,
                            "audit_stop": audit["expired"]},
                "audit_searched": audit["searched"], "outcome": audit["outcome"],
                "state_after": st.get("state"), "duration_s": duration,
                "motion_seen": started is not None, "attempts": su.attempts,
                "renew_rtts_ms": [ms for _, ms, code in renewer.records if code == "200"],
                "exec_ack_ms": (su.t_exec_ack - su.t_exec_sent) * 1e3,
                "renew_codes": dict(Counter(code for _, _, code in renewer.records)),
                "max_ack_gap_ms": float(np.max(gaps)) if gaps.size else math.nan,
                "refused": renewer.refused}

    def _audit_lease_stop(self, plan_id: str, pages: int = 20) -> dict[str, Any]:
        """Search the audit log, newest first, back to the plan's ``execute_start``, for a
        ``stop`` with cause ``lease_expired`` and the plan's ``execute_end`` outcome."""
        before: int | None = None
        expired, outcome, searched = False, None, 0
        for _ in range(pages):
            params: dict[str, Any] = {"limit": 500}
            if before is not None:
                params["before_id"] = before
            r = self.http.get("/api/log", params=params)
            if r.status_code != 200:
                break
            page = r.json()
            for rec in page["records"]:
                searched += 1
                if rec.get("plan_id") != plan_id:
                    continue
                if rec["kind"] == "stop" and rec["detail"].get("cause") == "lease_expired":
                    expired = True
                elif rec["kind"] == "execute_end":
                    outcome = rec["detail"].get("outcome")
                elif rec["kind"] == "execute_start":
                    return {"expired": expired, "outcome": outcome, "searched": searched}
            before = page.get("next_before_id")
            if before is None:
                break
        return {"expired": expired, "outcome": outcome, "searched": searched}


def server_timing(header: str | None) -> dict[str, float]:
    """Metric -> ``dur`` [ms] of a ``Server-Timing`` header (``app``: the front door's whole
    share; ``ctl``: its round trip to the control process; ``rec``: the durable audit
    record; ``wait``: from the accept to the app); empty without one."""
    out: dict[str, float] = {}
    for metric in (header or "").split(","):
        name, *params = (p.strip() for p in metric.split(";"))
        for param in params:
            key, _, value = param.partition("=")
            if key == "dur" and name:
                try:
                    out[name] = float(value)
                except ValueError:
                    pass
    return out


def _error(r: httpx.Response) -> str:
    try:
        return str(r.json().get("error"))
    except ValueError:
        return r.text[:80]


# --------------------------------------------------------------------------- the run


@dataclass
class Visit:
    """What one visit of a condition measured."""

    cond: str
    round: int
    t0: float
    t1: float
    estops: list[dict[str, Any]]
    lease: dict[str, Any] | None
    load: dict[str, Any]
    own_rate: dict[str, float]
    started: dict[str, Any]
    failures: list[str]
    cpu: dict[str, float]  # [% of one core] over the visit: service, load, measuring


def run_visit(bench: Bench, cond: Condition, rnd: int, n_estops: int, lease: bool,
              visit_cap_s: float) -> Visit:
    """Start ``cond``'s load, run the trials, collect the load's figures, stop the load."""
    started = bench.pool.start(cond, visit_cap_s) if cond.loaded else {}
    started.update(ws_expected=cond.ws_clients, slowloris_expected=cond.slowloris)
    if cond.loaded:
        time.sleep(1.0)  # let the loops reach their stride
    t0 = time.monotonic()
    cpu0 = _cpu(bench)
    estops: list[dict[str, Any]] = []
    failures: list[str] = []
    lease_res = None
    for _ in range(n_estops):
        try:
            estops.append(bench.estop_trial())
        except (BenchBroke, httpx.HTTPError) as exc:
            failures.append(f"e-stop trial: {exc}")
            if len(failures) >= 3:
                break
    if lease and len(failures) < 3:
        try:
            lease_res = bench.lease_trial()
        except (BenchBroke, httpx.HTTPError) as exc:
            failures.append(f"lease trial: {exc}")
    t1 = time.monotonic()
    cpu = {k: (x - cpu0[k]) / (t1 - t0) * 100 for k, x in _cpu(bench).items()}
    load = bench.pool.stats(t0, t1) if cond.loaded else {}
    if cond.loaded:
        bench.pool.stop()
        bench.settle()
    own = window_counts([s.t for s in bench.rec.between(t0, t1)], t0, t1)
    return Visit(cond.key, rnd, t0, t1, estops, lease_res, load, own, started, failures, cpu)


def _cpu(bench: Bench) -> dict[str, float]:
    """CPU seconds so far of the service, the load processes and this process."""
    return {"service": cpu_seconds(bench.service_pid),
            "load": sum(cpu_seconds(p) for p in bench.pool.pids()),
            "measuring": cpu_seconds(os.getpid())}


def _line(v: Visit) -> str:
    """One progress line for a visit."""
    acks = [e["ack_ms"] for e in v.estops]
    rests = [e["rest_ms"] for e in v.estops]
    parts = [f"  round {v.round} {v.cond:<4} {v.t1 - v.t0:5.1f} s"]
    for what in ("ws", "slowloris"):
        got, want = v.started.get(f"{what}_connected" if what == "ws" else "slowloris_open",
                                  0), v.started.get(f"{what}_expected", 0)
        if got < want:
            parts.append(f"only {got} of {want} {what} clients connected at the start")
    if acks:
        parts.append(f"e-stop ack {fmt(pct(acks, 50))}/{fmt(max(acks))} ms, rest "
                     f"{fmt(pct(rests, 50))}/{fmt(max(rests))} ms (median/max)")
    if v.load.get("ws"):
        parts.append(f"telemetry min {fmt(min(c['rate_hz'] for c in v.load['ws']))} Hz")
    if v.lease is not None:
        parts.append("lease EXPIRED" if v.lease["expired"] else "lease held")
    if v.failures:
        parts.append(f"{len(v.failures)} failed: {v.failures[-1][:120]}")
    return ", ".join(parts)


def summarise(visits: list[Visit], conds: Sequence[Condition]) -> dict[str, dict[str, Any]]:
    """Pool every visit's figures per condition."""
    out: dict[str, dict[str, Any]] = {}
    for c in conds:
        vs = [v for v in visits if v.cond == c.key]
        es = [e for v in vs for e in v.estops]
        valid_rest = [e["rest_ms"] for e in es if e["moving_seen"]]
        ws = [w for v in vs for w in v.load.get("ws", [])]
        leases = [v.lease for v in vs if v.lease is not None]
        ctrl = [e["control"] for e in es if e.get("control")]
        plans = Counter[str]()
        gets = Counter[str]()
        plan_lat: list[float] = []
        get_lat: list[float] = []
        slow = Counter[str]()
        seconds = sum(v.t1 - v.t0 for v in vs)
        for v in vs:
            if v.load:
                plans.update(v.load["plans"]["codes"])
                gets.update(v.load["gets"]["codes"])
                plan_lat += v.load["plans"]["latencies_ms"]
                get_lat += v.load["gets"]["latencies_ms"]
                slow.update({k: x for k, x in v.load["slowloris"].items() if k != "open_now"})
        out[c.key] = {
            "visits": len(vs), "seconds": seconds,
            "ack_ms": [e["ack_ms"] for e in es], "rest_ms": valid_rest,
            **{f: [e[f] for e in es if e["moving_seen"] and math.isfinite(e.get(f, math.nan))]
               for f in ("rest_bridge_ms", "rest_delivery_ms")},
            **{f: [e[f] for e in es if math.isfinite(e.get(f, math.nan))]
               for f in ("server_ms", "ctl_ms", "rec_ms", "wait_ms")},
            "no_motion_seen": sum(not e["moving_seen"] for e in es),
            "lease_first": sum(e["lease_expired_first"] for e in es),
            "estop_status": dict(Counter(e["status"] for e in es)),
            "exec_ack_ms": [e["exec_ack_ms"] for e in es],
            "estop_after_exec_ms": [e["estop_after_exec_ms"] for e in es],
            "attempts": [e["attempts"] for e in es] + [x["attempts"] for x in leases],
            "late_release": sum(not e["released_before_execute"] for e in es),
            "refusals": dict(Counter(r for e in es for r in e["refusals"])),
            "rest_before_ack": sum(e["rest_ms"] < e["ack_ms"] for e in es),
            "ws_rate_hz": [w["rate_hz"] for w in ws], "ws_min_1s": [w["min_1s"] for w in ws],
            "ws_max_gap_ms": [w["max_gap_ms"] for w in ws],
            "ws_errors": sum(w["errors"] for w in ws),
            "own_rate_hz": [v.own_rate["rate_hz"] for v in vs],
            "own_min_1s": [v.own_rate["min_1s"] for v in vs],
            "loop_ratio": [x["p99_period_s"] / x["nominal_period_s"] for x in ctrl
                           if x["nominal_period_s"] > 0],
            "loop_max_ratio": [x["max_period_s"] / x["nominal_period_s"] for x in ctrl
                               if x["nominal_period_s"] > 0],
            "leases": len(leases), "lease_expired": sum(x["expired"] for x in leases),
            "lease_signals": [x["signals"] for x in leases if x["expired"]],
            "lease_outcomes": dict(Counter(str(x["outcome"]) for x in leases)),
            "renew_ms": [ms for x in leases for ms in x["renew_rtts_ms"]],
            "renew_codes": sum((Counter(x["renew_codes"]) for x in leases), Counter()),
            "renew_max_gap_ms": [x["max_ack_gap_ms"] for x in leases],
            "lease_exec_ack_ms": [x.get("exec_ack_ms", math.nan) for x in leases],
            "plans": dict(plans), "gets": dict(gets), "plan_lat": plan_lat,
            "get_lat": get_lat, "slowloris": dict(slow),
            "failures": [f for v in vs for f in v.failures],
            "setup_s": [e["setup_s"] for e in es],
            "cpu": {k: sum(v.cpu[k] * (v.t1 - v.t0) for v in vs) / max(seconds, 1e-9)
                    for k in ("service", "load", "measuring")},
        }
    return out


def report(s: dict[str, dict[str, Any]], conds: Sequence[Condition], control_note: str,
           lease_timeout: float | None,
           gc_last: dict[str, Any] | None = None) -> dict[str, dict[str, bool | None]]:
    """Print the tables; returns the verdicts per condition and target."""
    keys = [c.key for c in conds]
    idle = s["idle"]

    def dist_rows(field_: str, fmt_digits: int = 1) -> list[list[str]]:
        rows = []
        for k in keys:
            v = s[k][field_]
            rows.append([k, str(len(v)), fmt(pct(v, 50), fmt_digits), fmt(pct(v, 99), fmt_digits),
                         fmt(max(v) if v else math.nan, fmt_digits),
                         ratio(pct(v, 50), pct(idle[field_], 50)),
                         ratio(pct(v, 99), pct(idle[field_], 99)),
                         ratio(max(v) if v else math.nan,
                               max(idle[field_]) if idle[field_] else math.nan)])
        return rows

    hdr = ["", "n", "median", "p99", "max", "median x idle", "p99 x idle", "max x idle"]
    print(f"\nE-stop HTTP acknowledgement [ms] (POST /api/estop {ESTOP_AFTER_S:g} s into a "
          f"motion; target under load p99 <= {TARGET_ESTOP_P99_MS:g}, max <= "
          f"{TARGET_ESTOP_MAX_MS:g})")
    print_table(hdr, dist_rows("ack_ms"))
    for k in keys:
        x = s[k]
        extra = [f"answers {x['estop_status']}"]
        if x["server_ms"]:  # the front door's Server-Timing: its share (accept to answer)
            extra.append(f"server's share (Server-Timing) median {fmt(pct(x['server_ms'], 50))}"
                         f" / p99 {fmt(pct(x['server_ms'], 99))} / max "
                         f"{fmt(max(x['server_ms']))} ms")
            for f, what in (("ctl_ms", "control round trip"), ("rec_ms", "durable record"),
                            ("wait_ms", "accept to app (reading the request)")):
                if x[f]:
                    extra.append(f"{what} median {fmt(pct(x[f], 50))} / p99 "
                                 f"{fmt(pct(x[f], 99))} / max {fmt(max(x[f]))} ms")
        if x["exec_ack_ms"]:
            extra.append(f"execute answered in {fmt(pct(x['exec_ack_ms'], 50))} ms median "
                         f"(max {fmt(max(x['exec_ack_ms']))}), e-stop sent "
                         f"{fmt(pct(x['estop_after_exec_ms'], 50))} ms after it was sent")
        extra.append(f"set-up {fmt(pct(x['setup_s'], 50), 2)} s median, attempts "
                     f"{dict(Counter(x['attempts']))}")
        if x["late_release"]:
            extra.append(f"{x['late_release']} with the load released only after execute")
        if x["refusals"]:
            extra.append(f"set-up refusals {x['refusals']}")
        print(f"    {k}: " + "; ".join(extra))

    print(f"\nArm at rest in telemetry after the e-stop request [ms] (first joints sample with "
          f"moving false or |v| < {REST_SPEED:g}, as the measuring client received it; "
          f"target <= {TARGET_REST_MS:g})")
    print_table(hdr, dist_rows("rest_ms"))
    for k in keys:
        x = s[k]
        note = f"    {k}: rest seen before the HTTP answer in {x['rest_before_ack']} of " \
               f"{len(x['ack_ms'])}"
        if x["no_motion_seen"]:
            note += (f"; {x['no_motion_seen']} trials left out (telemetry did not show the arm "
                     "moving up to the e-stop)")
        if x["lease_first"]:
            note += f"; in {x['lease_first']} the lease had expired before the e-stop"
        if x["rest_bridge_ms"]:
            note += (f"; at rest in the bridge median {fmt(pct(x['rest_bridge_ms'], 50))} / max "
                     f"{fmt(max(x['rest_bridge_ms']))} ms after the request, that sample's "
                     f"delivery median {fmt(pct(x['rest_delivery_ms'], 50))} / max "
                     f"{fmt(max(x['rest_delivery_ms']))} ms")
        print(note)

    print(f"\nTelemetry received per client [Hz] over each visit (configured 60 Hz; target >= "
          f"{TARGET_RATE_HZ:g} Hz to each of 50 clients)")
    rows = []
    for k in keys:
        x = s[k]
        r_ = x["ws_rate_hz"]
        per_visit = len(r_) // max(x["visits"], 1)
        rows.append([k, f"{per_visit} x {x['visits']}" if r_ else "0",
                     fmt(min(r_) if r_ else math.nan),
                     fmt(pct(r_, 50)), fmt(min(x["ws_min_1s"]) if r_ else math.nan, 0),
                     fmt(max(x["ws_max_gap_ms"]) if r_ else math.nan, 0), str(x["ws_errors"]),
                     fmt(min(x["own_rate_hz"]) if x["own_rate_hz"] else math.nan),
                     fmt(min(x["own_min_1s"]) if x["own_min_1s"] else math.nan, 0)])
    print_table(["", "clients x visits", "min Hz", "median Hz", "worst 1 s [msgs]", "max gap ms",
                 "errors", "own client Hz", "own worst 1 s"], rows)

    print(f"\nControl-loop period (GET /api/control; target p99 <= {TARGET_LOOP_RATIO:g}x "
          "nominal)")
    if all(not s[k]["loop_ratio"] for k in keys):
        print(f"  {control_note or 'n/a'}")
    else:
        print_table(["", "n", "p99/nominal median", "p99/nominal worst", "max/nominal worst"],
                    [[k, str(len(s[k]["loop_ratio"])), fmt(pct(s[k]["loop_ratio"], 50), 2),
                      fmt(max(s[k]["loop_ratio"]) if s[k]["loop_ratio"] else math.nan, 2),
                      fmt(max(s[k]["loop_max_ratio"]) if s[k]["loop_max_ratio"] else math.nan,
                          2)] for k in keys])
        print("  (each trial reads the endpoint once after its e-stop; the window is whatever "
              "the endpoint reports)")

    print("\nCollector pauses over the whole run, per process (GET /api/control; a pass stops "
          "every thread of its process)")
    if not gc_last:
        print("  n/a (the endpoint gives no collector figures)")
    else:
        rows = []
        for proc in ("service", "control", "front_door"):
            g = gc_last.get(proc)
            if g is None:
                rows.append([proc, "-", "-", "-", "-"])
                continue
            rows.append([proc, str(g["frozen_objects"]), "/".join(str(n) for n in g["passes"]),
                         "/".join(fmt(x) for x in g["longest_pause_ms"]),
                         fmt(g["total_pause_ms"])])
        print_table(["", "frozen objects", "passes gen0/1/2", "longest ms gen0/1/2",
                     "total ms"], rows)

    print(f"\nLease (renewed every {RENEW_EVERY_S:g} s over HTTP for a whole motion; lease "
          f"timeout {fmt(lease_timeout, 2)} s; target: it never expires on its own)")
    rows = []
    for k in keys:
        x = s[k]
        rows.append([k, str(x["leases"]), str(x["lease_expired"]), str(len(x["renew_ms"])),
                     fmt(pct(x["renew_ms"], 50)), fmt(pct(x["renew_ms"], 99)),
                     fmt(max(x["renew_ms"]) if x["renew_ms"] else math.nan),
                     fmt(max(x["renew_max_gap_ms"]) if x["renew_max_gap_ms"] else math.nan, 0),
                     fmt(max(x["lease_exec_ack_ms"]) if x["lease_exec_ack_ms"] else math.nan,
                         0),
                     " ".join(f"{c}={n}" for c, n in sorted(x["renew_codes"].items()))])
    print_table(["", "motions", "expired", "accepted", "RTT median", "RTT p99", "RTT max",
                 "longest gap ms", "execute RTT max", "answers"], rows)
    print("  (RTTs of accepted renewals; the gap runs from the execute answer, when the "
          "lease's clock restarts, to the last answer)")
    for k in keys:
        if s[k]["lease_expired"]:
            print(f"    {k}: expiry seen by {s[k]['lease_signals']}; outcomes "
                  f"{s[k]['lease_outcomes']}")

    print("\nLoad generated (per condition, all visits)")
    rows = []
    for k in keys:
        x = s[k]
        if not x["plans"] and not x["gets"] and not x["slowloris"]:
            continue
        n_p, n_g = sum(x["plans"].values()), sum(x["gets"].values())
        sec = max(x["seconds"], 1e-9)
        rows.append([k, f"{n_p} ({n_p / sec:.0f}/s)",
                     " ".join(f"{c}={n}" for c, n in sorted(x["plans"].items())),
                     fmt(pct(x["plan_lat"], 50), 0), f"{n_g} ({n_g / sec:.0f}/s)",
                     fmt(pct(x["get_lat"], 50), 0),
                     " ".join(f"{c}={n}" for c, n in sorted(x["slowloris"].items()) if n)])
    if rows:
        print_table(["", "plan requests", "plan answers", "plan ms median", "GET requests",
                     "GET ms median", "slowloris"], rows)
    print("\n  CPU over the visits [% of one core]: "
          + "; ".join(f"{k}: service {fmt(s[k]['cpu']['service'], 0)}, load "
                      f"{fmt(s[k]['cpu']['load'], 0)}, measuring "
                      f"{fmt(s[k]['cpu']['measuring'], 0)}" for k in keys))
    for k in keys:
        if s[k]["failures"]:
            print(f"  {k}: {len(s[k]['failures'])} trials failed, e.g. {s[k]['failures'][0]}")

    # Verdicts.
    verdicts: dict[str, dict[str, bool | None]] = {}
    for c in conds:
        x = s[c.key]
        acks, rests = x["ack_ms"], x["rest_ms"]
        r_ = x["ws_rate_hz"] or x["own_rate_hz"]
        verdicts[c.key] = {
            "estop_p99": pct(acks, 99) <= TARGET_ESTOP_P99_MS if acks else None,
            "estop_max": max(acks) <= TARGET_ESTOP_MAX_MS if acks else None,
            "rest": max(rests) <= TARGET_REST_MS if rests else None,
            "rate": min(r_) >= TARGET_RATE_HZ if r_ else None,
            "loop": max(x["loop_ratio"]) <= TARGET_LOOP_RATIO if x["loop_ratio"] else None,
            "lease": x["lease_expired"] == 0 if x["leases"] else None,
        }
    return verdicts


def print_summary(s: dict[str, dict[str, Any]], conds: Sequence[Condition],
                  verdicts: dict[str, dict[str, bool | None]], control_note: str) -> None:
    """The final table: one row per target, one column per condition."""
    def cell(k: str, value: str, what: str) -> str:
        ok = verdicts[k][what]
        return "n/a" if ok is None and value in ("-", "n/a") else f"{value} {verdict(ok)}"

    def mx(v: Sequence[float]) -> float:
        return max(v) if v else math.nan

    rows = []
    for label, what, get in (
            (f"e-stop ack p99 <= {TARGET_ESTOP_P99_MS:g} ms", "estop_p99",
             lambda x: fmt(pct(x["ack_ms"], 99))),
            (f"e-stop ack max <= {TARGET_ESTOP_MAX_MS:g} ms", "estop_max",
             lambda x: fmt(mx(x["ack_ms"]))),
            (f"at rest in telemetry max <= {TARGET_REST_MS:g} ms", "rest",
             lambda x: fmt(mx(x["rest_ms"]))),
            (f"telemetry min per client >= {TARGET_RATE_HZ:g} Hz", "rate",
             lambda x: fmt(min(x["ws_rate_hz"] or x["own_rate_hz"] or [math.nan]))),
            (f"control loop p99 <= {TARGET_LOOP_RATIO:g}x nominal", "loop",
             lambda x: fmt(mx(x["loop_ratio"]), 2) if x["loop_ratio"] else "n/a"),
            ("lease never expires on its own", "lease",
             lambda x: f"{x['lease_expired']}/{x['leases']} expired")):
        rows.append([label, *(cell(c.key, get(s[c.key]), what) for c in conds)])
    print("\nSummary (the targets are for the loaded conditions; idle is the reference)")
    print_table(["target", *(c.key for c in conds)], rows)
    if any(verdicts[c.key]["loop"] is None for c in conds) and control_note:
        print(f"  control loop: {control_note}")
    print("  telemetry: min over the load's clients (idle and C: the measuring client alone); "
          "B has 200 clients, more than the target's 50")
    loaded = [c.key for c in conds if c.key != "idle"]
    fails = [f"{k}:{w}" for k in loaded for w, ok in verdicts[k].items() if ok is False]
    na = [f"{k}:{w}" for k in loaded for w, ok in verdicts[k].items() if ok is None]
    measured = any(ok is not None for k in loaded for ok in verdicts[k].values())
    overall = ("FAIL (" + ", ".join(fails) + ")" if fails
               else "PASS" if measured else "nothing measured")
    print(f"  under load: {overall}" + (f"; not measured: {', '.join(na)}" if na else ""))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the tables."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="4 e-stop trials per condition in 2 rounds, about 1.5 minutes")
    ap.add_argument("--trials", type=int, default=None,
                    help="e-stop trials per condition (default 15, --quick 4)")
    ap.add_argument("--per-visit", type=int, default=None,
                    help="e-stop trials per visit of a condition (default 3, --quick 2)")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="start no new round after this many seconds (default 270, --quick 90)")
    ap.add_argument("--repo", type=Path, default=_ROOT,
                    help="tree whose service is run (default: this one)")
    ap.add_argument("--b-with-loops", action="store_true",
                    help="load B: 200 telemetry clients plus A's plan and GET loops")
    ap.add_argument("--save", type=Path, help="write every measurement as JSON")
    args = ap.parse_args(argv)
    trials = args.trials or (4 if args.quick else 15)
    per_visit = max(1, min(args.per_visit or (2 if args.quick else 3), trials))
    budget = args.budget_s or (90.0 if args.quick else 270.0)
    rounds = math.ceil(trials / per_visit)
    conds = conditions(args.b_with_loops)
    repo = args.repo.resolve()

    t_start = time.monotonic()
    print(f"bench_safety: python {platform.python_version()}, {os.cpu_count()} cpus, "
          f"load average {load_average()}")
    print(f"  service: python3 -m app --no-console from {repo} ({tree_version(repo)})")
    print(f"  up to {rounds} rounds x {len(conds)} conditions (order rotating), {per_visit} "
          f"e-stop trials and 1 lease motion per visit, at most {trials} e-stops per condition; "
          f"budget {budget:g} s")
    for c in conds:
        print(f"    {c.label}")
    print(f"  middle arm between {GOAL_A_DEG} and {GOAL_B_DEG} deg at {VELOCITY_SCALE:g} of "
          f"the limits; e-stop {ESTOP_AFTER_S:g} s after execute; lease renewed every "
          f"{RENEW_EVERY_S:g} s")

    token = secrets.token_hex(16)
    with tempfile.TemporaryDirectory(prefix="bench-safety-") as tmp:
        port = free_port()
        ep = Endpoint(HOST, port, token)
        service = ServiceProcess(repo, Path(tmp), token, port)
        pool: LoadPool | None = None
        recorder: TelemetryRecorder | None = None
        bench: Bench | None = None
        visits: list[Visit] = []
        try:
            service.wait_ready()
            print(f"  service up on {ep.base_url} in {time.monotonic() - t_start:.1f} s")
            pool = LoadPool(ep, run_seconds=budget + 600.0)
            recorder = TelemetryRecorder(ep.ws_url)
            recorder.start()
            if recorder.wait_for(lambda s: True, 0.0, 30.0) is None:
                raise BenchBroke("no telemetry on " + ep.ws_url)
            bench = Bench(ep, recorder, pool, service.proc.pid)
            bench.quiet_cpu = bench.service_cpu(1.0)
            print(f"  service CPU with nothing to do: {bench.quiet_cpu:.0f} % of one core")
            bench.control()
            print(f"  GET /api/control: "
                  f"{'present' if bench.control_present else bench.control_note or 'n/a'}")
            # Warm-up (untimed): the first plan and motion of the service.
            warm = bench.estop_trial()
            print(f"  warm-up e-stop (not counted): ack {fmt(warm['ack_ms'])} ms, rest "
                  f"{fmt(warm['rest_ms'])} ms\n")
            done = 0
            for rnd in range(1, rounds + 1):
                t_round = time.monotonic()
                n = min(per_visit, trials - done)
                order = conds[(rnd - 1) % len(conds):] + conds[:(rnd - 1) % len(conds)]
                for c in order:
                    v = run_visit(bench, c, rnd, n, lease=True, visit_cap_s=300.0)
                    visits.append(v)
                    print(_line(v), flush=True)
                    if pool.dead():
                        raise BenchBroke(f"load workers died: {pool.dead()}")
                done += n
                spent = time.monotonic() - t_start
                if rnd < rounds and spent + (time.monotonic() - t_round) > budget:
                    print(f"  (budget: stopping after round {rnd}, {spent:.0f} s)")
                    break
        except BenchBroke as exc:
            print(f"\nbench_safety: the benchmark broke: {exc}", file=sys.stderr)
            return 2
        finally:
            if bench is not None:
                bench.close()
            if recorder is not None:
                recorder.stop()
            if pool is not None:
                pool.close()
            code = service.stop()
            print(f"\n  service stopped (exit code {code}); run took "
                  f"{time.monotonic() - t_start:.0f} s; load average {load_average()}")
    s = summarise(visits, conds)
    verdicts = report(s, conds, bench.control_note if bench else "",
                      bench.lease_timeout if bench else None,
                      bench.gc_last if bench else None)
    print_summary(s, conds, verdicts, bench.control_note if bench else "")
    if args.save:
        args.save.write_text(json.dumps({"conditions": [asdict(c) for c in conds],
                                         "visits": [asdict(v) for v in visits],
                                         "verdicts": verdicts}, default=str, indent=1))
        print(f"  saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
