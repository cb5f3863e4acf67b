"""The 3D view's camera: Top, Side and Perspective views, and a camera that survives a reload
(issue 13 defect 7).

Each browser has its own camera (viser's per-client camera). The console keeps the camera of
each browser in that browser's localStorage (viser's ``client.local_storage``; the key is
:data:`STORAGE_KEY`), written a moment after the camera stops moving, and puts it back when
the page connects again: a reload, or the same browser profile opening the console later.
A stored camera that is not a valid one (not JSON, wrong shape, not finite, a zero view
distance) is ignored with a log line, and the browser gets the default view.

The views frame the workspace of the three arms: the columns at x 0-0.1 m, y -0.45..0.45 m,
each arm reaching 0.6 m, the arms' plane at about 0.75 m. The default (Perspective) view
shows all three arms, so one pixel there is some 4 mm at the target: the gizmo's drags are
scaled 1:4 onto the target (app.console.gizmo_drag).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import viser

log = logging.getLogger(__name__)

STORAGE_KEY = "mandible-console-camera"
"""localStorage key of the browser's camera."""
SAVE_AFTER_S = 0.4
"""A camera is stored this long after its last change [s] (an orbit sends tens a second)."""
RESTORE_TIMEOUT_S = 5.0
"""How long the console waits for a browser's stored camera [s]."""
FOV_RAD = math.radians(75.0)
"""Vertical field of view of every view [rad] (viser's default: the portrait 3D view between
the panels needs its width)."""
WORKSPACE_CENTRE_M = (0.30, 0.0, 0.55)
"""The point the views look at, robot frame [m]."""


@dataclass(frozen=True)
class CameraView:
    """A camera pose: where it is and what it looks at, robot frame [m], and its up axis."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def to_json(self) -> str:
        """The view as stored in the browser."""
        return json.dumps({"position": self.position, "look_at": self.look_at, "up": self.up})

    @staticmethod
    def from_json(text: str) -> CameraView:
        """A view from :meth:`to_json`'s text.

        Raises:
            ValueError: not a valid view (the message says what is wrong).
        """
        try:
            data = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"a stored camera must be JSON: {exc}") from None
        if not isinstance(data, Mapping):
            raise ValueError("a stored camera must be a JSON object")
        vec: dict[str, tuple[float, float, float]] = {}
        for key in ("position", "look_at", "up"):
            try:
                v = np.asarray(data[key], dtype=float)
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"a stored camera needs '{key}' as three numbers") from None
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"a stored camera's '{key}' must be three finite numbers")
            vec[key] = (float(v[0]), float(v[1]), float(v[2]))
        view = np.subtract(vec["look_at"], vec["position"])
        if float(np.linalg.norm(view)) < 1e-6:
            raise ValueError("a stored camera looks at its own position")
        if float(np.linalg.norm(vec["up"])) < 1e-6:
            raise ValueError("a stored camera's 'up' is zero")
        return CameraView(vec["position"], vec["look_at"], vec["up"])


def _at(offset: tuple[float, float, float]) -> CameraView:
    c = WORKSPACE_CENTRE_M
    return CameraView((c[0] + offset[0], c[1] + offset[1], c[2] + offset[2]), c)


VIEWS: dict[str, CameraView] = {
    # Straight down (a hair behind, so +x, the arms' reach, is up on the screen): the
    # planned motion is planar, and this is its plane.
    "Top": _at((-0.002, 0.0, 2.0)),
    # From the right side (-y), level with the arms: heights and the lift.
    "Side": _at((0.0, -2.0, 0.25)),
    "Perspective": _at((1.25, -1.35, 0.90)),
}
"""The view buttons, by label."""
DEFAULT_VIEW = "Perspective"


def apply_view(camera: viser.CameraHandle, view: CameraView) -> None:
    """Move a browser's camera to ``view`` (up first: the orientation follows from all
    three)."""
    camera.fov = FOV_RAD
    camera.up_direction = view.up
    camera.position = view.position
    camera.look_at = view.look_at


def view_of(camera: viser.CameraHandle) -> CameraView:
    """The view a browser's camera shows now."""
    p, t, u = (tuple(float(x) for x in np.asarray(v, dtype=float))
               for v in (camera.position, camera.look_at, camera.up_direction))
    return CameraView(p, t, u)  # type: ignore[arg-type]


class CameraMemory:
    """Each browser's camera, kept in its localStorage and put back when it connects.

    One thread stores the cameras that have been still for :data:`SAVE_AFTER_S` (an orbit
    sends tens of camera updates a second; each is only noted).

    Args:
        server: The viser server.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._lock = threading.Lock()
        self._due: dict[int, tuple[float, viser.ClientHandle]] = {}  # id -> (changed at, client)
        self._ready: set[int] = set()  # clients whose camera is restored: store theirs now
        self._quit = threading.Event()
        threading.Thread(target=self._store_loop, name="camera-store", daemon=True).start()

    def close(self) -> None:
        """Stop storing."""
        self._quit.set()

    def attach(self, client: viser.ClientHandle) -> None:
        """Restore ``client``'s stored camera (on a thread of its own: the browser answers
        over the WebSocket) and store its camera from then on."""
        client.camera.on_update(lambda cam: self._changed(client))
        threading.Thread(target=self._restore, args=(client,), daemon=True,
                         name=f"camera-restore-{client.client_id}").start()

    def forget(self, client_id: int) -> None:
        """The browser left: no more stores for it."""
        with self._lock:
            self._ready.discard(client_id)
            self._due.pop(client_id, None)

    def show(self, client: viser.ClientHandle, name: str) -> None:
        """Move ``client``'s camera to the view ``name`` (a key of :data:`VIEWS`).

        Raises:
            ValueError: an unknown view.
        """
        if name not in VIEWS:
            raise ValueError(f"unknown view {name!r}; the views are {', '.join(VIEWS)}")
        apply_view(client.camera, VIEWS[name])

    def _restore(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        try:
            text = client.local_storage.get_item(STORAGE_KEY, timeout=RESTORE_TIMEOUT_S)
        except (RuntimeError, TimeoutError) as exc:
            log.info("browser %d: no stored camera (%s)", cid, exc)
            text = None
        view: CameraView | None = None
        if text:
            try:
                view = CameraView.from_json(text)
            except ValueError as exc:
                log.warning("browser %d: stored camera ignored: %s", cid, exc)
        try:
            apply_view(client.camera, view or VIEWS[DEFAULT_VIEW])
        except Exception as exc:  # a browser gone meanwhile: nothing to restore
            log.info("browser %d: camera not restored (%s)", cid, exc)
            return
        with self._lock:
            self._ready.add(cid)

    def _changed(self, client: viser.ClientHandle) -> None:
        with self._lock:
            if client.client_id in self._ready:  # not the initial camera before the stored one
                self._due[client.client_id] = (time.monotonic(), client)

    def _store_loop(self) -> None:
        while not self._quit.wait(SAVE_AFTER_S / 4.0):
            now = time.monotonic()
            with self._lock:
                still = [c for cid, (t, c) in self._due.items() if now - t >= SAVE_AFTER_S]
                for c in still:
                    self._due.pop(c.client_id, None)
            for c in still:
                try:
                    c.local_storage.set_item(STORAGE_KEY, view_of(c.camera).to_json())
                except Exception as exc:  # a browser gone meanwhile
                    log.debug("browser %d: camera not stored (%s)", c.client_id, exc)


VIEW_PANEL_X_PX = -10.0
VIEW_PANEL_Y_PX = -10.0
"""The view buttons' gap from the 3D view's right and bottom edges [CSS px]."""
VIEW_PANEL_WIDTH_PX = 225.0
"""Narrow enough to sit beside the safety bar (bottom-left) in a 480 px wide 3D view."""


def add_view_buttons(gui: viser.GuiApi, memory: CameraMemory) -> viser.GuiButtonGroupHandle:
    """Top / Side / Perspective buttons in a small panel at the 3D view's bottom-right corner;
    each moves the camera of the browser that pressed it (any browser: it commands nothing)."""
    panel = gui.add_panel()
    with panel.add_tab("3D view", icon=viser.Icon.CAMERA):
        buttons = gui.add_button_group("View", tuple(VIEWS))
    panel.float(x=VIEW_PANEL_X_PX, y=VIEW_PANEL_Y_PX, width=VIEW_PANEL_WIDTH_PX)

    def pressed(ev: viser.GuiEvent) -> None:
        if ev.client is None:
            return
        try:
            memory.show(ev.client, str(buttons.value))
        except ValueError as exc:  # a raw client sending a made-up view
            ev.client.add_notification("Unknown view", str(exc), color="yellow",
                                       auto_close_seconds=8.0)
    buttons.on_click(pressed)
    return buttons
