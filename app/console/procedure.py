"""The separation-time procedure (paper section V.B, steps 1-5) as fixed (J2, J3) joint goals on
the paper preset: the demonstration the console ran before it took its targets from the
surgical plan file.

The console's Procedure tab no longer uses it: it runs app.console.surgical_procedure, whose
targets are the registered poses of a plan file. This list stays because
bench/bench_envelope.py counts how many of these motions still plan under each tracking
envelope (a fixed workload, comparable between runs); tests/console/test_procedure.py keeps
it feasible.

Each step names what the surgical team does and the motions it needs; each motion is one arm
to a joint goal (J2, J3) [deg], planned with the other two arms as obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Motion:
    """One arm to a joint goal.

    Attributes:
        arm: ``"left"``, ``"middle"`` or ``"right"``.
        j2_deg, j3_deg: The goal (J2 shoulder, J3 elbow) [deg].
        why: What the motion is for, shown to the operator.
    """

    arm: str
    j2_deg: float
    j3_deg: float
    why: str


@dataclass(frozen=True)
class Step:
    """One step of the procedure: instructions and its motions, in order."""

    title: str
    instruction: str
    motions: tuple[Motion, ...] = ()


SEPARATION_TIME_PROCEDURE: tuple[Step, ...] = (
    Step("1. Initialise",
         "Bring every arm to a non-interference position before the team approaches.",
         (Motion("left", 60.0, -60.0, "left arm clear of the middle arm's workspace"),
          Motion("right", -60.0, 60.0, "right arm clear of the middle arm's workspace"))),
    Step("2. Side arms to the bone segments",
         "Left, then right arm to the planned positions; the surgeon fixes each end effector "
         "to its free bone segment and the segments are brought to their preoperative "
         "positions.",
         (Motion("left", 34.1, -52.5, "left arm to the left free bone segment"),
          Motion("right", -34.1, 52.5, "right arm to the right free bone segment"))),
    Step("3. Implant in",
         "Loosen the left arm and move it a safe distance away; the right arm keeps its "
         "position; the middle arm brings the implant to its target pose.",
         (Motion("left", 60.0, -60.0, "left arm released and moved away"),
          Motion("middle", -32.13, 130.18, "middle arm carries the implant to its target"))),
    Step("4. Fix the right side, middle arm out",
         "Hold the middle and right arms; fix implant and right bone segment with titanium "
         "nails; adjust the passive joint and loosen the middle arm; move it clear.",
         (Motion("middle", 0.0, 0.0, "middle arm to a collision-free position"),)),
    Step("5. Left side",
         "Reconnect the left arm to its free bone segment; after spatial registration it "
         "brings the segment to its target, where it is nailed to the implant.",
         (Motion("left", 34.1, -52.5, "left arm brings the left segment to the implant"),)),
)
"""The demonstration procedure (goals checked reachable in sequence by tests/console)."""
