"""The console's Procedure tab: a surgical plan loaded and registered, and the separation-time
procedure run from it as one guided flow.

What the OR team does in the tab:

1. **Load the plan.** Pick a plan file from the list (the files in ``examples/plans`` and in
   the console's plans directory, by default ``<data dir>/plans``) and press *Load plan*, or
   upload one from this computer. The fiducials are registered at once; the panel shows the
   fiducial registration error (RMS, worst fiducial, each fiducial) against the configured
   limits. A plan above them, a malformed file or one that does not fit the procedure is
   refused with the reason, and the procedure in use (if any) stays as it was.
2. **Do each action in order.** A motion is planned, previewed, approved and executed in the
   tab itself (*Plan motion*, *Play motion preview*, *Approve motion...*, *Execute motion*),
   through the same service commands as the Motion tab: the approval sends exactly the
   previewed plan's hash, and the service refuses anything else. A motion is done only when
   the robot ended DONE with the tool at the target (REACHED_MM / REACHED_DEG of the pose,
   by the forward kinematics of the final joint state). A confirmation is a button that names
   what is confirmed ("Confirm: Left end effector fixed to the left bone segment").
3. Steps get a done mark when all their actions are done; the panel says when the procedure
   is complete.

The Procedure tab owns its plan: planning here discards a plan on the Motion tab, and a plan
made on the Motion tab afterwards makes this one stale (the service approves only the latest
plan; the panel checks it too). The C-space map follows the moving arm; the path and the ghost
(all six joints) are drawn in the shared 3D scene.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import viser

from app.console.gui_values import set_value
from app.console.service_client import ConsoleServiceError, ServiceClient, ServiceRefused
from app.console.surgical_procedure import (
    CONFIRMATIONS,
    ClearPosition,
    Confirmation,
    Motion,
    Procedure,
    ProcedureError,
    ProcedureRun,
    load_procedure,
    procedure_from_text,
    reached,
)
from robot_description.errors import RobotDescriptionError
from robot_description.kinematics import forward_kinematics, tool_link
from robot_description.parameters import RobotParams
from robot_description.registration import RegistrationLimits

log = logging.getLogger(__name__)

EXAMPLE_PLANS = Path(__file__).resolve().parents[2] / "examples" / "plans"
"""The example plans shipped with the software."""
DEFAULT_PLAN = EXAMPLE_PLANS / "mandible_reconstruction.json"
MAX_UPLOAD_BYTES = 1_000_000
"""Largest plan file accepted by upload [bytes]."""


class ConsoleHost(Protocol):
    """What the panel uses of app.console.console.OperatorConsole (its shared machinery:
    control, the command lock, notifications, the execution lease, the scene)."""

    server: viser.ViserServer
    params: RobotParams
    control: Any
    service: ServiceClient
    scene: Any
    feed: Any
    presence: Any
    preview: Any
    lease: dict[str, Any] | None
    _state_lock: Any
    _quit: threading.Event

    def _command(self, ev: viser.GuiEvent, fn: Callable[[int], None]) -> None: ...
    def _svc(self, client_id: int | None) -> ServiceClient: ...
    def _operator(self, client_id: int | None) -> Any: ...
    def _notify(self, client: viser.ClientHandle | None, title: str, body: str,
                colour: str = "red", everyone: bool = False) -> None: ...
    def _invalidate_plan(self) -> None: ...
    def _reset_target(self) -> None: ...
    def select_arm(self, arm: str) -> None: ...
    def joint_state(self) -> dict[str, float]: ...


@dataclass(frozen=True)
class MotionPreview:
    """A procedure motion's plan on screen.

    Attributes:
        index: The action it is for (ProcedureRun position).
        plan: The service's plan (HTTP answer).
        times: (K,) sample instants [s].
        names: The arm's active joints, J1..J6.
        q: (K, 6) their positions [m, rad].
        trace: (K, 3) tool points, robot frame [m].
    """

    index: int
    plan: dict[str, Any]
    times: np.ndarray
    names: tuple[str, ...]
    q: np.ndarray
    trace: np.ndarray


def plan_files(dirs: Sequence[Path]) -> dict[str, Path]:
    """Label -> path of the ``*.json`` files in ``dirs`` (missing directories are skipped).

    A file is labelled ``<folder name>/<file name>``, or by its full path when an earlier
    directory has the same folder name (so that a label never leaves the source in doubt).
    """
    out: dict[str, Path] = {}
    seen: set[str] = set()
    for d in dirs:
        if not d.is_dir():
            continue
        short = d.name not in seen
        seen.add(d.name)
        for f in sorted(d.glob("*.json")):
            out[f"{d.name}/{f.name}" if short else str(f)] = f
    return out


def _md(text: str) -> str:
    """``text`` shown literally in viser's markdown."""
    return "".join(f"\\{c}" if c in "\\`*_{}[]()#+-.!|<>~" else c for c in text)


def _joint_text(names: Sequence[str], q: np.ndarray) -> str:
    """``"J1 100.0 mm, J2 -32.1 deg, ..."`` of an arm's six joints [m, rad]."""
    parts = []
    for k, (n, v) in enumerate(zip(names, q, strict=True)):
        parts.append(f"J{k + 1} {v * 1e3:.1f} mm" if n.endswith("_lift")
                     else f"J{k + 1} {math.degrees(v):.1f} deg")
    return ", ".join(parts)


class ProcedurePanel:
    """The Procedure tab's GUI and flow (build it inside the tab's container).

    Args:
        host: The console.
        plan_dirs: Directories whose plan files are offered (besides uploads).
        limits: When a registration is refused (the console's configuration).
        default_plan: Loaded at start (None: nothing until the operator loads a plan).
    """

    def __init__(self, host: ConsoleHost, plan_dirs: Sequence[Path],
                 limits: RegistrationLimits, default_plan: Path | None = DEFAULT_PLAN) -> None:
        self.host = host
        self.plan_dirs = tuple(plan_dirs)
        self.limits = limits
        self.run: ProcedureRun | None = None
        self.preview: MotionPreview | None = None
        self.approved_id: str | None = None
        self.executing: str | None = None  # plan id of the motion under way
        self._lock = threading.RLock()
        gui = host.server.gui
        self._files = plan_files(self.plan_dirs)
        labels = tuple(self._files) or ("(no plan files)",)
        self.file_dd = gui.add_dropdown("Plan file", labels, initial_value=labels[0])
        self.load_btn = gui.add_button("Load plan", icon=viser.Icon.FILE_IMPORT)
        self.rescan_btn = gui.add_button("Rescan plan files", color="gray")
        self.upload_btn = gui.add_upload_button("Load plan from this computer...",
                                                mime_type="application/json,.json",
                                                icon=viser.Icon.UPLOAD)
        self.plan_md = gui.add_markdown("No surgical plan loaded.")
        self.steps_md = gui.add_markdown("")
        self.action_md = gui.add_markdown("")
        self.speed = gui.add_slider("Procedure speed [%]", min=1, max=100, step=1,
                                    initial_value=25)
        self.plan_btn = gui.add_button("Plan motion", icon=viser.Icon.ROUTE)
        self.play_btn = gui.add_button("Play motion preview", disabled=True,
                                       icon=viser.Icon.PLAYER_TRACK_NEXT)
        self.approve_btn = gui.add_button("Approve motion...", disabled=True,
                                          icon=viser.Icon.CIRCLE_CHECK)
        self.execute_btn = gui.add_button("Execute motion", disabled=True, color="green",
                                          icon=viser.Icon.PLAYER_PLAY)
        # One button per confirmation text: a double click confirms that action only, never
        # the next one as well.
        self.confirm_btns: dict[str, viser.GuiButtonHandle] = {}
        for text in CONFIRMATIONS:
            btn = gui.add_button(f"Confirm: {text}", color="teal", visible=False,
                                 icon=viser.Icon.CHECK)
            btn.on_click(self._confirm_on_click(text))
            self.confirm_btns[text] = btn
        self.progress = gui.add_progress_bar(0.0, animated=False)
        # Inputs an observer edits are put back (only the controlling browser sets them).
        self._accepted: dict[int, Any] = {id(h): h.value for h in (self.file_dd, self.speed)}
        for h in (self.file_dd, self.speed):
            h.on_update(self._guard_input)
        self.load_btn.on_click(lambda ev: host._command(ev, self._do_load_file))
        self.rescan_btn.on_click(lambda ev: self._rescan())
        self.upload_btn.on_upload(lambda ev: host._command(ev, self._do_load_upload))
        self.plan_btn.on_click(lambda ev: host._command(ev, self._do_plan))
        self.play_btn.on_click(lambda ev: self._play())
        self.approve_btn.on_click(lambda ev: host._command(ev, self._do_approve_dialog))
        self.execute_btn.on_click(lambda ev: host._command(ev, self._do_execute))
        if default_plan is not None:
            try:
                self._use(load_procedure(default_plan, self.limits, host.params))
            except (RobotDescriptionError, ProcedureError) as exc:
                self._refused(str(exc))
        self._refresh()

    def _guard_input(self, ev: Any) -> None:
        handle = ev.target
        if ev.client_id is None:  # set by the console itself
            self._accepted[id(handle)] = handle.value
            return
        if self.host.control.holder != ev.client_id:
            self.host._notify(ev.client, "Not in control", "only the controlling browser can "
                              "change the procedure's settings; your change was undone",
                              "yellow")
            old = self._accepted.get(id(handle))
            if old is not None and handle.value != old:
                handle.value = old
            return
        self._accepted[id(handle)] = handle.value

    # -- loading ----------------------------------------------------------------------------
    def _rescan(self) -> None:
        self._files = plan_files(self.plan_dirs)
        labels = tuple(self._files) or ("(no plan files)",)
        self.file_dd.options = labels
        if self.file_dd.value not in labels:
            set_value(self.file_dd, labels[0])

    def _passive(self) -> dict[str, float]:
        """The passive joints [m or rad] of the robot now (the IK of a pose depends on them)."""
        st = self.host.joint_state()
        return {k: v for k, v in st.items() if "passive" in k}

    def _check_idle(self, what: str = "load a plan") -> None:
        with self._lock:
            if self.executing is not None:
                raise ServiceRefused(0, "motion_running", f"a procedure motion is running; "
                                     f"{what} when it has ended")
        with self.host._state_lock:
            if self.host.lease is not None:
                raise ServiceRefused(0, "motion_running", f"a motion is running; {what} when "
                                     "it has ended")

    def _do_load_file(self, cid: int) -> None:
        self._check_idle()
        self._rescan()
        path = self._files.get(str(self.file_dd.value))
        if path is None:
            raise ServiceRefused(0, "no_plan_file", "choose a plan file first")
        try:
            proc = load_procedure(path, self.limits, self.host.params, self._passive())
        except (RobotDescriptionError, ProcedureError) as exc:
            self._refused(str(exc))
            raise ServiceRefused(0, "plan_refused", str(exc)) from None
        self._use_or_ask(cid, proc)

    def _use_or_ask(self, cid: int, proc: Procedure) -> None:
        """Use ``proc``; while a procedure is under way, only after the operator confirms
        that it is to be discarded (its arms may be fixed to the patient's bones)."""
        with self._lock:
            run = self.run
        cur = run.current() if run is not None else None
        if run is None or cur is None or cur[0] == 0:
            self._use(proc)
            return
        client = self.host.server.get_clients().get(cid)
        if client is None:
            return
        modal = client.gui.add_modal("Discard the procedure in progress?")
        with modal:
            client.gui.add_markdown(
                f"The procedure of **{_md(run.procedure.plan_name)}** is at action "
                f"{cur[0] + 1} of {len(run.procedure.actions)} "
                f"({_md(run.procedure.steps[cur[1]].title)}). Loading "
                f"**{_md(proc.plan_name)}** starts again from step 1, whatever the arms hold "
                "now.")
            yes = client.gui.add_button("Discard and load the new plan", color="red")
            no = client.gui.add_button("Keep the procedure in progress")

        def discard(ev: viser.GuiEvent) -> None:
            modal.close()
            self.host._command(ev, lambda c: self._replace(run, proc))

        yes.on_click(discard)
        no.on_click(lambda ev: modal.close())

    def _replace(self, run: ProcedureRun, proc: Procedure) -> None:
        self._check_idle()
        with self._lock:
            if self.run is not run:
                raise ServiceRefused(0, "stale", "the procedure changed meanwhile; load again")
        log.warning("procedure of %s discarded at action %s for %s",
                    run.procedure.plan_name, run.position + 1, proc.plan_name)
        self._use(proc)

    def _do_load_upload(self, cid: int) -> None:
        self._check_idle()
        up = self.upload_btn.value
        name = Path(up.name).name or "upload"
        if len(up.content) > MAX_UPLOAD_BYTES:
            msg = f"{name} is {len(up.content)} bytes; a plan file is at most {MAX_UPLOAD_BYTES}"
            self._refused(msg)
            raise ServiceRefused(0, "plan_refused", msg)
        try:
            proc = procedure_from_text(up.content.decode("utf-8"), f"upload: {name}",
                                       self.limits, self.host.params, self._passive())
        except UnicodeDecodeError:
            msg = f"{name} is not UTF-8 text"
            self._refused(msg)
            raise ServiceRefused(0, "plan_refused", msg) from None
        except (RobotDescriptionError, ProcedureError) as exc:
            self._refused(str(exc))
            raise ServiceRefused(0, "plan_refused", str(exc)) from None
        self._use_or_ask(cid, proc)

    def _use(self, proc: Procedure) -> None:
        """Make ``proc`` the procedure in use, from its first action."""
        with self._lock:
            self.run = ProcedureRun(proc)
            self._discard()
        reg = proc.registration
        per = ", ".join(f"{_md(n)} {e * 1e3:.2f}" for n, e in zip(reg.names, reg.errors_m,
                                                                  strict=True))
        self.plan_md.content = (
            f"**Plan:** {_md(proc.plan_name)}  \n"
            f"from {_md(proc.source)}  \n"
            f"Registration <span style='color:#080'>**accepted**</span>: "
            f"**FRE {reg.fre_rms_mm:.2f} mm RMS**, max {reg.fre_max_mm:.2f} mm at "
            f"{_md(reg.worst)} ({len(reg.names)} fiducials; limits "
            f"{self.limits.max_rms_mm:g} mm RMS, {self.limits.max_fiducial_mm:g} mm per "
            f"fiducial)  \nper fiducial [mm]: {per}")
        log.info("procedure plan loaded: %s from %s (%s)", proc.plan_name, proc.source,
                 reg.summary())
        self._refresh()

    def _refused(self, why: str) -> None:
        with self._lock:
            run = self.run
        keep = (f"The procedure in use is still **{_md(run.procedure.plan_name)}** "
                f"({_md(run.procedure.registration.summary())}), where it was."
                if run is not None else "No procedure is in use.")
        self.plan_md.content = (f"<span style='color:#c00'>**Plan refused**</span>: {_md(why)}"
                                f"  \n{keep}")
        log.warning("surgical plan refused: %s", why)

    # -- display -----------------------------------------------------------------------------
    def _refresh(self) -> None:
        """Redraw the step list, the current action and which buttons are offered (one
        writer at a time: callbacks and the motion watcher both call it)."""
        with self._lock:
            self._redraw()

    def _redraw(self) -> None:
        with self._lock:
            run, pv, approved, executing = self.run, self.preview, self.approved_id, \
                self.executing
        if run is None:
            self.steps_md.content = ""
            self.action_md.content = "Load a surgical plan to start the procedure."
            self._offer(None)
            return
        cur = run.current()
        proc = run.procedure
        lines = []
        k = 0
        for s, step in enumerate(proc.steps):
            n = len(step.actions)
            all_done = run.is_done(k + n - 1)
            here = cur is not None and cur[1] == s
            mark = "\u2714" if all_done else ("\u27a4" if here else "\u25cb")
            lines.append(f"{mark} **{_md(step.title)}**" if here else f"{mark} {_md(step.title)}")
            if here:
                lines.append(f"&nbsp;&nbsp;&nbsp;{_md(step.instruction)}")
                for j, a in enumerate(step.actions):
                    sub = ("\u2714" if run.is_done(k + j) else
                           "\u27a4" if cur is not None and cur[0] == k + j else "\u25cb")
                    text = a.label if isinstance(a, Motion) else f"confirm: {a.text}"
                    lines.append(f"&nbsp;&nbsp;&nbsp;{sub} {_md(text)}")
            k += n
        if cur is None:
            n_m = len(proc.motions)
            lines.append(f"\n<span style='color:#080'>**Procedure complete**</span>: all "
                         f"{len(proc.steps)} steps done ({n_m} motions, "
                         f"{len(proc.actions) - n_m} confirmations).")
        self.steps_md.content = "  \n".join(lines)
        if cur is None:
            self.action_md.content = ""
            self._offer(None)
            return
        index, _, action = cur
        if isinstance(action, Confirmation):
            self.action_md.content = (f"Action {index + 1} of {len(proc.actions)}: the team "
                                      f"confirms: **{_md(action.text)}**")
            self._offer(action)
            return
        self.action_md.content = self._motion_text(index, action, pv, approved, executing)
        self._offer(action)

    def _motion_text(self, index: int, m: Motion, pv: MotionPreview | None,
                     approved: str | None, executing: str | None) -> str:
        t = m.target
        where = (f"non-interference position ({t.describe()})" if isinstance(t, ClearPosition)
                 else f"tool at {t.describe()} (plan step {_md(t.plan_step)}, registered)")
        total = len(self.run.procedure.actions) if self.run else 0
        text = f"Action {index + 1} of {total}, a motion: **{_md(m.label)}**  \ntarget: {where}"
        if m.carrying:
            text += f"  \ncarrying {_md(m.carrying)}"
        if pv is not None and pv.index == index:
            p = pv.plan
            v = p["verification"]
            text += (f"  \n**Plan {p['id'][:8]}** ({p['branch'] or 'joints'}): duration "
                     f"**{p['trajectory']['duration_s']:.2f} s**, path "
                     f"{p['planner']['length_deg']:.1f} deg, margin "
                     f"{p['clearance_margin_mm']:.0f} mm, min 3D clearance "
                     f"**{v['min_cross_arm_clearance_mm']:.1f} mm**"
                     f"{' (certified)' if v.get('certified') else ''}")
            if executing == p["id"]:
                text += "  \n**Executing...**"
            elif approved == p["id"]:
                text += "  \nApproved: press *Execute motion*."
            else:
                text += "  \nPreview it, then *Approve motion...*"
        return text

    def _offer(self, action: Motion | Confirmation | None) -> None:
        with self._lock:
            pv, approved, executing = self.preview, self.approved_id, self.executing
        is_motion = isinstance(action, Motion)
        for text, btn in self.confirm_btns.items():
            btn.visible = isinstance(action, Confirmation) and action.text == text
        for b in (self.plan_btn, self.play_btn, self.approve_btn, self.execute_btn,
                  self.speed):
            b.visible = is_motion
        busy = executing is not None
        self.plan_btn.disabled = busy
        self.play_btn.disabled = pv is None or busy
        self.approve_btn.disabled = pv is None or busy or approved is not None
        self.execute_btn.disabled = pv is None or busy or approved != pv.plan["id"]
        self.load_btn.disabled = busy

    def _discard(self) -> None:
        """Drop the previewed or approved motion (lock held by the caller or not needed)."""
        with self._lock:
            had = self.preview is not None
            self.preview = None
            self.approved_id = None
        if had:
            self.host.scene.show_path(None)
            self.host.scene.show_ghost(None, None)

    # -- a confirmation -----------------------------------------------------------------------
    def _confirm_on_click(self, text: str) -> Callable[[viser.GuiEvent], None]:
        """The click handler of the button that confirms ``text`` (that text only)."""
        return lambda ev: self.host._command(ev, lambda c: self._do_confirm(c, text))

    def _do_confirm(self, cid: int, text: str) -> None:
        with self._lock:
            run = self.run
            cur = run.current() if run is not None else None
            if run is None or cur is None or not isinstance(cur[2], Confirmation) \
                    or cur[2].text != text:
                raise ServiceRefused(0, "not_current", f"'{text}' is not the action to confirm "
                                     "now")
        # In the service's audit log first (durable, under the operator's name): a confirmation
        # the log does not hold is not done, and the procedure does not move on.
        self.host._svc(cid).confirm(run.procedure.plan_name[:64], cur[0] + 1, text[:200])
        with self._lock:
            if self.run is run and run.current() == cur:  # commands run one at a time
                run.done(cur[0])
        who = self.host._operator(cid)
        log.info("procedure confirmation by %s: %s", who.name if who else f"browser {cid}", text)
        self.host._notify(None, "Confirmed", text, "green", everyone=True)
        self._refresh()

    # -- a motion: plan, preview, approve, execute --------------------------------------------
    def _current_motion(self) -> tuple[int, Motion]:
        with self._lock:
            run = self.run
        cur = run.current() if run is not None else None
        if cur is None or not isinstance(cur[2], Motion):
            raise ServiceRefused(0, "no_motion", "the current action is not a motion")
        return cur[0], cur[2]

    def _do_plan(self, cid: int) -> None:
        self._check_idle("plan the next motion")
        index, m = self._current_motion()
        self._discard()
        self.host._invalidate_plan()  # the Motion tab's plan is superseded by this one
        self.host.select_arm(m.arm)  # the map shows the moving arm
        self.host._reset_target()
        state = self.host.joint_state()
        ok, off = reached(self.host.params, m, state)
        if ok:
            with self._lock:
                if self.run is not None:
                    self.run.done(index, f"already there ({off})")
            self.host._notify(None, "Already there", f"{m.label}: the arm is at its target "
                              f"({off})", "blue", everyone=True)
            self._refresh()
            return
        self.action_md.content += "  \nPlanning..."
        svc = self.host._svc(cid)
        try:
            plan = svc.plan(m.arm, m.target.goal(), float(self.speed.value) / 100.0)
            traj = self.host.service.trajectory(plan["id"], 400)
        except ConsoleServiceError:
            self._refresh()
            raise
        self._show(index, m, plan, traj, state)

    def _show(self, index: int, m: Motion, plan: dict[str, Any], traj: dict[str, Any],
              state: dict[str, float]) -> None:
        names = tuple(j.name for j in self.host.params.arm(m.arm).joints if not j.passive)
        cols = [traj["joint_names"].index(n) for n in names]
        rows = np.asarray(traj["positions"], dtype=float)[:, cols]
        units = [traj["units"][c] for c in cols]
        q = np.column_stack([np.radians(rows[:, k]) if u == "deg" else rows[:, k]
                             for k, u in enumerate(units)])
        trace = []
        link = tool_link(m.arm)
        for row in q:
            s = {**state, **dict(zip(names, map(float, row), strict=True))}
            trace.append(forward_kinematics(self.host.params, s)[link][:3, 3])
        pv = MotionPreview(index, plan, np.asarray(traj["times_s"], dtype=float), names, q,
                           np.array(trace))
        with self._lock:
            self.preview = pv
            self.approved_id = None
        self.host.scene.show_path(pv.trace)
        self._ghost(pv, len(q) - 1)
        self._refresh()

    def _ghost(self, pv: MotionPreview, k: int) -> None:
        state = {**self.host.joint_state(), **dict(zip(pv.names, map(float, pv.q[k]),
                                                       strict=True))}
        self.host.scene.show_ghost(pv.plan["arm"], state, ok=True)

    def _play(self) -> None:
        """Move the ghost along the previewed motion (display only: any browser may)."""
        with self._lock:
            pv = self.preview
        if pv is None:
            return
        span = min(4.0, max(1.5, float(pv.times[-1])))
        t0 = time.monotonic()
        while not self.host._quit.is_set():
            with self._lock:
                if self.preview is not pv:
                    return
            frac = min(1.0, (time.monotonic() - t0) / span)
            k = int(np.clip(np.searchsorted(pv.times, frac * pv.times[-1]), 0, len(pv.times) - 1))
            self._ghost(pv, k)
            if frac >= 1.0:
                return
            time.sleep(0.05)

    def _checked_preview(self, plan_id: str | None = None) -> MotionPreview:
        """The preview, if it is still the one to act on (current action, nothing newer)."""
        with self._lock:
            pv, run = self.preview, self.run
        if pv is None:
            raise ServiceRefused(0, "no_plan", "plan the motion first")
        cur = run.current() if run is not None else None
        if cur is None or cur[0] != pv.index or (plan_id is not None
                                                 and pv.plan["id"] != plan_id):
            raise ServiceRefused(0, "stale_plan", "the plan on screen changed; plan again")
        if self.host.preview is not None:
            self._discard()
            self._refresh()
            raise ServiceRefused(0, "stale_plan", "a plan made on the Motion tab replaced this "
                                 "one; plan the procedure motion again")
        return pv

    def _do_approve_dialog(self, cid: int) -> None:
        pv = self._checked_preview()
        client = self.host.server.get_clients().get(cid)
        if client is None:
            return
        p = pv.plan
        arm = p["arm"]
        t = p["trajectory"]
        m = self.run.procedure.actions[pv.index][1] if self.run else None
        label = m.label if isinstance(m, Motion) else arm
        peak = max(t["peak_speeds"][n] for n in pv.names if not n.endswith("_lift"))
        carrying = f", carrying {m.carrying}" if isinstance(m, Motion) and m.carrying else ""
        modal = client.gui.add_modal("Approve this motion?")
        with modal:
            client.gui.add_markdown(
                f"**{_md(label)}**{_md(carrying)}.  \n"
                f"The **{arm} arm** moves from {_joint_text(pv.names, pv.q[0])}  \n"
                f"to {_joint_text(pv.names, pv.q[-1])}; the other arms hold.  \n"
                f"Duration **{t['duration_s']:.2f} s**, peak joint speed **{peak:.1f} deg/s** "
                f"({t['velocity_scale'] * 100:.0f} % of the limits).  \n"
                f"Minimum 3D clearance **{p['verification']['min_cross_arm_clearance_mm']:.1f} "
                f"mm**, planned with a {p['clearance_margin_mm']:.0f} mm margin.  \n"
                f"Plan `{p['id'][:12]}`, hash `{p['hash'][:16]}...`")
            yes = client.gui.add_button("Confirm approval", color="green")
            no = client.gui.add_button("Cancel")

        def confirm(ev: viser.GuiEvent) -> None:
            modal.close()
            self.host._command(ev, lambda c: self._do_approve(c, p["id"], p["hash"]))

        yes.on_click(confirm)
        no.on_click(lambda ev: modal.close())

    def _do_approve(self, cid: int, plan_id: str, plan_hash: str) -> None:
        self._checked_preview(plan_id)
        self.host._svc(cid).approve(plan_id, plan_hash)
        with self._lock:
            self.approved_id = plan_id
        self._refresh()

    def _do_execute(self, cid: int) -> None:
        pv = self._checked_preview()
        with self._lock:
            approved = self.approved_id
        if approved is None or approved != pv.plan["id"]:
            raise ServiceRefused(0, "not_approved", "approve the previewed motion first")
        if not self.host.presence.present(cid):
            raise ServiceRefused(0, "no_presence", "this browser's connection is not live")
        op = self.host._operator(cid)
        res = self.host._svc(cid).execute(approved)
        with self.host._state_lock:  # the console's lease keeper renews it while present
            self.host.lease = {**res, "client": cid, "token": op.token if op else None}
        with self._lock:
            self.executing = approved
        set_value(self.progress, 0.0)
        self._refresh()
        threading.Thread(target=self._watch, args=(pv, float(res["duration_s"])),
                         name="console-procedure-motion", daemon=True).start()

    def _watch(self, pv: MotionPreview, duration_s: float) -> None:
        """Follow the executing motion to its end; mark it done if the arm reached the
        target."""
        plan_id = pv.plan["id"]
        st: dict[str, Any] = {}
        while not self.host._quit.is_set():
            try:
                st = self.host.service.state()
            except ConsoleServiceError as exc:
                log.warning("procedure motion: state unavailable (%s)", exc)
                time.sleep(0.2)
                continue
            if st["state"] != "EXECUTING" and st.get("executing_plan") != plan_id:
                break
            prog = self.host.feed.snapshot.progress
            if prog and prog.get("plan_id") == plan_id and prog.get("duration"):
                set_value(self.progress,
                          float(min(100.0, 100.0 * prog["t"] / prog["duration"])))
            time.sleep(0.1)
        else:
            return
        with self._lock:
            self.executing = None
            run = self.run
        m = run.procedure.actions[pv.index][1] if run is not None else None
        self._discard()
        if isinstance(m, Motion) and st.get("state") == "DONE":
            ok, off = reached(self.host.params, m, {**st["positions"], **st["passive"]})
            if ok:
                set_value(self.progress, 100.0)
                with self._lock:
                    if self.run is run and run is not None:
                        run.done(pv.index, off)
                self.host._notify(None, "Procedure motion done", f"{m.label} ({off})", "green",
                                  everyone=True)
            else:
                self.host._notify(None, "Procedure motion off target",
                                  f"{m.label}: the motion ended but the arm is {off} "
                                  "from the target; it is not marked done: plan it again",
                                  everyone=True)
        elif isinstance(m, Motion):
            self.host._notify(None, "Procedure motion not done",
                              f"{m.label}: the robot is {st.get('state')} "
                              f"({st.get('reason', '')}); plan it again from where the arm is",
                              everyone=True)
        self._refresh()
