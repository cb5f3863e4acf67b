"""Render the whole robot in a default pose: top view and side view, written to docs/robot.png.

Uses matplotlib only (no GL context needed): every link mesh from robot_description.meshes is
placed by the own forward kinematics and drawn as filled triangles. Run from the repository
root: ``python -m examples.render_robot [--out docs/robot.png]``
(or ``PYTHONPATH=. python examples/render_robot.py`` when the package is not installed).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from robot_description.kinematics import forward_kinematics, planar_arm
from robot_description.meshes import robot_link_meshes
from robot_description.parameters import load_parameters

DEFAULT_POSE_DEG = {  # (J2, J3, J4, J5) [deg]; J1 lift [m] below
    "middle": (-32.13, 130.18, -98.0, 30.0),  # the paper's target pose of the middle arm
    "left": (-10.0, 90.0, -80.0, 30.0),
    "right": (-10.0, -80.0, 80.0, 30.0),
}
COLOURS = {"middle": "tab:blue", "left": "tab:orange", "right": "tab:green"}


def main() -> None:
    """Draw the top and side views and save the PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/robot.png")
    args = parser.parse_args()
    params = load_parameters()
    values: dict[str, float] = {}
    for arm, (j2, j3, j4, j5) in DEFAULT_POSE_DEG.items():
        values |= {f"{arm}_j1_lift": 0.10, f"{arm}_j2_shoulder": math.radians(j2),
                   f"{arm}_j3_elbow": math.radians(j3), f"{arm}_j4_wrist_yaw": math.radians(j4),
                   f"{arm}_j5_wrist_pitch": math.radians(j5)}
    frames = forward_kinematics(params, values)
    meshes = robot_link_meshes(params)
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 6.5))
    for ax, (i, j), title in ((top, (0, 1), "top view (x, y)"), (side, (0, 2), "side view (x, z)")):
        # Painter's order: draw low (top view) / far (side view) triangles first.
        depth_axis = 2 if ax is top else 1
        polys, colours, depth = [], [], []
        for link, mesh in meshes.items():
            arm = link.split("_", 1)[0]
            T = frames[link]
            v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
            tri = v[np.asarray(mesh.faces)]
            polys.extend(tri[:, :, [i, j]])
            depth.extend(tri[:, :, depth_axis].mean(axis=1) * (1 if ax is top else -1))
            c = "0.55" if link.endswith(("_base", "_carriage")) else COLOURS[arm]
            colours.extend([("wheat" if link.endswith("_implant") else c)] * len(tri))
        order = np.argsort(depth, kind="stable")
        ax.add_collection(PolyCollection([polys[k] for k in order],
                                         facecolors=[colours[k] for k in order],
                                         edgecolors="none", alpha=0.9))
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.grid(True, lw=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]" if ax is top else "z [m]")
    for arm in params.arms:  # dashed circles: each arm's planar reach (planner O_max)
        m = params.arm(arm).mount
        top.add_patch(plt.Circle((m.x, m.y), planar_arm(params, arm).reach, fill=False,
                                 ls="--", lw=0.8, color=COLOURS[arm], label=f"{arm} reach"))
    top.legend(loc="lower left", fontsize=8)
    top.set_xlim(-0.7, 0.9)
    top.set_ylim(-0.8, 0.8)
    fig.suptitle("Three-arm mandible robot, default pose (middle arm at the paper's target)")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, metadata={"Software": None})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
