"""CspExecution: a running trajectory with the state of its cyclic-synchronous-position stream."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.bridge.stop_policy import PathStop
from app.bridge.streaming import TrajectoryCursor


@dataclass(kw_only=True)
class CspExecution(TrajectoryCursor):
    """A running trajectory with the CSP stream's state (mutated only under the bridge lock)."""

    arm_idx: np.ndarray  # drive indices of every arm the trajectory moves
    c1: np.ndarray = field(init=False)  # (n,) last command sent (on the path at tau)
    c2: np.ndarray = field(init=False)  # (n,) the command before it
    step: float = 0.0  # [s] trajectory-clock step of the last period
    stop: PathStop | None = None  # the controlled stop, once stop() was called
    rest_sent: bool = False  # controlled stop: the last target equals the one before
    at_rest: bool = False  # controlled stop: the commanded motion is at rest, drives quick-stopped
    resuming: bool = False  # stopped drives at rest, being re-enabled
    stop_deadline: float = math.inf
    done_deadline: float = math.inf

    def __post_init__(self) -> None:
        self.c1 = self.positions[0].copy()
        self.c2 = self.positions[0].copy()

    def sent(self, cmd: np.ndarray, step: float) -> None:
        """Remember the command of this period and the clock step that led to it."""
        self.c2, self.c1 = self.c1, cmd.copy()
        self.step = step
