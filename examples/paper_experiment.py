"""The paper's experiment (section V.A, Figs. 13, 14 and 16), reproduced on our robot model.

The middle arm moves from its start to the pose whose (J2, J3) IK solution is
(-32.13, 130.18) deg, once with no obstacle and once with the left arm standing in its way (the
right arm is in the height band too). Writes three figures into docs/:

- ``paper_cspace.png``: the gridded C-space with each side arm's obstacle region and both paths
  (like Fig. 13c-e);
- ``paper_joint_time.png``: joint angle against time for both runs (like Fig. 14);
- ``three_arm_cspace.png``: the three arms seen from above with the avoiding motion, and the
  middle arm's C-space coloured by the arm that causes each obstacle (like Fig. 16).

The time axis uses a constant joint-space speed (figure only; the motion service
time-parameterises under each joint's velocity and acceleration limits).
Run from the repository root: ``python -m examples.paper_experiment [--out docs]``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

from planner import PlannerOptions, build_grid, plan
from planner.shortcut import path_length
from robot_description.collision import RobotCollisionChecker
from robot_description.extraction import planar_scene
from robot_description.kinematics import forward_kinematics, solve_ik, tool_link
from robot_description.parameters import load_parameters
from robot_description.presets import PAPER_TARGET_DEG, preset_state

SPEED_DEG_S = 5.0  # constant joint-space speed of the figure's time axis [deg/s]
RES = math.radians(0.5)
ARM_COLOURS = {"left": "#f28e2b", "right": "#59a14f"}


def _goal_from_ik(params, state: dict[str, float]) -> np.ndarray:
    """(J2, J3) [rad] of the middle arm for the paper's target pose, through the analytic IK."""
    target = dict(state)
    target["middle_j2_shoulder"], target["middle_j3_elbow"] = np.radians(PAPER_TARGET_DEG)
    pose = forward_kinematics(params, target)[tool_link("middle")]
    result = solve_ik(params, "middle", pose)
    best = min(
        result.solutions,
        key=lambda s: abs(s.values[1] - target["middle_j2_shoulder"])
        + abs(s.values[2] - target["middle_j3_elbow"]),
    )
    names = list(best.joint_names)
    j2 = best.values[names.index("middle_j2_shoulder")]
    j3 = best.values[names.index("middle_j3_elbow")]
    return np.array([j2, j3])


def _timed(path: np.ndarray, samples: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Resample a (N, 2) path [rad] at constant joint-space speed: times [s], (samples, 2)."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.degrees(s) / SPEED_DEG_S
    ts = np.linspace(0.0, t[-1], samples)
    q = np.stack([np.interp(ts, t, path[:, k]) for k in range(2)], axis=1)
    return ts, q


def _cspace_image(arm, obstacles) -> np.ndarray:
    """(n1, n2) int: 0 free, 1 left arm, 2 right arm, 3 both."""
    code = None
    for k, side in enumerate(("left", "right")):
        mine = [o for o in obstacles if o.tag.startswith(side)]
        occ = build_grid(arm, mine, RES).occupied if mine else None
        if code is None:
            n1, n2 = build_grid(arm, [], RES).shape
            code = np.zeros((n1, n2), dtype=int)
        if occ is not None:
            code |= occ.astype(int) << k
    return code


def _draw_cspace(ax, arm, code, runs) -> None:
    (lo1, hi1), (lo2, hi2) = (np.degrees(lim) for lim in arm.limits)
    cmap = ListedColormap(["#ffffff", ARM_COLOURS["left"], ARM_COLOURS["right"], "#7f7f7f"])
    ax.imshow(code.T, origin="lower", extent=(lo1, hi1, lo2, hi2), cmap=cmap, vmin=0, vmax=3,
              interpolation="nearest", aspect="auto")
    for label, path, style in runs:
        d = np.degrees(path)
        ax.plot(d[:, 0], d[:, 1], style, lw=2, label=label)
    start, goal = np.degrees(runs[0][1][0]), np.degrees(runs[0][1][-1])
    ax.plot(*start, "ko", ms=7)
    ax.plot(*goal, "k*", ms=12)
    ax.annotate("start", start, xytext=(5, 5), textcoords="offset points")
    ax.annotate("goal (-32.13, 130.18)", goal, xytext=(5, 5), textcoords="offset points")
    ax.set_xlabel("theta1 = J2 [deg]")
    ax.set_ylabel("theta2 = J3 [deg]")
    ax.legend(loc="lower left", fontsize=8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    arm, obstacles, start = planar_scene(params, state, "middle")
    goal = _goal_from_ik(params, state)
    options = PlannerOptions(resolution=RES)
    free_run = plan(arm, [], start, goal, options).raise_for_status()
    avoid = plan(arm, obstacles, start, goal, options).raise_for_status()
    code = _cspace_image(arm, obstacles)

    # 3D verification of both motions on the full model (every link of every arm).
    checker = RobotCollisionChecker(params)
    for name, run in (("obstacle-free", free_run), ("avoiding", avoid)):
        _, q = _timed(run.path, 600)
        states = []
        for t1, t2 in q:
            s = dict(state)
            s["middle_j2_shoulder"], s["middle_j3_elbow"] = float(t1), float(t2)
            states.append(s)
        report = checker.check_trajectory(states)
        print(f"{name:13s}: length {math.degrees(path_length(run.path)):6.1f} deg, "
              f"{len(run.path)} waypoints, 3D: first collision at sample "
              f"{report.first_collision_index} {report.first_collision_pairs}, "
              f"closest approach to another arm {report.min_cross_arm_distance * 1e3:.1f} mm")

    runs = [("no obstacle (straight)", free_run.path, "k--"),
            ("with the left arm in the way", avoid.path, "b-")]
    fig, ax = plt.subplots(figsize=(7, 6))
    _draw_cspace(ax, arm, code, runs)
    ax.set_title("Middle arm C-space at 0.5 deg: left arm (orange), right arm (green)")
    fig.tight_layout()
    fig.savefig(args.out / "paper_cspace.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, run, style in (("obstacle-free", free_run, ":"), ("avoiding", avoid, "-")):
        t, q = _timed(run.path)
        ax.plot(t, np.degrees(q[:, 0]), "C0" + style, lw=2, label=f"J2 (upper arm), {label}")
        ax.plot(t, np.degrees(q[:, 1]), "C3" + style, lw=2, label=f"J3 (forearm), {label}")
    ax.set_xlabel(f"time [s] (constant joint-space speed {SPEED_DEG_S:g} deg/s)")
    ax.set_ylabel("joint angle [deg]")
    ax.set_title("Collision-avoidance trajectory (cf. the paper's Fig. 14)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "paper_joint_time.png", dpi=110)
    plt.close(fig)

    fig, (top, cs) = plt.subplots(1, 2, figsize=(13, 6))
    frames = forward_kinematics(params, state)
    for arm_name, colour in (("left", ARM_COLOURS["left"]), ("right", ARM_COLOURS["right"])):
        pts = [frames[f"{arm_name}_{link}"][:2, 3] for link in ("upper_arm", "forearm")]
        base = frames[f"{arm_name}_upper_arm"][:2, 3]
        tip = frames[tool_link(arm_name)][:2, 3]
        chain = np.array([base, pts[1], tip])
        top.plot(chain[:, 0], chain[:, 1], "-o", color=colour, lw=6, alpha=0.8, label=arm_name)
    _, q = _timed(avoid.path, 12)
    for k, (t1, t2) in enumerate(q):
        s = dict(state)
        s["middle_j2_shoulder"], s["middle_j3_elbow"] = float(t1), float(t2)
        f = forward_kinematics(params, s)
        chain = np.array([f["middle_upper_arm"][:2, 3], f["middle_forearm"][:2, 3],
                          f[tool_link("middle")][:2, 3]])
        alpha = 0.25 + 0.75 * k / (len(q) - 1)
        label = "middle (avoiding)" if k == 0 else None
        top.plot(chain[:, 0], chain[:, 1], "-", color="C0", lw=3, alpha=alpha, label=label)
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("Top view: the middle arm's motion between the side arms")
    top.grid(alpha=0.3)
    top.legend(fontsize=8)
    _draw_cspace(cs, arm, code, runs[1:])
    cs.set_title("Three-arm C-space of the middle arm (cf. Fig. 16)")
    fig.tight_layout()
    fig.savefig(args.out / "three_arm_cspace.png", dpi=100)
    plt.close(fig)
    print(f"wrote {args.out}/paper_cspace.png, paper_joint_time.png, three_arm_cspace.png")


if __name__ == "__main__":
    main()
