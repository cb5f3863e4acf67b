"""Browser latency of the operator console (issue 13), in one run.

Usage::

    python bench/bench_console.py [--quick] [--trials N] [--rounds R] [--repo PATH ...]
                                  [--save out.json]

Each round starts ``python -m app`` (the README's start command: the motion service with the
simulated robot and the console) from every ``--repo`` tree in turn (default this one;
``--repo /work/main --repo .`` interleaves main and this tree, round after round), opens the
console in headless Debian chromium (Playwright, software WebGL), takes control and measures:

* **map**: a target change at the server (the typed x's callback, the same path a gizmo drag
  event takes: ``set_target_pose``, the assessment, the map) to the map ``<img>`` showing the
  new image (its ``src`` changed, decoded, and the next animation frame).
  Computed: the assessment (event to the map's request) and the map's drawing (layers, render,
  JPEG encode).
* **plan**: a click on Plan (dispatched in the page) to the plan's stats in the panel and to
  the map showing the path; the goal counts from the plan's reply at the console. Computed: the
  console's round trip to the service (plan and trajectory), as the console reports it.
* **telemetry**: a moving joint-state sample read by the console (during an executed motion) to
  the frame showing that pose: the first WebSocket message the page receives after the console
  queued the pose, then the frame after it (rendered) and the start of the next one (on
  screen; the page stamps every message and every animation frame). The scene graph is not
  readable from the page, so this is the nearest visible point. Computed: posing the robot
  (``show_robot``).

Clock: the console process stamps its events with ``time.time()``
(``bench/console_hook/sitecustomize.py``, loaded through ``PYTHONPATH`` and active only with
``MANDIBLE_BENCH_TIMING``: no product code is changed, so every tree is measured alike); the
page stamps with ``performance.timeOrigin + performance.now()`` (a MutationObserver). Both are
the wall clock of this machine; the run measures their offset (``page.evaluate`` bracketed by
``time.time()``) and corrects for it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))

from playwright.sync_api import Browser, Page, sync_playwright  # noqa: E402

from bench.machine import load_average  # noqa: E402

HOOK_DIR = Path(__file__).resolve().parent / "console_hook"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 860}
TOKEN = "bench-console-token"

GOAL_MAP_MS = 100.0  # the map updated within 100 ms of the drag event at the server (1 deg)
GOAL_PATH_MS = 150.0  # the path drawn within 150 ms of the plan's reply (1 deg)
GOAL_3D_MS = 50.0  # the 3D scene within 50 ms of telemetry

OBSERVER_JS = """() => {
  if (window.__bench) return;
  const B = window.__bench = {img: [], stats: [], label: []};
  const T = () => performance.timeOrigin + performance.now();
  function onImg(img, t) {
    const src = img.getAttribute('src') || '';
    if (!src.startsWith('blob:')) return;
    const e = {t: t, painted: null};
    B.img.push(e);
    img.decode().catch(() => {}).then(() => requestAnimationFrame(() => { e.painted = T(); }));
  }
  new MutationObserver((muts) => {
    const t = T();
    for (const m of muts) {
      if (m.type === 'attributes') {
        const el = m.target;
        if (m.attributeName === 'src' && el.tagName === 'IMG') onImg(el, t);
        else if (m.attributeName === 'style') {
          const tx = el.textContent || '';
          if (tx.length < 40 && tx.includes('middle arm')) B.label.push({t: t});
        }
        continue;
      }
      if (m.type === 'childList') {
        for (const n of m.addedNodes) {
          if (n.nodeType !== 1) continue;
          if (n.tagName === 'IMG') onImg(n, t);
          else n.querySelectorAll('img').forEach((i) => onImg(i, t));
        }
      }
      // the stats' text may change only inside its bold "Plan <id>": look a few levels up
      let el = m.target.nodeType === 1 ? m.target : m.target.parentElement;
      for (let k = 0; k < 4 && el && !(el.textContent || '').includes('round trip'); k++) {
        el = el.parentElement;
      }
      const tx = el ? (el.textContent || '') : '';
      if (tx.includes('round trip')) {
        const mm = tx.match(/Plan ([0-9a-f]{8})/);
        if (mm) B.stats.push({t: t, id: mm[1]});
      }
    }
  }).observe(document.body, {subtree: true, childList: true, characterData: true,
                             attributes: true, attributeFilter: ['src', 'style']});
}"""

INIT_JS = """(() => {
  const T = () => performance.timeOrigin + performance.now();
  window.__ws = []; window.__raf = [];
  // viser reads its WebSocket in a Web Worker and posts each batch to the page
  const Orig = window.Worker;
  window.Worker = class extends Orig {
    constructor(...a) {
      super(...a);
      this.addEventListener('message', () => { window.__ws.push(T()); });
    }
  };
  const loop = () => { window.__raf.push(T()); requestAnimationFrame(loop); };
  requestAnimationFrame(loop);
})();"""

CLICK_JS = """(name) => {
  const b = [...document.querySelectorAll('button')].find(
      (x) => x.textContent.trim() === name);
  if (!b) return null;
  const t = performance.timeOrigin + performance.now();
  b.click();
  return t;
}"""


# ---------------------------------------------------------------------------------------------
# the app and its marks
# ---------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Marks:
    """The console's timing file (JSON lines), read incrementally."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[dict[str, Any]] = []
        self._pos = 0

    def refresh(self) -> list[dict[str, Any]]:
        if self.path.exists():
            with self.path.open() as f:
                f.seek(self._pos)
                data = f.read()
            end = data.rfind("\n") + 1  # a line being written waits for the next read
            self._pos += len(data[:end].encode())
            self.items.extend(json.loads(line) for line in data[:end].splitlines() if line)
        return self.items

    def since(self, n: int, event: str, after: float = 0.0) -> list[dict[str, Any]]:
        return [m for m in self.refresh()[n:] if m["event"] == event and m["t"] >= after]


class App:
    """``python -m app`` from ``repo`` with the timing hook."""

    def __init__(self, repo: Path, tmp: Path) -> None:
        self.repo = repo
        self.api = f"http://127.0.0.1:{free_port()}"
        marks = tmp / "marks.jsonl"
        env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1",
               "MANDIBLE_BENCH_TIMING": str(marks),
               "PYTHONPATH": os.pathsep.join([str(HOOK_DIR), str(repo)])}
        env.pop("MANDIBLE_LOG_LEVEL", None)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", "--port", self.api.rsplit(":", 1)[1],
             "--console-port", str(free_port()), "--data-dir", str(tmp / "data")],
            cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.marks = Marks(marks)
        self.login_url = self._wait_url(120.0)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def _wait_url(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if "operator console:" in line:
                    return line.split("operator console:")[1].strip()
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError("no console address:\n" + "".join(self.lines[-40:]))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


# ---------------------------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------------------------
@dataclass
class Figures:
    """Per-trial figures [ms] of one tree, keyed by name."""

    samples: dict[str, list[float]] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def add(self, name: str, value: float) -> None:
        self.samples.setdefault(name, []).append(value)


def wait_until(fn: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = fn()
        if v:
            return v
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.02)


class Session:
    """One console page against one app."""

    def __init__(self, app: App, browser: Browser) -> None:
        self.app = app
        self.page: Page = browser.new_page(viewport=VIEWPORT)  # type: ignore[arg-type]
        self.page.set_default_timeout(60_000)
        self.page.add_init_script(INIT_JS)
        self.page.goto(app.login_url)
        self.page.get_by_role("button", name="EMERGENCY STOP").wait_for()
        self.page.locator("canvas[data-engine]").wait_for()
        alert = self.page.locator("#webgl-software-rendering button")
        if alert.count():
            alert.first.dispatch_event("click")
        self.page.evaluate(OBSERVER_JS)
        self.offset_s = self._clock_offset()
        self.page.evaluate(CLICK_JS, "Take control")
        self.page.get_by_text(re.compile(r"^You hold control")).wait_for()
        self.page.wait_for_timeout(1500)  # meshes and the first map arrive after the canvas

    def _clock_offset(self) -> float:
        """browser wall clock - server wall clock [s], from the tightest of 15 brackets."""
        best = (1e9, 0.0)
        for _ in range(15):
            a = time.time()
            b = float(self.page.evaluate("() => performance.timeOrigin + performance.now()"))
            c = time.time()
            best = min(best, (c - a, b / 1e3 - (a + c) / 2))
        return best[1]

    def browser(self, kind: str, start: int = 0) -> list[dict[str, Any]]:
        """The page's records of ``kind`` from index ``start``, times on the server clock
        [s]."""
        out = self.page.evaluate(f"(s) => window.__bench.{kind}.slice(s)", start)
        for e in out:
            e["t"] = e["t"] / 1e3 - self.offset_s
            if e.get("painted") is not None:
                e["painted"] = e["painted"] / 1e3 - self.offset_s
        return list(out)

    def count(self, kind: str) -> int:
        return int(self.page.evaluate(f"() => window.__bench.{kind}.length"))

    def messages_after(self, t: float) -> float | None:
        """When the first message batch after ``t`` [s, server clock] reached the page."""
        got = self.page.evaluate("(s) => window.__ws.find((t) => t >= s) ?? null",
                                 (t - 0.002 + self.offset_s) * 1e3)
        return None if got is None else got / 1e3 - self.offset_s

    def x_mm(self) -> float:
        return float(self.page.get_by_label("Target x [mm]", exact=True).input_value())

    # -- map -------------------------------------------------------------------------------
    def map_trial(self, x: float, fig: Figures) -> None:
        m = self.app.marks
        n0, b0 = len(m.refresh()), self.count("img")
        box = self.page.get_by_label("Target x [mm]", exact=True)
        box.fill(f"{x:.1f}")
        box.press("Enter")

        def done() -> tuple[dict, dict, dict, dict] | None:
            inp = m.since(n0, "input")
            if not inp:
                return None
            req = m.since(n0, "heat_request", inp[0]["t"])
            if not req:
                return None
            draw = [d for d in m.since(n0, "draw") if d["t0"] >= req[0]["t"]]
            if not draw:
                return None
            img = [e for e in self.browser("img", b0)
                   if e["t"] >= draw[0]["t"] - 0.002 and e["painted"] is not None]
            return (inp[0], req[0], draw[0], img[0]) if img else None

        try:
            inp, req, draw, img = wait_until(done, 20.0, "the map after a target change")
        except TimeoutError as exc:
            fig.failures.append(str(exc))
            return
        total = (img["painted"] - inp["t"]) * 1e3
        assess = (req["t"] - inp["t"]) * 1e3
        compute = (draw["t"] - draw["t0"]) * 1e3
        fig.add("map: event -> map visible", total)
        fig.add("map:   assessment (event -> map asked)", assess)
        fig.add("map:   map asked -> drawing starts", (draw["t0"] - req["t"]) * 1e3)
        fig.add("map:   drawing (compute + encode)", compute)
        msg = self.messages_after(draw["t"])
        if msg is not None and msg <= img["t"]:
            fig.add("map:   drawn -> message in the page", (msg - draw["t"]) * 1e3)
            fig.add("map:   message -> <img> src changed", (img["t"] - msg) * 1e3)
        fig.add("map:   drawn -> <img> src changed", (img["t"] - draw["t"]) * 1e3)
        fig.add("map:   src changed -> decoded, painted", (img["painted"] - img["t"]) * 1e3)
        fig.add("map: overhead (visible - assessment - drawing)", total - assess - compute)

    # -- plan ------------------------------------------------------------------------------
    def plan_trial(self, fig: Figures) -> str | None:
        m = self.app.marks
        n0, b0, s0 = len(m.refresh()), self.count("img"), self.count("stats")
        t_click = self.page.evaluate(CLICK_JS, "Plan")
        if t_click is None:
            fig.failures.append("no Plan button")
            return None
        t_click = t_click / 1e3 - self.offset_s

        def done() -> tuple[dict, dict, dict, dict, dict] | None:
            cmd, reply, prev = (m.since(n0, "plan_cmd"), m.since(n0, "plan_reply"),
                                m.since(n0, "preview"))
            fail = m.since(n0, "plan_fail")
            if fail:
                raise RuntimeError(f"plan refused: {fail[0]['why']}")
            if not (cmd and reply and prev):
                return None
            pid = reply[0]["id"][:8]
            stats = [e for e in self.browser("stats", s0) if e["id"] == pid]
            # the map with the path: the first one drawn after the reply (it may be sent
            # before the preview's other parts are)
            draw = [d for d in m.since(n0, "draw") if d["t0"] >= reply[0]["t"]]
            img = [e for e in self.browser("img", b0)
                   if draw and e["t"] >= draw[0]["t"] - 0.002 and e["painted"] is not None]
            if not (stats and img):
                return None
            return cmd[0], reply[0], prev[0], stats[0], img[0]

        try:
            cmd, reply, prev, stats, img = wait_until(done, 60.0, "the plan in the page")
        except RuntimeError as exc:
            fig.failures.append(str(exc))
            return None
        except TimeoutError as exc:
            seen = sorted({e["event"] for e in m.refresh()[n0:]})
            warn = [ln for ln in self.app.lines[-200:] if "WARNING" in ln or "ERROR" in ln]
            why = self.page.evaluate(
                "() => (document.body.innerText.match(/No plan[^\\n]*/) || [''])[0]")
            fig.failures.append(f"{exc}; console events since the click {seen}; {why}; "
                                f"{''.join(warn[-3:])}")
            return None
        rt = float(reply["wall_ms"])
        fig.add("plan: click -> stats visible", (stats["t"] - t_click) * 1e3)
        fig.add("plan:   click in page -> command at the server", (cmd["t"] - t_click) * 1e3)
        fig.add("plan:   round trip to the service (computed)", rt)
        fig.add("plan:   service's planning_ms", float(reply["planning_ms"] or 0.0))
        fig.add("plan:   reply -> preview handed to viser", (prev["t"] - reply["t"]) * 1e3)
        fig.add("plan: reply -> stats visible", (stats["t"] - reply["t"]) * 1e3)
        fig.add("plan: reply -> path on the map visible", (img["painted"] - reply["t"]) * 1e3)
        fig.add("plan: overhead (click -> stats - round trip)",
                (stats["t"] - t_click) * 1e3 - rt)
        return str(reply["id"])

    # -- execute, telemetry ----------------------------------------------------------------
    def execute_and_measure(self, fig: Figures, limit: int) -> None:
        """Approve and execute the plan on screen; each label move during the motion is a
        telemetry trial."""
        m = self.app.marks
        self.page.get_by_role("button", name="Approve...").wait_for()
        wait_until(lambda: self.page.get_by_role("button", name="Approve...").is_enabled(),
                   30, "Approve enabled")
        self.page.evaluate(CLICK_JS, "Approve...")
        dialog = self.page.get_by_role("dialog")
        dialog.get_by_role("button", name="Confirm approval").dispatch_event("click")
        wait_until(lambda: self.page.get_by_role("button", name="Execute").is_enabled(),
                   30, "Execute enabled")
        n0 = len(m.refresh())
        self.page.evaluate(CLICK_JS, "Execute")
        # the motion: done when moving samples stop for 1.5 s
        wait_until(lambda: m.since(n0, "sample"), 30, "a moving sample")
        wait_until(lambda: time.time() - m.since(n0, "sample")[-1]["t"] > 1.5, 60,
                   "the motion's end")
        samples = m.since(n0, "sample")
        poses = [p for p in m.since(n0, "pose") if p["t0"] <= samples[-1]["t"] + 0.5]
        ws = [t / 1e3 - self.offset_s for t in self.page.evaluate(
            "(s) => window.__ws.filter((t) => t >= s)", (samples[0]["t"] + self.offset_s) * 1e3)]
        frames = [t / 1e3 - self.offset_s for t in self.page.evaluate(
            "(s) => window.__raf.filter((t) => t >= s)", (samples[0]["t"] + self.offset_s) * 1e3)]
        used = 0
        for pose in poses[1:]:  # the first may be a sample from before the motion
            if used >= limit:
                break
            src = [s for s in samples if s["j2"] == pose["j2"] and s["t"] <= pose["t0"]]
            msg = next((t for t in ws if t >= pose["t"] - 0.002), None)
            if not src or msg is None:
                continue
            later = [f for f in frames if f >= msg]
            if len(later) < 2:
                continue
            s = src[-1]
            used += 1
            # the frame after the message renders it; the next frame's start is when that
            # one is on screen
            total = (later[1] - s["t"]) * 1e3
            work = (pose["t"] - pose["t0"]) * 1e3
            fig.add("3D: sample -> frame with the pose shown", total)
            fig.add("3D:   sample read -> display applies it", (pose["t0"] - s["t"]) * 1e3)
            fig.add("3D:   posing the robot (computed)", work)
            fig.add("3D:   posed -> message in the page", (msg - pose["t"]) * 1e3)
            fig.add("3D:   message -> frame shown", (later[1] - msg) * 1e3)
            fig.add("3D: overhead (visible - posing)", total - work)
        if not used:
            fig.failures.append(f"no telemetry trial ({len(poses)} poses, {len(ws)} messages, "
                                f"{len(samples)} samples)")
        wait_until(lambda: self.page.get_by_role("button", name="Plan").is_enabled(), 30,
                   "Plan enabled after the motion")
        self.page.wait_for_timeout(1000)


def run_round(repo: Path, browser: Browser, fig: Figures, trials: int) -> None:
    with tempfile.TemporaryDirectory(prefix="bench-console-") as tmp:
        app = App(repo, Path(tmp))
        try:
            s = Session(app, browser)
            try:
                x0 = s.x_mm()
                for k in range(trials):  # a new target, then a plan to it
                    s.map_trial(x0 - (10.0 if k % 2 == 0 else 25.0), fig)
                    s.page.wait_for_timeout(300)
                    s.plan_trial(fig)
                    s.page.wait_for_timeout(300)
                # a motion long enough for the telemetry trials: the first target that plans
                for dx in (-60.0, -45.0, -80.0, -35.0, 10.0):
                    s.map_trial(x0 + dx, Figures())
                    if s.plan_trial(Figures()) is not None:
                        break
                else:
                    fig.failures.append("no plan for the telemetry motion")
                    return
                try:
                    s.execute_and_measure(fig, 3 * trials)
                except TimeoutError as exc:
                    fig.failures.append(f"the telemetry motion: {exc}")
            finally:
                s.page.close()
        finally:
            app.close()


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------
def pct(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


GOALS = {"map: event -> map visible": GOAL_MAP_MS,
         "plan: reply -> path on the map visible": GOAL_PATH_MS,
         "plan: reply -> stats visible": GOAL_PATH_MS,
         "3D: sample -> frame with the pose shown": GOAL_3D_MS}


def report(results: dict[str, Figures]) -> None:
    names: list[str] = []
    for f in results.values():
        names += [n for n in f.samples if n not in names]
    repos = list(results)
    head = f"{'ms: median / p95 / worst (n)':52}" + "".join(f" | {r[-28:]:>30}" for r in repos)
    print(head)
    print("-" * len(head))
    for n in names:
        row = f"{n:52}"
        for r in repos:
            xs = results[r].samples.get(n, [])
            cell = (f"{statistics.median(xs):.1f} / {pct(xs, 0.95):.1f} / {max(xs):.1f} "
                    f"({len(xs)})") if xs else "-"
            row += f" | {cell:>30}"
        goal = GOALS.get(n)
        if goal is not None:
            verdicts = []
            for r in repos:
                xs = results[r].samples.get(n, [])
                verdicts.append("?" if not xs else "PASS" if statistics.median(xs) <= goal
                                else "FAIL")
            row += f"   goal median <= {goal:.0f}: {' / '.join(verdicts)}"
        print(row)
    for r, f in results.items():
        for why in f.failures:
            print(f"failed trial ({r}): {why}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=15, help="trials per measure per round")
    ap.add_argument("--quick", action="store_true", help="5 trials, 1 round")
    ap.add_argument("--rounds", type=int, default=1, help="rounds (every repo in each)")
    ap.add_argument("--repo", type=Path, action="append",
                    help="tree to run (repeatable, interleaved per round; default this one)")
    ap.add_argument("--save", type=Path, help="write every sample as JSON here")
    args = ap.parse_args(argv)
    trials = 5 if args.quick else args.trials
    rounds = 1 if args.quick else args.rounds
    repos = [p.resolve() for p in (args.repo or [_ROOT])]
    print(f"bench_console: {trials} trials x {rounds} round(s), trees {', '.join(map(str, repos))}")
    print(f"load average at start: {load_average()}")
    results = {str(r): Figures() for r in repos}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            for k in range(rounds):
                for repo in repos if k % 2 == 0 else reversed(repos):
                    t0 = time.monotonic()
                    run_round(repo, browser, results[str(repo)], trials)
                    print(f"round {k + 1}, {repo}: {time.monotonic() - t0:.0f} s, "
                          f"load average {load_average()}", flush=True)
        finally:
            browser.close()
    print(f"load average at end: {load_average()}")
    print("Clock: console time.time() and the page's performance.timeOrigin + now() (wall "
          "clock, offset measured and removed).")
    report(results)
    if args.save:
        args.save.write_text(json.dumps({r: {"samples": f.samples, "failures": f.failures}
                                         for r, f in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
