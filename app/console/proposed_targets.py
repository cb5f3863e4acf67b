"""Proposed targets: the poses the navigation system (OpenIGTLink, app.igtl) or a planning
tool proposed to the service (GET /api/targets), shown for the surgeon to adopt (issue 17).

A proposal never moves the robot, and never moves the console's target by itself: it is
listed in the Motion tab and drawn in 3D (an amber frame with its name), and a notification
tells every browser it came. *Adopt proposed target* (the browser in control only, no
motion running) makes it the target: the arm it is for is selected, the gizmo and the
inputs go to its pose, and the surgeon plans, previews, approves and executes as for any
other target.

The list is read from the service every :data:`POLL_S` seconds; a service that does not
answer leaves the list as it was (the panel says so).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
import viser

from app.console.gui_values import set_value
from app.console.pose_target import PoseTarget, md_escape
from app.console.service_client import ConsoleServiceError, ServiceClient, ServiceRefused

log = logging.getLogger(__name__)

POLL_S = 1.0
"""How often the proposals are read from the service [s]."""
NONE = "(none)"
MARKER_COLOUR = (1.0, 0.65, 0.0)
"""The proposals' colour in 3D (amber)."""


class TargetHost(Protocol):
    """What the proposals use of app.console.console.OperatorConsole."""

    server: viser.ViserServer
    service: ServiceClient
    lease: dict[str, Any] | None
    _state_lock: Any
    _accepted: dict[int, Any]

    def _command(self, ev: viser.GuiEvent, fn: Callable[[int], None]) -> None: ...
    def _guard_input(self, ev: Any, then: Callable[[], None]) -> None: ...
    def _notify(self, client: viser.ClientHandle | None, title: str, body: str,
                colour: str = "red", everyone: bool = False) -> None: ...
    def select_arm(self, arm: str) -> None: ...
    def set_target_pose(self, pose: PoseTarget) -> None: ...


def label_of(target: dict[str, Any]) -> str:
    """The dropdown's name of a proposal: its arm, its step, who proposed it (one proposal is
    kept per arm and step, so the name is unique)."""
    step = f" step {target['step']}" if target.get("step") else ""
    return f"{target['arm']} arm{step} ({target['source']})"


def pose_of(target: dict[str, Any]) -> PoseTarget:
    """The proposal's tool pose (its pose goal: position [m], roll/pitch/yaw [deg]).

    Raises:
        ValueError: a goal that is not a position and three angles (the message says which).
    """
    goal = target.get("goal") or {}
    try:
        position = np.asarray(goal["position_m"], dtype=float)
        rpy_deg = np.asarray(goal["rpy_deg"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ValueError("a proposed target needs goal.position_m and goal.rpy_deg") from None
    if position.shape != (3,) or not np.isfinite(position).all():
        raise ValueError("a proposed target's position must be three finite numbers [m]")
    return PoseTarget.from_rpy(position.tolist(), np.radians(rpy_deg).tolist())


def describe(target: dict[str, Any]) -> str:
    """The proposal for the panel (markdown): where, turned how, from whom, when [mm, deg]."""
    goal = target["goal"]
    x, y, z = (v * 1e3 for v in goal["position_m"])
    r, p, w = goal["rpy_deg"]
    frame = (f", image frame through the registration ({md_escape(target['registration'])})"
             if target.get("frame") == "image" else "")
    when = str(target.get("received_at", ""))[11:19]
    return (f"**{md_escape(label_of(target))}** at ({x:.1f}, {y:.1f}, {z:.1f}) mm, "
            f"roll/pitch/yaw ({r:.1f}, {p:.1f}, {w:.1f}) deg{frame}; received {when} UTC. "
            "Not the target until adopted; nothing moves by itself.")


class ProposedTargets:
    """The proposals' panel section and 3D frames (build it inside the Motion tab).

    Args:
        host: The console.
    """

    def __init__(self, host: TargetHost) -> None:
        self.host = host
        gui = host.server.gui
        self.folder = gui.add_folder("Proposed targets (navigation)")
        with self.folder:
            self.md = gui.add_markdown("No proposed targets.")
            self.choice = gui.add_dropdown("Proposed target", (NONE,), initial_value=NONE,
                                           visible=False)
            self.adopt_btn = gui.add_button("Adopt proposed target", icon=viser.Icon.TARGET,
                                            visible=False)
        host._accepted[id(self.choice)] = NONE
        self.choice.on_update(lambda ev: host._guard_input(ev, self._show_selected))
        self.adopt_btn.on_click(lambda ev: host._command(ev, self._do_adopt))
        self._lock = threading.Lock()
        self._targets: dict[str, dict[str, Any]] = {}  # label -> GET /api/targets entry
        self._frames: list[Any] = []
        self._unreachable = False

    # -- reading --------------------------------------------------------------------------------
    def loop(self, quit_event: threading.Event) -> None:
        """Read the proposals until ``quit_event`` is set (the console's thread)."""
        while not quit_event.is_set():
            try:
                self.refresh()
            except Exception:  # the loop must keep running; details in the log
                log.exception("proposed targets update failed")
            quit_event.wait(POLL_S)

    def refresh(self) -> None:
        """Read the proposals once and show what changed."""
        try:
            targets = self.host.service.targets()
        except ConsoleServiceError as exc:
            if not self._unreachable:
                self._unreachable = True
                self.md.content = f"Proposed targets unavailable: {md_escape(str(exc))}"
            return
        self._unreachable = False
        self.show(targets)

    def show(self, targets: Sequence[dict[str, Any]]) -> None:
        """Show ``targets`` (GET /api/targets entries): the list, the 3D frames, and a
        notification for each new or changed one."""
        new = {label_of(t): t for t in targets}
        with self._lock:
            old = self._targets
            if {k: v["id"] for k, v in new.items()} == {k: v["id"] for k, v in old.items()}:
                return
            self._targets = new
        fresh = [t for k, t in new.items() if k not in old or old[k]["id"] != t["id"]]
        for t in fresh:
            self.host._notify(None, "Target proposed",
                              f"{label_of(t)}: see Proposed targets in the Motion tab; it is "
                              "not the target until the surgeon adopts it", "blue",
                              everyone=True)
        labels = tuple(new) or (NONE,)
        want = label_of(fresh[-1]) if fresh else str(self.choice.value)
        value = want if want in labels else labels[-1]
        self.choice.options = labels
        set_value(self.choice, value)
        self.host._accepted[id(self.choice)] = value
        self.choice.visible = self.adopt_btn.visible = bool(new)
        self._show_selected()
        self._draw(list(new.values()))

    def _show_selected(self) -> None:
        with self._lock:
            t = self._targets.get(str(self.choice.value))
            n = len(self._targets)
        if t is None:
            self.md.content = "No proposed targets."
            return
        more = f"  \n{n} proposals; pick one above to adopt it." if n > 1 else ""
        self.md.content = describe(t) + more

    def _draw(self, targets: Sequence[dict[str, Any]]) -> None:
        scene = self.host.server.scene
        for h in self._frames:
            h.remove()
        self._frames = []
        for k, t in enumerate(targets):
            try:
                pose = pose_of(t)
            except ValueError as exc:
                log.warning("proposed target %s not drawn: %s", t.get("id"), exc)
                continue
            frame = scene.add_frame(f"/proposed/{k}", axes_length=0.06, axes_radius=0.004,
                                    origin_radius=0.012, origin_color=MARKER_COLOUR,
                                    position=np.asarray(pose.position, dtype=float),
                                    wxyz=np.asarray(pose.wxyz, dtype=float))
            scene.add_label(f"/proposed/{k}/name", f"proposed: {label_of(t)}",
                            position=(0.0, 0.0, 0.04))
            self._frames.append(frame)

    # -- adopting -------------------------------------------------------------------------------
    def selected(self) -> dict[str, Any] | None:
        """The proposal the dropdown names, or None."""
        with self._lock:
            return self._targets.get(str(self.choice.value))

    def _do_adopt(self, cid: int) -> None:
        t = self.selected()
        if t is None:
            raise ServiceRefused(0, "no_target", "no proposed target to adopt")
        with self.host._state_lock:
            if self.host.lease is not None:
                raise ServiceRefused(0, "motion_running",
                                     "a motion is running: adopt the target after it")
        try:
            pose = pose_of(t)
        except ValueError as exc:
            raise ServiceRefused(0, "invalid_target", str(exc)) from None
        self.host.select_arm(str(t["arm"]))
        self.host.set_target_pose(pose)
        x, y, z = (v * 1e3 for v in pose.position)
        client = self.host.server.get_clients().get(cid)
        self.host._notify(client, "Proposed target adopted",
                          f"{label_of(t)} is the target ({x:.1f}, {y:.1f}, {z:.1f}) mm: plan, "
                          f"preview, approve and execute it", "green")
        log.info("proposed target %s adopted (rpy %s deg)", t["id"],
                 [round(math.degrees(a), 2) for a in pose.rpy])
