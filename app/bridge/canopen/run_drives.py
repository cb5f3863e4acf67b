"""The 18 simulated CiA 402 drives as a process of their own, for bench tests on a real host.

On a Linux host with a vcan interface (no hardware)::

    sudo modprobe vcan
    sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
    python3 -m app.bridge.canopen.run_drives --channel vcan0 &
    python3 -m app --bridge canopen --can-interface socketcan --can-channel vcan0

The drives then see only CAN frames from another process through the kernel, as real drives
would (SocketCAN timing, no shared interpreter). They run until SIGINT / SIGTERM (or
``--seconds``), then power off and leave the bus.

Their encoders start at 0 (the lifts at their lower limit) each time this process starts, so
a service that keeps its last known positions (its data directory) refuses the next start-up
after a restart of this process with the joints moved (positions.py): accept it, or use a
fresh data directory for the bench.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path

from app.bridge.canopen.config import load_config
from app.bridge.canopen.simulated_drives import SimulatedDriveBus

log = logging.getLogger(__name__)


def main(argv: list[str] | None = None, stop: threading.Event | None = None) -> int:
    """Run the simulated drives until ``stop`` is set, a signal arrives or ``--seconds``
    [s] have passed; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--channel", required=True, help="CAN channel, e.g. vcan0")
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--config", type=Path, default=None,
                        help="drive configuration (default: the shipped drives.toml)")
    parser.add_argument("--seconds", type=float, default=0.0,
                        help="run this long [s] (0: until SIGINT / SIGTERM)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO,
                        format="%(asctime)s sim-drives %(levelname)s %(name)s: %(message)s")
    config = load_config(args.config)
    done = stop if stop is not None else threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: done.set())
    with SimulatedDriveBus(config, args.channel, args.interface):
        log.info("%d simulated drives on %s/%s (nodes %s)", len(config.drives),
                 args.interface, args.channel,
                 ", ".join(str(d.node_id) for d in config.drives))
        done.wait(args.seconds if args.seconds > 0 else None)
    log.info("simulated drives off")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
