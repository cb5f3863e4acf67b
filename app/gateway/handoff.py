"""Passing an accepted connection from the front door to the service, and small notices both
ways, over one AF_UNIX ``SOCK_SEQPACKET`` pair.

A connection travels as its descriptor (``SCM_RIGHTS``, the kernel's own way of handing a
socket to another process, as nginx and HAProxy do between their processes) with the bytes
the front door already read, in one message: the service reads on from where the front door
stopped, so nothing is lost or read twice. Notices are small JSON objects (the front door's
stops for the service's bookkeeping; the service's state for the front door's answers).

Every send is non-blocking: a service that does not take its connections fills the pair's
buffer, and the front door then answers 503 itself instead of waiting (:class:`HandoffRefused`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
from dataclasses import dataclass
from typing import Any

from app.errors import AppError

log = logging.getLogger(__name__)

MAX_MESSAGE_BYTES = 512 * 1024
"""Largest message: a connection's first bytes are at most one read of asyncio (256 KiB)."""
BUFFER_BYTES = 4 * 1024 * 1024
"""Send and receive buffer of each end: connections waiting for the service [bytes]."""

_CONNECTION = b"C"
_NOTICE = b"N"


class HandoffRefused(AppError):
    """The other end cannot take the message now (its buffer is full) or is gone."""


def channel_pair() -> tuple[socket.socket, socket.socket]:
    """(service end, front door end): a connected ``SOCK_SEQPACKET`` pair, non-blocking."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for end in (a, b):
        with contextlib.suppress(OSError):  # a smaller buffer only means earlier 503s
            end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, BUFFER_BYTES)
            end.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, BUFFER_BYTES)
        end.setblocking(False)
    return a, b


def send_connection(channel: socket.socket, fd: int, data: bytes) -> None:
    """Send the connection ``fd`` and the ``data`` already read from it.

    Raises:
        HandoffRefused: the service's end is full or closed (the connection stays ours).
    """
    if len(data) + 1 > MAX_MESSAGE_BYTES:
        raise HandoffRefused(f"{len(data)} bytes read before the hand-off: too many")
    try:
        socket.send_fds(channel, [_CONNECTION + data], [fd])
    except (BlockingIOError, InterruptedError):
        raise HandoffRefused("the service is not taking connections fast enough") from None
    except OSError as exc:
        raise HandoffRefused(f"the service's end is gone ({exc.strerror})") from None


def send_notice(channel: socket.socket, notice: dict[str, Any]) -> bool:
    """Send a notice; False (nothing sent) when the other end is full or gone."""
    try:
        channel.send(_NOTICE + json.dumps(notice).encode())
    except OSError:
        return False
    return True


@dataclass(frozen=True)
class Received:
    """One message: a connection (``connection`` and its first ``data``) or a ``notice``."""

    connection: socket.socket | None = None
    data: bytes = b""
    notice: dict[str, Any] | None = None


def receive(channel: socket.socket) -> Received | None:
    """The next message; None when none is waiting (or it was malformed and dropped).

    Raises:
        EOFError: the other end closed.
    """
    try:
        msg, fds, flags, _ = socket.recv_fds(channel, MAX_MESSAGE_BYTES, 1)
    except (BlockingIOError, InterruptedError):
        return None
    except OSError as exc:
        raise EOFError(f"hand-off channel: {exc.strerror}") from None
    if not msg and not fds:
        raise EOFError("hand-off channel closed")
    if flags & (socket.MSG_TRUNC | socket.MSG_CTRUNC) or msg[:1] not in (_CONNECTION, _NOTICE):
        for fd in fds:
            os.close(fd)
        log.error("hand-off channel: malformed message dropped (flags %#x)", flags)
        return None
    if msg[:1] == _CONNECTION:
        if len(fds) != 1:
            for fd in fds:
                os.close(fd)
            log.error("hand-off channel: connection message with %d descriptors", len(fds))
            return None
        return Received(connection=socket.socket(fileno=fds[0]), data=msg[1:])
    for fd in fds:
        os.close(fd)
    try:
        notice = json.loads(msg[1:])
    except ValueError:
        log.error("hand-off channel: notice is not JSON; dropped")
        return None
    return Received(notice=notice) if isinstance(notice, dict) else None
