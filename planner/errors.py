"""The planner's exception tree: every failure the planner reports derives from PlannerError."""


class PlannerError(Exception):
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
