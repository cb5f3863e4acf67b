"""The control process's entry point (``control_main``), started by :mod:`app.control.client`."""

from __future__ import annotations

import logging
import os
import signal
from multiprocessing.connection import Connection

from app.control.bridge_factory import BridgeSpec, make_bridge
from app.control.core import ControlCore, ControlOptions
from app.control.shared_state import SharedState
from app.core.gc_pauses import freeze_startup_heap
from app.core.logs import configure_logging

log = logging.getLogger(__name__)


def _raise_priority(options: ControlOptions) -> None:
    """Run ahead of the service, the planners and everything else on the machine.

    SCHED_FIFO at ``options.realtime_priority`` (as ros2_control's controller manager does)
    where the OS allows it (root or CAP_SYS_NICE): a runnable control thread then preempts any
    ordinary process at once. Every control thread sleeps between its events, so it cannot
    starve the machine. Else the nice value ``options.nice``; else as it is."""
    if options.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO,
                                  os.sched_param(options.realtime_priority))
            log.info("control process: SCHED_FIFO priority %d", options.realtime_priority)
            return
        except (OSError, AttributeError):
            pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, options.nice)
    except OSError:
        pass


def control_main(spec: BridgeSpec, options: ControlOptions, shm_name: str, n_joints: int,
                 safety: Connection, commands: Connection, events: Connection,
                 ready: Connection, front_door: Connection | None = None) -> None:
    """Build and connect the bridge, serve the service until it shuts us down or is lost,
    halt the bridge and return (the process exits).

    ``ready`` receives ``("ok", None)`` once the bridge is connected, or ``("err", name,
    message)`` when it could not be built or connected. ``front_door`` is the pipe end the
    front door's stop and e-stop come on (app.gateway)."""
    configure_logging("control")
    _raise_priority(options)
    # The service created the block and removes it. This process shares the service's
    # resource tracker (a fork of the fork server), so attaching registers nothing new.
    state = SharedState(n_joints, shm_name)

    def announce(exc: BaseException | None) -> None:
        ready.send(("ok", None) if exc is None else ("err", type(exc).__name__, str(exc)))

    try:
        try:
            bridge = make_bridge(spec)
        except Exception as exc:  # a bad configuration: the service refuses to start
            announce(exc)
            return
        core = ControlCore(bridge, state, safety, commands, events, options, front_door)
        # Before the loop starts: a collector pass stops this process's every thread.
        freeze_startup_heap()
        # SIGTERM / SIGINT (the service's interpreter exiting, an operator's kill): the
        # service is lost, so a running motion ends in a controlled stop, not mid-path.
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: core.lose_service("signal"))
        try:
            core.run(announce)
        except Exception:
            log.exception("control process failed")
    finally:
        state.close()
