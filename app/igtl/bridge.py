"""The OpenIGTLink server and its link to the motion service.

One asyncio loop serves every OpenIGTLink client (at most ``max_clients``), follows the
service's telemetry WebSocket for the joints and the state, and talks to the service over
HTTP with its token:

- received targets become proposed targets (``POST /api/targets``); received fiducial pairs a
  registration (``POST /api/registration``). Neither moves the robot: the surgeon plans,
  previews, approves and executes in the console as for any target. A refusal (an unknown
  device, a bad message, a registration above its error limits) is logged with the reason and
  changes nothing.
- every ``1 / rate_hz`` each tool's pose (URDF FK of the telemetry's joints, the passive joints
  as the service reports them), stamped with the time its joints arrived, and the state are
  sent to every client. A client that does not keep up (more than :data:`MAX_BUFFERED_BYTES`
  unsent) misses samples; it never delays the others.
- without telemetry (before its first sample, or none for :data:`STALE_AFTER_S`) no tool pose
  is sent: a navigation system must not draw a tool where the robot may not be. RobotState
  then says ``UNKNOWN``, ``moving`` null and why in ``fault``.

A client whose stream cannot be trusted (a body size above the limit, a stalled body) is
disconnected; a malformed message is skipped and logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
import warnings
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
import websockets
from pyigtl.messages import PointMessage, StringMessage, TransformMessage
from scipy.spatial.transform import Rotation

from app.igtl import devices
from app.igtl.wire import HEADER_BYTES, StreamBroken, WireError, decode, parse_header
from robot_description.kinematics import arm_forward_kinematics, tool_link
from robot_description.parameters import RobotParams, load_parameters

log = logging.getLogger(__name__)

MAX_BUFFERED_BYTES = 256 * 1024
"""Unsent bytes above which a client misses the next samples."""
BODY_TIMEOUT_S = 5.0
"""Longest wait for the rest of a message once its first byte has arrived [s]."""
STALE_AFTER_S = 0.5
"""Telemetry (60 Hz) older than this counts as lost: no tool poses are sent [s]."""
MM = 1e-3
ROTATION_TOL = 1e-4
"""How far from orthonormal a received rotation may be (float32 on the wire is ~1e-7)."""


@dataclass(frozen=True)
class IgtlOptions:
    """How the OpenIGTLink side runs.

    Attributes:
        host: Interface to bind (127.0.0.1 unless configured).
        port: TCP port (0: any free one; see IgtlBridge.port).
        rate_hz: Tool poses and state sent per second.
        max_clients: Connections served at once (more are closed at once).
    """

    host: str = "127.0.0.1"
    port: int = 18944
    rate_hz: float = 20.0
    max_clients: int = 8


class IgtlBridge:
    """OpenIGTLink server for one motion service.

    Args:
        service_url: ``http://host:port`` of the service.
        token: Its bearer token (targets and registrations are commands).
        options: See IgtlOptions.
    """

    def __init__(self, service_url: str, token: str, options: IgtlOptions | None = None,
                 params: RobotParams | None = None) -> None:
        self.service_url = service_url.rstrip("/")
        self.options = options or IgtlOptions()
        self._token = token
        self._params = params or load_parameters()
        self._writers: set[asyncio.StreamWriter] = set()
        self._joints: dict[str, float] = {}
        self._joints_at: tuple[float, float] | None = None  # (monotonic, wall) of their arrival
        self._passive: dict[str, float] = {}
        self._state: dict[str, Any] = {"state": "UNKNOWN", "moving": None,
                                       "fault": "no telemetry from the motion service yet"}
        self._fiducials: dict[str, PointMessage] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._failed: BaseException | None = None
        self.port = self.options.port
        self.stats = {"received": 0, "refused": 0, "sent": 0, "skipped_slow": 0}

    # -- running ------------------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0) -> None:
        """Serve from a thread of its own; returns once listening.

        Raises:
            RuntimeError: the server did not come up (the message says why).
        """
        self._thread = threading.Thread(target=self._run_thread, name="igtl", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self._failed is not None:
            raise RuntimeError(f"the OpenIGTLink server did not start: {self._failed}")

    def _run_thread(self) -> None:
        try:
            asyncio.run(self.serve())
        except BaseException as exc:  # reported to start()
            self._failed = exc
            self._ready.set()

    def stop(self) -> None:
        """Stop serving and wait for the thread."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    async def serve(self) -> None:
        """Serve until stop()."""
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        headers = {"Authorization": f"Bearer {self._token}", "X-Client": "igtl"}
        async with httpx.AsyncClient(base_url=self.service_url, headers=headers,
                                     timeout=10.0) as http:
            self._http = http
            st = (await http.get("/api/state")).json()
            self._passive = {k: float(v) for k, v in st.get("passive", {}).items()}
            self._joints = {k: float(v) for k, v in st["positions"].items()}
            server = await asyncio.start_server(self._client, self.options.host,
                                                self.options.port)
            self.port = server.sockets[0].getsockname()[1]
            log.info("OpenIGTLink server on %s:%d", self.options.host, self.port)
            tasks = [asyncio.create_task(self._telemetry()),
                     asyncio.create_task(self._broadcast())]
            self._ready.set()
            try:
                await self._stop.wait()
            finally:
                server.close()
                for t in tasks:
                    t.cancel()
                for w in list(self._writers):
                    w.close()
                await asyncio.gather(*tasks, return_exceptions=True)

    # -- the service ----------------------------------------------------------------------------
    async def _telemetry(self) -> None:
        ws_url = "ws" + self.service_url.removeprefix("http") + "/api/telemetry"
        while True:
            try:
                async with websockets.connect(ws_url, additional_headers={"X-Client": "igtl"},
                                              open_timeout=10) as ws:
                    async for raw in ws:
                        msg = json.loads(raw)
                        if msg.get("type") == "joints":
                            self._joints = {k: float(v) for k, v in msg["positions"].items()}
                            self._joints_at = (time.monotonic(), time.time())
                            self._state = {"state": msg.get("state"),
                                           "moving": bool(msg.get("moving")),
                                           "fault": msg.get("fault")}
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # the service restarting: try again shortly
                log.warning("OpenIGTLink: telemetry lost (%s); reconnecting", exc)
                await asyncio.sleep(1.0)

    async def _post(self, path: str, body: dict[str, Any], what: str) -> None:
        try:
            r = await self._http.post(path, json=body)
        except httpx.HTTPError as exc:
            self.stats["refused"] += 1
            log.warning("OpenIGTLink: %s not delivered: %s", what, exc)
            return
        if r.status_code >= 300:
            self.stats["refused"] += 1
            try:
                detail = r.json().get("detail")
            except ValueError:
                detail = r.text[:200]
            log.warning("OpenIGTLink: %s refused by the service (%d): %s", what,
                        r.status_code, detail)
        else:
            log.info("OpenIGTLink: %s accepted", what)

    # -- clients --------------------------------------------------------------------------------
    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        if len(self._writers) >= self.options.max_clients:
            log.warning("OpenIGTLink: %s refused: %d clients already", peer, len(self._writers))
            writer.close()
            return
        self._writers.add(writer)
        try:
            while True:
                # Idle between messages for as long as the navigation system likes, but a
                # header once begun must arrive whole: a client (or page) that sends a few
                # bytes and goes silent would hold one of the max_clients slots for ever.
                first = await reader.readexactly(1)
                raw_header = first + await asyncio.wait_for(
                    reader.readexactly(HEADER_BYTES - 1), BODY_TIMEOUT_S)
                header = parse_header(raw_header)
                body = await asyncio.wait_for(reader.readexactly(header.body_size),
                                              BODY_TIMEOUT_S)
                try:
                    self._handle(decode(header, raw_header, body))
                except WireError as exc:
                    self.stats["refused"] += 1
                    log.warning("OpenIGTLink: %s: message skipped: %s", peer, exc)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        except (StreamBroken, TimeoutError) as exc:
            log.warning("OpenIGTLink: %s disconnected: %s", peer,
                        str(exc) or f"message incomplete after {BODY_TIMEOUT_S:g} s")
        except Exception:  # never let one client end the server
            log.exception("OpenIGTLink: %s failed", peer)
        finally:
            self._writers.discard(writer)
            writer.close()

    def _handle(self, message: Any) -> None:
        self.stats["received"] += 1
        name = message.device_name
        if isinstance(message, TransformMessage):
            target = devices.target_device(name)
            if target is None:
                self.stats["refused"] += 1
                log.warning("OpenIGTLink: TRANSFORM %r is not a target device (Target_<Arm>"
                            "[_<step>] or RobotTarget_<Arm>[_<step>]); ignored", name)
                return
            self._propose(target, np.asarray(message.matrix, dtype=float), name)
        elif isinstance(message, PointMessage):
            if name not in (devices.IMAGE_FIDUCIALS, devices.ROBOT_FIDUCIALS):
                self.stats["refused"] += 1
                log.warning("OpenIGTLink: POINT %r is not a fiducial list (%s or %s); ignored",
                            name, devices.IMAGE_FIDUCIALS, devices.ROBOT_FIDUCIALS)
                return
            self._fiducials[name] = message
            self._maybe_register()
        else:
            self.stats["refused"] += 1
            log.warning("OpenIGTLink: %s %r is not used; ignored", message.message_type, name)

    def _propose(self, target: devices.TargetDevice, matrix_mm: np.ndarray, name: str) -> None:
        if matrix_mm.shape != (4, 4) or not np.isfinite(matrix_mm).all():
            self.stats["refused"] += 1
            log.warning("OpenIGTLink: %s is not a finite 4x4 transform; ignored", name)
            return
        pose = matrix_mm.copy()
        pose[:3, 3] *= MM
        R = pose[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL) or np.linalg.det(R) <= 0:
            self.stats["refused"] += 1
            log.warning("OpenIGTLink: %s: its rotation is not a rotation (not orthonormal "
                        "with det +1); ignored", name)
            return
        u, _, vt = np.linalg.svd(R)  # float32 on the wire: round to the nearest rotation
        R = u @ vt
        with warnings.catch_warnings():  # at pitch +-90 deg (tools down) any split is exact
            warnings.simplefilter("ignore", UserWarning)
            rpy = Rotation.from_matrix(R).as_euler("xyz", degrees=True)
        body = {"arm": target.arm, "step": target.step, "frame": target.frame,
                "position_m": [float(v) for v in pose[:3, 3]],
                "rpy_deg": [float(v) for v in rpy], "source": f"igtl:{name}"}
        asyncio.get_running_loop().create_task(self._post("/api/targets", body,
                                                          f"target {name}"))

    def _maybe_register(self) -> None:
        image = self._fiducials.get(devices.IMAGE_FIDUCIALS)
        robot = self._fiducials.get(devices.ROBOT_FIDUCIALS)
        if image is None or robot is None:
            return
        pi, pr = _points_mm(image), _points_mm(robot)
        if pi is None or pr is None or len(pi) != len(pr):
            self.stats["refused"] += 1
            log.warning("OpenIGTLink: fiducial lists of %s and %s points do not pair; waiting "
                        "for matching lists", None if pi is None else len(pi),
                        None if pr is None else len(pr))
            return
        names_i, names_r = _names(image), _names(robot)
        if names_i and names_r and sorted(names_i) == sorted(names_r):
            order = [names_r.index(n) for n in names_i]
            pr = pr[order]
        names = names_i or None
        self._fiducials.clear()  # one registration per pair of lists
        body = {"image_m": (pi * MM).tolist(), "robot_m": (pr * MM).tolist(), "names": names}
        asyncio.get_running_loop().create_task(self._post("/api/registration", body,
                                                          f"registration ({len(pi)} fiducials)"))

    # -- sending --------------------------------------------------------------------------------
    def tool_poses_m(self) -> dict[str, np.ndarray]:
        """Arm -> (4, 4) tool pose in the robot frame [m] at the latest telemetry."""
        values = {**self._passive, **self._joints}
        out = {}
        for arm in devices.ARMS:
            mine = {k: v for k, v in values.items() if k.startswith(f"{arm}_")}
            out[arm] = arm_forward_kinematics(self._params, arm, mine)[tool_link(arm)]
        return out

    def _messages(self) -> list[bytes]:
        now = time.time()
        out = []
        at = self._joints_at
        age = None if at is None else time.monotonic() - at[0]
        if age is None or age > STALE_AFTER_S:
            why = ("no telemetry from the motion service yet" if age is None else
                   f"no telemetry from the motion service for {age:.1f} s")
            state: dict[str, Any] = {"state": "UNKNOWN", "moving": None, "fault": why}
            return [StringMessage(json.dumps(state), timestamp=now,
                                  device_name=devices.STATE_DEVICE).pack()]
        assert at is not None
        for arm, T in self.tool_poses_m().items():
            M = np.array(T, dtype=float)
            M[:3, 3] /= MM
            out.append(TransformMessage(M, timestamp=at[1],
                                        device_name=devices.TOOL_DEVICES[arm]).pack())
        out.append(StringMessage(json.dumps(self._state), timestamp=now,
                                 device_name=devices.STATE_DEVICE).pack())
        return out

    async def _broadcast(self) -> None:
        period = 1.0 / self.options.rate_hz
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self._writers:
                continue
            try:
                data = b"".join(self._messages())
            except Exception:
                log.exception("OpenIGTLink: poses could not be computed")
                continue
            for w in list(self._writers):
                if w.transport.get_write_buffer_size() > MAX_BUFFERED_BYTES:
                    self.stats["skipped_slow"] += 1
                    continue
                w.write(data)
                self.stats["sent"] += 1


def _points_mm(message: PointMessage) -> np.ndarray | None:
    try:
        p = np.asarray(message.positions, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        return None
    return p if np.isfinite(p).all() else None


def _names(message: PointMessage) -> list[str]:
    names = message.names
    if not names or not isinstance(names, list | tuple):
        return []
    names = [str(n) for n in names]
    return names if len(set(names)) == len(names) else []
