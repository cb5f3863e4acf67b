"""The console's client of the motion service: HTTP commands and the telemetry WebSocket.

The console never moves the robot itself: every command goes through the service's API with
its bearer token, and every refusal comes back as :class:`ServiceRefused` carrying the service's
error code and message, so the console can show it to the operator.
"""

from __future__ import annotations

import copy
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
from websockets.exceptions import WebSocketException
from websockets.sync.client import ClientConnection, connect

from app.console.errors import ConsoleError

log = logging.getLogger(__name__)


RENEW_TIMEOUT_S = 0.5
"""Timeout of an HTTP lease renewal [s] (the lease itself lasts 0.6 s by default)."""


class ConsoleServiceError(ConsoleError):
    """Root of the errors of the service client."""


class ServiceRefused(ConsoleServiceError):
    """The service answered a request with an error (4xx or 5xx).

    Attributes:
        status: HTTP status code.
        code: The service's error code (e.g. ``"stale_plan"``, ``"invalid_transition"``).
        detail: The service's human-readable message.
    """

    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.status = status
        self.code = code
        self.detail = detail


class ServiceUnavailable(ConsoleServiceError):
    """The service could not be reached (not started, crashed, network)."""


def _detail(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


class ServiceClient:
    """Synchronous HTTP client of the motion service (thread-safe; one httpx.Client).

    Args:
        base_url: e.g. ``"http://127.0.0.1:8000"``.
        token: The service's bearer token (command endpoints).
        client_name: Sent as ``X-Client``; the audit log records it with each command.
        timeout_s: Per-request timeout [s]; planning at 1 deg takes about a second.
    """

    def __init__(self, base_url: str, token: str, client_name: str = "console",
                 timeout_s: float = 30.0) -> None:
        self.base_url = base_url.rstrip("/")
        self._token = token
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s)
        self.client_name = client_name

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def acting_as(self, client_name: str, token: str | None = None) -> ServiceClient:
        """A view of this client (same connection pool; do not close it) whose commands carry
        ``client_name`` as ``X-Client`` and ``token`` (a named operator's own; None: this
        client's), so the service's audit log records that person."""
        view = copy.copy(self)
        view.client_name = client_name
        if token is not None:
            view._token = token
        return view

    def request(self, method: str, path: str, *, json_body: Any = None,
                params: dict[str, Any] | None = None, command: bool = False,
                client: str | None = None, timeout_s: float | None = None) -> Any:
        """One request; the decoded JSON answer.

        Args:
            command: Send the bearer token (the service's command endpoints need it).
            client: ``X-Client`` for this request (default ``client_name``), e.g. the name of
                the browser that holds control, so the audit log says who commanded.
            timeout_s: This request's timeout [s] (default: the client's).

        Raises:
            ServiceRefused: a 4xx/5xx answer. ServiceUnavailable: no answer.
        """
        headers = {"X-Client": client or self.client_name}
        if command:
            headers["Authorization"] = f"Bearer {self._token}"
        try:
            extra: dict[str, Any] = {} if timeout_s is None else {"timeout": timeout_s}
            r = self._http.request(method, path, json=json_body, params=params, headers=headers,
                                   **extra)
        except httpx.HTTPError as exc:
            raise ServiceUnavailable(f"motion service at {self.base_url} unreachable: "
                                     f"{exc}") from exc
        try:
            body = r.json()
        except ValueError:
            body = {"error": "bad_response", "detail": r.text[:200]}
        if r.status_code >= 400:
            if not isinstance(body, dict):
                body = {"error": "error", "detail": body}
            raise ServiceRefused(r.status_code, str(body.get("error", "error")),
                                 _detail(body.get("detail", "")))
        return body

    # -- reads ---------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """GET /api/state."""
        return self.request("GET", "/api/state")

    def plan_status(self, plan_id: str) -> dict[str, Any]:
        """GET /api/plans/{id}."""
        return self.request("GET", f"/api/plans/{plan_id}")

    def trajectory(self, plan_id: str, max_samples: int = 400) -> dict[str, Any]:
        """GET /api/plans/{id}/trajectory."""
        return self.request("GET", f"/api/plans/{plan_id}/trajectory",
                            params={"max_samples": max_samples})

    def search_footprint(self, plan_id: str) -> dict[str, Any]:
        """GET /api/plans/{id}/search: the planner's search footprint (an open read)."""
        return self.request("GET", f"/api/plans/{plan_id}/search")

    def zones(self) -> list[dict[str, Any]]:
        """GET /api/zones -> the zones, oldest first."""
        return self.request("GET", "/api/zones")["zones"]

    def targets(self) -> list[dict[str, Any]]:
        """GET /api/targets -> the proposed targets (newest per arm and step), oldest first."""
        return self.request("GET", "/api/targets")["targets"]

    # -- commands ------------------------------------------------------------------------------
    def plan(self, arm: str, goal: dict[str, Any], velocity_scale: float,
             clearance_mm: float | None = None, client: str | None = None,
             elbow: str = "auto") -> dict[str, Any]:
        """POST /api/plans; the Plan. ``elbow``: ``"auto"``, ``"elbow_up"`` or
        ``"elbow_down"`` (sent only when not ``"auto"``, the service's default)."""
        body: dict[str, Any] = {"arm": arm, "goal": goal, "velocity_scale": velocity_scale}
        if clearance_mm is not None:
            body["clearance_mm"] = clearance_mm
        if elbow != "auto":
            body["elbow"] = elbow
        return self.request("POST", "/api/plans", json_body=body, command=True, client=client)

    def approve(self, plan_id: str, plan_hash: str, client: str | None = None) -> dict[str, Any]:
        """POST /api/plans/{id}/approve with the hash echoed."""
        return self.request("POST", f"/api/plans/{plan_id}/approve",
                            json_body={"hash": plan_hash}, command=True, client=client)

    def execute(self, plan_id: str, client: str | None = None) -> dict[str, Any]:
        """POST /api/plans/{id}/execute; ExecutionStarted (with the lease to renew)."""
        return self.request("POST", f"/api/plans/{plan_id}/execute", command=True, client=client)

    def renew(self, lease_id: str, client: str | None = None,
              timeout_s: float = RENEW_TIMEOUT_S) -> dict[str, Any]:
        """POST /api/lease/{id}/renew (answered by the service's front door, whatever load the
        service carries), with a short timeout: a renewal that late is no use."""
        return self.request("POST", f"/api/lease/{lease_id}/renew", command=True, client=client,
                            timeout_s=timeout_s)

    def stop(self, client: str | None = None) -> dict[str, Any]:
        """POST /api/stop (always accepted)."""
        return self.request("POST", "/api/stop", command=True, client=client)

    def estop(self, client: str | None = None) -> dict[str, Any]:
        """POST /api/estop (always accepted; latches)."""
        return self.request("POST", "/api/estop", command=True, client=client)

    def reset_estop(self, client: str | None = None) -> dict[str, Any]:
        """POST /api/estop/reset."""
        return self.request("POST", "/api/estop/reset", command=True, client=client)

    def reset_fault(self, client: str | None = None) -> dict[str, Any]:
        """POST /api/fault/reset."""
        return self.request("POST", "/api/fault/reset", command=True, client=client)

    def add_zone(self, spec: dict[str, Any], client: str | None = None) -> dict[str, Any]:
        """POST /api/zones; the Zone with its id."""
        return self.request("POST", "/api/zones", json_body=spec, command=True, client=client)

    def delete_zone(self, zone_id: str, client: str | None = None) -> dict[str, Any]:
        """DELETE /api/zones/{id}."""
        return self.request("DELETE", f"/api/zones/{zone_id}", command=True, client=client)

    def confirm(self, procedure: str, step: int, text: str,
                client: str | None = None) -> dict[str, Any]:
        """POST /api/procedure/confirmations: the team's confirmation, in the audit log."""
        return self.request("POST", "/api/procedure/confirmations", command=True,
                            json_body={"procedure": procedure, "step": step, "text": text},
                            client=client)


@dataclass
class TelemetrySnapshot:
    """The latest telemetry (replaced as a whole; readers take a reference).

    Attributes:
        positions: Active joint name -> position [m or rad].
        state: The service state (e.g. ``"EXECUTING"``).
        moving, estop_latched: From the bridge.
        fault: The latched fault's reason, or None.
        progress: The last ``progress`` message while a motion runs, else None.
        received: time.monotonic() [s] of the joint-state message.
    """

    positions: dict[str, float] = field(default_factory=dict)
    state: str = "UNKNOWN"
    moving: bool = False
    estop_latched: bool = False
    fault: str | None = None
    progress: dict[str, Any] | None = None
    received: float = 0.0


class TelemetryFeed:
    """A background thread reading the service's telemetry WebSocket, reconnecting on loss.

    Args:
        ws_url: e.g. ``"ws://127.0.0.1:8000/api/telemetry"``.
        on_event: Called with each ``event`` message (on the feed's thread; keep it short).
        client_name: ``X-Client`` of the connection (names the lease renewals in the audit).
        token: The bearer token, sent on the handshake: only the token that started an
            execution may renew its lease (None: read-only telemetry).
    """

    def __init__(self, ws_url: str, on_event: Callable[[dict[str, Any]], None] | None = None,
                 client_name: str = "console", token: str | None = None) -> None:
        self.ws_url = ws_url
        self._headers = {"X-Client": client_name}
        if token:
            self._headers["Authorization"] = f"Bearer {token}"
        self._on_event = on_event
        self._client_name = client_name
        self._lock = threading.Lock()
        self._snap = TelemetrySnapshot()
        self._quit = threading.Event()
        self._connected = threading.Event()
        self._fresh = threading.Event()  # a joint-state message since the last wait_fresh
        self._ws: ClientConnection | None = None
        self._thread = threading.Thread(target=self._run, name="console-telemetry", daemon=True)

    def start(self) -> None:
        """Start reading (returns at once)."""
        self._thread.start()

    def close(self) -> None:
        """Stop reading and close the socket."""
        self._quit.set()
        ws = self._ws
        if ws is not None:
            ws.close()
        self._thread.join(timeout=3.0)

    def wait_connected(self, timeout: float) -> bool:
        """True once the first joint-state message arrived (False on timeout)."""
        return self._connected.wait(timeout)

    @property
    def snapshot(self) -> TelemetrySnapshot:
        """The latest telemetry."""
        with self._lock:
            return self._snap

    def wait_fresh(self, timeout: float) -> bool:
        """Wait until a joint-state message arrives that the previous call did not see, at most
        ``timeout`` [s]; True when one did (the display shows a sample as it arrives instead of
        at its next tick). For one waiting thread."""
        got = self._fresh.wait(timeout)
        self._fresh.clear()  # before the caller reads the snapshot: a later sample wakes again
        return got

    def renew(self, lease_id: str, token: str | None = None) -> bool:
        """Send a lease renewal on the socket (with ``token`` when the lease is a named
        operator's: only the token that executed renews); False when not connected."""
        ws = self._ws
        if ws is None:
            return False
        msg = {"renew": lease_id} if token is None else {"renew": lease_id, "token": token}
        try:
            ws.send(json.dumps(msg))
        except (WebSocketException, OSError):
            return False
        return True

    def _run(self) -> None:
        while not self._quit.is_set():
            try:
                ws = connect(self.ws_url, additional_headers=self._headers,
                             open_timeout=5, close_timeout=1)
                with ws:  # (its __enter__ is typed as the base class's)
                    self._ws = ws
                    for text in ws:
                        if self._quit.is_set():
                            break
                        self._handle(json.loads(text))
            except (WebSocketException, OSError, ValueError) as exc:
                if not self._quit.is_set():
                    log.warning("telemetry connection lost (%s); reconnecting", exc)
            finally:
                self._ws = None
                self._connected.clear()
            self._quit.wait(0.5)

    def _handle(self, msg: dict[str, Any]) -> None:
        kind = msg.get("type")
        if kind == "joints":
            with self._lock:
                progress = self._snap.progress if msg.get("moving") else None
                self._snap = TelemetrySnapshot(
                    positions=dict(msg["positions"]), state=str(msg.get("state")),
                    moving=bool(msg.get("moving")), estop_latched=bool(msg.get("estop_latched")),
                    fault=msg.get("fault"), progress=progress, received=time.monotonic())
            self._connected.set()
            self._fresh.set()
        elif kind == "progress":
            with self._lock:
                self._snap = TelemetrySnapshot(**{**self._snap.__dict__, "progress": msg})
        elif kind == "event" and self._on_event is not None:
            try:
                self._on_event(msg)
            except Exception:  # a broken listener must not end the feed
                log.exception("telemetry event listener failed")
