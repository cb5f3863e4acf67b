"""Timing hook of bench/bench_console.py, loaded by every Python process of ``python -m app``
through ``PYTHONPATH`` (Python imports ``sitecustomize`` at start-up) and active only when
``MANDIBLE_BENCH_TIMING`` names a file.

It wraps a few methods of the console as they are imported (no product code changes, so the
same hook measures this tree and ``--repo`` trees alike) and appends one JSON line per event
to that file: ``{"event": ..., "t": time.time(), ...}``. ``time.time()`` is the wall clock,
which the browser's ``performance.timeOrigin + performance.now()`` shares on this machine.

Events (``t`` is when the wrapped call began unless said otherwise):

* ``input``: a typed target coordinate's callback (``OperatorConsole._on_position_input``).
* ``gizmo``: a gizmo drag event's callback (``_on_gizmo``), with its phase.
* ``heat_request``: the map was asked for (``_request_heatmap``).
* ``draw``: the map drawn and handed to viser (``_draw_heatmap``): ``t0`` start, ``t`` end.
* ``plan_cmd``: Plan's command began (``_do_plan``); ``plan_fail``: it raised (refused).
* ``plan_reply``: the service's plan and trajectory arrived (``_show_preview`` entry), with
  the console's round trip ``wall_ms`` and the service's ``planning_ms``; ``preview``: that
  call returned (the path, stats and plot handed to viser).
* ``sample``: a moving joint-state message read from the telemetry socket
  (``TelemetryFeed._handle``), with the middle arm's J2.
* ``pose``: the live robot posed (``RobotScene.show_robot``, its messages queued in viser):
  ``t0`` start, ``t`` end, the middle arm's J2 of the pose.
"""

from __future__ import annotations

import functools
import importlib.abc
import json
import os
import sys
import threading
import time
from typing import Any

_PATH = os.environ.get("MANDIBLE_BENCH_TIMING")
_lock = threading.Lock()
_out: Any = None


def mark(event: str, t: float | None = None, **fields: Any) -> None:
    global _out
    line = json.dumps({"event": event, "t": time.time() if t is None else t, **fields})
    with _lock:
        if _out is None:
            _out = open(str(_PATH), "a", buffering=1)  # lives as long as the process
        _out.write(line + "\n")


def _before(cls: Any, name: str, event: str, extra: Any = None) -> None:
    fn = getattr(cls, name)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        fields = extra(*args, **kwargs) if extra is not None else {}
        if fields is not None:
            mark(event, **fields)
        return fn(*args, **kwargs)
    setattr(cls, name, wrapper)


def _span(cls: Any, name: str, event: str) -> None:
    fn = getattr(cls, name)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.time()
        out = fn(*args, **kwargs)
        mark(event, t0=t0)
        return out
    setattr(cls, name, wrapper)


def _patch_console(mod: Any) -> None:
    c = mod.OperatorConsole
    _before(c, "_on_position_input", "input")
    _before(c, "_on_gizmo", "gizmo", lambda self, ev: {"phase": getattr(ev, "phase", None)})
    _before(c, "_request_heatmap", "heat_request")
    _span(c, "_draw_heatmap", "draw")
    plan = c._do_plan

    @functools.wraps(plan)
    def do_plan(self: Any, cid: Any) -> Any:
        mark("plan_cmd")
        try:
            return plan(self, cid)
        except BaseException as exc:
            mark("plan_fail", why=str(exc)[:300])
            raise
    c._do_plan = do_plan
    show = c._show_preview

    @functools.wraps(show)
    def show_preview(self: Any, plan: Any, traj: Any, wall_ms: float) -> Any:
        mark("plan_reply", id=plan["id"], wall_ms=wall_ms, planning_ms=plan.get("planning_ms"))
        out = show(self, plan, traj, wall_ms)
        mark("preview", id=plan["id"])
        return out
    c._show_preview = show_preview


def _patch_feed(mod: Any) -> None:
    f = mod.TelemetryFeed
    handle = f._handle

    @functools.wraps(handle)
    def _handle(self: Any, msg: Any) -> Any:
        if msg.get("type") == "joints" and msg.get("moving"):
            mark("sample", j2=msg["positions"].get("middle_j2_shoulder"))
        return handle(self, msg)
    f._handle = _handle


def _patch_scene(mod: Any) -> None:
    s = mod.RobotScene
    show = s.show_robot

    @functools.wraps(show)
    def show_robot(self: Any, positions: Any) -> Any:
        t0 = time.time()
        out = show(self, positions)
        mark("pose", t0=t0, j2=positions.get("middle_j2_shoulder"))
        return out
    s.show_robot = show_robot


_TARGETS = {"app.console.console": _patch_console,
            "app.console.service_client": _patch_feed,
            "app.console.robot_scene": _patch_scene}


class _Finder(importlib.abc.MetaPathFinder):
    """Patches the target modules right after they are executed."""

    def find_spec(self, name: str, path: Any, target: Any = None) -> Any:
        patch = _TARGETS.get(name)
        if patch is None:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        loader: Any = spec.loader
        if loader is None:
            return None
        run = loader.exec_module

        def exec_module(module: Any) -> None:
            run(module)
            patch(module)
        loader.exec_module = exec_module
        return spec


if _PATH:
    sys.meta_path.insert(0, _Finder())
