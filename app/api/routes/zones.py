"""Keep-out zones: list (open), add and delete (commands)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Path

from app.api.deps import ClientDep, ServiceDep
from robot_description.zones import Zone, ZoneList, ZoneSpec

router = APIRouter(prefix="/zones", tags=["zones"])

ZoneId = Annotated[str, Path(min_length=1, max_length=64, pattern="^[0-9a-f]+$")]


@router.get("", response_model=ZoneList)
def list_zones(service: ServiceDep) -> ZoneList:
    """All keep-out zones (robot frame, m and deg), oldest first."""
    return service.list_zones()


@router.post("", response_model=Zone, status_code=201)
def add_zone(body: Annotated[ZoneSpec, Body()], service: ServiceDep, client: ClientDep) -> Zone:
    """Add a box, vertical cylinder or sphere; plans made before it are stale."""
    return service.add_zone(body, client)


@router.delete("/{zone_id}", response_model=Zone)
def delete_zone(zone_id: ZoneId, service: ServiceDep, client: ClientDep) -> Zone:
    """Remove a keep-out zone; plans made before are stale."""
    return service.delete_zone(zone_id, client)
