"""The benchmark's fixed scenes: one registry, :data:`SCENES`, shared by every benchmark script.

Every scene uses the same middle arm (:data:`ARM`: l1 = 0.32 m, w1 = 0.07 m, l2 = 0.28 m,
w2 = 0.06 m, joint limits +-170 deg). Obstacles are given in the middle arm's frame (shoulder
axis at the origin, +X the direction the robot faces, +Y to its left), as the paper's left and
right arms would appear in the middle arm's plane: chains of thick segments. Starts and goals
are stored in radians; :func:`_q_deg` exists only to write them down in degrees.

All scenes are fixed: the "random" ones are drawn from seeded generators, so the registry is the
same on every run. ``expect_path`` says whether start and goal are connected in free C-space.
It was established with margin when the scenes were made: every scene with a path stays
connected in the baseline's conservative grid at 2 deg, and every no-path scene stays
disconnected at 0.25 deg even with all obstacles shrunk by 1 cm, so the answer does not depend
on the resolution. :func:`check_scene` re-checks clearances and the straight segment.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.arm import PlanarArm
from planner.distance import clearance
from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle, obstacle_arrays

#: The middle arm of every scene (metres, radians).
ARM = PlanarArm(
    l1=0.32,
    w1=0.07,
    l2=0.28,
    w2=0.06,
    limits=((-math.radians(170.0), math.radians(170.0)),) * 2,
)


@dataclass(frozen=True)
class Scene:
    """One benchmark problem.

    Attributes:
        name: Registry key.
        arm: The planar arm.
        obstacles: 1-8 obstacles in the arm frame [m].
        start: (2,) start configuration [rad].
        goal: (2,) goal configuration [rad].
        expect_path: True when start and goal are connected in free C-space.
        note: One line on what the scene exercises.
    """

    name: str
    arm: PlanarArm
    obstacles: tuple[Obstacle, ...]
    start: np.ndarray
    goal: np.ndarray
    expect_path: bool
    note: str = ""


def _q_deg(theta1_deg: float, theta2_deg: float) -> np.ndarray:
    """Configuration (2,) [rad] from joint angles in degrees."""
    q = np.radians([theta1_deg, theta2_deg])
    q.setflags(write=False)
    return q


def _chain(points: Sequence[tuple[float, float]], radius: float, tag: str) -> list[Obstacle]:
    """A robot arm seen in the plane: consecutive thick segments through ``points`` [m]."""
    return [SegmentObstacle(points[k], points[k + 1], radius, tag) for k in range(len(points) - 1)]


def _mirror(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The same chain reflected across the X axis (the right arm from the left one) [m]."""
    return [(x, -y) for x, y in points]


def _random_points(seed: int, count: int) -> list[Obstacle]:
    """Seeded disks in the annulus the forearm sweeps, radius 0.02-0.04 m."""
    rng = np.random.default_rng(seed)
    out: list[Obstacle] = []
    while len(out) < count:
        rho = rng.uniform(0.40, 0.58)
        ang = rng.uniform(-math.pi, math.pi)
        out.append(
            PointObstacle(
                (round(rho * math.cos(ang), 4), round(rho * math.sin(ang), 4)),
                round(float(rng.uniform(0.02, 0.04)), 4),
                "random",
            )
        )
    return out


def _random_segments(seed: int, count: int) -> list[Obstacle]:
    """Seeded short capsules (0.05-0.15 m long, radius 0.02-0.03 m) beyond the upper arm."""
    rng = np.random.default_rng(seed)
    out: list[Obstacle] = []
    while len(out) < count:
        rho = rng.uniform(0.42, 0.56)
        ang = rng.uniform(-math.pi, math.pi)
        half = rng.uniform(0.025, 0.075)
        tilt = rng.uniform(-math.pi, math.pi)
        cx, cy = rho * math.cos(ang), rho * math.sin(ang)
        dx, dy = half * math.cos(tilt), half * math.sin(tilt)
        out.append(
            SegmentObstacle(
                (round(cx - dx, 4), round(cy - dy, 4)),
                (round(cx + dx, 4), round(cy + dy, 4)),
                round(float(rng.uniform(0.02, 0.03)), 4),
                "random",
            )
        )
    return out


# Side arms of the robot (left on +Y), as chains through their joint positions [m].
_LEFT_PAPER = [(0.05, 0.55), (0.30, 0.42), (0.48, 0.12)]
_LEFT_REACH = [(-0.05, 0.52), (0.25, 0.47), (0.42, 0.26)]
_LEFT_NARROW = [(0.0, 0.50), (0.30, 0.40), (0.47, 0.16)]
_LEFT_THREE = [(-0.10, 0.55), (0.18, 0.52), (0.36, 0.36), (0.50, 0.30)]
_LEFT_ACROSS = [(0.05, 0.50), (0.38, 0.34), (0.52, 0.08)]
_RIGHT_SHORT = [(0.05, -0.55), (0.30, -0.47), (0.42, -0.36)]
_RING = [
    (0.47 * math.cos(math.radians(22.5 + 45.0 * k)), 0.47 * math.sin(math.radians(22.5 + 45.0 * k)))
    for k in range(9)
]


def _scenes() -> list[Scene]:
    """Build the registry (deterministic)."""
    return [
        Scene(
            "open_far_post",
            ARM,
            (PointObstacle((0.50, -0.50), 0.03, "post"),),
            _q_deg(-60.0, 30.0),
            _q_deg(60.0, -30.0),
            True,
            "one obstacle out of the way: the straight joint-space line is free",
        ),
        Scene(
            "paper_experiment",
            ARM,
            tuple(_chain(_LEFT_PAPER, 0.035, "left arm")),
            _q_deg(0.0, 0.0),
            _q_deg(-32.13, 130.18),
            True,
            "the paper's Fig. 13: the left arm stands in the straight path to the goal",
        ),
        Scene(
            "post_in_front",
            ARM,
            (PointObstacle((0.46, 0.0), 0.04, "post"),),
            _q_deg(35.0, -40.0),
            _q_deg(-35.0, 40.0),
            True,
            "a post straight ahead: the extended arm must fold to pass it",
        ),
        Scene(
            "wall_in_front",
            ARM,
            (SegmentObstacle((0.42, -0.18), (0.42, 0.18), 0.02, "wall"),),
            _q_deg(60.0, -20.0),
            _q_deg(-60.0, 20.0),
            True,
            "a wall ahead: the forearm must fold back while the upper arm sweeps past",
        ),
        Scene(
            "side_arms_reach_in",
            ARM,
            tuple(
                _chain(_LEFT_REACH, 0.03, "left arm")
                + _chain(_mirror(_LEFT_REACH), 0.03, "right arm")
            ),
            _q_deg(-150.0, 0.0),
            _q_deg(150.0, 0.0),
            True,
            "two 2-segment side arms reaching towards the middle arm's workspace",
        ),
        Scene(
            "side_arms_narrow",
            ARM,
            tuple(
                _chain(_LEFT_NARROW, 0.03, "left arm")
                + _chain(_mirror(_LEFT_NARROW), 0.03, "right arm")
            ),
            _q_deg(0.0, 0.0),
            _q_deg(-100.0, -120.0),
            True,
            "side arms leave a corridor ahead; the goal folds the forearm to the left",
        ),
        Scene(
            "side_arms_three_links",
            ARM,
            tuple(
                _chain(_LEFT_THREE, 0.025, "left arm")
                + _chain(_mirror(_LEFT_THREE), 0.025, "right arm")
            ),
            _q_deg(-40.0, -140.0),
            _q_deg(40.0, 140.0),
            True,
            "3-segment side arms on both sides; start and goal tucked behind opposite arms",
        ),
        Scene(
            "side_arms_across",
            ARM,
            tuple(
                _chain(_LEFT_ACROSS, 0.035, "left arm") + _chain(_RIGHT_SHORT, 0.035, "right arm")
            ),
            _q_deg(-20.0, 0.0),
            _q_deg(150.0, 30.0),
            True,
            "the left arm reaches across the front, the right arm is shorter",
        ),
        Scene(
            "slalom",
            ARM,
            (
                PointObstacle((0.50, 0.22), 0.03, "post"),
                PointObstacle((0.45, -0.25), 0.03, "post"),
                PointObstacle((0.25, 0.48), 0.03, "post"),
                PointObstacle((-0.05, 0.50), 0.03, "post"),
                PointObstacle((0.20, -0.50), 0.03, "post"),
            ),
            _q_deg(130.0, -30.0),
            _q_deg(-100.0, 30.0),
            True,
            "five posts around the arm",
        ),
        Scene(
            "random_points",
            ARM,
            tuple(_random_points(seed=7, count=6)),
            _q_deg(-150.0, 40.0),
            _q_deg(100.0, -120.0),
            True,
            "six seeded disks (seed 7) in the forearm's annulus",
        ),
        Scene(
            "random_segments",
            ARM,
            tuple(_random_segments(seed=12, count=8)),
            _q_deg(-150.0, 100.0),
            _q_deg(130.0, -110.0),
            True,
            "eight seeded capsules (seed 12): the maximum obstacle count",
        ),
        Scene(
            "behind_shoulder",
            ARM,
            (
                SegmentObstacle((-0.45, 0.25), (-0.55, 0.05), 0.03, "cart"),
                SegmentObstacle((-0.55, -0.05), (-0.45, -0.25), 0.03, "cart"),
                PointObstacle((0.40, 0.30), 0.03, "post"),
            ),
            _q_deg(110.0, 30.0),
            _q_deg(-110.0, -30.0),
            True,
            "obstacles behind the robot; the joint limits forbid passing through 180 deg",
        ),
        Scene(
            "elbow_swing",
            ARM,
            (
                SegmentObstacle((0.25, 0.30), (0.45, 0.30), 0.03, "bar"),
                SegmentObstacle((0.25, -0.30), (0.45, -0.30), 0.03, "bar"),
            ),
            _q_deg(20.0, 130.0),
            _q_deg(-20.0, -130.0),
            True,
            "two bars above and below: the forearm swings through the gap ahead",
        ),
        Scene(
            "no_path_shoulder_post",
            ARM,
            (PointObstacle((0.18, 0.0), 0.03, "post"),),
            _q_deg(60.0, -30.0),
            _q_deg(-60.0, 30.0),
            False,
            "a post at the shoulder blocks a full theta1 band around 0 deg",
        ),
        Scene(
            "no_path_shoulder_bar",
            ARM,
            (
                SegmentObstacle((0.10, 0.24), (0.24, 0.10), 0.02, "bar"),
                PointObstacle((0.55, -0.30), 0.03, "post"),
            ),
            _q_deg(-10.0, 40.0),
            _q_deg(110.0, -40.0),
            False,
            "a bar across the upper arm's sweep between start and goal",
        ),
        Scene(
            "no_path_ring_fence",
            ARM,
            tuple(SegmentObstacle(_RING[k], _RING[k + 1], 0.02, "fence") for k in range(8)),
            _q_deg(30.0, 120.0),
            _q_deg(30.0, -120.0),
            False,
            "an octagonal fence: the forearm cannot unfold, so theta2 cannot cross 0 deg",
        ),
        Scene(
            "no_path_side_arms_post",
            ARM,
            tuple(
                _chain(_LEFT_REACH, 0.03, "left arm")
                + _chain(_mirror(_LEFT_REACH), 0.03, "right arm")
                + [PointObstacle((0.22, 0.02), 0.035, "instrument")]
            ),
            _q_deg(-150.0, 0.0),
            _q_deg(150.0, 0.0),
            False,
            "the side-arms scene with an instrument in front of the shoulder",
        ),
    ]


#: All benchmark scenes by name, in a fixed order.
SCENES: dict[str, Scene] = {scene.name: scene for scene in _scenes()}


@dataclass(frozen=True)
class SceneCheck:
    """Facts about one scene, computed with the exact clearance.

    Attributes:
        start_clearance, goal_clearance: Exact clearance of start and goal [m].
        straight_clearance: Smallest clearance along the straight joint-space segment start ->
            goal, sampled so that no arm point moves more than 1 mm between samples [m]; <= 0
            means the path needs a detour.
        problems: What is wrong with the scene (empty when it is usable).
    """

    start_clearance: float
    goal_clearance: float
    straight_clearance: float
    problems: tuple[str, ...]


def check_scene(scene: Scene, min_clearance: float = 0.01) -> SceneCheck:
    """Check a scene: 1-8 obstacles, start and goal inside the limits with clearance > min [m]."""
    a, b, r = obstacle_arrays(scene.obstacles)
    ends = np.stack([scene.start, scene.goal])
    c_start, c_goal = clearance(scene.arm, a, b, r, ends)
    d = scene.goal - scene.start
    bound = scene.arm.reach * abs(d[0]) + scene.arm.forearm_reach * abs(d[1])
    s = np.linspace(0.0, 1.0, max(2, math.ceil(bound / 2e-3) + 1))[:, None]
    straight = float(np.min(clearance(scene.arm, a, b, r, scene.start + s * d)))
    problems = []
    if not 1 <= len(scene.obstacles) <= 8:
        problems.append(f"{len(scene.obstacles)} obstacles, expected 1-8")
    for name, q, c in (("start", scene.start, c_start), ("goal", scene.goal, c_goal)):
        if not scene.arm.within_limits(*q):
            problems.append(f"{name} outside the joint limits")
        if c <= min_clearance:
            problems.append(f"{name} clearance {c * 1e3:.1f} mm <= {min_clearance * 1e3:.0f} mm")
    return SceneCheck(float(c_start), float(c_goal), straight, tuple(problems))
