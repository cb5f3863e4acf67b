"""The motion stepper: Plan, Play preview, Approve and Execute, with the plan's summary and the
progress, as one card at the top of the Motion tab (issue 13 defect 6: after Plan they were
below the fold).

The card says which step is done and which comes next (:func:`steps_text`); the console
enables each button when its step is due (the service checks the order again). The card is
the first thing in the Motion tab, so it is on screen without scrolling at 1366x768 with a
plan's summary in it; the target's inputs follow it.
"""

from __future__ import annotations

from typing import Literal

import viser

Stage = Literal["target", "planned", "approved", "executing"]
"""Where the motion is: no plan yet (set the target and plan), planned (preview and approve),
approved (execute), executing."""

_STEPS = ("Plan", "Preview", "Approve", "Execute")


def steps_text(stage: Stage) -> str:
    """One line naming the four steps, the done ones ticked and the next one in bold."""
    done = {"target": 0, "planned": 1, "approved": 3, "executing": 3}[stage]
    parts = []
    for k, name in enumerate(_STEPS):
        if k < done:
            parts.append(f"~~{k + 1}. {name}~~ &#10003;")
        elif k == done or (stage == "planned" and k == 2):
            running = " (running)" if stage == "executing" else ""
            parts.append(f"**{k + 1}. {name}**{running}")
        else:
            parts.append(f"{k + 1}. {name}")
    return " &rarr; ".join(parts)


class MotionStepper:
    """The card's handles, built in the caller's current GUI container (the Motion tab).

    Attributes:
        steps_md: The steps line (:func:`steps_text`).
        plan_btn: Plan to the target.
        plan_md: The plan's summary (or why there is none).
        scrub: The preview's time [% of the plan's duration].
        play_btn: Play the preview (the ghost along the path).
        approve_btn: Approve the previewed plan (a dialog confirms it).
        execute_btn: Execute the approved plan.
        progress: The motion's progress [%].
    """

    def __init__(self, gui: viser.GuiApi) -> None:
        self.folder = gui.add_folder("Plan, preview, approve, execute")
        with self.folder:
            self.steps_md = gui.add_markdown(steps_text("target"))
            self.plan_btn = gui.add_button("Plan", icon=viser.Icon.ROUTE)
            self.plan_md = gui.add_markdown("No plan yet.")
            self.play_btn = gui.add_button("Play preview", disabled=True,
                                           icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.scrub = gui.add_slider("Preview t [%]", min=0, max=100, step=1,
                                        initial_value=100, disabled=True)
            self.approve_btn = gui.add_button("Approve...", disabled=True,
                                              icon=viser.Icon.CIRCLE_CHECK)
            self.execute_btn = gui.add_button("Execute", disabled=True, color="green",
                                              icon=viser.Icon.PLAYER_PLAY)
            self.progress = gui.add_progress_bar(0.0, animated=False)
        self._stage: Stage = "target"

    def show_stage(self, stage: Stage) -> None:
        """Mark the steps for ``stage``."""
        if stage != self._stage:
            self._stage = stage
            self.steps_md.content = steps_text(stage)
