"""The wording of the planning refusals (issue 13 defect 5: "the goal collides at clearance
0 mm: goal collides (clearance -24.34 mm)" said "collides" and "clearance" twice)."""

from __future__ import annotations

from app.service.planning import _overlap_text


def test_the_planners_clearance_becomes_how_much_too_close() -> None:
    assert _overlap_text("goal collides (clearance -24.34 mm)") == ": 24.34 mm too close"
    assert _overlap_text("start collides (clearance 0.00 mm)") == ": 0.00 mm too close"
    sentence = f"the goal collides{_overlap_text('goal collides (clearance -24.34 mm)')} " \
               "at clearance 0 mm"
    assert sentence == "the goal collides: 24.34 mm too close at clearance 0 mm"
    assert sentence.count("collides") == 1 and sentence.count("clearance") == 1


def test_an_unexpected_planner_message_is_quoted_not_lost() -> None:
    assert _overlap_text("something else") == " (something else)"
    assert _overlap_text("") == ""
