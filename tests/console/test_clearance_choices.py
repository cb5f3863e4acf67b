"""The console's Clearance choices end at the tracking envelope (the service's floor)."""

from __future__ import annotations

import pytest

from app.console.console import clearance_choices


@pytest.mark.parametrize(("env", "last", "margins"), [
    (9.01, 9.1, [20.0, 10.0]), (1.5, 1.5, [20.0, 10.0, 5.0, 2.0]), (12.0, 12.0, [20.0])])
def test_choices_never_go_below_the_envelope(env: float, last: float,
                                             margins: list[float]) -> None:
    choices = clearance_choices(env)
    assert choices[0].startswith("auto") and f"{last:.1f} mm" in choices[0]
    values = [float(c.split()[0]) for c in choices[1:]]
    assert values == [*margins, last]
    assert min(values) >= env
    assert "minimum" in choices[-1]
