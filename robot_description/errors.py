"""The robot description's exception tree: every failure derives from RobotDescriptionError,
itself under the project's root (planner.errors.MandibleError)."""

from planner.errors import MandibleError


class RobotDescriptionError(MandibleError):
    """Root of every error raised by the robot_description package."""


class ParameterError(RobotDescriptionError, ValueError):
    """robot.toml is missing a key, has an unknown key, or a value of the wrong type or range.

    The message names the offending key as a dotted path, e.g. ``arms.left.upper_arm.width``.
    """


class UnknownName(RobotDescriptionError, KeyError):
    """An arm, joint or link name that the robot does not have; the message lists valid names."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class InvalidPose(RobotDescriptionError, ValueError):
    """A target pose or joint value that is malformed: NaN/inf, wrong shape, not a rigid motion."""


class MissingJoint(InvalidPose):
    """A joint state lacks joint values that are needed; the message lists the missing ones."""


class RegistrationError(RobotDescriptionError, ValueError):
    """A fiducial set that cannot be registered or whose registration error is above the limit.

    Attributes:
        registration: The fit that was refused (its FRE), or None when no fit could be made
            (fewer than 3 fiducials, collinear ones, malformed input).
    """

    def __init__(self, message: str, registration: object | None = None) -> None:
        super().__init__(message)
        self.registration = registration


class PlanError(RobotDescriptionError, ValueError):
    """A surgical plan file that cannot be read or is invalid; the message names the field."""
