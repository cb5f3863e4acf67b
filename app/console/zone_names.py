"""Short names of the keep-out zones for the console ("Z1", "Z2", ...).

The service names a zone by a 32-character id only, and a moved or resized zone is a new
zone (a new id). The console gives each zone a short name the first time it sees it, and a
zone that replaces another (Move / resize) keeps the old one's name, so the operator reads
the same name in the dropdown, the list and the 3D view (issue 13 defect 10).
"""

from __future__ import annotations

import threading
from collections.abc import Iterable


class ZoneNames:
    """Zone id -> short name, stable for the console's life (thread-safe)."""

    def __init__(self, prefix: str = "Z") -> None:
        self._prefix = prefix
        self._names: dict[str, str] = {}
        self._next = 1
        self._lock = threading.Lock()

    def name(self, zone_id: str) -> str:
        """The zone's short name, given now if it has none."""
        with self._lock:
            if zone_id not in self._names:
                self._names[zone_id] = f"{self._prefix}{self._next}"
                self._next += 1
            return self._names[zone_id]

    def names(self, zone_ids: Iterable[str]) -> list[str]:
        """The short names of ``zone_ids``, in their order."""
        return [self.name(z) for z in zone_ids]

    def replace(self, old_id: str, new_id: str) -> None:
        """``new_id`` replaces ``old_id`` (a moved zone): it takes the old one's name."""
        with self._lock:
            old = self._names.pop(old_id, None)
            if old is not None:
                self._names[new_id] = old

    def id_of(self, name: str) -> str | None:
        """The id named ``name``, or None."""
        with self._lock:
            return next((z for z, n in self._names.items() if n == name), None)

    def shorten(self, text: str) -> str:
        """``text`` with every zone named by its short name: the full 32-character id (the
        service's messages) and ``zone <first 8 characters>`` (the planar obstacles' tags)
        both become the name, e.g. ``zone Z1 cylinder`` (issue 13 defect 10)."""
        with self._lock:
            names = list(self._names.items())
        for zone_id, name in names:
            text = text.replace(zone_id, name)
        for zone_id, name in names:
            text = text.replace(f"zone {zone_id[:8]}", f"zone {name}")
        return text
