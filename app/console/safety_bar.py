"""The safety bar: STOP, EMERGENCY STOP, the robot's state and who is in control, always on
screen (issue 13 defect 6: scrolling the panel hid the robot's state).

It is a panel of its own (viser's standalone panel, app.console.console docks the main panel
right), floating over the bottom-left corner of the 3D view, outside the main panel's scroll:
scrolling the main panel, or any tab of it, never moves it. Its height follows its content
(viser's auto-height floating window). Not at the top: viser shows its notifications (the
console's refusals among them) at the 3D view's top-left, 20 em wide, and a window there
would cover them. Reset e-stop / fault shows only while there is a
latched e-stop or a fault to reset.

Everything in it is server-scoped (every browser sees the same bar); STOP and E-STOP are
accepted from every logged-in browser (the console checks who pressed, not the bar).
"""

from __future__ import annotations

import viser

BAR_X_PX = 10.0
"""The bar's gap from the 3D view's left edge [CSS px]."""
BAR_Y_PX = -10.0
"""The bar's gap from the 3D view's bottom edge [CSS px] (negative: from the far edge)."""
BAR_WIDTH_PX = 230.0
"""The bar's width [CSS px]: the buttons' labels and a state line fit."""

STATE_COLOURS = {"ESTOP": "#c00", "FAULT": "#c00", "EXECUTING": "#080", "STOPPED": "#c60"}
"""Robot state -> the colour of its name in the bar (others dark grey)."""


def state_text(state: str, estop_latched: bool, fault: str | None) -> str:
    """The bar's robot-state line (markdown): the state in its colour, a latched e-stop, the
    fault."""
    colour = STATE_COLOURS.get(state, "#333")
    text = f"Robot: <span style='color:{colour}'>**{state}**</span>"
    if estop_latched:
        text += " - **E-STOP latched** (reset needed)"
    if fault:
        text += f"  \nFault: {fault}"
    return text


class SafetyBar:
    """The bar's handles; the console wires the buttons and writes the two lines.

    Attributes:
        panel: The floating panel.
        stop_btn: Controlled stop of the moving arm (any browser).
        estop_btn: Emergency stop of all arms (any browser), latched until reset.
        reset_btn: Reset a latched e-stop or a fault (the browser in control); hidden while
            there is nothing to reset.
        state_md: The robot's state line.
        control_md: Who holds control.
    """

    def __init__(self, gui: viser.GuiApi) -> None:
        self.panel = gui.add_panel()
        with self.panel.add_tab("Safety", icon=viser.Icon.ALERT_OCTAGON):
            self.stop_btn = gui.add_button("STOP", color="orange", icon=viser.Icon.PLAYER_STOP,
                                           hint="controlled stop (any browser)")
            self.estop_btn = gui.add_button("EMERGENCY STOP", color="red",
                                            icon=viser.Icon.ALERT_OCTAGON,
                                            hint="halt all arms at once; latched until reset")
            self.reset_btn = gui.add_button("Reset e-stop / fault", color="gray", visible=False)
            self.state_md = gui.add_markdown("**Connecting to the motion service...**")
            self.control_md = gui.add_markdown("Control: **nobody** (press *Take control*)")
        self.panel.float(x=BAR_X_PX, y=BAR_Y_PX, width=BAR_WIDTH_PX)

    def show_state(self, state: str, estop_latched: bool, fault: str | None) -> None:
        """The robot's state line, and the reset button while there is something to reset."""
        self.state_md.content = state_text(state, estop_latched, fault)
        resettable = estop_latched or state in ("ESTOP", "FAULT") or bool(fault)
        if self.reset_btn.visible != resettable:
            self.reset_btn.visible = resettable
