"""Control-loop timing of the CANopen bridge on python-can's virtual bus.

Runs the CanopenBridge against 18 simulated CiA 402 drives (one process, virtual bus) while a
slow trajectory moves all 18 joints, and measures the achieved control period (median, p99,
max), the jitter (|period - nominal|: median and p99), the work per cycle (supervision,
trajectory, 18 RPDOs and a SYNC) and the process CPU. The baseline in the same run is the
SimulatedBridge's loop (no bus) at the same rates.

    python bench/bench_canopen.py                 # 100 Hz and 200 Hz, 6 s each
    python bench/bench_canopen.py --rates 100 --seconds 10

CPU is the whole process (bridge, both CAN notifier threads, the 18 simulated drives and their
heartbeat threads) in percent of one core; on real hardware the drives' share is not on the
host. Nothing is asserted: the figures are printed.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.bridge.base import RobotBridge
from app.bridge.canopen import (
    CanopenBridge,
    SimulatedDriveBus,
    default_config_path,
    load_config,
)
from app.bridge.sim import LoopStats, SimOptions, SimulatedBridge


@dataclass(frozen=True)
class Result:
    """One measured run: loop timing [s], CPU [% of one core], work per cycle [s]."""

    name: str
    rate_hz: float
    stats: LoopStats
    jitter_median: float
    jitter_p99: float
    cpu_percent: float
    busy_median: float
    busy_p99: float
    outcome: str


def _slow_move(bridge: RobotBridge, seconds: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A trajectory of every joint, 5 % of the way through its range and back (all limits)."""
    names = list(bridge.joint_names)
    q0 = np.array([bridge.read_state().positions[n] for n in names])
    t = np.arange(0.0, seconds, 0.01)
    amp = np.where([n.endswith("j1_lift") for n in names], 0.01, 0.05)  # [m] / [rad]
    q = q0 + amp * np.sin(np.pi * t / seconds)[:, None] ** 2
    return t, q, names


def _measure(name: str, rate: float, bridge: RobotBridge, seconds: float,
             stats: Callable[[], LoopStats], busy: Callable[[], np.ndarray]) -> Result:
    bridge.connect()
    try:
        time.sleep(0.5)  # settle
        t, q, names = _slow_move(bridge, seconds)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        bridge.execute(t, q, names)
        result = bridge.wait(seconds + 5.0)
        cpu = (time.process_time() - cpu0) / (time.perf_counter() - wall0) * 100.0
        s = stats()
        work = busy()
    finally:
        bridge.close()
    return Result(name, rate, s, *_jitter(bridge, rate), cpu,
                  float(np.median(work)) if len(work) else float("nan"),
                  float(np.percentile(work, 99)) if len(work) else float("nan"),
                  result.outcome.value if result else "timeout")


_last_ticks: dict[int, np.ndarray] = {}


def _jitter(bridge: RobotBridge, rate: float) -> tuple[float, float]:
    d = np.abs(np.diff(_last_ticks.pop(id(bridge))) - 1.0 / rate)
    return float(np.median(d)), float(np.percentile(d, 99))


def _grab_ticks(bridge: SimulatedBridge | CanopenBridge) -> Callable[[], LoopStats]:
    def stats() -> LoopStats:
        _last_ticks[id(bridge)] = bridge.tick_times()  # both bridges: a copy under their lock
        return bridge.loop_stats()

    return stats


def run_sim(rate: float, seconds: float) -> Result:
    bridge = SimulatedBridge(options=SimOptions(rate_hz=rate))
    return _measure("SimulatedBridge (no bus)", rate, bridge, seconds, _grab_ticks(bridge),
                    lambda: np.array([]))


def run_canopen(rate: float, seconds: float, workdir: Path) -> Result:
    text = default_config_path().read_text(encoding="utf-8")
    text = text.replace("rate_hz = 100.0", f"rate_hz = {rate}")
    # The virtual bus has no bit rate: let the loop run at rates a real 1 Mbit/s bus with 18
    # drives could not carry (start-up refuses those with the shipped bus_load_budget).
    text = text.replace("bus_load_budget = 0.6 ", "bus_load_budget = 1.0 ")
    path = workdir / f"drives_{rate:.0f}.toml"
    path.write_text(text, encoding="utf-8")
    config = load_config(path)
    channel = f"bench-{rate:.0f}-{time.monotonic_ns()}"
    drives = SimulatedDriveBus(config, channel)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    return _measure("CanopenBridge + 18 drives", rate, bridge, seconds, _grab_ticks(bridge),
                    bridge.cycle_busy_times)


def _ms(seconds: float) -> str:
    return f"{seconds * 1000.0:7.3f}m" if np.isfinite(seconds) else f"{'-':>8s}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0])
    parser.add_argument("--seconds", type=float, default=6.0, help="motion per run [s]")
    args = parser.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="bench_canopen_"))
    shutil.copy(default_config_path().with_name("drive.eds"), workdir / "drive.eds")
    results: list[Result] = []
    try:
        for rate in args.rates:
            results.append(run_sim(rate, args.seconds))
            results.append(run_canopen(rate, args.seconds, workdir))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    ms = 1000.0
    print(f"{'loop':28s} {'rate':>5s} {'cycles':>6s} {'median':>8s} {'p99':>8s} {'max':>8s} "
          f"{'jit med':>8s} {'jit p99':>8s} {'work med':>8s} {'work p99':>8s} {'CPU':>6s} "
          "outcome")
    for r in results:
        s = r.stats
        print(f"{r.name:28s} {r.rate_hz:5.0f} {s.samples:6d} {s.median_period * ms:7.3f}m "
              f"{s.p99_period * ms:7.3f}m {s.max_period * ms:7.2f}m {r.jitter_median * ms:7.3f}m "
              f"{r.jitter_p99 * ms:7.3f}m {_ms(r.busy_median)} {_ms(r.busy_p99)} "
              f"{r.cpu_percent:5.1f}% {r.outcome}")
    print("\nratios CanopenBridge / SimulatedBridge at the same rate:")
    for base, can in zip(results[::2], results[1::2], strict=True):
        print(f"  {base.rate_hz:5.0f} Hz: median period x{can.stats.median_period / base.stats.median_period:.3f}, "  # noqa: E501
              f"p99 period x{can.stats.p99_period / base.stats.p99_period:.3f}, "
              f"CPU x{can.cpu_percent / max(base.cpu_percent, 1e-9):.1f}")
    print("(ms = milliseconds; jitter = |period - nominal|; work = one cycle's computation "
          "and sending; CPU = whole process, % of one core)")


if __name__ == "__main__":
    main()
