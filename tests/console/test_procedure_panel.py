"""The Procedure tab's plan sources and its configuration flags (no browser: the flow is in
test_procedure_browser.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.__main__ import main
from app.console.procedure_panel import DEFAULT_PLAN, EXAMPLE_PLANS, plan_files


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
