"""RxBuffer: the latest frames from the drives, as the CAN notifier thread leaves them."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from canopen.emcy import EmcyError

HISTORY = 32
"""Commands remembered per SYNC, to match a late TPDO with what it answered."""
_TIMESTAMP_SANITY = 1.0  # [s] CAN timestamps further from time.time() are on another clock


@dataclass
class RxBuffer:
    """Latest frames from the drives, written by the CAN notifier thread (under ``lock``)."""

    n: int
    lock: threading.Lock = field(default_factory=threading.Lock)
    statusword: np.ndarray = field(init=False)
    counts: np.ndarray = field(init=False)
    error_code: np.ndarray = field(init=False)
    t_pdo: np.ndarray = field(init=False)  # perf_counter [s] of the last TPDO
    seq: np.ndarray = field(init=False)  # SYNC counter the last TPDO answered
    t_hb: np.ndarray = field(init=False)  # perf_counter [s] of the last heartbeat
    hb_state: np.ndarray = field(init=False)  # NMT state in the last heartbeat
    emcy: list[tuple[int, EmcyError]] = field(default_factory=list)
    # (SYNC counter, time.time() [s] just before it was sent), newest last: a TPDO answers
    # the last SYNC sent before the TPDO's own CAN timestamp.
    syncs: deque[tuple[int, float]] = field(default_factory=lambda: deque(maxlen=HISTORY))

    def answered(self, timestamp: float | None, fallback: int) -> int:
        """The SYNC counter a TPDO with CAN ``timestamp`` (time.time() base) answers (lock
        held); ``fallback`` (the newest SYNC, by arrival) when the interface's timestamps are
        not on that clock or none is older."""
        if timestamp is None or abs(time.time() - timestamp) > _TIMESTAMP_SANITY:
            return fallback
        for seq, sent in reversed(self.syncs):
            if sent <= timestamp:
                return seq
        return fallback

    def __post_init__(self) -> None:
        self.statusword = np.zeros(self.n, dtype=np.int64)
        self.counts = np.zeros(self.n, dtype=np.int64)
        self.error_code = np.zeros(self.n, dtype=np.int64)
        self.t_pdo = np.full(self.n, -math.inf)
        self.seq = np.full(self.n, -1, dtype=np.int64)
        self.t_hb = np.full(self.n, -math.inf)
        self.hb_state = np.full(self.n, -1, dtype=np.int64)
