"""Write examples/plans/mandible_reconstruction.json, the example surgical plan.

Run ``python examples/plans/make_mandible_plan.py``; the output is deterministic (a test checks
that the committed file is what this script writes).

How it is built: the targets are chosen as tool poses in the robot frame, in front of the
middle column where the patient's mandible lies (x ~ 0.47-0.52 m, z ~ 0.88-0.90 m), each with
IK solutions inside the joint limits (kinematics.solve_ik_all, passive joints at 0) and, with
the first solution per arm, the arms not yet used at PARK_DEG and the others holding their last
target, no collision in the 3D model (tests/robot_description/test_plan_file.py checks both).
The console's separation-time procedure built from it plans, motion by motion, through the
service's planner (tests/console/test_surgical_procedure.py).
A made-up CT frame (the image frame) is related to the robot frame by ``T_ROBOT_FROM_IMAGE``;
the targets and the fiducials' image coordinates are that frame's view of them, and the
fiducials' robot coordinates carry 0.2 mm (per axis, Gaussian, fixed seed) of simulated pointer
error, so the plan registers with an FRE of a few tenths of a millimetre.
Numbers are rounded to 0.01 mm and 0.001 deg.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

OUT = Path(__file__).resolve().parent / "mandible_reconstruction.json"

# Robot frame <- image frame (a CT with the patient's head towards the robot).
_R = Rotation.from_euler("zyx", [100.0, -5.0, 8.0], degrees=True).as_matrix()
_CENTRE_ROBOT = np.array([0.49, 0.0, 0.90])  # [m] mandible centre in the robot frame
_CENTRE_IMAGE = np.array([12.0, -148.0, -61.0]) * 1e-3  # [m] the same point in the CT
T_ROBOT_FROM_IMAGE = np.eye(4)
T_ROBOT_FROM_IMAGE[:3, :3] = _R
T_ROBOT_FROM_IMAGE[:3, 3] = _CENTRE_ROBOT - _R @ _CENTRE_IMAGE

# Fiducials (bone screws) around the mandible, robot frame [m].
FIDUCIALS_ROBOT = {
    "symphysis": (0.560, 0.000, 0.880),
    "parasymphysis_L": (0.540, 0.035, 0.905),
    "angle_L": (0.465, 0.048, 0.890),
    "angle_R": (0.467, -0.047, 0.889),
    "ramus_L": (0.430, 0.052, 0.930),
    "ramus_R": (0.432, -0.050, 0.931),
}
POINTER_ERROR_M = 0.2e-3

# The non-interference positions of the separation-time procedure (app.console.
# surgical_procedure.CLEAR_DEG: J2, J3), with the lift and the wrist of the simulator's start
# (preset paper_v_a): (J1 [m], J2 .. J6 [deg]), passive joints at 0.
PARK_DEG = {
    "middle": (0.10, -32.13, 130.18, 0.0, 90.0, 0.0),
    "left": (0.10, 90.0, -120.0, 0.0, 90.0, 0.0),
    "right": (0.10, -90.0, 120.0, 0.0, 90.0, 0.0),
}

# Procedure steps: arm -> tool pose in the robot frame: position [m], URDF rpy [deg]. The step
# names are the ones the separation-time procedure takes its targets from. The side arms hold
# their segments 0.12 m either side of the implant, which comes in with its tool 15 deg off the
# vertical: with the wrist tilted further the middle arm's planar model (its forearm grown to
# cover the wrist and the implant at every wrist angle of the motion) does not fit between the
# held segments.
STEPS = [
    ("grasp_segments", "Left and right arms take hold of the two mandible segments where "
     "they lie after the resection.", {
         "left": ((0.470, 0.145, 0.895), (5.0, 45.0, -78.0)),
         "right": ((0.468, -0.142, 0.897), (-4.0, 44.0, 81.0)),
     }),
    ("reduce_segments", "Both segments to their planned positions (the reduction).", {
        "left": ((0.475, 0.120, 0.900), (0.0, 45.0, -80.0)),
        "right": ((0.474, -0.118, 0.900), (0.0, 45.0, 80.0)),
    }),
    ("place_implant", "The middle arm brings the implant to its planned position; the right "
     "arm keeps holding its segment.", {
         "middle": ((0.520, 0.000, 0.880), (0.0, 75.0, 0.0)),
     }),
    ("fix_left", "The left segment against the implant, where it is nailed to it.", {
        "left": ((0.477, 0.112, 0.900), (0.0, 45.0, -80.0)),
    }),
]


def _rpy_matrix(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    r, p, y = (math.radians(a) for a in rpy_deg)
    return Rotation.from_euler("ZYX", [y, p, r]).as_matrix()  # Rz(yaw) Ry(pitch) Rx(roll)


def _to_image(position_m: np.ndarray, R: np.ndarray) -> tuple[list[float], list[float]]:
    inv = np.linalg.inv(T_ROBOT_FROM_IMAGE)
    p = inv[:3, :3] @ position_m + inv[:3, 3]
    yaw, pitch, roll = Rotation.from_matrix(inv[:3, :3] @ R).as_euler("ZYX", degrees=True)
    return ([round(float(v) * 1e3, 2) for v in p],
            [round(float(a), 3) for a in (roll, pitch, yaw)])


def build_plan() -> dict:
    """The plan document (JSON-ready)."""
    rng = np.random.default_rng(12)
    fiducials = []
    for name, robot in FIDUCIALS_ROBOT.items():
        image, _ = _to_image(np.array(robot), np.eye(3))
        measured = np.array(robot) + rng.normal(0.0, POINTER_ERROR_M, 3)
        fiducials.append({"name": name, "image_mm": image,
                          "robot_mm": [round(float(v) * 1e3, 2) for v in measured]})
    steps = []
    for name, description, targets in STEPS:
        out = {}
        for arm, (pos, rpy) in targets.items():
            position_mm, rpy_deg = _to_image(np.array(pos), _rpy_matrix(rpy))
            out[arm] = {"position_mm": position_mm, "rpy_deg": rpy_deg}
        steps.append({"name": name, "description": description, "targets": out})
    return {
        "format": "mandible-surgical-plan",
        "version": 1,
        "name": "Example: segmental mandible reconstruction",
        "image_frame": "planning CT (made up for this example), millimetres",
        "fiducials": fiducials,
        "steps": steps,
    }


def plan_text() -> str:
    """The plan document as the committed JSON text."""
    text = json.dumps(build_plan(), indent=2)
    # One line per coordinate triple.
    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
                  text) + "\n"


if __name__ == "__main__":
    OUT.write_text(plan_text())
    print(f"wrote {OUT}")
