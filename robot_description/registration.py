"""Rigid registration of paired fiducials, image -> robot coordinates (least squares).

Each fiducial is measured twice: in the image (planning CT) frame and in the robot frame (e.g.
touched with a tracked pointer). The rigid motion ``p_robot = R p_image + t`` that minimises
the sum of squared distances is the Kabsch fit: both point sets centred on their centroids,
``R`` from ``scipy.spatial.transform.Rotation.align_vectors`` (the least-squares rotation, SVD
inside), ``t = c_robot - R c_image``. The fiducial registration error (FRE) is the distance
``|R p_image + t - p_robot|`` per fiducial; its RMS over the set is the usual FRE figure.

A set is refused (RegistrationError) with fewer than 3 fiducials, when either point set is
(nearly) collinear (the rotation about the line is then unknown), or when the FRE's RMS or any
single fiducial's error is above RegistrationLimits. Lengths are metres inside; the limits and
the reported errors are millimetres (names ending ``_mm``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from robot_description.errors import RegistrationError

MM = 1e-3
"""One millimetre [m]."""


@dataclass(frozen=True)
class RegistrationLimits:
    """When a registration is refused [mm].

    Attributes:
        max_rms_mm: Largest accepted RMS FRE over the set (default 2.0 mm).
        max_fiducial_mm: Largest accepted error of any one fiducial (default 3.0 mm): with
            many fiducials one bad one moves the RMS little but stands out here.
        min_spread_mm: Least RMS distance of either point set from its best-fit line
            (default 1.0 mm); below it the set counts as collinear.
    """

    max_rms_mm: float = 2.0
    max_fiducial_mm: float = 3.0
    min_spread_mm: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_rms_mm", "max_fiducial_mm", "min_spread_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise RegistrationError(f"RegistrationLimits.{name} must be > 0, got {v!r}")


@dataclass(frozen=True, eq=False)
class Registration:
    """A fitted image -> robot rigid motion and its fiducial registration error.

    Attributes:
        transform: (4, 4) robot frame <- image frame [m] (read-only array).
        names: Fiducial names, in input order.
        errors_m: Per fiducial ``|T p_image - p_robot|`` [m], same order.
    """

    transform: np.ndarray
    names: tuple[str, ...]
    errors_m: tuple[float, ...]

    @property
    def fre_rms_mm(self) -> float:
        """RMS fiducial registration error [mm]."""
        return math.sqrt(sum(e * e for e in self.errors_m) / len(self.errors_m)) / MM

    @property
    def fre_max_mm(self) -> float:
        """Largest single fiducial's error [mm]."""
        return max(self.errors_m) / MM

    @property
    def worst(self) -> str:
        """Name of the fiducial with the largest error."""
        return self.names[int(np.argmax(self.errors_m))]

    def summary(self) -> str:
        """One line: ``"FRE 0.31 mm RMS, max 0.52 mm at F3 (5 fiducials)"``."""
        return (f"FRE {self.fre_rms_mm:.2f} mm RMS, max {self.fre_max_mm:.2f} mm at "
                f"{self.worst} ({len(self.names)} fiducials)")

    def to_robot(self, points_m: np.ndarray) -> np.ndarray:
        """Map image-frame points (N, 3) or (3,) [m] to the robot frame, same shape."""
        p = np.asarray(points_m, dtype=float)
        return p @ self.transform[:3, :3].T + self.transform[:3, 3]

    def pose_to_robot(self, pose_image: np.ndarray) -> np.ndarray:
        """(4, 4) image-frame pose [m] -> the same pose in the robot frame [m]."""
        return self.transform @ np.asarray(pose_image, dtype=float)


def _points(name: str, points: object) -> np.ndarray:
    try:
        p = np.array(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RegistrationError(f"{name} fiducials must be (N, 3) numbers [m]: {exc}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise RegistrationError(f"{name} fiducials must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise RegistrationError(f"{name} fiducials contain NaN or inf")
    return p


def line_spread_m(points_m: np.ndarray) -> float:
    """RMS distance [m] of (N, 3) points from their best-fit line (0 for collinear points)."""
    c = points_m - points_m.mean(axis=0)
    eig = np.linalg.eigvalsh(c.T @ c / len(c))  # ascending principal variances
    return math.sqrt(max(0.0, float(eig[0] + eig[1])))


def register_fiducials(
    image_m: np.ndarray | Sequence[Sequence[float]],
    robot_m: np.ndarray | Sequence[Sequence[float]],
    names: Sequence[str] | None = None,
    limits: RegistrationLimits | None = None,
) -> Registration:
    """Least-squares rigid fit of paired fiducials, image -> robot.

    Args:
        image_m: (N, 3) fiducials in the image frame [m].
        robot_m: (N, 3) the same fiducials in the robot frame [m], same order.
        names: N fiducial names for the messages (default ``F1 .. FN``).
        limits: When to refuse (default RegistrationLimits()).

    Returns:
        The Registration (transform robot <- image, per-fiducial errors).

    Raises:
        RegistrationError: fewer than 3 pairs, mismatched or malformed input, a (nearly)
            collinear point set, or an FRE above the limits (the message names the worst
            fiducial; ``.registration`` holds the refused fit).
    """
    lim = limits or RegistrationLimits()
    a, b = _points("image", image_m), _points("robot", robot_m)
    if len(a) != len(b):
        raise RegistrationError(f"{len(a)} image fiducials but {len(b)} robot fiducials")
    labels = tuple(names) if names is not None else tuple(f"F{k + 1}" for k in range(len(a)))
    if len(labels) != len(a):
        raise RegistrationError(f"{len(labels)} fiducial names for {len(a)} fiducials")
    if len(set(labels)) != len(labels):
        raise RegistrationError(f"fiducial names must be unique, got {list(labels)}")
    if len(a) < 3:
        raise RegistrationError(
            f"registration needs at least 3 fiducials that are not on one line, got {len(a)}")
    for frame, p in (("image", a), ("robot", b)):
        spread = line_spread_m(p) / MM
        if spread < lim.min_spread_mm:
            raise RegistrationError(
                f"the fiducials are (nearly) collinear in {frame} coordinates: their RMS "
                f"distance from the best-fit line is {spread:.3g} mm, below "
                f"{lim.min_spread_mm:g} mm; the rotation about that line is undetermined")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy warns when the rotation is not unique
        try:
            rot, _ = Rotation.align_vectors(b - cb, a - ca)
        except UserWarning as exc:
            raise RegistrationError(f"the fiducials do not fix a rotation: {exc}") from None
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = cb - T[:3, :3] @ ca
    T.setflags(write=False)
    errors = np.linalg.norm(a @ T[:3, :3].T + T[:3, 3] - b, axis=1)
    reg = Registration(T, labels, tuple(float(e) for e in errors))
    over = []
    if reg.fre_rms_mm > lim.max_rms_mm:
        over.append(f"RMS above the limit {lim.max_rms_mm:g} mm")
    if reg.fre_max_mm > lim.max_fiducial_mm:
        over.append(f"{reg.worst} above the single-fiducial limit {lim.max_fiducial_mm:g} mm")
    if over:
        raise RegistrationError(
            f"registration refused: {reg.summary()}, {' and '.join(over)}; check fiducial "
            f"{reg.worst} (re-measure it or leave it out)", reg)
    return reg
