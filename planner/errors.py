"""The project's exception root, and the planner's exception tree.

``MandibleError`` is the root of every error the project raises: the planner's, the robot
description's (``RobotDescriptionError``) and the application's (``app.errors.AppError``). It
lives here because the planner is the lowest layer: every package may import it, and it
imports nothing of the project, so the root costs no upward import. Every failure the planner
reports derives from ``PlannerError``.
"""


class MandibleError(Exception):
    """Root of every error raised by the project (planner, robot_description, app)."""


class PlannerError(MandibleError):
    """Root of every error raised by the planner package."""


class InvalidInput(PlannerError, ValueError):
    """A malformed arm, obstacle, scene or option (NaN, negative size, reversed limits, ...)."""


class PlanningFailed(PlannerError):
    """A well-formed request that has no plan; ``status`` says why (CLI status string)."""

    status: str = "no_path"


class StartInCollision(PlanningFailed):
    """The start configuration collides with an obstacle (or with the clearance margin)."""

    status = "invalid_start"


class GoalInCollision(PlanningFailed):
    """The goal configuration collides with an obstacle (or with the clearance margin)."""

    status = "invalid_goal"


class NoPath(PlanningFailed):
    """Start and goal are free but not connected through the certified free space."""

    status = "no_path"
