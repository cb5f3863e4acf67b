"""Which Host headers and Origins a port answers: the DNS-rebinding and cross-origin checks.

Shared by the motion service (app.api.access, an ASGI front) and the operator console
(app.console.access, inside viser's server). Pure: no framework imports.

A Host header is accepted when it names this machine's loopback (``127.0.0.1``,
``localhost``, ``[::1]``), the interface the port is bound to, or a configured name, always
with the port the request arrived on. A configured entry with a port (``or-pc.local:9000``,
e.g. behind a port forward) is accepted with that port only. Origins are compared as
(scheme, host, port) with the default port filled in; the literal ``null`` never matches.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

from app.errors import AppError

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
_WILDCARD_BINDS = ("", "0.0.0.0", "::", "[::]")
_NAME = re.compile(r"^(?:\[[0-9a-f:.]{2,45}\]|[a-z0-9](?:[a-z0-9.-]{0,251}[a-z0-9])?)$")
_DEFAULT_PORTS = {"http": 80, "https": 443}


class AccessConfigError(AppError, ValueError):
    """A configured host name or origin is malformed (the message names it)."""


def split_host(value: str) -> tuple[str, int | None]:
    """(name, port) of a Host header or a configured host entry; name lowercased, IPv6 in
    brackets, port None when absent.

    Raises:
        ValueError: not a host name with an optional port.
    """
    text = value.strip().lower()
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise ValueError(f"unclosed IPv6 bracket in {value!r}")
        name, rest = text[: end + 1], text[end + 1:]
    else:
        name, sep, port_text = text.partition(":")
        rest = f":{port_text}" if sep else ""
    if not _NAME.match(name):
        raise ValueError(f"{value!r} is not a host name")
    if not rest:
        return name, None
    if not rest.startswith(":") or not rest[1:].isdigit() or not 0 < int(rest[1:]) < 65536:
        raise ValueError(f"{value!r} has no valid port")
    return name, int(rest[1:])


def origin_key(origin: str) -> tuple[str, str, int] | None:
    """(scheme, host, port) of an Origin header or configured origin; None when it is not
    ``http(s)://host[:port]`` (e.g. ``null``, a path, credentials)."""
    text = origin.strip()
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError:
        return None
    scheme = parts.scheme.lower()
    if scheme not in _DEFAULT_PORTS or parts.username is not None or parts.password is not None:
        return None
    if parts.path not in ("", "/") or parts.query or parts.fragment or not parts.hostname:
        return None
    netloc = parts.netloc.rsplit("@", 1)[-1]
    try:
        name, _ = split_host(netloc)
    except ValueError:
        return None
    return scheme, name, port if port is not None else _DEFAULT_PORTS[scheme]


def bind_name(bind_host: str) -> str | None:
    """The host name a specific bind address adds to the accepted ones (None: a wildcard or
    loopback bind adds nothing beyond the loopback names)."""
    host = bind_host.strip().lower()
    if host in _WILDCARD_BINDS:
        return None
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    try:
        name, _ = split_host(host)
    except ValueError:
        return None
    return name


@dataclass(frozen=True)
class HostPolicy:
    """The accepted Host names and extra Origins of one port.

    Attributes:
        names: Host names accepted with the port a request arrived on (lowercase).
        exact: ``name:port`` entries accepted only with that port.
        extra_origins: Configured origins, as (scheme, host, port) keys.
    """

    names: frozenset[str]
    exact: frozenset[tuple[str, int]]
    extra_origins: frozenset[tuple[str, str, int]]

    @classmethod
    def build(cls, bind_host: str, hosts: Iterable[str] = (),
              origins: Iterable[str] = ()) -> HostPolicy:
        """The policy of a port bound to ``bind_host`` with the configured ``hosts``
        (``name`` or ``name:port``) and ``origins``.

        Raises:
            AccessConfigError: a malformed entry.
        """
        names = set(LOOPBACK_NAMES)
        own = bind_name(bind_host)
        if own is not None:
            names.add(own)
        exact: set[tuple[str, int]] = set()
        for entry in hosts:
            try:
                name, port = split_host(entry)
            except ValueError as exc:
                raise AccessConfigError(f"allowed host {entry!r}: {exc}") from None
            if port is None:
                names.add(name)
            else:
                exact.add((name, port))
        keys = set()
        for entry in origins:
            key = origin_key(entry)
            if key is None:
                raise AccessConfigError(f"allowed origin {entry!r} is not http(s)://host[:port]")
            keys.add(key)
        return cls(frozenset(names), frozenset(exact), frozenset(keys))

    def host_allowed(self, header: str | None, port: int) -> bool:
        """True when a request that arrived on ``port`` may carry this Host header."""
        if not header:
            return False
        try:
            name, given = split_host(header)
        except ValueError:
            return False
        given = 80 if given is None else given  # browsers leave out only the default port
        return (name in self.names and given == port) or (name, given) in self.exact

    def own_origins(self, port: int) -> frozenset[tuple[str, str, int]]:
        """The origins of pages served by this port itself (http, each accepted name)."""
        own = {("http", n, port) for n in self.names}
        own |= {("http", n, p) for n, p in self.exact}
        return frozenset(own)

    def origin_allowed(self, origin: str, port: int,
                       also: Iterable[tuple[str, str, int]] = ()) -> bool:
        """True when a WebSocket handshake that arrived on ``port`` may come from ``origin``:
        this port's own origins, the configured ones, or ``also``."""
        key = origin_key(origin)
        if key is None:
            return False
        return key in self.own_origins(port) or key in self.extra_origins or key in set(also)


def origin_text(key: tuple[str, str, int]) -> str:
    """``scheme://host:port`` of an origin key."""
    return f"{key[0]}://{key[1]}:{key[2]}"


class LogThrottle:
    """At most one log line per ``period_s`` for refusals (a page can repeat them in a loop);
    the lines in between are counted into the next one. Thread-safe enough for a counter."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._last = -1e9
        self._skipped = 0

    def ready(self, now: float) -> int | None:
        """The number of lines skipped since the last one when a line may go out now, else
        None (and this one is counted)."""
        if now - self._last < self.period_s:
            self._skipped += 1
            return None
        skipped, self._skipped, self._last = self._skipped, 0, now
        return skipped
