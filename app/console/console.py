"""OperatorConsole: the viser console wired to the motion service.

What the operator does: take control, pick the arm (default the middle arm, which carries the
implant), drag or turn the target gizmo at its tool (or type the pose: x, y, z [mm], roll,
pitch, yaw [deg]), pick the elbow branch (auto, up, down), look at the ghost (the complete IK
configuration, all six joints) and the C-space heatmap, press Plan, look at the preview (3D
trace, scrubbed ghost, path on the map, joint plot, stats), press Approve and confirm the
summary, press Execute, watch the progress.
STOP and E-STOP are always there, for every browser, in the safety bar with the robot's
state and who holds control (app.console.safety_bar: it floats over the 3D view, outside the
panel's scroll); Plan, Play preview, Approve, Execute and the progress are one card at the top
of the Motion tab (app.console.stepper). The 3D view has Top, Side and Perspective views and
each browser's camera survives a reload (app.console.camera_views); the gizmo's drags are
scaled 1:4 onto the target (app.console.gizmo_drag). Targets proposed to the service (the
navigation system over OpenIGTLink) are listed and drawn, and become the target only when
the surgeon adopts one (app.console.proposed_targets).

Safety rules kept here (the service enforces them again):

* Only logged-in browsers reach the console at all (app.console.access: login token, session
  cookie, Host and Origin checks inside viser's server); each is an operator by name.
* Only the browser that holds control commands (ControlArbiter.check in every command callback;
  a raw client can trigger a disabled button). STOP and E-STOP are accepted from anyone
  logged in. Control passes by release, by a request the holder grants, or after the holder's
  presence has been gone for ``handover_after_s`` with a request waiting.
* Commands go to the service with the operator's own token when they logged in with a named
  one, so the service's audit log records the person and the browser.
* Plan, Approve and Execute run one at a time (viser runs callbacks concurrently: a double click
  must not plan twice): a non-blocking command lock answers "busy".
* Approve sends exactly the previewed plan's hash; any change of target, arm, speed, zones or
  of the robot makes the service refuse it as stale, and the console shows why.
* The execution lease is renewed only while the controlling browser is present
  (BrowserPresence); when it leaves, the console stops renewing and commands a stop, and the
  service's lease watchdog stops the motion anyway if the console itself dies.
* Every refusal or error reaches the operator as a notification; nothing is dropped silently.

Threads: viser's callback pool (commands, inputs), a display thread showing each telemetry
sample as it arrives, at most 20 times a second (robot pose, state, progress, executed
trace), a lease keeper, and a heatmap thread woken on every change.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import viser

from app.console.access import AccessConfig, ConsoleAccess, Operator, login_url
from app.console.camera_views import (
    DEFAULT_VIEW,
    FOV_RAD,
    VIEWS,
    CameraMemory,
    add_view_buttons,
)
from app.console.control import BrowserPresence, ControlArbiter, NotInControl
from app.console.gizmo_drag import GIZMO_PX, ScaledDrag
from app.console.gui_values import set_value
from app.console.heatmap import HeatmapCache, render
from app.console.joint_plot import (
    PLOT_LEGEND,
    PLOT_PADDING_PX,
    PLOT_SCALES_EMPTY,
    plot_frame,
    plot_series,
)
from app.console.pose_target import (
    LADDER_M,
    PoseAssessment,
    PoseTarget,
    assess_pose,
    describe_assessment,
    trajectory_si,
)
from app.console.procedure_panel import EXAMPLE_PLANS, ProcedurePanel
from app.console.proposed_targets import ProposedTargets
from app.console.robot_scene import RobotScene
from app.console.safety_bar import SafetyBar
from app.console.search_footprint import MapFootprint
from app.console.service_client import (
    ConsoleServiceError,
    ServiceClient,
    ServiceRefused,
    TelemetryFeed,
)
from app.console.stepper import MotionStepper
from app.console.viser_guard import live_connection
from app.console.zone_names import ZoneNames
from app.core.access import bind_name
from robot_description.kinematics import forward_kinematics, tool_link
from robot_description.parameters import ARM_NAMES, RobotParams, load_parameters
from robot_description.position_ik import solve_tool_position, tool_position
from robot_description.registration import RegistrationLimits
from robot_description.zones import Zone

log = logging.getLogger(__name__)


def _mm3(v_m: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Three lengths [m] as the zone inputs show them: mm, to 0.1 mm."""
    x, y, z = (round(float(c) * 1e3, 1) for c in v_m)
    return x, y, z


def _md_escape(text: str) -> str:
    """``text`` shown literally in viser's markdown (names may hold ``_`` or ``.``)."""
    return "".join(f"\\{c}" if c in "\\`*_{}[]()#+-.!|<>~" else c for c in text)


ELBOW_CHOICES = {"auto": "auto", "up": "elbow_up", "down": "elbow_down"}
"""The Elbow dropdown's entries -> the plan request's ``elbow``."""


def _moves_text(params: RobotParams, arm: str, pv: PlanPreview) -> str:
    """The joints a previewed plan moves, from -> to (mm for the lift, deg otherwise)."""
    if not pv.joints:
        return (f"J2 and J3 from ({math.degrees(pv.q[0, 0]):.1f}, "
                f"{math.degrees(pv.q[0, 1]):.1f}) deg to ({math.degrees(pv.q[-1, 0]):.1f}, "
                f"{math.degrees(pv.q[-1, 1]):.1f}) deg")
    first, last = pv.joints[0], pv.joints[-1]
    parts = []
    for name in first:
        a, b = first[name], last[name]
        if abs(b - a) <= 1e-9:
            continue
        short = name.removeprefix(f"{arm}_").split("_")[0].upper()
        if params.arm(arm).joint(name).kind == "prismatic":
            parts.append(f"{short} {a * 1e3:.1f} -> {b * 1e3:.1f} mm")
        else:
            parts.append(f"{short} {math.degrees(a):.1f} -> {math.degrees(b):.1f} deg")
    return ", ".join(parts) or "nothing"


def _peak_deg_s(peaks: dict[str, float]) -> float:
    """The fastest revolute joint of a plan [deg/s] (the plan's ``peak_speeds``; the lift's is
    in m/s and left out)."""
    return max((v for n, v in peaks.items() if not n.endswith("_j1_lift")), default=0.0)


CLEARANCE_CHOICES = ("auto (largest of 20/10/5/2/0 mm)", "20 mm", "10 mm", "5 mm", "2 mm",
                     "0 mm")


def clearance_choices(envelope_mm: float) -> tuple[str, ...]:
    """The Clearance dropdown for a tracking envelope [mm]: the service refuses any margin
    below it, so the list ends at it (rounded up to 0.1 mm) and says so."""
    floor = math.ceil(envelope_mm * 10.0) / 10.0
    return (f"auto (largest of 20/10/5 mm, at least the envelope {floor:.1f} mm)",
            *(f"{m:g} mm" for m in (20.0, 10.0, 5.0, 2.0) if m > floor),
            f"{floor:.1f} mm (tracking envelope: the minimum)")


@dataclass(frozen=True)
class ConsoleOptions:
    """Options of the console.

    Attributes:
        host: Interface viser binds (loopback unless told otherwise).
        port: viser port (0: any free port; viser moves up when a port is busy, so read
            :attr:`OperatorConsole.port`).
        resolution_deg: Heatmap resolution [deg] (1 or 0.5 at the operator's choice).
        display_hz: Rate of the robot/status display updates [Hz].
        lease_renew_s: Lease renewal period [s] (the service's timeout is longer).
        presence_timeout_s: A controlling browser silent this long is gone [s].
        handover_after_s: A request for control passes when the holder has been silent
            (no presence) this long [s].
        heatmap_px: Heatmap image side [px].
        plans_dir: A directory of surgical plan files offered in the Procedure tab besides
            the examples (None: the examples only).
        registration: When the Procedure tab refuses a plan's fiducial registration.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    resolution_deg: float = 1.0
    display_hz: float = 20.0
    lease_renew_s: float = 0.15
    presence_timeout_s: float = 0.5
    handover_after_s: float = 10.0
    heatmap_px: int = 360
    plans_dir: Path | None = None
    registration: RegistrationLimits = field(default_factory=RegistrationLimits)


@dataclass(frozen=True)
class PlanPreview:
    """The plan on screen: the service's Plan plus its sampled trajectory."""

    plan: dict[str, Any]
    times: np.ndarray  # (K,) [s]
    q: np.ndarray  # (K, 2) J2, J3 [rad]
    joints: tuple[dict[str, float], ...] = ()  # (K,) the arm's joints per sample [m, rad]


class OperatorConsole:
    """The console: a viser server and its GUI, talking to the motion service.

    Args:
        service: HTTP client of the motion service.
        feed: Telemetry feed of the service (started by the console).
        options: Console options.
        params: Robot parameters (default: the packaged robot).
        access: Who may log in (default: a fresh random login token, see :attr:`login_url`).

    Raises:
        app.console.viser_guard.ViserHookMissing: the access check cannot be installed.
    """

    def __init__(self, service: ServiceClient, feed: TelemetryFeed,
                 options: ConsoleOptions | None = None, params: RobotParams | None = None,
                 access: ConsoleAccess | None = None) -> None:
        self.options = options or ConsoleOptions()
        self.params = params or load_parameters()
        self.service = service
        self.feed = feed
        self.access = access or ConsoleAccess(
            AccessConfig(login_token=secrets.token_urlsafe(32)), self.options.host)
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner regardless
            self.server = self.access.server(host=self.options.host, port=self.options.port,
                                             label="Mandible robot console", verbose=False)
        # No Share button: it would contact share.viser.studio (the OR network is closed).
        self.server.gui.configure_theme(titlebar_content=None, control_width="large",
                                        show_share_button=False, brand_color=(40, 110, 180))
        self.server.gui.main_panel.dock_right()
        self.control = ControlArbiter(on_change=self._control_changed, describe=self._who)
        self._operators: dict[int, Operator] = {}  # viser client id -> who logged in
        self._control_lock = threading.RLock()
        self.presence = BrowserPresence(self.server, timeout_s=self.options.presence_timeout_s)
        self.scene = RobotScene(self.server, self.params)
        self.heatmap = HeatmapCache()
        # The last search footprint fetched: (plan id, footprint or why there is none), and
        # the caption shown (heatmap thread only).
        self._footprint: tuple[str, MapFootprint | str] | None = None
        self._footprint_caption = ""
        self._cmd_lock = threading.Lock()
        self._assess_lock = threading.Lock()
        self._assessing = False  # an assessment runs (guarded by _assess_lock)
        self._assess_again = False  # the target changed meanwhile: judge it again
        self._state_lock = threading.RLock()
        self._quit = threading.Event()
        self._heat_wake = threading.Event()
        self._renew_wake = threading.Event()
        # (client id, lease id) to renew over HTTP
        self._renew_due: tuple[int | None, str] | None = None
        self.heatmap_latency_ms: list[float] = []
        self._heat_requested = 0.0
        # shared state (guarded by _state_lock)
        self.arm = "middle"
        self.target: np.ndarray | None = None  # (3,) the target tool point [m]
        self.target_pose: PoseTarget | None = None  # the target tool pose (position, rotation)
        self._gizmo_anchor: ScaledDrag | None = None  # where the gizmo's next drag starts
        self.assessment: PoseAssessment | None = None
        self.preview: PlanPreview | None = None
        self.approved_id: str | None = None
        self.lease: dict[str, Any] | None = None
        self.executed: list[tuple[float, float, float]] = []
        self._zones: list[dict[str, Any]] = []
        self.zone_names = ZoneNames()
        self._passive: dict[str, float] = {}
        self._client_gui: dict[int, dict[str, Any]] = {}
        self._build_gui()
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_disconnected)

    # =========================================================================================
    # life cycle
    # =========================================================================================
    @property
    def port(self) -> int:
        """The port viser actually bound."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The console's address (loopback when bound to every interface)."""
        host = bind_name(self.options.host) or "127.0.0.1"
        return f"http://{host}:{self.port}/"

    @property
    def login_url(self) -> str:
        """The address with the console's login token (``url`` when only named tokens log
        in)."""
        return login_url(self.url, self.access.config.login_token)

    def start(self) -> None:
        """Connect to the service and start the background threads."""
        st = self.service.state()
        self._passive = dict(st.get("passive", {}))
        envelopes = [e.get("total_mm", 0.0) for e in st.get("envelope_mm", {}).values()]
        if envelopes:  # the largest arm's at the reporting speed; a faster plan says its own
            choices = clearance_choices(max(envelopes))
            self.clear_dd.options = choices
            set_value(self.clear_dd, choices[0])
        self._zones = self.service.zones()
        self.feed.start()
        self.feed.wait_connected(5.0)
        self.presence.start()
        self._reset_target()
        self._show_zones()
        self._refresh_zone_list()
        for target in (self._display_loop, self._lease_loop, self._heatmap_loop,
                       self._http_renew_loop):
            threading.Thread(target=target, name=f"console-{target.__name__}",
                             daemon=True).start()
        threading.Thread(target=self.proposals.loop, args=(self._quit,),
                         name="console-proposed-targets", daemon=True).start()
        self._request_heatmap()

    def close(self) -> None:
        """Stop the threads, the feed and the viser server."""
        self._quit.set()
        self.cameras.close()
        self._heat_wake.set()
        self._renew_wake.set()
        self.presence.stop()
        self.feed.close()
        self.server.stop()

    # =========================================================================================
    # GUI
    # =========================================================================================
    def _build_gui(self) -> None:
        gui = self.server.gui
        self._accepted: dict[int, Any] = {}  # the accepted values of the shared inputs
        # The safety bar floats over the 3D view, outside the main panel's scroll: STOP,
        # E-STOP, the robot's state and who holds control never scroll away (defect 6).
        self.safety = SafetyBar(gui)
        self.stop_btn = self.safety.stop_btn
        self.estop_btn = self.safety.estop_btn
        self.reset_btn = self.safety.reset_btn
        self.control_md = self.safety.control_md
        self.stop_btn.on_click(lambda ev: self._safety(ev, "stop"))
        self.estop_btn.on_click(lambda ev: self._safety(ev, "estop"))
        self.reset_btn.on_click(self._on_reset)
        # Shared: who is here. Each browser's own buttons (take, request, release, grant,
        # refuse) are added to this folder per client.
        self.control_folder = gui.add_folder("Control")
        with self.control_folder:
            self.people_md = gui.add_markdown("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Motion", icon=viser.Icon.ROUTE):
            # Plan, preview, approve, execute and the progress first: one card on screen
            # without scrolling (defect 6); the target's inputs follow.
            self.stepper = MotionStepper(gui)
            st = self.stepper
            self.plan_btn, self.plan_md, self.scrub = st.plan_btn, st.plan_md, st.scrub
            self.play_btn, self.approve_btn = st.play_btn, st.approve_btn
            self.execute_btn, self.progress = st.execute_btn, st.progress
            # What the navigation system proposed (issue 17): shown, adopted only on request.
            self.proposals = ProposedTargets(self)
            self.arm_dd = gui.add_dropdown("Arm", ARM_NAMES, initial_value="middle")
            self.x_in = gui.add_number("Target x [mm]", 0.0, step=0.1)
            self.y_in = gui.add_number("Target y [mm]", 0.0, step=0.1)
            self.z_in = gui.add_number("Target z [mm]", 0.0, step=0.1)
            self.roll_in = gui.add_number("Roll [deg]", 0.0, step=0.1)
            self.pitch_in = gui.add_number("Pitch [deg]", 0.0, step=0.1)
            self.yaw_in = gui.add_number("Yaw [deg]", 0.0, step=0.1)
            self.elbow_dd = gui.add_dropdown("Elbow", tuple(ELBOW_CHOICES), initial_value="auto")
            self.z_md = gui.add_markdown(
                "The tool frame's pose in the robot frame (the gizmo: red = tool x); roll, pitch, "
                "yaw about the fixed x, y, z axes, R = Rz(yaw) Ry(pitch) Rx(roll).")
            self.target_md = gui.add_markdown("")
            self.speed = gui.add_slider("Speed [%]", min=1, max=100, step=1, initial_value=25)
            self.clear_dd = gui.add_dropdown("Clearance", CLEARANCE_CHOICES,
                                             initial_value=CLEARANCE_CHOICES[0])
            self.plan_on_release = gui.add_checkbox("Plan on release", False)
        with tabs.add_tab("Keep-out zones", icon=viser.Icon.BOX):
            self.zone_kind = gui.add_dropdown("Shape", ("cylinder", "box", "sphere"),
                                              initial_value="cylinder")
            self.zone_center = gui.add_vector3("Centre [mm]", (450.0, 0.0, 900.0), step=5.0)
            self.zone_size = gui.add_vector3("Size / radius, height [mm]", (60.0, 60.0, 300.0),
                                             step=5.0)
            self.zone_add = gui.add_button("Add zone")
            self.zone_dd = gui.add_dropdown("Zone", ("(none)",), initial_value="(none)")
            self.zone_apply = gui.add_button("Move / resize selected")
            self.zone_del = gui.add_button("Delete selected", color="red")
            self.zone_md = gui.add_markdown("")
        with tabs.add_tab("Procedure", icon=viser.Icon.LIST_NUMBERS):
            dirs = [EXAMPLE_PLANS] + ([self.options.plans_dir] if self.options.plans_dir
                                      else [])
            self.procedure = ProcedurePanel(self, dirs, self.options.registration)
        # The map and the joint plot get their own docked panel, beside the 3D view, so the
        # operator sees them while using the controls.
        self.map_panel = gui.add_panel()
        with self.map_panel.add_tab("C-space map", icon=viser.Icon.GRID_DOTS):
            self.res_dd = gui.add_dropdown("Resolution", ("1 deg", "0.5 deg"),
                                           initial_value="1 deg" if self.options.resolution_deg
                                           >= 1.0 else "0.5 deg")
            blank = np.full((self.options.heatmap_px, self.options.heatmap_px, 3), 255, np.uint8)
            self.heat_img = gui.add_image(blank, label="C-space of the moving arm (J2 x J3)",
                                          format="jpeg", jpeg_quality=85)
            # The plan's search on the map (issue 13): fetched over HTTP for the plan on
            # screen, gone with it (search_footprint).
            self.footprint_cb = gui.add_checkbox(
                "Show search footprint", initial_value=False,
                hint="the cells the planner's search expanded (cyan) and the corridor it "
                     "used (dark teal), for the plan on screen")
            self.footprint_md = gui.add_markdown("")
            z = np.zeros(2)
            self.plot = gui.add_uplot(
                (np.array([0.0, 1.0]), z, z, z, z),
                series=plot_series(), scales=PLOT_SCALES_EMPTY, legend=PLOT_LEGEND,
                padding=PLOT_PADDING_PX, title="joint angle [deg] vs time [s]", aspect=1.6)
        self.map_panel.dock_left()
        self.map_panel.set_width(self.options.heatmap_px + 50)
        # Each browser's camera: the default view, the Top / Side / Perspective buttons, and
        # the browser's own camera back after a reload (camera_views, defect 7).
        default = VIEWS[DEFAULT_VIEW]
        self.server.initial_camera.position = default.position
        self.server.initial_camera.look_at = default.look_at
        self.server.initial_camera.fov = FOV_RAD
        self.cameras = CameraMemory(self.server)
        self.view_buttons = add_view_buttons(gui, self.cameras)
        # The target tool frame: translation along and rotation about its own axes.
        # A constant size on screen whatever the view (fixed: scale in px), its drags scaled
        # 1:4 onto the target (gizmo_drag; defect 7: small and over-sensitive).
        self.gizmo = self.server.scene.add_transform_controls(
            "/target", scale=GIZMO_PX, fixed=True, line_width=3.0, depth_test=False)
        self.gizmo.on_update(self._on_gizmo)
        self.arm_dd.on_update(self._on_arm)
        for h in (self.x_in, self.y_in, self.z_in):
            h.on_update(self._on_position_input)
        for h in (self.roll_in, self.pitch_in, self.yaw_in):
            h.on_update(self._on_rotation_input)
        self.elbow_dd.on_update(lambda ev: self._guard_input(ev, self._on_elbow))
        self.speed.on_update(lambda ev: self._guard_input(ev, self._invalidate_plan))
        self.clear_dd.on_update(lambda ev: self._guard_input(ev, self._on_elbow))
        self.res_dd.on_update(lambda ev: self._request_heatmap())
        self.footprint_cb.on_update(lambda ev: self._request_heatmap())
        self.plan_btn.on_click(lambda ev: self._command(ev, self._do_plan))
        self.scrub.on_update(self._on_scrub)
        self.play_btn.on_click(lambda ev: self._play_preview())
        self.zone_gizmo = self.server.scene.add_transform_controls(
            "/zone_gizmo", scale=0.12, disable_rotations=True, depth_test=False, visible=False)
        self.zone_gizmo.on_update(self._on_zone_gizmo)
        self.approve_btn.on_click(lambda ev: self._command(ev, self._do_approve_dialog))
        self.execute_btn.on_click(lambda ev: self._command(ev, self._do_execute))
        self.zone_add.on_click(lambda ev: self._command(ev, self._do_zone_add))
        self.zone_apply.on_click(lambda ev: self._command(ev, self._do_zone_apply))
        self.zone_del.on_click(lambda ev: self._command(ev, self._do_zone_delete))
        self.zone_dd.on_update(lambda ev: self._on_zone_select())
        self.plan_on_release.on_update(lambda ev: self._guard_input(ev, lambda: None))
        # the accepted values of the shared inputs, to put back an observer's edits
        self._accepted.update({
            id(h): h.value for h in (self.arm_dd, self.x_in, self.y_in, self.z_in, self.roll_in,
                                     self.pitch_in, self.yaw_in, self.elbow_dd, self.speed,
                                     self.clear_dd, self.plan_on_release)})

    # -- per-client -----------------------------------------------------------------------------
    def _operator(self, client_id: int | None) -> Operator | None:
        """Who logged in the browser ``client_id`` (its session's operator), or None."""
        if client_id is None:
            return None
        with self._control_lock:
            op = self._operators.get(client_id)
        if op is None:
            op = self.access.operator_of_client(self.server, client_id)
            if op is not None:
                with self._control_lock:
                    self._operators[client_id] = op
        return op

    def _who(self, client_id: int) -> str:
        """``"alice (browser 3)"``: the operator's name and the browser."""
        op = self._operator(client_id)
        return f"{op.name if op else 'unknown'} (browser {client_id})"

    def _who_md(self, client_id: int) -> str:
        op = self._operator(client_id)
        return f"**{_md_escape(op.name if op else 'unknown')}** (browser {client_id})"

    def _client_connected(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        if self._operator(cid) is None:  # the guard lets no such browser in: never a GUI
            log.warning("viser client %d has no session: disconnecting it", cid)
            self._disconnect(cid)
            return
        self.cameras.attach(client)
        with self.control_folder:
            md = client.gui.add_markdown("You are **observing**.", order=-1000)
            take = client.gui.add_button("Take control", icon=viser.Icon.HAND_STOP)
            release = client.gui.add_button("Release control", visible=False)
            ask_md = client.gui.add_markdown("", visible=False)
            grant = client.gui.add_button("Grant control", color="green", visible=False)
            refuse = client.gui.add_button("Refuse", visible=False)
        take.on_click(self._on_take)
        release.on_click(self._on_release)
        grant.on_click(self._on_grant)
        refuse.on_click(self._on_refuse)
        with self._control_lock:
            self._client_gui[cid] = {"md": md, "take": take, "release": release,
                                     "ask_md": ask_md, "grant": grant, "refuse": refuse}
        self._refresh_control()

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        with self._control_lock:
            self._client_gui.pop(cid, None)
        self.cameras.forget(cid)
        self.presence.forget(cid)
        self.control.withdraw(cid)
        if self.control.holder == cid:
            self._operator_gone(f"{self._who(cid)} disconnected")
            self.control.release(cid)
        with self._control_lock:
            self._operators.pop(cid, None)
        self._refresh_control()

    def _disconnect(self, client_id: int) -> None:
        conn = live_connection(self.server, client_id)
        if conn is not None:
            asyncio.run_coroutine_threadsafe(conn.close(1008, "no session"),
                                             self.server.get_event_loop())

    def _control_changed(self, old: int | None, new: int | None) -> None:
        self._refresh_control()

    def _refresh_control(self) -> None:
        """Show who holds control and who is here, and each browser the buttons it may use:
        the holder release (and grant or refuse a request), the others take or request."""
        with self._control_lock:
            holder, pending = self.control.holder, self.control.pending
            asker = pending.requester if pending is not None else None
            self.control_md.content = ("Control: **nobody** (press *Take control*)"
                                       if holder is None else f"Control: {self._who_md(holder)}")
            here = []
            for cid in sorted(self._client_gui):
                role = (" - in control" if cid == holder else
                        " - asking for control" if cid == asker else "")
                here.append(f"{self._who_md(cid)}{role}")
            self.people_md.content = "Logged in here: " + (", ".join(here) or "nobody")
            for cid, g in list(self._client_gui.items()):
                mine = cid == holder
                op = self._operator(cid)
                me = f"{_md_escape(op.name if op else 'unknown')}, browser {cid}"
                with contextlib.suppress(Exception):  # a closing client may vanish under us
                    g["md"].content = (f"You **hold control** ({me})." if mine
                                       else f"You are **observing** ({me}).")
                    g["take"].label = "Take control" if holder is None else "Request control"
                    g["take"].visible = not mine
                    g["release"].visible = mine
                    if mine and asker is not None:
                        g["ask_md"].content = f"{self._who_md(asker)} asks for control."
                    elif cid == asker and holder is not None:
                        g["ask_md"].content = (
                            f"You asked {self._who_md(holder)} for control. It passes to you "
                            "when they grant it, or when they have been gone for "
                            f"{self.options.handover_after_s:g} s.")
                    g["ask_md"].visible = (mine and asker is not None) or cid == asker
                    g["grant"].visible = g["refuse"].visible = mine and asker is not None

    def _notify(self, client: viser.ClientHandle | None, title: str, body: str,
                colour: str = "red", everyone: bool = False) -> None:
        """Show a notification to one browser (or all), zones by their short names; never
        raises."""
        body = self.zone_names.shorten(body)
        targets = (list(self.server.get_clients().values()) if everyone or client is None
                   else [client])
        for c in targets:
            with contextlib.suppress(Exception):
                # viser types the colour as its palette's names, which are the ones passed
                c.add_notification(title, body, color=cast(Any, colour),
                                   auto_close_seconds=8.0, with_close_button=True)
        log.info("console notification %s: %s", title, body)

    def _notify_id(self, client_id: int, title: str, body: str, colour: str) -> None:
        client = self.server.get_clients().get(client_id)
        if client is not None:
            self._notify(client, title, body, colour)

    def _client_label(self, client_id: int | None) -> str:
        """``X-Client`` of this browser's commands. With a named operator's own token the
        service logs ``<name>/console-browser-N``; with the console's, ``console/browser-N``."""
        op = self._operator(client_id)
        return (f"console-browser-{client_id}" if op is not None and op.named
                else f"console/browser-{client_id}")

    def _svc(self, client_id: int | None) -> ServiceClient:
        """The service client acting for this browser's operator (their token and label)."""
        op = self._operator(client_id)
        return self.service.acting_as(self._client_label(client_id),
                                      op.token if op is not None else None)

    # -- guards ---------------------------------------------------------------------------------
    def _command(self, ev: viser.GuiEvent, fn: Callable[[int], None]) -> None:
        """Run a command callback for the controlling browser, one command at a time."""
        try:
            self.control.check(ev.client_id)
        except NotInControl as exc:
            self._notify(ev.client, "Not in control", str(exc), "yellow")
            return
        if not self._cmd_lock.acquire(blocking=False):
            self._notify(ev.client, "Busy", "another command is still running", "yellow")
            return
        try:
            fn(ev.client_id)  # type: ignore[arg-type]
        except ServiceRefused as exc:
            self._notify(ev.client, f"Refused: {exc.code}", exc.detail)
        except ConsoleServiceError as exc:
            self._notify(ev.client, "Motion service unavailable", str(exc))
        except Exception as exc:  # shown, never a silent failure; details in the log
            log.exception("console command failed")
            self._notify(ev.client, "Console error", f"{type(exc).__name__}: {exc}")
        finally:
            self._cmd_lock.release()

    def _guard_input(self, ev: Any, then: Callable[[], None]) -> None:
        """Inputs edited by a browser without control are put back."""
        handle = ev.target
        if ev.client_id is None:  # set by the console itself
            return
        if self.control.holder != ev.client_id:
            self._notify(ev.client, "Not in control", "only the controlling browser can change "
                         "the motion settings; your change was undone", "yellow")
            old = self._accepted.get(id(handle))
            if old is not None and handle.value != old:
                handle.value = old
            return
        self._accepted[id(handle)] = handle.value
        then()

    # -- safety ---------------------------------------------------------------------------------
    def _safety(self, ev: viser.GuiEvent, what: str) -> None:
        """STOP / E-STOP from any logged-in browser: never queued behind other commands."""
        svc = self._svc(ev.client_id)
        try:
            res = svc.estop() if what == "estop" else svc.stop()
            who = self._who(ev.client_id) if ev.client_id is not None else "the console"
            self._notify(None, "E-STOP" if what == "estop" else "STOP",
                         f"{res['detail']} (from {who})",
                         "red" if what == "estop" else "orange", everyone=True)
        except ConsoleServiceError as exc:
            self._notify(ev.client, f"{what.upper()} FAILED", str(exc))
        with self._state_lock:
            self.lease = None
        # A stop ends the plan: the service will not execute it, so nothing may show it as
        # ready (issue 13 defect 4: the path stayed drawn and Play preview enabled).
        self._discard_plan("<span style='color:#c00'>**No plan**</span>: "
                           f"{'E-STOP' if what == 'estop' else 'STOP'} pressed; plan again.")

    def _on_reset(self, ev: viser.GuiEvent) -> None:
        def reset(cid: int) -> None:
            svc = self._svc(cid)
            st = svc.state()
            if st["estop_latched"] or st["state"] == "ESTOP":
                res = svc.reset_estop()
            elif st["state"] == "FAULT":
                res = svc.reset_fault()
            else:
                self._notify(ev.client, "Nothing to reset", f"state is {st['state']}", "blue")
                return
            self._notify(ev.client, "Reset", res["detail"], "green")
        self._command(ev, reset)

    def _operator_gone(self, why: str) -> None:
        """The controlling browser left: no more lease renewals, and a controlled stop."""
        with self._state_lock:
            running = self.lease is not None
            self.lease = None
        if running:
            log.warning("operator presence lost (%s): stopping the motion", why)
            with contextlib.suppress(ConsoleServiceError):
                self.service.stop("console/presence")
            self._notify(None, "Motion stopped", f"the controlling browser is gone ({why})",
                         everyone=True)

    # -- control --------------------------------------------------------------------------------
    def _motion_running(self) -> bool:
        with self._state_lock:
            return self.lease is not None

    def _on_take(self, ev: viser.GuiEvent) -> None:
        """Take control when nobody holds it, else ask the holder for it."""
        cid = ev.client_id
        if cid is None or self._operator(cid) is None:
            return
        outcome = self.control.request(cid)
        holder = self.control.holder
        if outcome == "taken":
            self._notify(ev.client, "Control", "you hold control of the robot", "green")
        elif outcome == "holder":
            self._notify(ev.client, "Control", "you already hold control", "blue")
        elif outcome == "asked" and holder is not None:
            self._notify(ev.client, "Control requested",
                         f"asked {self._who(holder)}; control passes to you when they grant "
                         f"it, or when they have been gone for "
                         f"{self.options.handover_after_s:g} s", "blue")
            self._notify_id(holder, "Control requested",
                            f"{self._who(cid)} asks for control: Grant or Refuse", "yellow")
        elif outcome == "waiting" and holder is not None:
            self._notify(ev.client, "Control requested",
                         f"still waiting for {self._who(holder)} to answer", "blue")
        else:
            pending = self.control.pending
            first = self._who(pending.requester) if pending is not None else "someone"
            self._notify(ev.client, "Control refused",
                         f"{self._who(holder) if holder is not None else 'nobody'} holds "
                         f"control and {first} asked first", "yellow")
        self._refresh_control()

    def _on_release(self, ev: viser.GuiEvent) -> None:
        if ev.client_id is None:
            return
        if self._motion_running():
            self._notify(ev.client, "Control kept", "a motion is running: stop it first",
                         "yellow")
            return
        if not self.control.release(ev.client_id):
            self._notify(ev.client, "Control", "you do not hold control", "yellow")

    def _on_grant(self, ev: viser.GuiEvent) -> None:
        cid = ev.client_id
        if cid is None:
            return
        if self._motion_running():
            self._notify(ev.client, "Control kept", "a motion is running: stop it first",
                         "yellow")
            return
        new = self.control.grant(cid)
        if new is None:
            self._notify(ev.client, "Control", "there is no request to grant", "yellow")
            return
        self._notify(ev.client, "Control handed over", f"{self._who(new)} holds control",
                     "blue")
        self._notify_id(new, "Control", f"you hold control (granted by {self._who(cid)})",
                        "green")

    def _on_refuse(self, ev: viser.GuiEvent) -> None:
        cid = ev.client_id
        if cid is None:
            return
        refused = self.control.refuse(cid)
        if refused is not None:
            self._notify_id(refused, "Control refused",
                            f"{self._who(cid)} keeps control", "yellow")
        self._refresh_control()

    def _check_handover(self) -> None:
        """A waiting request passes once the holder has been gone for the set time."""
        if self._motion_running():
            return  # the presence rule stops the motion first; control passes afterwards
        old = self.control.holder
        new = self.control.pass_if_absent(self.presence.silent_for,
                                          self.options.handover_after_s)
        if new is not None and old is not None:
            self._notify(None, "Control passed",
                         f"{self._who(new)} holds control: {self._who(old)} was gone for "
                         f"{self.options.handover_after_s:g} s", "yellow", everyone=True)

    # =========================================================================================
    # target
    # =========================================================================================
    def joint_state(self) -> dict[str, float]:
        """Live active joints plus the passive ones [m or rad]."""
        return {**self.feed.snapshot.positions, **self._passive}

    def _reset_target(self) -> None:
        """The target at the arm's current tool pose."""
        state = self.joint_state()
        if not state:
            return
        self.set_target_pose(PoseTarget.of_tool(self.params, self.arm, state))

    def _set_target(self, p: np.ndarray) -> None:
        """Target the tool point ``p`` (3,) [m] at the arm's current height, with the
        orientation the held lift and wrist give there (J2 and J3 alone move it: the elbow
        branch nearest the current joints; the current target's orientation when neither
        reaches ``p``)."""
        state = self.joint_state()
        if not state:
            return
        arm = self.arm
        p = np.array([float(p[0]), float(p[1]), float(tool_position(self.params, arm,
                                                                     state)[2])])
        with self._state_lock:
            current = self.target_pose
        rotation = current.rotation if current is not None else PoseTarget.of_tool(
            self.params, arm, state).rotation
        ik = solve_tool_position(self.params, arm, p, state)
        here = np.array([state[f"{arm}_j2_shoulder"], state[f"{arm}_j3_elbow"]])
        sols = sorted(ik.solutions, key=lambda sol: float(np.abs(
            np.array([sol["j2_shoulder"], sol["j3_elbow"]]) - here).sum()))
        if sols:
            T = forward_kinematics(self.params, {**state, **sols[0].as_dict()})[tool_link(arm)]
            rotation = T[:3, :3]
        self.set_target_pose(PoseTarget(p, rotation))

    def set_target_pose(self, pose: PoseTarget, move_gizmo: bool = True) -> None:
        """Make ``pose`` the target: the plan is discarded, the gizmo (unless a drag of it is
        under way: ``move_gizmo`` False) and the inputs show it (mm and deg, rounded for
        display only), and it is assessed."""
        with self._state_lock:
            self.target_pose = pose
            self.target = np.array(pose.position)
            self._invalidate_plan()
        if move_gizmo:
            self._show_gizmo(pose)
        shown = [*(round(float(v) * 1e3, 1) for v in pose.position),
                 *(round(math.degrees(float(a)), 2) for a in pose.rpy)]
        for h, v in zip(self._pose_inputs(), shown, strict=True):
            h.value = v
            self._accepted[id(h)] = v
        self._assess()

    def _show_gizmo(self, pose: PoseTarget) -> None:
        """Put the gizmo at ``pose``, unless it is there already (a drag in progress reports
        its own pose: writing the same rotation back, maybe as the other quaternion sign,
        would only disturb it)."""
        try:
            there = PoseTarget.from_wxyz(np.asarray(self.gizmo.position, dtype=float),
                                         np.asarray(self.gizmo.wxyz, dtype=float))
        except ValueError:
            there = None
        if (there is None or np.abs(there.position - pose.position).max() > 1e-9
                or np.abs(there.rotation - pose.rotation).max() > 1e-9):
            self.gizmo.position = np.asarray(pose.position, dtype=float)
            self.gizmo.wxyz = np.asarray(pose.wxyz, dtype=float)
        # The next drag scales its travel from here (gizmo_drag).
        self._gizmo_anchor = ScaledDrag(pose, np.asarray(self.gizmo.position, dtype=float))

    def _pose_inputs(self) -> tuple[Any, ...]:
        return (self.x_in, self.y_in, self.z_in, self.roll_in, self.pitch_in, self.yaw_in)

    def _elbow(self) -> str:
        return ELBOW_CHOICES.get(str(self.elbow_dd.value), "auto")

    def _assess(self) -> None:
        """Judge the target (pose_target.assess_pose, some 20-60 ms) and show the verdict.

        One assessment runs at a time: a call while one runs only asks for another after it,
        which then judges the latest target (a drag sends tens of poses a second; each need not
        be judged, the last must be)."""
        with self._assess_lock:
            if self._assessing:
                self._assess_again = True
                return
            self._assessing = True
        try:
            while True:
                self._assess_once()
                with self._assess_lock:  # decide and clear under one lock: no request lost
                    if not self._assess_again:
                        self._assessing = False
                        return
                    self._assess_again = False
        except BaseException:
            with self._assess_lock:
                self._assessing = False
            raise

    def _assess_once(self) -> None:
        with self._state_lock:
            pose, arm = self.target_pose, self.arm
        state = self.joint_state()
        if pose is None or not state:
            return
        try:
            margin = self._clearance_mm()
            a = assess_pose(self.params, state, arm, pose, self._elbow(), self._zone_models(),
                            LADDER_M if margin is None else (margin / 1e3,))
        except Exception as exc:  # shown, never silent
            self.target_md.content = (f"<span style='color:#c00'>Target invalid: "
                                      f"{_md_escape(str(exc))}</span>")
            self.scene.show_ghost(None, None)
            self.scene.show_target_marker(pose.position, ok=False)
            return
        with self._state_lock:
            self.assessment = a
        shown = a.preferred or next((c for c in a.candidates if c.joints is not None), None)
        if shown is not None and shown.joints is not None:
            self.scene.show_ghost(arm, {**state, **shown.joints}, ok=a.ok)
        else:
            self.scene.show_ghost(None, None)
        self.scene.show_target_marker(pose.position, ok=a.ok)
        self.target_md.content = self.zone_names.shorten(
            describe_assessment(self.params, a, state))
        self._request_heatmap()

    def _on_gizmo(self, ev: Any) -> None:
        phase = getattr(ev, "phase", "update")
        if ev.client_id is None:
            return
        if self.control.holder != ev.client_id:
            if phase == "start":
                self._notify(ev.client, "Not in control", "only the controlling browser can "
                             "move the target", "yellow")
            with self._state_lock:
                pose = self.target_pose
            if pose is not None:
                self._show_gizmo(pose)
            return
        try:
            at = PoseTarget.from_wxyz(np.asarray(self.gizmo.position, dtype=float),
                                      np.asarray(self.gizmo.wxyz, dtype=float))
        except ValueError as exc:
            self._notify(ev.client, "Invalid target", str(exc))
            return
        # Motion scaling (gizmo_drag): the target moves a quarter of the gizmo's travel; the
        # gizmo snaps back onto the target when the drag ends. The callbacks of one drag may
        # run out of order (viser's thread pool): each reads the gizmo's latest pose, and
        # after the snap a late one finds no travel.
        anchor = self._gizmo_anchor or ScaledDrag(at, np.asarray(at.position))
        self.set_target_pose(anchor.target_at(at), move_gizmo=phase == "end")
        if phase == "end" and self.plan_on_release.value:
            self._command(ev, self._do_plan)

    def _put_back(self) -> None:
        """Show the accepted target again in the inputs (after a refused edit)."""
        with self._state_lock:
            pose = self.target_pose
        if pose is not None:
            self.set_target_pose(pose)

    def _on_position_input(self, ev: Any) -> None:
        """x, y or z [mm] typed: the target moves, its orientation stays."""
        def apply() -> None:
            with self._state_lock:
                pose = self.target_pose
            if pose is None:
                return
            try:
                p = np.array([self.x_in.value, self.y_in.value, self.z_in.value],
                             dtype=float) / 1e3
                new = pose.with_position(p)
            except (TypeError, ValueError) as exc:
                self._notify(ev.client, "Invalid target", f"x, y and z must be numbers: {exc}")
                self._put_back()
                return
            self.set_target_pose(new)
        self._guard_input(ev, apply)

    def _on_rotation_input(self, ev: Any) -> None:
        """Roll, pitch or yaw [deg] typed: the target turns about its point."""
        def apply() -> None:
            with self._state_lock:
                pose = self.target_pose
            if pose is None:
                return
            try:
                rpy = np.radians(np.array([self.roll_in.value, self.pitch_in.value,
                                           self.yaw_in.value], dtype=float))
                new = PoseTarget.from_rpy(pose.position, rpy)
            except (TypeError, ValueError) as exc:
                self._notify(ev.client, "Invalid target",
                             f"roll, pitch and yaw must be numbers: {exc}")
                self._put_back()
                return
            self.set_target_pose(new)
        self._guard_input(ev, apply)

    def _on_elbow(self) -> None:
        """The elbow choice or the clearance changed: the plan goes, the target is judged
        again (they decide which candidate the ghost shows)."""
        self._invalidate_plan()
        self._assess()

    def _on_arm(self, ev: Any) -> None:
        def apply() -> None:
            with self._state_lock:
                if self.lease is not None:
                    self._notify(ev.client, "Arm kept", "a motion is running", "yellow")
                    set_value(self.arm_dd, self.arm)
                    return
                self.arm = str(self.arm_dd.value)
                self.heatmap.invalidate()
            self._forget_arm_display()
            self._reset_target()
        self._guard_input(ev, apply)

    def select_arm(self, arm: str) -> None:
        """Select the moving arm (console-side, e.g. the procedure)."""
        with self._state_lock:
            changed = arm != self.arm
            self.arm = arm
            self.heatmap.invalidate()
        set_value(self.arm_dd, arm)
        self._accepted[id(self.arm_dd)] = arm
        if changed:
            self._forget_arm_display()

    def _forget_arm_display(self) -> None:
        """The arm changed: the previous arm's plan, executed path, stats and joint plot go
        (issue 13 defect 3: they stayed on the new arm's map)."""
        with self._state_lock:
            arm = self.arm
            self.executed = []
        self._discard_plan(f"No plan for the {arm} arm yet.")
        self._clear_plot()

    def _clear_plot(self) -> None:
        """An empty joint plot (no plan on screen)."""
        z = np.zeros(2)
        self.plot.scales = PLOT_SCALES_EMPTY
        self.plot.series = plot_series()
        self.plot.data = (np.array([0.0, 1.0]), z, z, z, z)

    # =========================================================================================
    # plan, preview, approve, execute
    # =========================================================================================
    def _discard_plan(self, why: str) -> None:
        """No plan any more, shown alike everywhere: the panel says ``why`` (markdown), the
        path leaves the 3D view and the map, preview, approve and execute are disabled."""
        with self._state_lock:
            self.preview = None
            self.approved_id = None
        self.scene.show_path(None)
        self.plan_md.content = why
        self.stepper.show_stage("target")
        self.approve_btn.disabled = True
        self.execute_btn.disabled = True
        self.scrub.disabled = True
        self.play_btn.disabled = True
        self._request_heatmap()

    def _invalidate_plan(self) -> None:
        with self._state_lock:
            had = self.preview is not None
            self.preview = None
            self.approved_id = None
        if had:
            self.scene.show_path(None)
            self.plan_md.content = "Target or settings changed: plan again."
            self._request_heatmap()  # the path and the search footprint leave the map
        self.stepper.show_stage("target")
        self.approve_btn.disabled = True
        self.execute_btn.disabled = True
        self.scrub.disabled = True
        self.play_btn.disabled = True

    def _resolution(self) -> float:
        return math.radians(0.5 if self.res_dd.value == "0.5 deg" else 1.0)

    def _clearance_mm(self) -> float | None:
        v = str(self.clear_dd.value)
        return None if v.startswith("auto") else float(v.split()[0])

    def _do_plan(self, cid: int) -> None:
        with self._state_lock:
            pose, arm = self.target_pose, self.arm
        if pose is None:
            raise ServiceRefused(0, "no_target", "set a target first")
        self.plan_md.content = "Planning..."
        goal = pose.service_goal()
        t0 = time.perf_counter()
        try:
            plan = self._svc(cid).plan(arm, goal, float(self.speed.value) / 100.0,
                                       self._clearance_mm(), elbow=self._elbow())
            traj = self.service.trajectory(plan["id"], 400)
        except ConsoleServiceError as exc:  # the old plan is no plan either (issue 13 defect 4)
            self._discard_plan(f"<span style='color:#c00'>**No plan**</span>: "
                               f"{_md_escape(self.zone_names.shorten(str(exc)))}")
            raise
        self._show_preview(plan, traj, (time.perf_counter() - t0) * 1e3)

    def _show_preview(self, plan: dict[str, Any], traj: dict[str, Any], wall_ms: float) -> None:
        arm = plan["arm"]
        names, rows = trajectory_si(traj)
        i2, i3 = names.index(f"{arm}_j2_shoulder"), names.index(f"{arm}_j3_elbow")
        q = rows[:, [i2, i3]]
        state = self.joint_state()
        joints = tuple(dict(zip(names, row.tolist(), strict=True)) for row in rows)
        preview = PlanPreview(plan, np.asarray(traj["times_s"]), q, joints)
        with self._state_lock:
            self.preview = preview
            self.approved_id = None
            self.executed = []
        # The path on the map needs only J2, J3: its thread draws it while the stats go out
        # and the 3D trace is computed (forward kinematics of every sample, ~50 ms).
        self._request_heatmap()
        t = plan["trajectory"]
        v = plan["verification"]
        st = plan["planner"]
        peak = _peak_deg_s(t["peak_speeds"])
        # Short enough for the stepper card to stay on screen at 1366x768 (defect 6).
        self.plan_md.content = (
            f"**Plan {plan['id'][:8]}**: {plan['arm']} arm, {plan['branch'] or 'joints'}"
            f"{', wrist flipped' if plan.get('wrist') == 'flip' else ''}, "
            f"**{t['duration_s']:.2f} s** at {t['velocity_scale'] * 100:.0f} %  \n"
            f"min clearance to the other arms **{v['min_cross_arm_clearance_mm']:.1f} mm** "
            f"({' / '.join(v.get('cross_arm_pair') or ('?', '?'))}), margin "
            f"{plan['clearance_margin_mm']:.0f} mm, 3D check passed"
            f"{' (certified)' if v.get('certified') else ''}  \n"
            f"{st['length_deg']:.1f} deg, peak {peak:.1f} deg/s, {st['expanded']} expansions, "
            f"{plan['planning_ms']:.0f} ms (round trip {wall_ms:.0f} ms)")
        self.scrub.disabled = False
        self.play_btn.disabled = False
        set_value(self.scrub, 100)
        self.approve_btn.disabled = False
        self.execute_btn.disabled = True
        self.stepper.show_stage("planned")
        self.server.flush()  # the stats and the buttons now, not at the next window
        trace = np.array([tool_position(self.params, arm, {**state, **j}) for j in joints])
        with self._state_lock:
            current = self.preview is preview
        if current:  # not re-planned or discarded meanwhile
            self.scene.show_path(trace)
        self._update_plot()
        self.server.flush()

    def _on_scrub(self, ev: Any) -> None:
        with self._state_lock:
            pv, arm = self.preview, self.arm
        if pv is None:
            return
        t = pv.times[-1] * float(self.scrub.value) / 100.0
        k = int(np.clip(np.searchsorted(pv.times, t), 0, len(pv.times) - 1))
        ghost = self.joint_state()
        if pv.joints:
            ghost.update(pv.joints[k])
        else:
            ghost[f"{arm}_j2_shoulder"], ghost[f"{arm}_j3_elbow"] = pv.q[k]
        self.scene.show_ghost(arm, ghost, ok=True)

    def _play_preview(self) -> None:
        """Animate the ghost along the previewed plan (display only: any browser may)."""
        with self._state_lock:
            pv = self.preview
        if pv is None:
            return
        span = min(4.0, max(1.5, float(pv.times[-1])))  # seconds the animation takes
        t0 = time.monotonic()
        while not self._quit.is_set():
            with self._state_lock:
                if self.preview is not pv:
                    return  # re-planned or invalidated meanwhile
            frac = min(1.0, (time.monotonic() - t0) / span)
            set_value(self.scrub, round(100 * frac))
            if frac >= 1.0:
                return
            time.sleep(0.05)

    def _do_approve_dialog(self, cid: int) -> None:
        with self._state_lock:
            pv = self.preview
        if pv is None:
            raise ServiceRefused(0, "no_plan", "plan first; only a previewed plan can be approved")
        client = self.server.get_clients().get(cid)
        if client is None:
            return
        p = pv.plan
        arm = p["arm"]
        t = p["trajectory"]
        peak = _peak_deg_s(t["peak_speeds"])
        modal = client.gui.add_modal("Approve this motion?")
        with modal:
            client.gui.add_markdown(
                f"**{arm} arm** moves {_moves_text(self.params, arm, pv)}; the other arms "
                "hold.  \n"
                f"Duration **{t['duration_s']:.2f} s**, peak joint speed **{peak:.1f} deg/s** "
                f"({t['velocity_scale'] * 100:.0f} % of the limits).  \n"
                f"Minimum 3D clearance **{p['verification']['min_cross_arm_clearance_mm']:.1f} "
                f"mm**, planned with a {p['clearance_margin_mm']:.0f} mm margin.  \n"
                f"Plan `{p['id'][:12]}`, hash `{p['hash'][:16]}...`")
            yes = client.gui.add_button("Confirm approval", color="green")
            no = client.gui.add_button("Cancel")

        def confirm(ev: viser.GuiEvent) -> None:
            modal.close()
            self._command(ev, lambda c: self._do_approve(c, p["id"], p["hash"]))

        yes.on_click(confirm)
        no.on_click(lambda ev: modal.close())

    def _do_approve(self, cid: int, plan_id: str, plan_hash: str) -> None:
        with self._state_lock:
            pv = self.preview
        if pv is None or pv.plan["id"] != plan_id:
            raise ServiceRefused(0, "stale_plan", "the plan on screen changed; approve again")
        self._svc(cid).approve(plan_id, plan_hash)
        with self._state_lock:
            self.approved_id = plan_id
        self.execute_btn.disabled = False
        self.approve_btn.disabled = True
        self.stepper.show_stage("approved")
        client = self.server.get_clients().get(cid)
        self._notify(client, "Approved", f"plan {plan_id[:8]} approved: press Execute", "green")

    def _do_execute(self, cid: int) -> None:
        with self._state_lock:
            pv, approved = self.preview, self.approved_id
        if pv is None or approved is None or approved != pv.plan["id"]:
            raise ServiceRefused(0, "not_approved", "approve the previewed plan first")
        if not self.presence.present(cid):
            raise ServiceRefused(0, "no_presence", "this browser's connection is not live")
        op = self._operator(cid)
        res = self._svc(cid).execute(approved)
        with self._state_lock:  # renewed with the token that executed (the service checks)
            self.lease = {**res, "client": cid, "token": op.token if op else None}
            self.executed = []
        self.execute_btn.disabled = True
        self.approve_btn.disabled = True
        self.stepper.show_stage("executing")

    # =========================================================================================
    # zones
    # =========================================================================================
    def _zone_models(self) -> tuple[Zone, ...]:
        return tuple(Zone.model_validate(z) for z in self._zones)

    def _zone_spec(self) -> dict[str, Any]:
        c = [v / 1e3 for v in self.zone_center.value]
        s = [v / 1e3 for v in self.zone_size.value]
        kind = str(self.zone_kind.value)
        if kind == "box":
            return {"shape": "box", "center_m": c, "size_m": s, "yaw_deg": 0.0}
        if kind == "cylinder":
            return {"shape": "cylinder", "center_m": c, "radius_m": s[0], "height_m": s[2]}
        return {"shape": "sphere", "center_m": c, "radius_m": s[0]}

    def _zones_changed(self, selected: str | None = None) -> None:
        self._zones = self.service.zones()
        self._show_zones(selected)
        self._refresh_zone_list(selected)
        self.heatmap.invalidate()
        self._invalidate_plan()
        self._assess()

    def _show_zones(self, selected: str | None = None) -> None:
        """The zones in 3D, each with its short name."""
        names = {z["id"]: self.zone_names.name(z["id"]) for z in self._zones}
        self.scene.show_zones(self._zones, selected, names)

    def _selected_zone(self) -> str:
        """The id of the zone the dropdown names, or ``"(none)"``."""
        return self.zone_names.id_of(str(self.zone_dd.value)) or "(none)"

    def _refresh_zone_list(self, selected: str | None = None) -> None:
        """The dropdown and the list name each zone by its short name (issue 13 defect 10:
        zones were named only by a 32-character id)."""
        names = tuple(self.zone_names.name(z["id"]) for z in self._zones) or ("(none)",)
        self.zone_dd.options = names
        want = self.zone_names.name(selected) if selected is not None else None
        set_value(self.zone_dd, want if want in names else names[-1])
        self.zone_md.content = "\n".join(
            f"- **{self.zone_names.name(z['id'])}** {z['zone']['shape']} at "
            f"({', '.join(f'{v * 1e3:.0f}' for v in z['zone']['center_m'])}) mm"
            for z in self._zones) or "No keep-out zones."

    def _on_zone_select(self) -> None:
        sel = self._selected_zone()
        self._show_zones(sel)
        zone = next((z for z in self._zones if z["id"] == sel), None)
        if zone is None:
            self.zone_gizmo.visible = False
            return
        spec = zone["zone"]
        set_value(self.zone_kind, spec["shape"])
        set_value(self.zone_center, _mm3(spec["center_m"]))
        if spec["shape"] == "box":
            set_value(self.zone_size, _mm3(spec["size_m"]))
        else:
            r = spec["radius_m"]
            set_value(self.zone_size, _mm3((r, r, spec.get("height_m", 2 * r))))
        self.zone_gizmo.position = tuple(spec["center_m"])
        self.zone_gizmo.visible = True

    def _on_zone_gizmo(self, ev: Any) -> None:
        if ev.client_id is None:
            return
        sel = self._selected_zone()
        zone = next((z for z in self._zones if z["id"] == sel), None)
        if self.control.holder != ev.client_id or zone is None:
            if getattr(ev, "phase", "") == "start":
                self._notify(ev.client, "Not in control", "only the controlling browser can "
                             "move a keep-out zone", "yellow")
            if zone is not None:
                self.zone_gizmo.position = tuple(zone["zone"]["center_m"])
            return
        if getattr(ev, "phase", "end") != "end":
            return  # the zone moves on release: one audit record and one re-plan per move
        set_value(self.zone_center, _mm3(self.zone_gizmo.position))
        self._command(ev, self._do_zone_apply)

    def _do_zone_add(self, cid: int) -> None:
        z = self._svc(cid).add_zone(self._zone_spec())
        self._zones_changed(z["id"])

    def _do_zone_apply(self, cid: int) -> None:
        sel = self._selected_zone()
        if sel == "(none)":
            raise ServiceRefused(0, "no_zone", "select a zone first")
        svc = self._svc(cid)
        new = svc.add_zone(self._zone_spec())
        self.zone_names.replace(sel, new["id"])  # the moved zone keeps its name
        svc.delete_zone(sel)
        self._zones_changed(new["id"])

    def _do_zone_delete(self, cid: int) -> None:
        sel = self._selected_zone()
        if sel == "(none)":
            raise ServiceRefused(0, "no_zone", "no zone selected")
        self._svc(cid).delete_zone(sel)
        self._zones_changed()

    # =========================================================================================
    # background loops
    # =========================================================================================
    def _display_loop(self) -> None:
        """Show each telemetry sample when it arrives (not at the next tick of a clock of its
        own: that waited up to a period), at most ``display_hz`` times a second; without
        telemetry, every period."""
        period = 1.0 / self.options.display_hz
        last_pos: dict[str, float] = {}
        last_state: tuple[str, bool, str | None] | None = None
        shown = time.monotonic() - period
        while not self._quit.is_set():
            self._quit.wait(max(0.0, shown + period - time.monotonic()))  # the rate cap
            self.feed.wait_fresh(period)
            if self._quit.is_set():
                return
            shown = time.monotonic()
            try:
                snap = self.feed.snapshot
                if not snap.positions:
                    self.safety.state_md.content = ("**Waiting for telemetry from the motion "
                                                    "service**")
                    continue
                if snap.positions != last_pos:
                    self.scene.show_robot({**snap.positions, **self._passive})
                    moved_other = any(
                        abs(snap.positions.get(k, 0.0) - v) > 1e-6 for k, v in last_pos.items()
                        if not k.startswith(f"{self.arm}_j2") and
                        not k.startswith(f"{self.arm}_j3"))
                    last_pos = dict(snap.positions)
                    self._record_executed(snap)
                    if moved_other:
                        self._assess()
                    else:
                        self._request_heatmap()
                status = (snap.state, bool(snap.estop_latched), snap.fault)
                if status != last_state:
                    self.safety.show_state(*status)
                    last_state = status
                prog = snap.progress
                if prog and prog.get("duration"):
                    set_value(self.progress,
                              float(min(100.0, 100.0 * prog["t"] / prog["duration"])))
            except Exception:  # the display must keep running; details in the log
                log.exception("console display update failed")

    def _record_executed(self, snap: Any) -> None:
        with self._state_lock:
            pv, lease, arm = self.preview, self.lease, self.arm
            if pv is None or lease is None or pv.plan["arm"] != arm:
                return
            prog = snap.progress
            if not prog or prog.get("plan_id") != pv.plan["id"]:
                return
            self.executed.append((float(prog["t"]), snap.positions[f"{arm}_j2_shoulder"],
                                  snap.positions[f"{arm}_j3_elbow"]))
        if len(self.executed) % 5 == 0:
            self._update_plot()

    def _update_plot(self) -> None:
        with self._state_lock:
            pv = self.preview
            ex = np.array(self.executed) if self.executed else np.zeros((0, 3))
        if pv is None:
            return
        scales, series, data = plot_frame(pv.times, pv.q, ex)
        self.plot.scales = scales
        if series != self.plot.series:
            self.plot.series = series
        self.plot.data = data

    def _lease_loop(self) -> None:
        while not self._quit.wait(self.options.lease_renew_s):
            with self._state_lock:
                lease = self.lease
            if lease is None:
                try:
                    self._check_handover()
                except Exception:  # the lease keeper must keep running; details in the log
                    log.exception("control hand-over check failed")
                continue
            snap = self.feed.snapshot
            if snap.state not in ("EXECUTING", "APPROVED"):
                with self._state_lock:
                    if self.lease is lease:
                        self.lease = None
                self._execution_ended(snap)
                continue
            if not self.presence.present(lease["client"]):
                self._operator_gone(f"browser {lease['client']} stopped answering")
                continue
            # Both ways at once: on the telemetry socket (never blocks; served by the service)
            # and over HTTP from a thread of its own (answered by the service's front door
            # however busy the service is). Whichever arrives first keeps the lease.
            self.feed.renew(lease["lease_id"], lease.get("token"))
            self._renew_due = (lease["client"], lease["lease_id"])
            self._renew_wake.set()

    def _http_renew_loop(self) -> None:
        """Send the lease loop's latest renewal over HTTP (one in flight at a time; a newer
        one replaces a waiting one, so a slow answer never queues renewals)."""
        while not self._quit.is_set():
            self._renew_wake.wait()
            self._renew_wake.clear()
            due, self._renew_due = self._renew_due, None
            if due is None or self._quit.is_set():
                continue
            with contextlib.suppress(ConsoleServiceError):
                self._svc(due[0]).renew(due[1])

    def _execution_ended(self, snap: Any) -> None:
        self._update_plot()
        set_value(self.progress, 100.0 if snap.state == "DONE" else self.progress.value)
        colour = "green" if snap.state == "DONE" else "red"
        self._notify(None, f"Motion {snap.state.lower()}",
                     snap.fault or f"the robot is {snap.state}", colour, everyone=True)
        with self._state_lock:
            pv = self.preview
        self._discard_plan(f"Plan {pv.plan['id'][:8]} ended: {snap.state}." if pv is not None
                           else f"Motion ended: {snap.state}.")
        self._reset_target()

    def _request_heatmap(self) -> None:
        if not self._heat_wake.is_set():
            self._heat_requested = time.perf_counter()
        self._heat_wake.set()

    def _heatmap_loop(self) -> None:
        while not self._quit.is_set():
            self._heat_wake.wait()
            if self._quit.is_set():
                return
            self._heat_wake.clear()
            t0 = self._heat_requested
            try:
                self._draw_heatmap()
                self.heatmap_latency_ms.append((time.perf_counter() - t0) * 1e3)
                del self.heatmap_latency_ms[:-500]
            except Exception:
                log.exception("heatmap update failed")
            time.sleep(0.02)  # at most ~30 frames/s: the browser cannot show more anyway

    def _draw_heatmap(self) -> None:
        state = self.joint_state()
        if not state:
            return
        with self._state_lock:
            arm, a, pv = self.arm, self.assessment, self.preview
            ex = np.array(self.executed)[:, 1:] if self.executed else None
        layers = self.heatmap.get(self.params, state, arm, self._zone_models(),
                                  self._resolution())
        current = np.array([state[f"{arm}_j2_shoulder"], state[f"{arm}_j3_elbow"]])
        goals = a.goals() if a is not None and a.arm == arm else None
        valid = a.goal_valid() if a is not None and goals else None
        shown = pv.plan if pv is not None and pv.plan["arm"] == arm else None
        footprint = self._search_footprint(shown)
        img = render(layers, current=current, goals=goals, goal_valid=valid,
                     path=pv.q if shown is not None and pv is not None else None,
                     executed=ex, size_px=self.options.heatmap_px,
                     underlay=footprint.draw if footprint is not None else None)
        self.heat_img.image = img

    def _search_footprint(self, plan: dict[str, Any] | None) -> MapFootprint | None:
        """The search footprint to draw for ``plan`` (the plan on the map, or None), fetched
        once per plan while "Show search footprint" is ticked; its caption under the map.
        None (and no caption) without a plan or with the box unticked: a stale, discarded or
        other arm's plan is no plan on the map (heatmap thread only)."""
        fp: MapFootprint | None = None
        caption = ""
        if plan is not None and self.footprint_cb.value:
            cached = self._footprint
            if cached is None or cached[0] != plan["id"]:
                try:
                    got: MapFootprint | str = MapFootprint.from_api(
                        self.service.search_footprint(plan["id"]))
                except (ConsoleServiceError, ValueError) as exc:
                    got = f"Search footprint not available: {_md_escape(str(exc))}"
                cached = self._footprint = (plan["id"], got)
            if isinstance(cached[1], MapFootprint):
                fp = cached[1]
                caption = fp.caption()
            else:
                caption = cached[1]
        if caption != self._footprint_caption:
            self._footprint_caption = caption
            self.footprint_md.content = caption
        return fp
