"""A3.6 questionnaire: only the scale's values, every item answered, Q4 text only with difficulties."""

from __future__ import annotations

from typing import Any

import pytest

from app.study import QuestionnaireError, StudyDefinition, validate_answers

GOOD: dict[str, Any] = {
    "Q1": 4,
    "Q2": 5,
    "Q3": 3,
    "Q4": "some",
    "Q4_text": "  toe up was hard  ",
    "Q5": "not",
    "Q6": "tiring",
}


def _problems(a3: StudyDefinition, answers: dict[str, Any], interface: str = "pedal") -> dict[str, str]:
    with pytest.raises(QuestionnaireError) as err:
        validate_answers(a3, interface, answers)
    return dict(err.value.problems)


def test_valid_answers_carry_value_score_label_and_text(a3: StudyDefinition) -> None:
    v = validate_answers(a3, "pedal", GOOD)
    by = v.by_id()
    assert v.interface == "pedal" and list(by) == ["Q1", "Q2", "Q3", "Q4", "Q5", "Q6"]
    assert (by["Q1"].value, by["Q1"].score, by["Q1"].label) == (4, 4, "agree")
    assert (by["Q4"].value, by["Q4"].score, by["Q4"].text) == ("some", 2, "toe up was hard")
    assert (by["Q5"].score, by["Q6"].score) == (1, 2)
    assert v.scores() == {"q1": 4, "q2": 5, "q3": 3, "q4": 2, "q4_text": "toe up was hard", "q5": 1, "q6": 2}


@pytest.mark.parametrize(
    ("item", "value"),
    [("Q1", 0), ("Q2", 6), ("Q3", "4"), ("Q1", True), ("Q3", 3.5), ("Q4", "no"), ("Q5", 1), ("Q6", "VERY")],
)
def test_values_outside_the_scale_are_refused(a3: StudyDefinition, item: str, value: Any) -> None:
    probs = _problems(a3, {**GOOD, item: value})
    assert list(probs) == [item]
    assert "allowed values" in probs[item]
    if item in ("Q1", "Q2", "Q3"):
        assert "1 (strongly disagree)" in probs[item] and "5 (strongly agree)" in probs[item]
    if item == "Q4":
        assert "'none'" in probs[item] and "'a_lot'" in probs[item]
    if item in ("Q5", "Q6"):
        assert "'not'" in probs[item] and "'tiring'" in probs[item] and "'very'" in probs[item]


def test_missing_and_unknown_keys_all_reported(a3: StudyDefinition) -> None:
    answers = {k: v for k, v in GOOD.items() if k not in ("Q2", "Q6")}
    answers["Q7"] = 3
    probs = _problems(a3, answers)
    assert set(probs) == {"Q2", "Q6", "Q7"}
    assert "missing" in probs["Q2"] and "unknown" in probs["Q7"]


def test_free_text_only_with_difficulties(a3: StudyDefinition) -> None:
    probs = _problems(a3, {**GOOD, "Q4": "none", "Q4_text": "nothing"})
    assert list(probs) == ["Q4_text"] and "'some', 'a_lot'" in probs["Q4_text"]
    # Blank text with "none" is no text; "a_lot" without text is fine (the text is optional).
    assert validate_answers(a3, "pedal", {**GOOD, "Q4": "none", "Q4_text": "   "}).by_id()["Q4"].text is None
    no_text = {k: v for k, v in GOOD.items() if k != "Q4_text"} | {"Q4": "a_lot"}
    assert validate_answers(a3, "buttons", no_text).scores()["q4_text"] is None
    assert "must be text" in _problems(a3, {**GOOD, "Q4_text": 12})["Q4_text"]
    assert "longer than 2000" in _problems(a3, {**GOOD, "Q4_text": "x" * 2001})["Q4_text"]


def test_unknown_interface_is_refused(a3: StudyDefinition) -> None:
    probs = _problems(a3, GOOD, interface="joystick")
    assert "pedal" in probs["interface"] and "buttons" in probs["interface"]
    with pytest.raises(QuestionnaireError, match="must be an object"):
        validate_answers(a3, "pedal", [4, 5])  # type: ignore[arg-type]


# A3.6 as the report prints it: item stems and the options under each. Q6's options are the last line of
# the text as it reaches us (cut off there); the definition's are the project's own, Q5's three.
REPORT_ITEMS = {
    "Q1": ("The mapping between foot movements and the robot movements is intuitive.",
           "strongly disagree, disagree, neutral, agree, strongly agree"),
    "Q2": ("It was easy for me to control the robot arm with the foot.",
           "strongly disagree, disagree, neutral, agree, strongly agree"),
    "Q3": ("I could control the robot arm accurately with the foot",
           "strongly disagree, disagree, neutral, agree, strongly agree"),
    "Q4": ("Did you meet some difficulties in the operation?", "no difficulty, some difficulties, a lot of difficulties"),
    "Q5": ("It was physically tiring for me to operate the robot", "not tiring, tiring, very tiring"),
    "Q6": ("It was mentally tiring for me to operate the robot", "not tiring, tiring, very tiring"),
}


@pytest.mark.parametrize("name", ["a3", "tiny"])
def test_the_items_are_worded_as_in_a3_6(name: str, request: pytest.FixtureRequest) -> None:
    definition: StudyDefinition = request.getfixturevalue(name)
    items = definition.questionnaire.items
    assert [it.id for it in items] == list(REPORT_ITEMS)
    for it in items:
        stem, options = REPORT_ITEMS[it.id]
        # the report drops the full stop after Q3, Q5 and Q6: the definition ends every statement with one
        assert it.text.rstrip(".") == stem.rstrip("."), it.id
        assert [o.label for o in it.scale] == options.split(", "), it.id
    q4 = definition.questionnaire.item("Q4")
    assert q4.free_text is not None and q4.free_text.prompt == "If you had difficulties, please specify them:"
