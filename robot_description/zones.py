"""Keep-out zones: simple solids in the robot frame that every plan must avoid.

A zone is a box (centre, size, yaw about the vertical axis), a vertical cylinder (centre,
radius, height) or a sphere (centre, radius), all in the robot frame [m, deg]; e.g. the
patient's head, the surgical table, a retractor.

Planar projection (:func:`planar_zone_obstacles`). A zone whose vertical extent meets the
moving arm's height band (closed intervals, as for the other arms' links) becomes planar
obstacles in the moving arm's C-space frame:

- cylinder: a PointObstacle disk of the cylinder's radius about its axis (the cross-section is
  the same at every height);
- sphere: a PointObstacle disk of the largest cross-section inside the band: the sphere's radius
  when its centre is inside the band, else ``sqrt(r^2 - d^2)`` with ``d`` the distance from the
  centre to the nearer band end;
- box: its footprint rectangle as four SegmentObstacles (its edges) with radius 0. The planner
  only tests the boundary, so a moving arm lying entirely inside a large footprint would look
  free: :func:`start_inside_footprint` catches that case, and the service treats a start inside
  a box footprint (that meets the band) as a start in collision. A goal inside a footprint with
  the start outside is unreachable without crossing an edge, so the planner reports no path.

3D verification (:func:`zone_meshes`): every zone is a trimesh primitive (boxes exact, spheres
and cylinders as circumscribing polytopes) checked against the moving arm's links that J2 and
J3 carry, at every verification sample (RobotCollisionChecker.check_environment).

The geometry lives with the robot model, so that the console draws and maps zones without
importing the service; the service keeps them in its data directory (app.service.zone_store)
and puts them in every plan's hash.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field

from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

MAX_ZONES = 64
"""Most zones the service keeps at once."""

ZCoord = Annotated[float, Field(ge=-3.0, le=3.0, description="m, robot frame")]
Size = Annotated[float, Field(gt=0.0, le=3.0, description="m")]
Radius = Annotated[float, Field(gt=0.0, le=1.5, description="m")]
Label = Annotated[str, Field(max_length=64, pattern=r"^[\w .,:()/+-]*$")]

_POLY_SIDES = 32
"""Sides of the polygons that circumscribe cylinders and spheres in the 3D check."""


class BoxZone(BaseModel):
    """A box: centre [m], edge lengths along its own x, y, z [m], yaw about vertical [deg]."""

    model_config = _CONFIG
    shape: Literal["box"] = "box"
    label: Label = ""
    center_m: tuple[ZCoord, ZCoord, ZCoord]
    size_m: tuple[Size, Size, Size]
    yaw_deg: Annotated[float, Field(ge=-360.0, le=360.0)] = 0.0


class CylinderZone(BaseModel):
    """A cylinder with a vertical axis: centre [m], radius [m], height [m]."""

    model_config = _CONFIG
    shape: Literal["cylinder"] = "cylinder"
    label: Label = ""
    center_m: tuple[ZCoord, ZCoord, ZCoord]
    radius_m: Radius
    height_m: Size


class SphereZone(BaseModel):
    """A sphere: centre [m], radius [m]."""

    model_config = _CONFIG
    shape: Literal["sphere"] = "sphere"
    label: Label = ""
    center_m: tuple[ZCoord, ZCoord, ZCoord]
    radius_m: Radius


ZoneSpec = Annotated[BoxZone | CylinderZone | SphereZone, Field(discriminator="shape")]


class Zone(BaseModel):
    """A stored keep-out zone."""

    model_config = _CONFIG
    id: str
    created_at: str
    zone: ZoneSpec


class ZoneList(BaseModel):
    """All zones, oldest first."""

    model_config = _CONFIG
    zones: tuple[Zone, ...]


def z_range(spec: BoxZone | CylinderZone | SphereZone) -> tuple[float, float]:
    """(bottom, top) [m] of the zone in the robot frame."""
    cz = spec.center_m[2]
    half = (spec.size_m[2] / 2 if isinstance(spec, BoxZone)
            else spec.height_m / 2 if isinstance(spec, CylinderZone) else spec.radius_m)
    return cz - half, cz + half


def box_corners(spec: BoxZone) -> np.ndarray:
    """(4, 2) footprint corners [m] in the robot frame, counter-clockwise."""
    c, s = math.cos(math.radians(spec.yaw_deg)), math.sin(math.radians(spec.yaw_deg))
    hx, hy = spec.size_m[0] / 2, spec.size_m[1] / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.array(spec.center_m[:2])


def _to_planar(Cinv: np.ndarray, xy: np.ndarray, z: float) -> np.ndarray:
    pts = np.column_stack([xy, np.full(len(xy), z)])
    return pts @ Cinv[:3, :3].T + Cinv[:3, 3]


def planar_zone_obstacles(zones: Sequence[Zone], Cinv: np.ndarray,
                          band: tuple[float, float]) -> tuple[Obstacle, ...]:
    """Zones meeting ``band`` as obstacles in the moving arm's planar frame.

    Args:
        zones: The zones (robot frame).
        Cinv: (4, 4) planar frame <- robot frame (inverse of ``cspace_frame``; +Z up).
        band: (z_bottom, z_top) [m] of the moving arm in its planar frame.
    """
    dz = float(Cinv[2, 3])  # the planar frame is the robot frame moved and turned about z
    out: list[Obstacle] = []
    for zone in zones:
        spec = zone.zone
        lo, hi = (v + dz for v in z_range(spec))
        if not (lo <= band[1] and band[0] <= hi):
            continue
        tag = f"zone {zone.id[:8]} {spec.label}".strip()
        if isinstance(spec, BoxZone):
            p = _to_planar(Cinv, box_corners(spec), spec.center_m[2])[:, :2]
            for k in range(4):
                a, b = p[k], p[(k + 1) % 4]
                out.append(SegmentObstacle((float(a[0]), float(a[1])),
                                           (float(b[0]), float(b[1])), 0.0, tag))
            continue
        c = _to_planar(Cinv, np.array([spec.center_m[:2]]), spec.center_m[2])[0]
        radius = spec.radius_m
        if isinstance(spec, SphereZone):
            cz = c[2]
            d = 0.0 if band[0] <= cz <= band[1] else min(abs(cz - band[0]), abs(cz - band[1]))
            radius = math.sqrt(max(radius * radius - d * d, 0.0))
        out.append(PointObstacle((float(c[0]), float(c[1])), float(radius) + 1e-9, tag))
    return tuple(out)


def start_inside_footprint(zones: Sequence[Zone], Cinv: np.ndarray, band: tuple[float, float],
                           points: np.ndarray) -> Zone | None:
    """The first box zone meeting ``band`` whose footprint contains one of ``points``.

    Args:
        points: (N, 2) points of the moving arm [m] in its planar frame (e.g. samples along
            its links' centre lines).
    """
    dz = float(Cinv[2, 3])
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    for zone in zones:
        spec = zone.zone
        if not isinstance(spec, BoxZone):
            continue
        lo, hi = (v + dz for v in z_range(spec))
        if not (lo <= band[1] and band[0] <= hi):
            continue
        p = _to_planar(Cinv, box_corners(spec), spec.center_m[2])[:, :2]
        inside = np.ones(len(pts), dtype=bool)
        for k in range(4):  # counter-clockwise convex polygon: left of every edge
            a, b = p[k], p[(k + 1) % 4]
            cross = (b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0])
            inside &= cross >= 0.0
        if inside.any():
            return zone
    return None


def zone_mesh(spec: BoxZone | CylinderZone | SphereZone) -> trimesh.Trimesh:
    """The zone as a convex mesh in the robot frame (never smaller than the solid)."""
    T = np.eye(4)
    T[:3, 3] = spec.center_m
    if isinstance(spec, BoxZone):
        c, s = math.cos(math.radians(spec.yaw_deg)), math.sin(math.radians(spec.yaw_deg))
        T[:2, :2] = [[c, -s], [s, c]]
        return trimesh.creation.box(extents=spec.size_m, transform=T)
    if isinstance(spec, CylinderZone):
        r = spec.radius_m / math.cos(math.pi / _POLY_SIDES)  # circumscribed polygon
        return trimesh.creation.cylinder(radius=r, height=spec.height_m, sections=_POLY_SIDES,
                                         transform=T)
    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    # Scale so that every face's plane lies outside the unit sphere (circumscribing).
    inner = float(np.min(np.abs(np.einsum("ij,ij->i", ico.face_normals,
                                          ico.vertices[ico.faces[:, 0]]))))
    ico.apply_scale(spec.radius_m / inner)
    ico.apply_transform(T)
    return ico


def zone_meshes(zones: Sequence[Zone]) -> dict[str, trimesh.Trimesh]:
    """Zone id -> mesh (robot frame), for the 3D check."""
    return {z.id: zone_mesh(z.zone) for z in zones}


def zones_payload(zones: Sequence[Zone]) -> list[dict]:
    """The zones' geometry, ordered by id, for the plan hash."""
    return [{"id": z.id, **z.zone.model_dump(mode="json")}
            for z in sorted(zones, key=lambda z: z.id)]
