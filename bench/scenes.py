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
        obstacles: 1-12 obstacles in the arm frame [m].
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


# --------------------------------------------------------------------------- generated scenes

_SPAN = math.radians(165.0)  # starts and goals are drawn inside +-165 deg
_MIN_END_CLEARANCE = 0.05  # m, as the hand-made scenes


def _side_arm(rng: np.random.Generator, side: float, links: int) -> list[tuple[float, float]]:
    """A side arm's joint positions [m]: its base beside the middle arm, reaching inwards."""
    x = rng.uniform(-0.15, 0.10)
    y = side * rng.uniform(0.50, 0.58)
    pts = [(round(x, 4), round(y, 4))]
    heading = math.atan2(-side * rng.uniform(0.2, 1.0), 1.0)
    for _ in range(links):
        length = rng.uniform(0.14, 0.26)
        heading += side * rng.uniform(-0.9, 0.2)
        x, y = x + length * math.cos(heading), y + length * math.sin(heading)
        pts.append((round(x, 4), round(y, 4)))
    return pts


def _draw_obstacles(rng: np.random.Generator, family: str, count: int) -> list[Obstacle]:
    """Obstacles of one generated family (``count`` is the number of loose ones)."""
    if family == "three_arm":
        obs = _chain(_side_arm(rng, 1.0, int(rng.integers(2, 4))), round(rng.uniform(0.025,
                     0.035), 4), "left arm")
        obs += _chain(_side_arm(rng, -1.0, int(rng.integers(2, 4))), round(rng.uniform(0.025,
                      0.035), 4), "right arm")
        loose = _random_points(int(rng.integers(1 << 30)), count) if count else []
        return obs + [PointObstacle(o.p, o.radius, "instrument") for o in loose]
    if family == "points":
        return _random_points(int(rng.integers(1 << 30)), count)
    if family == "segments":
        return _random_segments(int(rng.integers(1 << 30)), count)
    half = count // 2
    return _random_points(int(rng.integers(1 << 30)), count - half) + _random_segments(
        int(rng.integers(1 << 30)), half
    )


def _connected_at_2_deg(arm: PlanarArm, obstacles: Sequence[Obstacle], start: np.ndarray,
                        goal: np.ndarray) -> bool:
    """Whether the baseline's conservative grid at 2 deg joins start and goal: then a path
    exists at every resolution the benchmark runs (its free cells are free everywhere)."""
    from scipy import ndimage

    from bench import baseline  # lazy: baseline imports nothing from here

    res = math.radians(2.0)
    grid = baseline.build_grid(arm, obstacles, res)
    n1, n2 = grid.occupied.shape
    arrays = obstacle_arrays(obstacles)
    cells = []
    for q in (start, goal):
        c = tuple(int(v) for v in np.clip(np.floor((q - grid.lo) / res), 0, [n1 - 1, n2 - 1]))
        centre = grid.lo + (np.array(c) + 0.5) * res
        if grid.occupied[c] or not baseline.segment_free(arm, arrays, q, centre):
            return False
        cells.append(c)
    labels, _ = ndimage.label(~grid.occupied, structure=np.ones((3, 3), dtype=bool))
    return bool(labels[cells[0]] == labels[cells[1]])


def _generated(family: str, index: int, count: int) -> Scene:
    """The first draw of a seeded generator that gives a usable scene with a detour.

    Usable: start and goal more than 5 cm clear, the straight segment between them collides,
    and the baseline's conservative grid at 2 deg connects them. Deterministic: the same
    scene on every run.
    """
    rng = np.random.default_rng([sum(map(ord, family)), index, count])
    while True:
        obstacles = tuple(_draw_obstacles(rng, family, count))
        ends = rng.uniform(-_SPAN, _SPAN, size=(200, 2, 2))  # (draw, start/goal, joint)
        c = clearance(ARM, *obstacle_arrays(obstacles), ends.reshape(-1, 2)).reshape(200, 2)
        for k in np.flatnonzero(np.all(c > _MIN_END_CLEARANCE, axis=1)):
            start, goal = ends[k, 0].copy(), ends[k, 1].copy()
            start.setflags(write=False)
            goal.setflags(write=False)
            scene = Scene(f"{family}_{index:02d}", ARM, obstacles, start, goal, True)
            chk = check_scene(scene, _MIN_END_CLEARANCE)
            if chk.problems or chk.straight_clearance > 0:
                continue
            if _connected_at_2_deg(ARM, obstacles, start, goal):
                kind = {"three_arm": f"side arms and {count} instrument(s)",
                        "points": f"{count} seeded disks", "segments": f"{count} seeded capsules",
                        "mixed": f"{count} seeded disks and capsules"}[family]
                return Scene(scene.name, ARM, obstacles, start, goal, True, f"generated: {kind}")
            break  # connected-ness depends on the obstacles too: draw new ones


def _generated_scenes() -> list[Scene]:
    """38 generated scenes with a path: 14 three-arm layouts (4-6 arm links and 0-6 loose
    instruments, 4-12 obstacles), 8 each of disks and capsules (1-12) and 8 mixed (2-12)."""
    out = [_generated("three_arm", k, k % 7) for k in range(14)]
    counts = (1, 2, 4, 5, 7, 9, 11, 12)
    for family in ("points", "segments"):
        out += [_generated(family, k, n) for k, n in enumerate(counts)]
    out += [_generated("mixed", k, n) for k, n in enumerate((2, 3, 5, 6, 8, 10, 11, 12))]
    return out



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
    """Check a scene: 1-12 obstacles, start and goal inside the limits with clearance > min [m]."""
    a, b, r = obstacle_arrays(scene.obstacles)
    ends = np.stack([scene.start, scene.goal])
    c_start, c_goal = clearance(scene.arm, a, b, r, ends)
    d = scene.goal - scene.start
    bound = scene.arm.reach * abs(d[0]) + scene.arm.forearm_reach * abs(d[1])
    s = np.linspace(0.0, 1.0, max(2, math.ceil(bound / 2e-3) + 1))[:, None]
    straight = float(np.min(clearance(scene.arm, a, b, r, scene.start + s * d)))
    problems = []
    if not 1 <= len(scene.obstacles) <= 12:
        problems.append(f"{len(scene.obstacles)} obstacles, expected 1-12")
    for name, q, c in (("start", scene.start, c_start), ("goal", scene.goal, c_goal)):
        if not scene.arm.within_limits(*q):
            problems.append(f"{name} outside the joint limits")
        if c <= min_clearance:
            problems.append(f"{name} clearance {c * 1e3:.1f} mm <= {min_clearance * 1e3:.0f} mm")
    return SceneCheck(float(c_start), float(c_goal), straight, tuple(problems))


#: The 17 hand-made scenes by name, in a fixed order.
NAMED: dict[str, Scene] = {scene.name: scene for scene in _scenes()}
#: All benchmark scenes by name: the hand-made ones, then the generated ones.
SCENES: dict[str, Scene] = NAMED | {scene.name: scene for scene in _generated_scenes()}
