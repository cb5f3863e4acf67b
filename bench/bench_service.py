"""Benchmark the motion service end to end: plan latency over HTTP, and the telemetry rate.

Usage::

    python bench/bench_service.py [--quick] [--requests N] [--ws-seconds S]

One run starts the real server (uvicorn serving ``app.main.create_app`` in a thread, as the
integration tests do: ``app.testing.live_server.Server``) and measures:

1. **Plan latency.** N plan requests (default 300, ``--quick`` 60) for the middle arm at the
   service's 1 deg grid resolution, cycling through several joint goals so that consecutive
   requests differ. Interleaved with them, on the same scene (the robot never moves during
   this part, so the scene is identical): the same plan through ``MotionService.plan``
   in-process (no HTTP), and a bare ``planner.plan`` call at the clearance margin the service
   chose, and the service's two other stages on that path through their public APIs (the
   ruckig time parameterisation; the 3D check of the path as the service does it now,
   certified and adaptive (robot_description.path_check, capped at the service's verification
   step), and as it used to, RobotCollisionChecker samples every OLD_VERIFY_STEP_RAD; with
   both sample counts). The ratios show the cost of the service (goal checks, time
   parameterisation, 3D verification, hashing, audit log) and of HTTP (FastAPI, JSON,
   uvicorn) on top of planning.
2. **Telemetry rate.** A WebSocket client on ``/api/telemetry`` for S seconds (default 10,
   ``--quick`` 3) with the robot idle, then again during an execution (a slow, long motion
   whose lease another client renews every 200 ms over HTTP): joint-state messages per
   second, distinct samples per second (``seq`` changes), and inter-arrival median / p99 /
   max as received by the client.

Times are wall clock (:func:`time.perf_counter`) in ms. The plan request body has no
resolution field (the grid resolution is a service option, 1 deg by default); it allows
``velocity_scale`` and ``clearance_mm``, which this run leaves at their defaults.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

import planner  # noqa: E402
from app.motion.trajectory import parameterise  # noqa: E402
from app.service.models import JointGoal  # noqa: E402
from app.testing.live_server import Server  # noqa: E402
from bench.machine import load_average  # noqa: E402
from bench.tables import print_table  # noqa: E402
from robot_description.collision import RobotCollisionChecker, samples_for_segment  # noqa: E402
from robot_description.extraction import planar_scene  # noqa: E402
from robot_description.path_check import check_path  # noqa: E402

TOKEN = "bench-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "bench"}
ARM = "middle"
# Short, collision-free moves of the middle arm from its start (0, 0) deg.
GOALS_DEG: tuple[tuple[float, float], ...] = (
    (-4.0, 4.0), (-8.0, 8.0), (-12.0, 6.0), (-6.0, 14.0), (-16.0, 12.0), (-20.0, 20.0))
# A long motion for the telemetry-under-execution measurement (the paper's target).
LONG_GOAL_DEG = (-32.13, 130.18)
LONG_SCALE = 0.05  # 5 % of the joint limits: the motion lasts well over 10 s
OLD_VERIFY_STEP_RAD = 0.005  # the sampled-only 3D verification the certified check replaced


def pct(values: Sequence[float], q: float) -> float:
    """The q-th percentile (nan for an empty sequence)."""
    return float(np.percentile(values, q)) if len(values) else math.nan


def fmt(x: float, digits: int = 1) -> str:
    """A number for a table cell ('-' for nan)."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _goal(q: tuple[float, float]) -> dict[str, Any]:
    return {"kind": "joints", "j2_deg": q[0], "j3_deg": q[1]}


# --------------------------------------------------------------------------- plan latency


def bench_plans(srv: Server, n: int) -> dict[str, list[float]]:
    """Time ``n`` HTTP plan requests, interleaved with the in-process service and planner."""
    c, service = srv.client, srv.app.state.service
    params = service.params
    state = {**srv.app.state.bridge.read_state().positions, **service.passive_state}
    parm, obstacles, start = planar_scene(params, state, ARM)
    margins: dict[tuple[float, float], float] = {}
    for q in GOALS_DEG:  # warm-up (imports, caches) and the margin the service picks per goal
        r = c.post("/api/plans", json={"arm": ARM, "goal": _goal(q)}, headers=AUTH)
        if r.status_code != 201:
            raise SystemExit(f"warm-up plan to {q} failed: {r.status_code} {r.text}")
        margins[q] = r.json()["clearance_margin_mm"]
    out: dict[str, list[float]] = {k: [] for k in (
        "http", "service_reported", "planner_reported", "in_process_service", "planner",
        "parameterise", "verify_3d", "verify_3d_old", "samples", "samples_old")}
    held = {j.name: state[j.name] for j in params.arm(ARM).joints if not j.passive}
    checker = RobotCollisionChecker(params)  # its own: the service's is not thread-safe
    sopts = service.options
    for i in range(n):
        q = GOALS_DEG[i % len(GOALS_DEG)]
        t0 = time.perf_counter()
        r = c.post("/api/plans", json={"arm": ARM, "goal": _goal(q)}, headers=AUTH)
        out["http"].append((time.perf_counter() - t0) * 1e3)
        if r.status_code != 201:
            raise SystemExit(f"plan {i} to {q} failed: {r.status_code} {r.text}")
        body = r.json()
        out["service_reported"].append(body["planning_ms"])
        out["planner_reported"].append(body["planner"]["total_ms"])
        t0 = time.perf_counter()
        service.plan(ARM, JointGoal(j2_deg=q[0], j3_deg=q[1]), client="bench-inproc")
        out["in_process_service"].append((time.perf_counter() - t0) * 1e3)
        opts = planner.PlannerOptions(resolution=math.radians(1.0), clearance=margins[q] / 1e3)
        t0 = time.perf_counter()
        res = planner.plan(parm, obstacles, start, np.radians(q), opts)
        out["planner"].append((time.perf_counter() - t0) * 1e3)
        if not res.ok:
            raise SystemExit(f"in-process planner failed for {q}: {res.message}")
        # The service's other stages on the same path, through their public APIs.
        t0 = time.perf_counter()
        parameterise(params, ARM, res.path, held, 0.25, service.options.dt)
        out["parameterise"].append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        rep = check_path(checker, ARM, state, res.path, max_step_rad=sopts.verify_step_rad,
                         min_distance_m=sopts.verify_min_distance_m,
                         min_tol_m=sopts.verify_min_tol_m)
        out["verify_3d"].append((time.perf_counter() - t0) * 1e3)
        out["samples"].append(rep.n_samples)
        t0 = time.perf_counter()
        old = checker.check_trajectory(_verification_states(res.path, state, OLD_VERIFY_STEP_RAD))
        out["verify_3d_old"].append((time.perf_counter() - t0) * 1e3)
        out["samples_old"].append(old.n_samples)
    return out


def _verification_states(path: np.ndarray, state: dict[str, float],
                         step: float) -> list[dict[str, float]]:
    """Full joint states along the path every ``step`` [rad] (as the old check sampled)."""
    n2, n3 = f"{ARM}_j2_shoulder", f"{ARM}_j3_elbow"
    states: list[dict[str, float]] = []
    for a, b in itertools.pairwise(path):
        seg = samples_for_segment({n2: a[0], n3: a[1]}, {n2: b[0], n3: b[1]}, step)
        states += [{**state, **x} for x in (seg[1:] if states else seg)]
    return states


# --------------------------------------------------------------------------- telemetry


def measure_ws(srv: Server, seconds: float) -> dict[str, Any]:
    """Receive telemetry for ``seconds``; joint-state arrival statistics as the client sees
    them."""
    arrivals: list[float] = []
    seqs: list[int] = []
    kinds: Counter[str] = Counter()
    with srv.ws() as ws:
        hello = json.loads(ws.recv(timeout=10))
        end = time.perf_counter() + seconds
        while (now := time.perf_counter()) < end:
            try:
                text = ws.recv(timeout=max(end - now, 0.001))
            except TimeoutError:
                break
            t = time.perf_counter()
            msg = json.loads(text)
            kinds[msg["type"]] += 1
            if msg["type"] == "joints":
                arrivals.append(t)
                seqs.append(int(msg["seq"]))
    gaps = np.diff(arrivals) * 1e3 if len(arrivals) > 1 else np.array([])
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else math.nan
    return {
        "rate_hz_configured": hello["rate_hz"],
        "seconds": span,
        "joints": len(arrivals),
        "rate": (len(arrivals) - 1) / span if len(arrivals) > 1 else math.nan,
        "distinct_rate": (len(set(seqs)) - 1) / span if len(arrivals) > 1 else math.nan,
        "gap_median_ms": pct(gaps, 50), "gap_p99_ms": pct(gaps, 99),
        "gap_max_ms": float(gaps.max()) if gaps.size else math.nan,
        "kinds": dict(kinds),
    }


def ws_during_execution(srv: Server, seconds: float) -> tuple[dict[str, Any], float]:
    """Telemetry while a long motion runs (its lease renewed over HTTP every 200 ms)."""
    c = srv.client
    r = c.post("/api/plans", json={"arm": ARM, "goal": _goal(LONG_GOAL_DEG),
                                   "velocity_scale": LONG_SCALE}, headers=AUTH)
    r.raise_for_status()
    plan = r.json()
    c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]},
           headers=AUTH).raise_for_status()
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    r.raise_for_status()
    started = r.json()
    quit_ = threading.Event()

    def renew() -> None:
        with httpx.Client(base_url=srv.url, timeout=10) as own:
            while not quit_.wait(started["lease_renew_interval_s"]):
                if own.post(f"/api/lease/{started['lease_id']}/renew",
                            headers=AUTH).status_code != 200:
                    return  # the execution ended

    renewer = threading.Thread(target=renew, daemon=True)
    renewer.start()
    try:
        window = min(seconds, plan["trajectory"]["duration_s"] - 1.0)
        stats = measure_ws(srv, window)
        still = c.get("/api/state").json()["state"]
    finally:
        c.post("/api/stop", headers=AUTH)  # controlled stop; leave the robot at rest
        quit_.set()
        renewer.join(5)
    stats["state_at_end"] = still
    deadline = time.monotonic() + 30
    while c.get("/api/state").json()["moving"] and time.monotonic() < deadline:
        time.sleep(0.05)
    return stats, plan["trajectory"]["duration_s"]


# --------------------------------------------------------------------------- report


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="60 plans, 3 s per telemetry window")
    ap.add_argument("--requests", type=int, default=None, help="plan requests (default 300)")
    ap.add_argument("--ws-seconds", type=float, default=None,
                    help="seconds per telemetry window (default 10)")
    args = ap.parse_args(argv)
    n = args.requests or (60 if args.quick else 300)
    ws_s = args.ws_seconds or (3.0 if args.quick else 10.0)

    print(f"bench_service: python {platform.python_version()}, {os.cpu_count()} cpus, "
          f"load average {load_average()}")
    print(f"  {n} plan requests, {len(GOALS_DEG)} goals {GOALS_DEG} deg, arm {ARM}, "
          f"1 deg grid; telemetry windows {ws_s:g} s")
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(Path(tmp), TOKEN, lease_timeout_s=5.0)
        try:
            t0 = time.perf_counter()
            plans = bench_plans(srv, n)
            t_plans = time.perf_counter() - t0
            idle = measure_ws(srv, ws_s)
            busy, duration = ws_during_execution(srv, ws_s)
        finally:
            srv.stop()

    print(f"\nPlan latency [ms] ({n} requests each, {t_plans:.1f} s in all)")
    names = {
        "http": "HTTP POST /api/plans (client)",
        "service_reported": "  planning_ms the service reports",
        "planner_reported": "  planner total_ms it reports",
        "in_process_service": "MotionService.plan in-process",
        "planner": "planner.plan in-process",
        "parameterise": "  + time parameterisation (ruckig)",
        "verify_3d": "  + 3D check of the path (certified, path_check)",
        "verify_3d_old": f"  (old: sampled every {OLD_VERIFY_STEP_RAD} rad, not used)",
        "samples": "  3D check samples, certified [count]",
        "samples_old": "  3D check samples, old [count]",
    }
    rows = []
    for key, label in names.items():
        v = plans[key]
        rows.append([label, fmt(pct(v, 50), 2), fmt(pct(v, 95), 2), fmt(max(v), 2)])
    print_table(["", "median", "p95", "max"], rows)
    med = {k: pct(v, 50) for k, v in plans.items()}
    p95 = {k: pct(v, 95) for k, v in plans.items()}
    print("\n  ratios (median / p95):")
    for a, b, what in (("http", "planner", "HTTP plan vs bare planner (service + HTTP overhead)"),
                       ("in_process_service", "planner", "service in-process vs bare planner"),
                       ("http", "in_process_service", "HTTP vs service in-process (HTTP only)")):
        print(f"    {what}: {med[a] / med[b]:.2f}x / {p95[a] / p95[b]:.2f}x")
    print(f"    HTTP overhead per request: {med['http'] - med['in_process_service']:.2f} ms "
          "median")

    print(f"\nTelemetry on /api/telemetry (configured {idle['rate_hz_configured']:g} Hz)")
    rows = []
    for label, s in (("idle", idle), (f"executing ({duration:.1f} s motion)", busy)):
        rows.append([label, fmt(s["seconds"], 2), str(s["joints"]), fmt(s["rate"], 2),
                     fmt(s["distinct_rate"], 2), fmt(s["gap_median_ms"], 2),
                     fmt(s["gap_p99_ms"], 2), fmt(s["gap_max_ms"], 2),
                     " ".join(f"{k}={v}" for k, v in sorted(s["kinds"].items()))])
    print_table(["", "window s", "joints", "msg/s", "distinct/s", "gap med ms", "gap p99 ms",
                 "gap max ms", "messages"], rows)
    print(f"  state at the end of the execution window: {busy['state_at_end']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
