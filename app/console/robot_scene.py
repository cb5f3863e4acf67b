"""The console's 3D scene (viser): the live robot, the ghost of the target, the previewed path,
the keep-out zones, the floor and the arm names.

Everything here is server-scoped, so every browser sees the same scene. The robot comes from
the generated URDF (robot_description/urdf/robot.urdf, meshes beside it) through viser's URDF
support on yourdfpy; the implant is the middle arm's ``middle_implant`` link. Positions in the
scene are the robot frame [m].
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import cast

import numpy as np
import viser
from viser.extras import ViserUrdf

from robot_description.kinematics import forward_kinematics
from robot_description.parameters import ARM_NAMES, RobotParams
from robot_description.zones import Zone, zone_mesh

URDF_PATH = Path(__file__).resolve().parents[2] / "robot_description" / "urdf" / "robot.urdf"

GHOST_OK = (0.20, 0.60, 1.00)
GHOST_BAD = (0.95, 0.15, 0.15)
GHOST_OPACITY = 0.35

PATH_COLOUR = (0.85, 0.10, 0.75)
ZONE_COLOUR = (0.95, 0.35, 0.10)
ZONE_SELECTED = (1.00, 0.80, 0.00)

LABEL_RISE_M = 0.20
"""How far an arm's name floats above its elbow [m]."""
LABEL_MOVE_RAD = 0.02
LABEL_MOVE_M = 0.005
"""An arm's label follows its elbow once J2 has turned this far [rad] or J1 moved this far
[m] since the label was placed (forward kinematics of the whole robot costs ~4 ms)."""


def rgb8(colour: Sequence[float]) -> tuple[int, int, int]:
    """An RGB colour in [0, 1] as the 0-255 integers viser's scene props hold.

    viser converts a float colour to integers when a node is added, but a later assignment to a
    handle's ``color`` is sent as it is: floats in [0, 1] then read as 0-255 integers, i.e.
    black (issue 13: a grey ghost however the target fared).
    """
    r, g, b = (round(min(max(float(c), 0.0), 1.0) * 255.0) for c in colour)
    return (r, g, b)


class RobotScene:
    """Handles of the 3D scene; the console calls these from its threads (one writer each).

    Args:
        server: The viser server.
        params: Robot parameters (arm bases for the labels).
        urdf_path: The robot's URDF.
    """

    def __init__(self, server: viser.ViserServer, params: RobotParams,
                 urdf_path: Path = URDF_PATH) -> None:
        self.server = server
        self._lock = threading.Lock()
        scene = server.scene
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_grid("/floor", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, 0.0))
        scene.add_frame("/robot", show_axes=False)
        self.robot = ViserUrdf(server, urdf_path, root_node_name="/robot")
        self.joint_names: tuple[str, ...] = tuple(self.robot.get_actuated_joint_names())
        self._ghost_frame = scene.add_frame("/ghost", show_axes=False, visible=False)
        self.ghost = ViserUrdf(server, urdf_path, root_node_name="/ghost",
                               mesh_color_override=(*GHOST_OK, GHOST_OPACITY))
        # viser 1.1: the MeshHandles it added (typed there as plain scene nodes)
        self._ghost_meshes = cast(list[viser.MeshHandle], list(self.ghost._meshes))
        self.params = params
        # Each name floats above its own arm's elbow and follows it (issue 13 defect 8: at
        # the column tops, "left arm" sat over the middle arm's forearm in the default view).
        self._labels = {arm: scene.add_label(f"/labels/{arm}", f"{arm} arm",
                                             position=(params.arm(arm).mount.x,
                                                       params.arm(arm).mount.y, 0.95))
                        for arm in ARM_NAMES}
        self._label_at: dict[str, tuple[float, float]] = {}  # arm -> (J1 [m], J2 [rad])
        self._marker = scene.add_icosphere("/target_marker", radius=0.02, color=GHOST_OK,
                                           opacity=0.8, visible=False)
        self._path: viser.SplineCatmullRomHandle | None = None
        self._zone_handles: dict[str, viser.MeshHandle] = {}
        self._ghost_arm: str | None = None

    # -- robot ---------------------------------------------------------------------------------
    def _vector(self, positions: Mapping[str, float]) -> np.ndarray:
        return np.array([float(positions.get(n, 0.0)) for n in self.joint_names])

    def show_robot(self, positions: Mapping[str, float]) -> None:
        """Pose the live robot; ``positions`` holds active and passive joints [m or rad]."""
        self.robot.update_cfg(self._vector(positions))
        self._place_labels(positions)

    def label_position(self, arm: str) -> np.ndarray:
        """(3,) where ``arm``'s name is shown, robot frame [m]."""
        return np.asarray(self._labels[arm].position, dtype=float)

    def _place_labels(self, positions: Mapping[str, float]) -> None:
        """Each arm's name above its elbow, when J1 or J2 moved enough since it was put."""
        moved = []
        for arm in ARM_NAMES:
            now = (float(positions.get(f"{arm}_j1_lift", 0.0)),
                   float(positions.get(f"{arm}_j2_shoulder", 0.0)))
            was = self._label_at.get(arm)
            if (was is None or abs(now[0] - was[0]) > LABEL_MOVE_M
                    or abs(now[1] - was[1]) > LABEL_MOVE_RAD):
                moved.append((arm, now))
        if not moved:
            return
        full = {n: float(positions.get(n, 0.0)) for n in self.joint_names}
        T = forward_kinematics(self.params, full)
        for arm, now in moved:
            elbow = T[f"{arm}_forearm"][:3, 3]  # the forearm's frame sits on the J3 axis
            self._labels[arm].position = (float(elbow[0]), float(elbow[1]),
                                          float(elbow[2]) + LABEL_RISE_M)
            self._label_at[arm] = now

    # -- ghost ---------------------------------------------------------------------------------
    def show_ghost(self, arm: str | None, positions: Mapping[str, float] | None,
                   ok: bool = True) -> None:
        """Show the moving arm (only) at ``positions`` (every joint [m or rad]: the lift and
        the wrist as well as J2, J3), blue when ``ok`` else red; None hides it."""
        if arm is None or positions is None:
            self._ghost_frame.visible = False
            return
        if arm != self._ghost_arm:
            for mesh in self._ghost_meshes:
                # names look like "/ghost/visual/<arm>_base/...": keep the moving arm only
                mesh.visible = mesh.name.split("/")[3].startswith(f"{arm}_")
            self._ghost_arm = arm
        colour = rgb8(GHOST_OK if ok else GHOST_BAD)
        for mesh in self._ghost_meshes:
            if mesh.visible and tuple(mesh.color) != colour:
                mesh.color = colour
        self.ghost.update_cfg(self._vector(positions))
        self._ghost_frame.visible = True

    def ghost_colour(self) -> tuple[int, int, int] | None:
        """The colour (0-255) the ghost's visible meshes have, or None when it is hidden."""
        if not self._ghost_frame.visible:
            return None
        shown = [(int(m.color[0]), int(m.color[1]), int(m.color[2]))
                 for m in self._ghost_meshes if m.visible]
        return shown[0] if shown and all(c == shown[0] for c in shown) else None

    def show_target_marker(self, position: Sequence[float] | np.ndarray | None,
                           ok: bool = True) -> None:
        """A small sphere at the target tool point [m], blue when ``ok`` else red (an
        unreachable target has no ghost configuration; the marker shows where it is)."""
        if position is None:
            self._marker.visible = False
            return
        self._marker.color = rgb8(GHOST_OK if ok else GHOST_BAD)
        x, y, z = (float(v) for v in position)
        self._marker.position = (x, y, z)
        self._marker.visible = True

    # -- path ----------------------------------------------------------------------------------
    def show_path(self, points: np.ndarray | None) -> None:
        """The previewed end-effector trace, (N, 3) robot frame [m]; None removes it."""
        if self._path is not None:
            self._path.remove()
            self._path = None
        if points is not None and len(points) >= 2:
            self._path = self.server.scene.add_spline_catmull_rom(
                "/preview/path", np.asarray(points, dtype=float), tension=0.0,
                thickness=4.0, thickness_units="screen", color=PATH_COLOUR)

    # -- zones ---------------------------------------------------------------------------------
    def zone_ids(self) -> set[str]:
        """Ids of the zones drawn."""
        with self._lock:
            return set(self._zone_handles)

    def show_zones(self, zones: Sequence[dict], selected: str | None = None,
                   names: Mapping[str, str] | None = None) -> None:
        """Draw the service's keep-out zones (GET /api/zones entries), replacing the old ones;
        each with its short name (``names``: id -> name) above it."""
        with self._lock:
            for handle in self._zone_handles.values():
                handle.remove()  # its name label goes with it (a child node)
            self._zone_handles.clear()
            for entry in zones:
                zone = Zone.model_validate(entry)
                mesh = zone_mesh(zone.zone)
                colour = ZONE_SELECTED if zone.id == selected else ZONE_COLOUR
                vertices = np.asarray(mesh.vertices, dtype=np.float32)
                self._zone_handles[zone.id] = self.server.scene.add_mesh_simple(
                    f"/zones/{zone.id}", vertices=vertices,
                    faces=np.asarray(mesh.faces, dtype=np.uint32), color=colour, opacity=0.4)
                if names and zone.id in names:
                    top = vertices.max(axis=0)
                    centre = (vertices.max(axis=0) + vertices.min(axis=0)) / 2.0
                    self.server.scene.add_label(
                        f"/zones/{zone.id}/name", names[zone.id],
                        position=(float(centre[0]), float(centre[1]), float(top[2]) + 0.03))
