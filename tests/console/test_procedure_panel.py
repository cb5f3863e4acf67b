"""The Procedure tab's plan sources and its configuration flags (no browser: the flow is in
test_procedure_browser.py)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from live_server import Server
from viser._gui_handles import UploadedFile

from app.__main__ import main
from app.console.access import AccessConfig
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.launch import start_console
from app.console.procedure_panel import DEFAULT_PLAN, EXAMPLE_PLANS, plan_files
from app.console.service_client import ServiceRefused
from app.console.surgical_procedure import CLEAR_DEG


def test_plan_files_lists_the_examples_and_the_plans_directory(tmp_path: Path) -> None:
    mine = tmp_path / "plans"
    mine.mkdir()
    (mine / "b.json").write_text("{}")
    (mine / "a.json").write_text("{}")
    (mine / "notes.txt").write_text("not a plan")
    files = plan_files([EXAMPLE_PLANS, mine, tmp_path / "missing"])
    assert files[f"plans/{DEFAULT_PLAN.name}"] == DEFAULT_PLAN
    # the same folder name twice: the second is listed by its full path
    assert list(files)[1:] == [str(mine / "a.json"), str(mine / "b.json")]
    assert plan_files([tmp_path / "missing"]) == {}


@pytest.mark.parametrize(("flag", "value"), [("--fre-max-rms-mm", "0"),
                                             ("--fre-max-mm", "nan"),
                                             ("--fre-max-mm", "25")])
def test_registration_limit_flags_out_of_range_are_refused(
        flag: str, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([flag, value])
    assert exc.value.code == 2
    assert f"{flag} must be above 0 and at most 20 mm" in capsys.readouterr().err


# -- the panel against the real service, without a browser ----------------------------------
# (the commands are called as the console's command callbacks call them, after the control
# check; execution needs a live browser and is in test_procedure_browser.py)

TOKEN = "procedure-panel-token"


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, OperatorConsole]]:
    tmp = tmp_path_factory.mktemp("panel")
    srv = Server(tmp, TOKEN)
    console = start_console(srv.url, TOKEN, ConsoleOptions(port=0),
                            AccessConfig(login_token="procedure-panel-login-0123456789"))
    yield srv, console
    console.close()
    srv.stop()


def test_a_refused_upload_changes_nothing(rig: tuple[Server, OperatorConsole]) -> None:
    srv, console = rig
    panel = console.procedure
    run = panel.run
    assert run is not None
    before = srv.client.get("/api/state").json()
    doc = json.loads(DEFAULT_PLAN.read_text())
    doc["fiducials"][0]["robot_mm"][0] += 8.0  # symphysis 8 mm off
    for content, why in ((json.dumps(doc).encode(), "check fiducial symphysis"),
                         (b"\xff\xfe", "is not UTF-8 text"),
                         (DEFAULT_PLAN.read_bytes().replace(b"560.0", b"NaN", 1),
                          "NaN is not a number")):
        panel.upload_btn._impl.value = UploadedFile("mine.json", content)
        with pytest.raises(ServiceRefused, match=why):
            panel._do_load_upload(0)
        assert panel.run is run and run.position == 0
        assert "Plan refused" in panel.plan_md.content
        assert "still **Example: segmental mandible reconstruction**" in panel.plan_md.content
    after = srv.client.get("/api/state").json()
    assert after["latest_plans"] == before["latest_plans"]
    panel.upload_btn._impl.value = UploadedFile("good.json", DEFAULT_PLAN.read_bytes())
    panel._do_load_upload(0)
    assert panel.run is not run and panel.run.procedure.source == "upload: good.json"
    assert "FRE 0.21 mm RMS" in panel.plan_md.content


def test_a_motion_tab_plan_makes_the_procedure_plan_stale(
        rig: tuple[Server, OperatorConsole]) -> None:
    srv, console = rig
    panel = console.procedure
    panel._do_plan(0)
    pv = panel.preview
    assert pv is not None and pv.index == 0 and pv.plan["arm"] == "middle"
    assert pv.q.shape[1] == 6 and np.allclose(pv.q[-1, 1:3], np.radians(CLEAR_DEG["middle"]))
    assert console.preview is None  # planning here discarded the Motion tab's plan
    # The Motion tab plans (its target is the middle arm's tool, 5 cm nearer the column).
    assert console.target is not None
    console._set_target(console.target + np.array([-0.05, 0.0, 0.0]))
    console._do_plan(0)
    assert console.preview is not None
    with pytest.raises(ServiceRefused, match="a plan made on the Motion tab replaced this one"):
        panel._do_approve(0, pv.plan["id"], pv.plan["hash"])
    assert srv.client.get("/api/state").json()["approved_plan"] is None
    assert panel.preview is None
    # Planned again here, approved: exactly that plan is the service's approved one.
    panel._do_plan(0)
    pv = panel.preview
    assert pv is not None and console.preview is None
    panel._do_approve(0, pv.plan["id"], pv.plan["hash"])
    assert srv.client.get("/api/state").json()["approved_plan"] == pv.plan["id"]
    with pytest.raises(ServiceRefused, match="connection is not live"):
        panel._do_execute(0)  # no live browser: no motion
    assert srv.client.get("/api/state").json()["state"] == "APPROVED"
